# SMoFinder — the commands of the README.
#   make demo                 index the built-in demo library and run a query
#   make demo DATA=folder/    the same on your own folder of ASF/AMC files
#   make test                 virtualenv, install, unpack the shared data, run the tests
#   make index DATA=data/cmu [SHARDS=shards/]
#   make data                 unpack ../shared/data into data/ (instant the second time)

PYTHON ?= python3
VENV   ?= .venv
SHARED ?= ../shared
SHARDS ?= shards/
JOBS   ?= 2
BIN     = $(VENV)/bin
STAMP   = $(VENV)/.installed

.PHONY: all venv data demo test index query stats bench clean

all: test

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip

$(STAMP): $(BIN)/python pyproject.toml
	$(BIN)/pip install --quiet -e '.[test]'
	touch $(STAMP)

venv: $(STAMP)

data:
	@if [ -x $(SHARED)/data/unpack.sh ]; then $(SHARED)/data/unpack.sh data; \
	else echo "no $(SHARED)/data: the tests that need the shared data sets will be skipped"; fi

demo: $(STAMP)
ifdef DATA
	$(BIN)/smofinder demo $(DATA) --shards $(SHARDS)demo-user --jobs $(JOBS)
else
	$(BIN)/smofinder demo --shards $(SHARDS)demo --jobs $(JOBS)
endif

test: $(STAMP) data
	$(BIN)/python -m pytest $(PYTEST_ARGS)

index: $(STAMP)
	@test -n "$(DATA)" || { echo "usage: make index DATA=folder/ [SHARDS=shards/]"; exit 2; }
	$(BIN)/smofinder index $(DATA) --shards $(SHARDS) --jobs $(JOBS) $(INDEX_ARGS)

stats: $(STAMP)
	$(BIN)/smofinder stats --shards $(SHARDS)

clean:
	rm -rf $(VENV) shards/demo shards/demo-library *.egg-info

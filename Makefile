# SMoFinder — the commands of the README.
#   make demo                 index the built-in demo library and run a query
#   make demo DATA=folder/    the same on your own folder of ASF/AMC files
#   make test                 virtualenv, install, unpack the shared data, run the tests
#   make test-fast            the unit and docs tests only: synthetic data, no shared data sets, the slow ones aside (a minute of CPU, in 2 processes)
#   make index DATA=data/cmu [SHARDS=shards/]
#   make reindex DATA=data/cmu [SHARDS=shards/]   bring the index in line with the folder (what cron runs)
#   make data                 unpack ../shared/data into data/ (instant the second time)
#   make bench / bench-quick  the benchmarks (under 20 / 3 minutes); figures appended to bench/RESULTS.md
#   make serve [SHARDS=shards/] [PORT=8000]   the web app on http://127.0.0.1:PORT/
#   make aot                  the optional ahead-of-time kernels (the aot extra): short commands start without numba
#   make bench-install        time make demo on a fresh clone against a plain venv with the same dependencies
#   make debs                 install the Debian packages the tests use: chromium, ffmpeg (root, only when missing)

PYTHON ?= python3
VENV   ?= .venv
SHARED ?= ../shared
SHARDS ?= shards/
JOBS   ?= 2
PORT   ?= 8000
BIN     = $(VENV)/bin
STAMP   = $(VENV)/.installed
TEST_STAMP = $(VENV)/.installed-test

.PHONY: all venv aot data demo test test-fast index reindex query stats bench bench-quick bench-install clean serve debs browser

all: test

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

# The runtime dependencies only, then the kernels a first run needs, compiled on two cores
# (smofinder/warmup.py); the test tools and the ahead-of-time kernels are separate targets.
$(STAMP): $(BIN)/python pyproject.toml
	$(BIN)/pip install --quiet -e .
	$(BIN)/python -m compileall -q smofinder  # byte code, as a non-editable install has it
	$(BIN)/python -m smofinder.warmup
	touch $(STAMP)

venv: $(STAMP)

$(TEST_STAMP): $(STAMP)
	$(BIN)/pip install --quiet -e '.[test]'
	$(BIN)/python -m smofinder.warmup --part queries  # the rest of the query kernels (banded DTW, alignment), as serve's
	touch $(TEST_STAMP)

# Optional: the kernels compiled ahead of time into smofinder/_kernels*.so (numba's pycc, which
# needs setuptools: the aot extra), so that the short commands never load numba; about a minute.
aot: $(STAMP)
	$(BIN)/pip install --quiet -e '.[aot]'
	$(BIN)/python -m smofinder.warmup --aot

data:
	@if [ -x $(SHARED)/data/unpack.sh ]; then $(SHARED)/data/unpack.sh data; \
	else echo "no $(SHARED)/data: the tests that need the shared data sets will be skipped"; fi

demo: $(STAMP)
ifdef DATA
	$(BIN)/smofinder demo $(DATA) --shards $(SHARDS)demo-user --jobs $(JOBS)
else
	$(BIN)/smofinder demo --shards $(SHARDS)demo --jobs $(JOBS)
endif

# The Debian packages the tests use: chromium (the browser test drives it; no test tool ever
# downloads a browser) and ffmpeg (MP4 renders).  Installed only when missing, as root.
debs:
	@missing=""; \
	command -v chromium >/dev/null 2>&1 || command -v chromium-browser >/dev/null 2>&1 || missing="chromium"; \
	command -v ffmpeg >/dev/null 2>&1 || missing="$$missing ffmpeg"; \
	if [ -z "$$missing" ]; then :; \
	elif [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	  echo "installing Debian's $$missing for the tests"; \
	  { apt-get update -q && DEBIAN_FRONTEND=noninteractive apt-get install -y -q $$missing >/dev/null; } \
	  || echo "could not install $$missing: the tests that need it will be skipped"; \
	else echo "no $$missing (and no root apt-get to install it): the tests that need it will be skipped"; fi

browser: debs

test: $(TEST_STAMP) data debs
	$(BIN)/python -m pytest $(PYTEST_ARGS)

# The slow tests (marked slow: the ahead-of-time build, the fuzz cases …) run in make test; test-fast runs
# the others in JOBS processes (pytest-xdist, a test module to a process: its fixtures built once).
test-fast: $(TEST_STAMP)
	@start=$$(date +%s); $(BIN)/python -m pytest tests/unit tests/docs -m 'not slow' -n $(JOBS) --dist loadfile $(PYTEST_ARGS); rc=$$?; \
	echo "make test-fast: $$(( $$(date +%s) - start )) s"; exit $$rc

index: $(STAMP)
	@test -n "$(DATA)" || { echo "usage: make index DATA=folder/ [SHARDS=shards/]"; exit 2; }
	$(BIN)/smofinder index $(DATA) --shards $(SHARDS) --jobs $(JOBS) $(INDEX_ARGS)

reindex: $(STAMP)
	@test -n "$(DATA)" || { echo "usage: make reindex DATA=folder/ [SHARDS=shards/]"; exit 2; }
	$(BIN)/smofinder reindex $(DATA) --shards $(SHARDS) --jobs $(JOBS) $(REINDEX_ARGS)

serve: $(STAMP)
	$(BIN)/smofinder serve --shards $(SHARDS) --port $(PORT)

BENCH_STAMP = $(VENV)/.installed-bench
$(BENCH_STAMP): $(TEST_STAMP)
	$(BIN)/pip install --quiet -e '.[bench]'
	touch $(BENCH_STAMP)

bench: $(BENCH_STAMP) data
	$(BIN)/python -m bench.run $(BENCH)

bench-quick: $(BENCH_STAMP) data
	$(BIN)/python -m bench.run --quick $(BENCH)

bench-install:
	python3 -m bench.install --python $(PYTHON)

stats: $(STAMP)
	$(BIN)/smofinder stats --shards $(SHARDS)

clean:
	rm -rf $(VENV) shards/demo shards/demo-library *.egg-info

"""SMoFinder benchmarks: `python -m bench.run [--quick] [NAME ...]` (or `make bench`)."""

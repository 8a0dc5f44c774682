"""Benchmarks behind `make bench`: each module's `run()` returns (name, value, unit) rows."""

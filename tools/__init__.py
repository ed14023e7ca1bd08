"""Benchmarks, simulator front-ends and scripts (run as ``python tools/NAME.py``)."""

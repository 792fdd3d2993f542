"""Benchmarks: the performance table (bench.py) and the accuracy-vs-time study (study.py)."""

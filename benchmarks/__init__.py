"""Benchmarks: time and memory tables (`python -m benchmarks.bench`)."""

"""Benchmarks: each module prints its figures and the baseline it compares with (python -m bench.<name>)."""

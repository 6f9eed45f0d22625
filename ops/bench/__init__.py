"""Benchmarks (scripts with main(), not tests)."""

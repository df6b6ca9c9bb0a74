"""Benchmarks behind ``hdmap bench``."""

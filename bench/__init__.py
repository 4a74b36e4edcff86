"""Benchmarks (`make bench`): speed and memory numbers, printed, not asserted."""

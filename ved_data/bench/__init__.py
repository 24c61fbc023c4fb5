"""Benchmarks that print figures (`ved-data bench ...`): accuracy against synthetic ground truth,
speed against reference implementations. Never timed tests: figures are reported, not asserted."""

"""Benchmarks, demos and figure-producing scripts (importable so `sadm bench` can reach them)."""

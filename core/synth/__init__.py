"""Synthetic data with exact ground truth for tests and benchmarks (rigs, recordings)."""

"""Throughput benchmarks of imogic_jax (not installed with the package)."""

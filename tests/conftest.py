"""Shared test set-up: JAX's persistent compilation cache outside the repository (so that the
suite compiles each program once per machine rather than once per run) and quiet logs, as
every entry point sets them."""

from imogic_jax.runtime import configure_runtime

configure_runtime(min_compile_time_s=0.0)

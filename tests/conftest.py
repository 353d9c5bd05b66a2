"""Shared test set-up: JAX's persistent compilation cache outside the repository, so that the
suite compiles each program once per machine rather than once per run."""

import os

import jax

jax.config.update(
    "jax_compilation_cache_dir",
    os.environ.get("IMOGIC_JAX_CACHE", os.path.expanduser("~/.cache/imogic_jax/jax")),
)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)

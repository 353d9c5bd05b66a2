"""Process-wide settings for imogic_jax's entry points and test suite.

They apply on request only: no module of the library changes global state when it is imported.
"""

import gc
import logging
import os

DEFAULT_CACHE_DIR = os.path.join("~", ".cache", "imogic_jax", "jax")
# XLA's CPU scheduler that orders a program for concurrency spreads the native engine's control
# step (about 190 small fusions) over the cores, where the threads' waiting for each other costs
# more than the operations: with the memory-ordered scheduler the step's call takes 120-180 us
# instead of 290-440 us on a 2-core CPU, with the same results to the bit (BENCHMARKS.md). A
# CPU-only option: other backends ignore it.
CPU_XLA_FLAGS = ("--xla_cpu_enable_concurrency_optimized_scheduler=false",)


def cache_dir() -> str:
    """JAX's persistent compilation cache: $IMOGIC_JAX_CACHE, or ~/.cache/imogic_jax/jax."""
    return os.environ.get("IMOGIC_JAX_CACHE", os.path.expanduser(DEFAULT_CACHE_DIR))


def configure_runtime(*, min_compile_time_s: float = 0.0) -> None:
    """Points JAX's compilation cache outside the repository; quiets JAX, orbax and MuJoCo.

    Call it before the first computation: it also adds `CPU_XLA_FLAGS` to `XLA_FLAGS` (a flag
    that `XLA_FLAGS` already sets keeps the user's value), which XLA reads once, when JAX first
    uses its backend.

    Args:
        min_compile_time_s: programs that compile faster than this are not cached; 0 (the default)
            caches every program, so that a warm run compiles nothing.
    """
    flags = os.environ.get("XLA_FLAGS", "")
    for flag in CPU_XLA_FLAGS:
        if flag.split("=")[0] not in flags:
            flags = f"{flags} {flag}".strip()
    os.environ["XLA_FLAGS"] = flags
    import jax
    import mujoco

    jax.config.update("jax_compilation_cache_dir", cache_dir())
    jax.config.update("jax_persistent_cache_min_compile_time_secs", min_compile_time_s)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    for name in ("absl", "jax", "orbax", "jax._src"):
        logging.getLogger(name).setLevel(logging.WARNING)
    # MuJoCo prints a warning for each diverging simulation and appends it to ./MUJOCO_LOG.TXT;
    # the engines flag those rollouts (metrics.jsonl: `diverged`), so keep them out of the console.
    mujoco_log = logging.getLogger("mujoco")
    mujoco.set_mju_user_warning(lambda message: mujoco_log.debug(message))


def freeze_before_exit() -> None:
    """Spares the interpreter's exit its final garbage collections over every object (`gc.freeze`).

    For an entry point about to return. Importing MJX with MuJoCo Warp leaves some 800,000
    tracked objects (Warp's parsed kernels), and the collections of the interpreter's shutdown
    traverse them all: 2.5 s on a 2-core CPU, 0.2 s frozen. The memory goes back to the system
    with the process.
    """
    gc.freeze()

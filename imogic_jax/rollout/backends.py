"""The rollout engines by name, and the choice `auto` makes."""

import jax

BACKENDS = ("auto", "mjx", "native")


def resolve_backend(backend: str) -> str:
    """`auto` is `native` when JAX runs on the CPU and `mjx` on an accelerator.

    On the CPU the C engine is much faster than MJX at every batch size measured
    (`python -m benchmarks.throughput`, BENCHMARKS.md; the 2-core development machine): block
    Task 2 1.4e5 against 4.5e4 physics steps/s at 15 rollouts and 2.4e5 against 2.9e4 at 64,
    the peg 6.3e4 against 2.5e3 at 15. MJX is for an accelerator with many rollouts at once.

    Args:
        backend: one of `BACKENDS`.

    Returns:
        "native" or "mjx".
    """
    if backend not in BACKENDS:
        raise ValueError(f"unknown rollout backend {backend!r}; choose one of {BACKENDS}")
    if backend == "auto":
        return "native" if jax.default_backend() == "cpu" else "mjx"
    return backend

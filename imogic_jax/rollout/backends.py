"""The rollout engines by name, and the choice `auto` makes."""

import jax

BACKENDS = ("auto", "mjx", "native")


def resolve_backend(backend: str) -> str:
    """`auto` is `native` when JAX runs on the CPU and `mjx` on an accelerator.

    On the CPU the C engine is much faster than MJX: on the 2-core development machine, for
    block Task 1 with contact-rich policies, 8e4 against 5e3 physics steps/s for 15 rollouts
    and 2.4e5 against 4e3 for 128. MJX pays off on an accelerator with many rollouts at once.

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

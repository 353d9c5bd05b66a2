"""The rollout engines by name, and the choice `auto` makes."""

import jax

BACKENDS = ("auto", "mjx", "native", "native_loop", "warp")


def resolve_backend(backend: str) -> str:
    """`auto` is `native` when JAX runs on the CPU and `warp` on an accelerator (`mjx` without Warp).

    On the CPU, `native_loop` where the native engine's kernel cannot be built (no C++ compiler:
    `native_kernel.kernel_unavailable`, which the trainer's first line then names). The C engine
    is much faster than MJX at every batch size measured
    (`python -m benchmarks.throughput`, BENCHMARKS.md; the 2-core development machine): block
    Task 2 1.4e5 against 5.0e4 physics steps/s at 15 rollouts and 2.6e5 against 2.8e4 at 64,
    the peg 8.1e4 against 3.0e3 at 15. On an H100 the Warp engine is the fastest at every batch
    size measured (BENCHMARKS.md): block Task 2 2.65e7 physics steps/s at 16384 rollouts against
    2.7e6 for `native_loop` and 9.9e5 for `native` over the host's 16 cores (2026-12-24); MJX
    was 0.4x Warp there on 2026-12-15 (6.1e6 against 1.5e7), the peg 4.7e5 against 1.7e6 at 4096.

    Args:
        backend: one of `BACKENDS`.

    Returns:
        "native", "native_loop", "mjx" or "warp".
    """
    if backend not in BACKENDS:
        raise ValueError(f"unknown rollout backend {backend!r}; choose one of {BACKENDS}")
    if backend == "auto":
        if jax.default_backend() == "cpu":
            from imogic_jax.rollout.native_kernel import kernel_unavailable

            return "native" if kernel_unavailable() is None else "native_loop"
        from imogic_jax.rollout.warp_engine import warp_available

        return "warp" if warp_available() is None else "mjx"
    return backend

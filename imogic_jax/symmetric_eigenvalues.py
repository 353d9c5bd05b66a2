"""Eigenvalues of small symmetric matrices, with no batch limit on any device.

The stability checks (eq. (6) in `imogic_jax.policy.is_stable`, the hold certificate in
`imogic_jax.hold`) need the eigenvalues of many (D, D) matrices, D <= 6: one set per member,
per rejection round, per search. On a GPU, `jnp.linalg.eigvalsh` calls cuSOLVER's batched
Jacobi solver, which refuses large batches: 1024 paper-scale searches of block Task 2 with the
hold certificate (16 rejection rounds of 15360 members with K = 8, about 3.9e6 matrices in one
call) stopped with `gpusolverDnSsyevjBatched_bufferSize ... cuSolver invalid value error` on
an H200 (jax 0.11.2). Off the CPU they are therefore computed by the cyclic Jacobi method
(Golub and Van Loan, Matrix Computations, 4th ed., section 8.5) written in
`jax.numpy`: array operations with no batch limit, fused into the surrounding kernels. On the
CPU, LAPACK's `eigvalsh` stays: it has no such limit, and the Jacobi method's longer programs
cost a paper-scale training on the 2-core CPU about 2 s of its 14-16 s (BENCHMARKS.md).

Each rotation zeroes one off-diagonal pair (p, q) with

    theta = (a_qq - a_pp) / (2 a_pq),  t = sign(theta) / (|theta| + sqrt(1 + theta^2)),
    c = 1 / sqrt(1 + t^2),  s = t c,  a_pp <- a_pp - t a_pq,  a_qq <- a_qq + t a_pq

(Rutishauser's update of the diagonal, which avoids the cancellation of rotating it). Measured
in float32 on random symmetric matrices (D in {2, 3, 6}, condition numbers 1 to 1e8): 6 sweeps
reach the floor of the rounding error, at most 4e-7 lambda_max against float64 (LAPACK's float32
`eigvalsh`: up to 1.3e-6; `pytest -s tests/test_symmetric_eigenvalues.py` prints both);
`SWEEPS` = 8 leaves two sweeps of margin. The tests run the Jacobi method on the CPU, alone and
inside both stability checks. NumPy inputs take NumPy's `eigvalsh`, in their own dtype.
"""

import functools
import itertools

import jax
import jax.numpy as jnp
import numpy as np

from imogic_jax.arrays import Array

SWEEPS = 8  # cyclic sweeps; 6 reach float32's rounding floor for D <= 6 (module docstring)


def symmetric_part(xp, matrices):
    """`(M + M^T) / 2` of each `(..., D, D)` matrix, exactly symmetric; `xp` is numpy or jax.numpy."""
    return 0.5 * (matrices + xp.swapaxes(matrices, -1, -2))


def symmetric_eigenvalues(matrices: Array, *, method: str | None = None) -> Array:
    """The eigenvalues of the symmetric part of each matrix, ascending.

    Args:
        matrices: `(..., D, D)`, NumPy or JAX; NaN entries give NaN eigenvalues.
        method: for JAX inputs, "lapack" (`jnp.linalg.eigvalsh`) or "jacobi"
            (`jacobi_eigenvalues`); None: `default_method()`.

    Returns:
        `(..., D)` in the inputs' namespace and dtype.
    """
    if isinstance(matrices, np.ndarray):
        return np.linalg.eigvalsh(symmetric_part(np, matrices))
    method = default_method() if method is None else method
    if method == "lapack":
        return jnp.linalg.eigvalsh(symmetric_part(jnp, matrices))
    if method == "jacobi":
        return jacobi_eigenvalues(matrices)
    raise ValueError(f"symmetric_eigenvalues: method must be 'lapack', 'jacobi' or None, got {method!r}")


def default_method() -> str:
    """The method for JAX inputs: LAPACK where JAX computes on the CPU, else Jacobi (module docstring)."""
    return "lapack" if jax.default_backend() == "cpu" else "jacobi"


@functools.partial(jax.jit, static_argnames="sweeps")  # one compilation per shape, also for eager callers
def jacobi_eigenvalues(matrices: Array, *, sweeps: int = SWEEPS) -> jax.Array:
    """The eigenvalues of the symmetric part of each matrix by cyclic Jacobi sweeps, ascending.

    `matrices (..., D, D)` -> `(..., D)`, in the inputs' dtype.
    """
    dim = matrices.shape[-1]
    pairs = tuple(itertools.combinations(range(dim), 2))

    def sweep(_, a):
        for p, q in pairs:
            a_pq, a_pp, a_qq = a[..., p, q], a[..., p, p], a[..., q, q]
            zero = a_pq == 0
            theta = (a_qq - a_pp) / (2 * jnp.where(zero, 1, a_pq))
            t = jnp.where(zero, 0, jnp.where(theta == 0, 1, jnp.sign(theta) / (jnp.abs(theta)
                                                                            + jnp.hypot(1, theta))))
            c = jax.lax.rsqrt(1 + t * t)[..., None]
            s = t[..., None] * c
            row_p, row_q = a[..., p, :], a[..., q, :]
            a = a.at[..., p, :].set(c * row_p - s * row_q).at[..., q, :].set(s * row_p + c * row_q)
            column_p, column_q = a[..., :, p], a[..., :, q]
            a = a.at[..., :, p].set(c * column_p - s * column_q).at[..., :, q].set(s * column_p + c * column_q)
            a = a.at[..., p, q].set(0).at[..., q, p].set(0)
            a = a.at[..., p, p].set(a_pp - t * a_pq).at[..., q, q].set(a_qq + t * a_pq)
        return a

    symmetric = symmetric_part(jnp, matrices)
    diagonalised = jax.lax.fori_loop(0, sweeps, sweep, symmetric) if pairs else symmetric
    return jnp.sort(jnp.diagonal(diagonalised, 0, -2, -1), axis=-1)

"""Cholesky factors of small SPD matrices and the whitening they give, fused on any device.

The hold certificate (`imogic_jax.hold`) whitens (D, D) matrices, D <= 6, by a Cholesky factor,
W = L^-1 X L^-T with M = L L^T: once per candidate, per rejection round, per search, so that
1024 paper-scale searches on a GPU whiten millions of them in one step of the certified sampler.
On the CPU this is LAPACK's (`jnp.linalg.cholesky`, then two `jnp.linalg.solve`). Elsewhere each
of those is a batched cuSOLVER or cuBLAS call per step, with its own launches and workspace,
for matrices of 4 to 36 entries; here they are written out entry by entry instead,

    L_jj = sqrt(m_jj - sum_{k<j} L_jk^2),   L_ij = (m_ij - sum_{k<j} L_ik L_jk) / L_jj   (i > j)
    (L^-1 B)_i = (b_i - sum_{k<i} L_ik (L^-1 B)_k) / L_ii                                   (rows)

(Cholesky-Banachiewicz and forward substitution; Golub and Van Loan, Matrix Computations, 4th
ed., algorithms 4.2.1 and 3.1.1): array operations that fuse into the surrounding kernels. Both
methods give NaN where the matrix is not positive definite (a pivot <= 0 or NaN), which every
comparison of the certificate refuses. The method follows the eigenvalues' rule
(`symmetric_eigenvalues.default_method`): LAPACK where JAX computes on the CPU, the written-out
forms elsewhere. The tests check the written-out forms on the CPU against float64 and inside the
certificate. Measured on an H200 (`python -m benchmarks.sampler_parts --num-seeds 1024`,
BENCHMARKS.md): the certificate of 245,760 block Task 2 candidates 8.0 ms against 9.0 ms with
cuSOLVER's and cuBLAS's batched calls, the whole sampler of 1024 searches 22.6 against 24.4 ms.
"""

import jax
import jax.numpy as jnp

from imogic_jax.arrays import Array
from imogic_jax.symmetric_eigenvalues import symmetric_part

METHODS = ("lapack", "unrolled")


def default_method() -> str:
    """LAPACK where JAX computes on the CPU, else the written-out forms (module docstring)."""
    return "lapack" if jax.default_backend() == "cpu" else "unrolled"


def _method(method: str | None) -> str:
    method = default_method() if method is None else method
    if method not in METHODS:
        raise ValueError(f"small_cholesky: method must be one of {METHODS} or None, got {method!r}")
    return method


def cholesky(matrices: Array, *, method: str | None = None) -> jax.Array:
    """The lower Cholesky factor of the symmetric part of each `(..., D, D)` matrix.

    NaN in the lower triangle of a matrix that is not positive definite (its upper stays 0, as
    LAPACK's). `method`: "lapack", "unrolled" or None (`default_method()`).
    """
    symmetric = symmetric_part(jnp, jnp.asarray(matrices))
    if _method(method) == "lapack":
        return jnp.linalg.cholesky(symmetric)
    dim = symmetric.shape[-1]
    factor: list[list[jax.Array]] = [[jnp.zeros(symmetric.shape[:-2], symmetric.dtype)] * dim for _ in range(dim)]
    definite = jnp.ones(symmetric.shape[:-2], bool)
    for j in range(dim):
        pivot = symmetric[..., j, j] - sum((factor[j][k] ** 2 for k in range(j)), jnp.zeros(()))
        definite = definite & (pivot > 0)  # (NaN compares False)
        factor[j][j] = jnp.sqrt(jnp.where(pivot > 0, pivot, 1))
        for i in range(j + 1, dim):
            dot = sum((factor[i][k] * factor[j][k] for k in range(j)), jnp.zeros(()))
            factor[i][j] = (symmetric[..., i, j] - dot) / factor[j][j]
    stacked = jnp.stack([jnp.stack(row, axis=-1) for row in factor], axis=-2)
    lower = jnp.tri(dim, dtype=bool)
    return jnp.where(definite[..., None, None] | ~lower, stacked, jnp.nan)


def whiten(factor: Array, matrices: Array, *, method: str | None = None) -> jax.Array:
    """`L^-1 sym(X) L^-T` for the lower factors `L (..., D, D)` and matrices `X (..., D, D)`.

    NaN where `L` has a NaN (a factor of a matrix that is not positive definite). `method` as
    for `cholesky`.
    """
    symmetric = symmetric_part(jnp, jnp.asarray(matrices))
    factor = jnp.asarray(factor)
    if _method(method) == "lapack":
        left = jnp.linalg.solve(factor, symmetric)
        return jnp.linalg.solve(factor, jnp.swapaxes(left, -1, -2))
    left = _forward_substitution(factor, symmetric)
    return _forward_substitution(factor, jnp.swapaxes(left, -1, -2))


def _forward_substitution(factor: jax.Array, right: jax.Array) -> jax.Array:
    """`L^-1 B` row by row, for lower triangular `L (..., D, D)` and `B (..., D, D)`."""
    factor, right = jnp.broadcast_arrays(factor, right)
    rows: list[jax.Array] = []
    for i in range(factor.shape[-1]):
        rest = sum((factor[..., i, k, None] * rows[k] for k in range(i)), jnp.zeros(()))
        rows.append((right[..., i, :] - rest) / factor[..., i, i, None])
    return jnp.stack(rows, axis=-2)

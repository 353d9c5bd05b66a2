"""Cholesky factors of small SPD matrices, the solves and the whitening they give, fused on any device.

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

The rollouts' control step solves with the arm's mass matrix (nv = 7) and its task-space mobility
(D = 6) at every control step of every simulation (`tasks.operational_space`): `solver` gives
M^-1 B by the factor and a forward and a back substitution,

    (L^-T Y)_i = (y_i - sum_{k>i} L_ki (L^-T Y)_k) / L_ii                                  (rows, last first)

the same rule choosing SciPy's `cho_factor` and `cho_solve` on the CPU.
"""

from collections.abc import Callable

import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl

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


def solver(matrix: Array, *, method: str | None = None) -> Callable[[Array], jax.Array]:
    """The map `B -> M^-1 B` for an SPD `matrix` M `(..., D, D)`, factored once.

    `B` is `(..., D)` or `(..., D, N)`. The method as for `cholesky`; "lapack" is SciPy's
    `cho_factor` and `cho_solve`. NaN where M is not positive definite (the written-out forms).
    """
    matrix = jnp.asarray(matrix)
    if _method(method) == "lapack":
        lapack_factor = jsl.cho_factor(matrix)

        def solve_columns(columns: jax.Array) -> jax.Array:
            return jsl.cho_solve(lapack_factor, columns)
    else:
        factor = cholesky(matrix, method="unrolled")

        def solve_columns(columns: jax.Array) -> jax.Array:
            return _back_substitution(factor, _forward_substitution(factor, columns))

    def solve(right: Array) -> jax.Array:
        right = jnp.asarray(right)
        if right.ndim == matrix.ndim - 1:  # vectors, as one-column matrices (SciPy's rule for a batch is ambiguous)
            return solve_columns(right[..., None])[..., 0]
        return solve_columns(right)

    return solve


def _forward_substitution(factor: jax.Array, right: jax.Array) -> jax.Array:
    """`L^-1 B` row by row, for lower triangular `L (..., D, D)` and `B (..., D, N)`."""
    rows: list[jax.Array] = []
    for i in range(factor.shape[-1]):
        rest = sum((factor[..., i, k, None] * rows[k] for k in range(i)), jnp.zeros(()))
        rows.append((right[..., i, :] - rest) / factor[..., i, i, None])
    return jnp.stack(jnp.broadcast_arrays(*rows), axis=-2)


def _back_substitution(factor: jax.Array, right: jax.Array) -> jax.Array:
    """`L^-T B` row by row from the last, for lower triangular `L (..., D, D)` and `B (..., D, N)`."""
    dim = factor.shape[-1]
    rows: dict[int, jax.Array] = {}
    for i in reversed(range(dim)):
        rest = sum((factor[..., k, i, None] * rows[k] for k in range(i + 1, dim)), jnp.zeros(()))
        rows[i] = (right[..., i, :] - rest) / factor[..., i, i, None]
    return jnp.stack(jnp.broadcast_arrays(*(rows[i] for i in range(dim))), axis=-2)

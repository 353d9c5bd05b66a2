"""Solutions of small general linear systems, fused on any device.

The passivity gate (`imogic_jax.passivity.gate`) solves two (D, D) systems, D <= 6, at every
control step of every simulation: the fixed-point matrix of the discrete-gradient wrench and the
brake's. `jnp.linalg.solve` is LAPACK's `getrf` and `getrs` on the CPU; on a GPU each call is
cuSOLVER's batched LU, a permutation kernel and cuBLAS's batched triangular solves, several
launches with their pointer arrays for matrices of 4 to 36 entries. Traced on an H100 at 15360
simulations of block Task 2 (`python -m benchmarks.control_step --trace`, BENCHMARKS.md), their
kernels were 15.5 of the 62.5 launches a control step, and with them written out the step makes
28. Here they are written out instead, Gaussian elimination with partial pivoting (Golub and
Van Loan, Matrix Computations, 4th ed., algorithm 3.4.1): for column j, the row of the largest
|a_ij|, i >= j, is swapped to row j, and

    a_i <- a_i - (a_ij / a_jj) a_j   (i > j, on the rows of [A | B]),
    x_i = (b'_i - sum_{k>i} u_ik x_k) / u_ii                                       (rows, last first)

array operations that fuse into the surrounding kernels. The method follows the eigenvalues'
rule (`small_cholesky.default_method`): LAPACK where JAX computes on the CPU, the written-out
form elsewhere; NumPy inputs take NumPy's `solve`. A singular matrix gives non-finite entries
either way. The tests check the written-out form on the CPU against float64, and inside the gate.
"""

import jax
import jax.numpy as jnp
import numpy as np

from imogic_jax import small_cholesky
from imogic_jax.arrays import Array


def solve(matrix: Array, right: Array, *, method: str | None = None) -> Array:
    """`A^-1 B` for `matrix` A `(..., D, D)` and `right` B `(..., D)` or `(..., D, N)`.

    NumPy inputs: `np.linalg.solve`. JAX inputs: `method` "lapack" (`jnp.linalg.solve`),
    "unrolled" (the module docstring's elimination) or None (`default_method()`).
    """
    xp = np if isinstance(matrix, np.ndarray) and isinstance(right, np.ndarray) else jnp
    unrolled = False
    if xp is jnp:
        method = small_cholesky.default_method() if method is None else method
        if method not in small_cholesky.METHODS:
            raise ValueError(f"small_lu: method must be one of {small_cholesky.METHODS} or None, got {method!r}")
        matrix, right = jnp.asarray(matrix), jnp.asarray(right)
        unrolled = method == "unrolled"
    # Vectors are solved as one-column matrices, except one vector for LAPACK, which takes it as it is
    # (and would read a batch of them as matrices).
    as_column = right.ndim == matrix.ndim - 1 and (matrix.ndim > 2 or unrolled)
    columns = right[..., None] if as_column else right
    solution = _eliminate(jnp.asarray(matrix), jnp.asarray(columns)) if unrolled else xp.linalg.solve(matrix, columns)
    return solution[..., 0] if as_column else solution


def inverse(matrix: Array, *, method: str | None = None) -> Array:
    """`A^-1` of each `(..., D, D)` matrix: `np.linalg.inv` for NumPy, else `solve` with the identity."""
    if isinstance(matrix, np.ndarray):
        return np.linalg.inv(matrix)
    identity = jnp.broadcast_to(jnp.eye(matrix.shape[-1], dtype=matrix.dtype), matrix.shape)
    return solve(matrix, identity, method=method)


def _eliminate(matrix: jax.Array, right: jax.Array) -> jax.Array:
    """The elimination with partial pivoting on the rows of [A | B]; `(..., D, N)`."""
    dim = matrix.shape[-1]
    batch = jnp.broadcast_shapes(matrix.shape[:-2], right.shape[:-2])
    augmented = jnp.concatenate([jnp.broadcast_to(matrix, (*batch, dim, dim)),
                                 jnp.broadcast_to(right, (*batch, dim, right.shape[-1]))], axis=-1)
    rows = [augmented[..., i, :] for i in range(dim)]  # each (..., D + N)
    for j in range(dim):
        below = rows[j:]
        pivot = jnp.argmax(jnp.stack([jnp.abs(row[..., j]) for row in below], axis=-1), axis=-1)  # (...,)
        chosen = [(pivot == offset)[..., None] for offset in range(len(below))]
        pivot_row = sum((jnp.where(is_pivot, row, 0.0) for is_pivot, row in zip(chosen, below, strict=True)),
                        jnp.zeros(()))
        for offset in range(1, len(below)):
            rows[j + offset] = jnp.where(chosen[offset], rows[j], rows[j + offset])  # row j takes the pivot's place
        rows[j] = pivot_row
        for i in range(j + 1, dim):
            rows[i] = rows[i] - (rows[i][..., j] / rows[j][..., j])[..., None] * rows[j]
    solution: dict[int, jax.Array] = {}
    for i in reversed(range(dim)):
        rest = sum((rows[i][..., k, None] * solution[k] for k in range(i + 1, dim)), jnp.zeros(()))
        solution[i] = (rows[i][..., dim:] - rest) / rows[i][..., i, None]
    return jnp.stack([solution[i] for i in range(dim)], axis=-2)

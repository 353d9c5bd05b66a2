"""Eigenvalues of small symmetric matrices: accuracy against float64 LAPACK, any batch size,
NaN propagation, the NumPy path, and the stability checks built on them."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from imogic_jax.symmetric_eigenvalues import symmetric_eigenvalues

NUM_MATRICES = 4000


def random_symmetric(rng: np.random.Generator, dim: int, condition: float, count: int) -> np.ndarray:
    """`(count, dim, dim)` float32 symmetric matrices with condition numbers up to `condition`,
    scales spread over six decades, and one eigenvalue of either sign in a quarter of them."""
    rotations, _ = np.linalg.qr(rng.normal(size=(count, dim, dim)))
    eigenvalues = np.exp(rng.uniform(0.0, np.log(condition), size=(count, dim)))
    eigenvalues *= 10.0 ** rng.uniform(-3.0, 3.0, size=(count, 1))
    eigenvalues[: count // 4, 0] *= -1.0
    return np.einsum("nij,nj,nkj->nik", rotations, eigenvalues, rotations).astype(np.float32)


@functools.cache
def _jitted():
    return jax.jit(symmetric_eigenvalues)


@pytest.mark.parametrize("dim", [1, 2, 3, 6])
@pytest.mark.parametrize("condition", [1.0, 1e3, 1e6, 1e8])
def test_float32_eigenvalues_agree_with_float64_lapack(dim, condition):
    matrices = random_symmetric(np.random.default_rng(dim), dim, condition, NUM_MATRICES)
    exact = np.linalg.eigvalsh(matrices.astype(np.float64))
    computed = np.asarray(_jitted()(jnp.asarray(matrices)))
    assert computed.dtype == np.float32
    scale = np.max(np.abs(exact), axis=-1, keepdims=True)
    # Measured: at most 4e-7 (LAPACK's float32 eigvalsh reaches 1.3e-6 on the same matrices).
    assert np.max(np.abs(computed - exact) / scale) < 1e-6
    assert np.all(np.diff(computed, axis=-1) >= 0)


def test_the_symmetric_part_is_what_counts():
    rng = np.random.default_rng(0)
    matrices = rng.normal(size=(50, 3, 3)).astype(np.float32)
    symmetric = 0.5 * (matrices + np.swapaxes(matrices, -1, -2))
    np.testing.assert_allclose(np.asarray(_jitted()(jnp.asarray(matrices))),
                               np.linalg.eigvalsh(symmetric.astype(np.float64)), atol=2e-6)


def test_a_batch_beyond_cusolvers_limit_under_vmap():
    # 1024 searches x 8 rounds x 15 members x 2 matrices: the shape at which cuSOLVER stopped.
    matrices = jnp.broadcast_to(jnp.diag(jnp.arange(1.0, 4.0)), (1024, 8, 15, 2, 3, 3))
    smallest = jax.jit(jax.vmap(lambda m: symmetric_eigenvalues(m)[..., 0]))(matrices)
    assert smallest.shape == (1024, 8, 15, 2)
    assert np.all(np.asarray(smallest) == 1.0)


def test_nan_entries_give_nan_and_empty_batches_stay_empty():
    matrices = jnp.asarray([np.eye(3), np.full((3, 3), np.nan)], jnp.float32)
    eigenvalues = np.asarray(_jitted()(matrices))
    np.testing.assert_array_equal(eigenvalues[0], [1.0, 1.0, 1.0])
    assert np.all(np.isnan(eigenvalues[1]))
    assert symmetric_eigenvalues(jnp.zeros((0, 6, 6))).shape == (0, 6)


def test_numpy_inputs_stay_numpy_float64():
    matrices = random_symmetric(np.random.default_rng(1), 6, 1e4, 20).astype(np.float64)
    eigenvalues = symmetric_eigenvalues(matrices)
    assert isinstance(eigenvalues, np.ndarray) and eigenvalues.dtype == np.float64
    np.testing.assert_array_equal(eigenvalues, np.linalg.eigvalsh(matrices))

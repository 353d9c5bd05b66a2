"""Eigenvalues of small symmetric matrices: the Jacobi method's accuracy against float64 LAPACK,
any batch size, NaN propagation, the choice of method, and the NumPy path. (tests/test_hold.py
runs the hold certificate's soundness test with either method.)"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from imogic_jax import policy, symmetric_eigenvalues
from imogic_jax.symmetric_eigenvalues import jacobi_eigenvalues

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
    return jax.jit(jacobi_eigenvalues)


@pytest.mark.parametrize("dim", [1, 2, 3, 6])
@pytest.mark.parametrize("condition", [1.0, 1e3, 1e6, 1e8])
def test_float32_eigenvalues_agree_with_float64_lapack(dim, condition):
    matrices = random_symmetric(np.random.default_rng(dim), dim, condition, NUM_MATRICES)
    exact = np.linalg.eigvalsh(matrices.astype(np.float64))
    computed = np.asarray(_jitted()(jnp.asarray(matrices)))
    assert computed.dtype == np.float32
    scale = np.max(np.abs(exact), axis=-1, keepdims=True)
    # Measured: at most 4e-7 (LAPACK's float32 eigvalsh reaches 1.3e-6 on the same matrices);
    # `pytest -s` prints both.
    lapack = np.asarray(jnp.linalg.eigvalsh(jnp.asarray(matrices)))
    error, lapack_error = (np.max(np.abs(values - exact) / scale) for values in (computed, lapack))
    print(f"D = {dim}, condition {condition:.0e}: Jacobi {error:.2e}, LAPACK float32 {lapack_error:.2e}")
    assert error < 1e-6
    assert np.all(np.diff(computed, axis=-1) >= 0)


def test_the_symmetric_part_is_what_counts():
    rng = np.random.default_rng(0)
    matrices = rng.normal(size=(50, 3, 3)).astype(np.float32)
    symmetric = 0.5 * (matrices + np.swapaxes(matrices, -1, -2))
    np.testing.assert_allclose(np.asarray(_jitted()(jnp.asarray(matrices))),
                               np.linalg.eigvalsh(symmetric.astype(np.float64)), atol=2e-6)


def test_a_batch_beyond_cusolvers_limit_under_vmap():
    # 1024 searches x 16 rounds x 15 members x 16 mixture matrices: where cuSOLVER stopped.
    matrices = jnp.broadcast_to(jnp.diag(jnp.arange(1.0, 3.0)), (1024, 16, 15, 16, 2, 2))
    smallest = jax.jit(jax.vmap(lambda m: jacobi_eigenvalues(m)[..., 0]))(matrices)
    assert smallest.shape == (1024, 16, 15, 16)
    assert np.all(np.asarray(smallest) == 1.0)


def test_nan_entries_give_nan_and_empty_batches_stay_empty():
    matrices = jnp.asarray([np.eye(3), np.full((3, 3), np.nan)], jnp.float32)
    eigenvalues = np.asarray(_jitted()(matrices))
    np.testing.assert_array_equal(eigenvalues[0], [1.0, 1.0, 1.0])
    assert np.all(np.isnan(eigenvalues[1]))
    assert jacobi_eigenvalues(jnp.zeros((0, 6, 6))).shape == (0, 6)


def test_the_method_lapack_on_the_cpu_jacobi_elsewhere_and_a_bad_name_refused():
    assert jax.default_backend() == "cpu" and symmetric_eigenvalues.default_method() == "lapack"
    matrices = jnp.asarray(random_symmetric(np.random.default_rng(2), 3, 1e3, 30))
    np.testing.assert_array_equal(np.asarray(symmetric_eigenvalues.symmetric_eigenvalues(matrices)),
                                  np.asarray(jnp.linalg.eigvalsh(matrices)))
    np.testing.assert_array_equal(np.asarray(symmetric_eigenvalues.symmetric_eigenvalues(matrices, method="jacobi")),
                                  np.asarray(jacobi_eigenvalues(matrices)))
    with pytest.raises(ValueError, match="'lapack', 'jacobi' or None, got 'qr'"):
        symmetric_eigenvalues.symmetric_eigenvalues(matrices, method="qr")


def test_is_stable_decides_alike_with_either_method(monkeypatch):
    rng = np.random.default_rng(3)
    for dim, num_components in ((2, 1), (3, 2), (6, 3)):
        # A quarter of the pool's matrices have one negative eigenvalue, at least 1e-5 of the
        # largest (far beyond either method's error): about a third of the sets pass.
        count = 2 + 2 * num_components
        pool = rng.permutation(random_symmetric(rng, dim, 1e5, 40 * count)).reshape(40, count, dim, dim)
        sets = policy.IMogicParams(
            jnp.asarray(pool[:, 0]), jnp.asarray(pool[:, 1]), jnp.asarray(pool[:, 2:2 + num_components]),
            jnp.asarray(pool[:, 2 + num_components:]), jnp.zeros((40, num_components, dim)),
            jnp.ones((40, num_components)))
        decisions = {}
        for method in ("lapack", "jacobi"):
            monkeypatch.setattr(symmetric_eigenvalues, "default_method", lambda m=method: m)
            decisions[method] = np.asarray(jax.jit(jax.vmap(policy.is_stable))(sets))
        np.testing.assert_array_equal(decisions["lapack"], decisions["jacobi"])
        assert 0 < decisions["jacobi"].sum() < 40, (dim, decisions["jacobi"].sum())


def test_numpy_inputs_stay_numpy_float64():
    matrices = random_symmetric(np.random.default_rng(1), 6, 1e4, 20).astype(np.float64)
    eigenvalues = symmetric_eigenvalues.symmetric_eigenvalues(matrices)
    assert isinstance(eigenvalues, np.ndarray) and eigenvalues.dtype == np.float64
    np.testing.assert_array_equal(eigenvalues, np.linalg.eigvalsh(matrices))

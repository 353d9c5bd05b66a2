"""Small general solves: the written-out elimination (the accelerators' method) against float64
LAPACK on matrices that need pivoting, non-finite answers for singular matrices, LAPACK's bits on
the CPU, NumPy's for NumPy inputs, and a bad method name refused. (tests/rollout/
test_step_linear_algebra.py runs the gate and the arm's solves with either method.)"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from imogic_jax import small_lu


def random_matrices(rng: np.random.Generator, dim: int, condition: float, count: int) -> np.ndarray:
    """`(count, dim, dim)` non-symmetric matrices of condition number up to `condition`."""
    left, _ = np.linalg.qr(rng.normal(size=(count, dim, dim)))
    right, _ = np.linalg.qr(rng.normal(size=(count, dim, dim)))
    singular_values = np.exp(rng.uniform(0.0, np.log(condition), size=(count, dim)))
    return np.einsum("nij,nj,njk->nik", left, singular_values, right)


@pytest.mark.parametrize("dim", [1, 2, 3, 6])
def test_the_elimination_errs_no_more_than_float32_lapack(dim):
    """Against float64 on matrices of condition up to 1e3, with vector and matrix right-hand sides:
    the error relative to the solution's norm within twice LAPACK's in float32."""
    rng = np.random.default_rng(dim)
    matrices = jnp.asarray(random_matrices(rng, dim, 1e3, 2000), jnp.float32)
    rights = {"vector": jnp.asarray(rng.normal(size=(2000, dim)), jnp.float32),
              "matrix": jnp.asarray(rng.normal(size=(2000, dim, 3)), jnp.float32)}
    for kind, right in rights.items():
        exact = np.linalg.solve(np.asarray(matrices, np.float64),
                                np.asarray(right, np.float64)[..., None] if kind == "vector" else np.asarray(right))
        exact = exact[..., 0] if kind == "vector" else exact
        scale = np.linalg.norm(exact.reshape(2000, -1), axis=-1).reshape(2000, *([1] * (exact.ndim - 1)))
        errors = {}
        for method in ("lapack", "unrolled"):
            solution = jax.jit(lambda a, b, method=method: small_lu.solve(a, b, method=method))(matrices, right)
            assert solution.shape == right.shape and solution.dtype == jnp.float32
            errors[method] = float(np.max(np.abs(np.asarray(solution, np.float64) - exact) / scale))
        print(f"D = {dim}, {kind}: relative errors {errors}")
        assert errors["unrolled"] <= 2 * errors["lapack"] + 1e-6 and errors["unrolled"] < 1e-3


def test_the_inverse_and_a_permutation_that_only_pivoting_solves():
    swap = jnp.asarray([[0.0, 1.0, 0.0], [0.0, 0.0, 2.0], [4.0, 0.0, 0.0]])
    right = jnp.asarray([1.0, 2.0, 3.0])
    np.testing.assert_allclose(np.asarray(small_lu.solve(swap, right, method="unrolled")), [0.75, 1.0, 1.0])
    np.testing.assert_allclose(np.asarray(small_lu.inverse(swap, method="unrolled") @ swap), np.eye(3), atol=1e-7)


@pytest.mark.parametrize("method", ["lapack", "unrolled"])
def test_a_singular_matrix_gives_non_finite_entries(method):
    singular = jnp.asarray([[[1.0, 2.0], [2.0, 4.0]], [[0.0, 0.0], [0.0, 1.0]]])
    solution = np.asarray(small_lu.solve(singular, jnp.ones((2, 2)), method=method))
    assert not np.all(np.isfinite(solution), axis=-1).any()


def test_lapack_on_the_cpu_numpy_for_numpy_and_a_bad_name_refused():
    assert jax.default_backend() == "cpu"
    rng = np.random.default_rng(3)
    matrices = random_matrices(rng, 4, 1e2, 20)
    right = rng.normal(size=(20, 4))
    as_jax = jnp.asarray(matrices, jnp.float32), jnp.asarray(right, jnp.float32)
    np.testing.assert_array_equal(np.asarray(small_lu.solve(*as_jax)),
                                  np.asarray(jnp.linalg.solve(as_jax[0], as_jax[1][..., None])[..., 0]))
    np.testing.assert_array_equal(np.asarray(small_lu.solve(as_jax[0][0], as_jax[1][0])),
                                  np.asarray(jnp.linalg.solve(as_jax[0][0], as_jax[1][0])))
    np.testing.assert_array_equal(np.asarray(small_lu.inverse(as_jax[0])), np.asarray(jnp.linalg.inv(as_jax[0])))
    columns = right[..., None]
    np.testing.assert_array_equal(small_lu.solve(matrices, columns), np.linalg.solve(matrices, columns))
    np.testing.assert_array_equal(small_lu.inverse(matrices), np.linalg.inv(matrices))
    with pytest.raises(ValueError, match=r"one of \('lapack', 'unrolled'\) or None, got 'qr'"):
        small_lu.solve(*as_jax, method="qr")

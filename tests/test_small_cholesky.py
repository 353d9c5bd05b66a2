"""Cholesky factors and whitening of small SPD matrices: the written-out forms (the accelerators'
method) against float64 LAPACK, NaN where a matrix is not positive definite, LAPACK's bits on
the CPU, and a bad method name refused. (tests/test_hold.py runs the certificate with either.)"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from imogic_jax import small_cholesky


def random_spd(rng: np.random.Generator, dim: int, condition: float, count: int) -> np.ndarray:
    """`(count, dim, dim)` SPD matrices with condition numbers up to `condition`, scales over six decades."""
    rotations, _ = np.linalg.qr(rng.normal(size=(count, dim, dim)))
    eigenvalues = np.exp(rng.uniform(0.0, np.log(condition), size=(count, dim)))
    eigenvalues *= 10.0 ** rng.uniform(-3.0, 3.0, size=(count, 1))
    return np.einsum("nij,nj,nkj->nik", rotations, eigenvalues, rotations)


@pytest.mark.parametrize("dim", [1, 2, 3, 6])
def test_the_written_out_forms_err_no_more_than_float32_lapack(dim):
    """Against float64, on metrics of condition up to 1e4: the factor's error relative to its norm
    and the whitened matrix's relative to its largest eigenvalue (what the certificate reads),
    each within twice LAPACK's in float32 (whitening by a factor of condition 100 loses about
    100^2 ulps: up to 3e-4 for either method)."""
    rng = np.random.default_rng(dim)
    metrics, matrices = (jnp.asarray(random_spd(rng, dim, condition, 2000), jnp.float32)
                         for condition in (1e4, 1e3))
    exact_factor = np.linalg.cholesky(np.asarray(metrics, np.float64))  # of the float32 metrics, exactly
    inverse = np.linalg.inv(exact_factor)
    exact = inverse @ np.asarray(matrices, np.float64) @ np.swapaxes(inverse, -1, -2)
    largest = np.max(np.abs(np.linalg.eigvalsh(exact)), axis=-1)[:, None, None]
    errors = {}
    for method in small_cholesky.METHODS:
        factor = jax.jit(lambda m, method=method: small_cholesky.cholesky(m, method=method))(metrics)
        whitened = jax.jit(lambda f, x, method=method: small_cholesky.whiten(f, x, method=method))(factor, matrices)
        errors[method] = (
            np.max(np.abs(np.asarray(factor, np.float64) - exact_factor)
                   / np.linalg.norm(exact_factor, axis=(-2, -1), keepdims=True)),
            np.max(np.abs(np.asarray(whitened, np.float64) - exact) / largest))
        if method == "unrolled":
            assert np.all(np.triu(np.asarray(factor), 1) == 0)
    print(f"D = {dim}: errors (factor, whitened) {errors}")
    for unrolled, lapack in zip(errors["unrolled"], errors["lapack"], strict=True):
        assert unrolled <= 2 * lapack + 1e-7 and unrolled < 1e-3


@pytest.mark.parametrize("method", small_cholesky.METHODS)
def test_a_matrix_that_is_not_positive_definite_gives_nan_everywhere(method):
    matrices = jnp.asarray([[[1.0, 0.0], [0.0, 2.0]], [[1.0, 2.0], [2.0, 1.0]], [[0.0, 0.0], [0.0, 1.0]],
                            [[np.nan, 0.0], [0.0, 1.0]], [[2.0, 0.0], [0.0, -1e-6]]], jnp.float32)
    factor = np.asarray(small_cholesky.cholesky(matrices, method=method))
    rows, columns = np.tril_indices(2)
    assert np.all(np.isfinite(factor[0])) and np.all(np.isnan(factor[1:, rows, columns]))
    assert np.all(factor[:, 0, 1] == 0)
    whitened = np.asarray(small_cholesky.whiten(factor, jnp.ones((5, 2, 2)), method=method))
    assert np.all(np.isfinite(whitened[0])) and np.all(np.isnan(whitened[1:]))


def test_lapack_on_the_cpu_with_its_bits_and_a_bad_name_refused():
    assert jax.default_backend() == "cpu" and small_cholesky.default_method() == "lapack"
    rng = np.random.default_rng(9)
    metrics, matrices = (jnp.asarray(random_spd(rng, 3, 1e3, 50), jnp.float32) for _ in range(2))
    factor = small_cholesky.cholesky(metrics)
    np.testing.assert_array_equal(np.asarray(factor), np.asarray(jnp.linalg.cholesky(metrics)))
    left = jnp.linalg.solve(factor, matrices)
    np.testing.assert_array_equal(np.asarray(small_cholesky.whiten(factor, matrices)),
                                  np.asarray(jnp.linalg.solve(factor, jnp.swapaxes(left, -1, -2))))
    with pytest.raises(ValueError, match=r"one of \('lapack', 'unrolled'\) or None, got 'qr'"):
        small_cholesky.cholesky(metrics, method="qr")


@pytest.mark.parametrize("dim", [2, 6, 7])
def test_the_written_out_solver_errs_no_more_than_float32_lapack(dim):
    """M^-1 B for mass-matrix-like SPD M of condition up to 1e4, vector and matrix B, against
    float64: the error relative to the solution's norm within twice SciPy's cho_solve in float32."""
    rng = np.random.default_rng(10 + dim)
    matrices = jnp.asarray(random_spd(rng, dim, 1e4, 2000), jnp.float32)
    for right in (jnp.asarray(rng.normal(size=(2000, dim)), jnp.float32),
                  jnp.asarray(rng.normal(size=(2000, dim, 4)), jnp.float32)):
        vector = right.ndim == 2
        exact = np.linalg.solve(np.asarray(matrices, np.float64),
                                np.asarray(right, np.float64)[..., None] if vector else np.asarray(right, np.float64))
        exact = exact[..., 0] if vector else exact
        scale = np.linalg.norm(exact.reshape(2000, -1), axis=-1).reshape(2000, *([1] * (exact.ndim - 1)))
        errors = {}
        for method in small_cholesky.METHODS:
            solve = jax.jit(lambda m, b, method=method: small_cholesky.solver(m, method=method)(b))
            solution = solve(matrices, right)
            assert solution.shape == right.shape
            errors[method] = float(np.max(np.abs(np.asarray(solution, np.float64) - exact) / scale))
        print(f"D = {dim}, B {right.shape[1:]}: relative errors {errors}")
        assert errors["unrolled"] <= 2 * errors["lapack"] + 1e-6 and errors["unrolled"] < 1e-2


def test_the_solver_is_scipy_s_on_the_cpu_and_nan_where_not_positive_definite():
    rng = np.random.default_rng(11)
    matrices = jnp.asarray(random_spd(rng, 3, 1e2, 10), jnp.float32)
    right = jnp.asarray(rng.normal(size=(10, 3, 2)), jnp.float32)
    expected = jax.vmap(lambda m, b: jax.scipy.linalg.cho_solve(jax.scipy.linalg.cho_factor(m), b))(matrices, right)
    np.testing.assert_array_equal(np.asarray(jax.vmap(lambda m, b: small_cholesky.solver(m)(b))(matrices, right)),
                                  np.asarray(expected))
    indefinite = jnp.asarray([[1.0, 2.0], [2.0, 1.0]])
    assert np.all(np.isnan(np.asarray(small_cholesky.solver(indefinite, method="unrolled")(jnp.ones(2)))))

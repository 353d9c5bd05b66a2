"""Wishart and Gamma in mean/dof form: log-density, entropy, moments and samples against
scipy.stats; the entropy constant gamma against the authors' numbers; and the samplers'
positive-definiteness guarantee in float32 (see the module docstring of
`imogic_jax.distributions`)."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.stats
from hypothesis import given, settings
from hypothesis import strategies as st

from imogic_jax import distributions
from imogic_jax.policy import IMogicParams, is_stable
from imogic_jax.symmetric_eigenvalues import symmetric_eigenvalues

TAU = 32 * np.finfo(np.float32).eps  # the samplers' floor
DIMS = (1, 2, 3, 6)
BATCH = 2048  # samples per call of the SPD checks


def random_spd(rng: np.random.Generator, dim: int, condition: float, size: int) -> np.ndarray:
    """`size` SPD matrices with eigenvalues log-spaced over `condition`, random orientation and
    overall scale in [1e-2, 1e2]."""
    rotations, _ = np.linalg.qr(rng.normal(size=(size, dim, dim)))
    scales = 10.0 ** rng.uniform(-2, 2, (size, 1))
    eigenvalues = np.logspace(0.0, -np.log10(condition), dim) * scales
    return (rotations * eigenvalues[:, None, :]) @ np.swapaxes(rotations, -1, -2)


def as_float32(x) -> np.ndarray:
    """`x` rounded to float32, back in float64: the reference sees exactly what JAX sees."""
    return np.asarray(x, np.float32).astype(np.float64)


def assert_within(actual, expected, tolerance):
    """|actual - expected| < tolerance, element-wise (tolerance may be an array)."""
    np.testing.assert_array_less(np.abs(np.asarray(actual, np.float64) - expected), tolerance)


def reference_cases(dim: int, seed: int, condition: float):
    """Means, dofs (D - 1/2 to 1e7) and scipy Wishart draws, all representable in float32."""
    rng = np.random.default_rng(seed)
    dofs = np.array([dim - 0.5, dim + 1.0, dim + 1.5, 10.0, 100.0, 1e4, 1e6, 1e7])
    means = as_float32(random_spd(rng, dim, condition, dofs.size))
    draws = [
        scipy.stats.wishart(df=dof, scale=mean / dof).rvs(random_state=rng)
        for mean, dof in zip(means, dofs, strict=True)
    ]
    x = as_float32(np.reshape(draws, (dofs.size, dim, dim)))
    return means, dofs, x


def scipy_wishart(mean: np.ndarray, dof: float):
    return scipy.stats.wishart(df=dof, scale=mean / dof)


@pytest.mark.parametrize("dim", DIMS)
def test_log_prob_and_entropy_match_scipy_in_float64(dim):
    """The formulas themselves, to double precision, on means of condition number up to 1e3."""
    means, dofs, x = reference_cases(dim, seed=dim, condition=1e3)
    with jax.enable_x64(True):
        log_prob = distributions.wishart_log_prob(x, means, dofs)
        entropy = distributions.wishart_entropy(means, dofs)
        assert log_prob.dtype == entropy.dtype == jnp.float64
    cases = list(zip(x, means, dofs, strict=True))
    expected_log_prob = np.array([scipy_wishart(m, n).logpdf(xi) for xi, m, n in cases])
    expected_entropy = np.array([scipy_wishart(m, n).entropy() for _, m, n in cases])
    # scipy's own textbook evaluation rounds terms of size dof D ln(dof).
    rounding = 2e-15 * dim * dofs * np.log1p(dofs)
    assert_within(log_prob, expected_log_prob, 1e-9 * (1 + np.abs(expected_log_prob)) + rounding)
    assert_within(entropy, expected_entropy, 1e-9 * (1 + np.abs(expected_entropy)) + rounding)


@pytest.mark.parametrize("dim", DIMS)
def test_log_prob_and_entropy_are_accurate_in_float32_up_to_dof_1e7(dim):
    """float32, dof D + 1 to 1e7, well-conditioned means: the textbook formula would lose every
    digit at large dof. Near the mode log p moves by about sqrt(dof) eps per ulp of x."""
    means, dofs, x = (a[1:] for a in reference_cases(dim, seed=10 + dim, condition=10.0))
    log_prob = jax.jit(distributions.wishart_log_prob)(x, means, dofs)
    entropy = jax.jit(distributions.wishart_entropy)(means, dofs)
    assert log_prob.dtype == entropy.dtype == jnp.float32
    cases = list(zip(x, means, dofs, strict=True))
    expected = np.array([scipy_wishart(m, n).logpdf(xi) for xi, m, n in cases])
    assert_within(log_prob, expected, 1e-5 * (1 + np.abs(expected)) + 2e-6 * dim * np.sqrt(dofs))
    np.testing.assert_allclose(
        entropy, [scipy_wishart(m, n).entropy() for _, m, n in cases], rtol=1e-5, atol=5e-6 * dim**2
    )


def test_gamma_log_prob_and_entropy_match_scipy():
    rng = np.random.default_rng(0)
    dofs = np.array([0.5, 2.0, 7.5, 100.0, 1e4, 1e7])
    means = as_float32(10.0 ** rng.uniform(-2, 2, dofs.size))
    reference = scipy.stats.gamma(a=dofs / 2, scale=2 * means / dofs)
    x = as_float32(reference.rvs(random_state=rng))
    expected = reference.logpdf(x)
    log_prob = distributions.gamma_log_prob(x, means, dofs)
    assert_within(log_prob, expected, 1e-5 * (1 + np.abs(expected)) + 2e-6 * np.sqrt(dofs))
    np.testing.assert_allclose(
        distributions.gamma_entropy(means, dofs), reference.entropy(), rtol=1e-5, atol=1e-5
    )


@jax.jit
def _sample_many(key, mean, dof):
    return distributions.wishart_sample(key, mean, dof, (100_000,))


@pytest.mark.parametrize("dof", [2.5, 4.0, 50.0])
def test_monte_carlo_moments_match_the_wishart(dof):
    """1e5 samples of a 3x3 Wishart: mean within 5 standard errors; element variances
    nu (W_ij^2 + W_ii W_jj) within 5 % (about 6 standard errors at dof 2.5, where the
    elements are most heavy-tailed). dof 2.5 < D exercises the boosted Gamma draw."""
    rng = np.random.default_rng(int(dof))
    mean = as_float32(random_spd(rng, 3, 30.0, 1)[0])
    samples = np.asarray(_sample_many(jax.random.key(int(dof)), mean, dof), np.float64)
    scale = mean / dof
    variance = dof * (scale**2 + np.outer(np.diag(scale), np.diag(scale)))
    standard_error = np.sqrt(variance / samples.shape[0])
    np.testing.assert_array_less(np.abs(samples.mean(0) - mean), 5 * standard_error)
    np.testing.assert_allclose(samples.var(0), variance, rtol=0.05)


@jax.jit
def _gamma_many(key, mean, dof):
    return distributions.gamma_sample(key, mean, dof, (100_000,))


@pytest.mark.parametrize("dof", [2.0, 7.5, 1e3, 1e7])
def test_gamma_samples_pass_ks_against_scipy(dof):
    mean = 0.7
    samples = np.asarray(_gamma_many(jax.random.key(int(np.log(dof) * 100)), mean, dof))
    reference = scipy.stats.gamma(a=dof / 2, scale=2 * mean / dof)
    assert scipy.stats.kstest(samples, reference.cdf).pvalue > 1e-3


@pytest.mark.parametrize("concentration", [0.3, 1.0, 5e6])
def test_standard_gamma_passes_ks_including_the_boost_below_one(concentration):
    samples = jax.jit(distributions._standard_gamma, static_argnums=(2, 3))(
        jax.random.key(1), concentration, (100_000,), jnp.float32
    )
    reference = scipy.stats.gamma(concentration)
    assert scipy.stats.kstest(np.asarray(samples), reference.cdf).pvalue > 1e-3


@pytest.mark.parametrize(
    "dim,expected", [(1, 2.53), (2, 0.83), (3, 0.41), (6, 0.12)]
)
def test_entropy_gamma_matches_the_authors_finite_difference(dim, expected):
    gamma = float(distributions.entropy_gamma(dim, dim + 1.0))
    assert gamma == pytest.approx(expected, abs=5e-3)

    def entropy(dof):
        return scipy.stats.wishart(df=dof, scale=np.eye(dim) / dof).entropy()

    exact = -np.log((dim + 101.0) / (dim + 1.0)) / (entropy(dim + 101.0) - entropy(dim + 1.0))
    assert gamma == pytest.approx(exact, rel=1e-5)


@pytest.mark.parametrize("dim", DIMS)
def test_entropy_gamma_tends_to_four_over_d_d_plus_one(dim):
    assert float(distributions.entropy_gamma(dim, 1e5)) == pytest.approx(
        4 / (dim * (dim + 1)), rel=2e-3
    )
    # At the top of the documented range (the dof bound 1e7) gamma is within O(1/dof) of the
    # limit; in float32 it came out 2.097 (D = 1) and 0.109 (D = 6).
    gammas = distributions.entropy_gamma(dim, np.array([1e6, 1e7]))
    assert gammas.dtype == np.float64
    np.testing.assert_allclose(gammas, 4 / (dim * (dim + 1)), rtol=1e-5)
    assert abs(gammas[1] - 4 / (dim * (dim + 1))) < abs(gammas[0] - 4 / (dim * (dim + 1)))


def test_entropy_difference_at_fixed_mean_does_not_depend_on_the_mean():
    rng = np.random.default_rng(3)
    means = as_float32(random_spd(rng, 3, 1e3, 2))
    drop = distributions.wishart_entropy(means, 104.0) - distributions.wishart_entropy(means, 4.0)
    np.testing.assert_allclose(drop[0], drop[1], rtol=1e-5)


@functools.cache
def _spd_checker(dim: int):
    """A jitted (key, means (BATCH, D, D), dofs (BATCH,)) -> (violations, worst margin,
    symmetric), compiled once per dimension. The margin is lambda_min / (tau lambda_max) for
    D >= 2 and S / (tau mean) for D = 1; the guarantee says it is at least 1 (up to rounding)."""

    def check(key, means, dofs):
        samples = distributions.wishart_sample(key, means, dofs)
        empty = jnp.zeros((BATCH, 0, dim, dim))
        params = IMogicParams(
            samples, samples, empty, empty, jnp.zeros((BATCH, 0, dim)), jnp.zeros((BATCH, 0))
        )
        stable = jax.vmap(is_stable)(params)
        eigenvalues = symmetric_eigenvalues(samples)
        if dim == 1:
            margin = samples[:, 0, 0] / (TAU * means[:, 0, 0])
        else:
            margin = eigenvalues[:, 0] / (TAU * eigenvalues[:, -1])
        symmetric = jnp.all(samples == jnp.swapaxes(samples, -1, -2))
        return jnp.sum(~stable), jnp.min(margin), symmetric

    return jax.jit(check)


def _check_spd(dim, seed, means, dofs):
    violations, margin, symmetric = _spd_checker(dim)(
        jax.random.key(seed), jnp.asarray(means, jnp.float32), jnp.asarray(dofs, jnp.float32)
    )
    return int(violations), float(margin), bool(symmetric)


@pytest.mark.parametrize("dim", DIMS)
def test_samples_are_spd_at_the_hardest_corner(dim):
    """dof = D + 1 around means of condition number 1e6, where 1-4 % of exact Wishart samples
    are not positive definite in float32: 10 x 2048 samples, each around its own mean."""
    rng = np.random.default_rng(dim)
    total = 0
    for seed in range(10):
        means = random_spd(rng, dim, 1e6, BATCH)
        violations, margin, symmetric = _check_spd(dim, seed, means, np.full(BATCH, dim + 1.0))
        total += violations
        assert symmetric
        assert margin >= 0.5
    print(f"D = {dim}: {total} of {10 * BATCH} samples fail is_stable")
    assert total == 0


@settings(max_examples=40, deadline=None)
@given(
    dim=st.sampled_from(DIMS),
    log_condition=st.floats(0.0, 6.0),
    dof_exponent=st.one_of(st.sampled_from([0.0, 1.0]), st.floats(0.0, 1.0)),
    seed=st.integers(0, 2**31 - 1),
)
def test_samples_are_spd_for_any_dof_and_conditioning(dim, log_condition, dof_exponent, seed):
    """dof = (D + 1) (1e7 / (D + 1))^u for u in [0, 1], so both ends D + 1 and 1e7 occur."""
    rng = np.random.default_rng(seed)
    means = random_spd(rng, dim, 10.0**log_condition, BATCH)
    dof = (dim + 1.0) * (1e7 / (dim + 1.0)) ** dof_exponent
    violations, margin, symmetric = _check_spd(dim, seed, means, np.full(BATCH, dof))
    assert (violations, symmetric) == (0, True)
    assert margin >= 0.5


def test_shapes_broadcast_and_dtype_is_kept_without_recompiling():
    sample = jax.jit(distributions.wishart_sample, static_argnums=3)
    means = jnp.broadcast_to(jnp.eye(2), (4, 2, 2))
    first = sample(jax.random.key(0), means, 5.0, (3,))
    second = sample(jax.random.key(1), 2.0 * means, 7.0, (3,))
    assert first.shape == second.shape == (3, 4, 2, 2)
    assert first.dtype == second.dtype == jnp.float32
    assert sample._cache_size() == 1
    per_mean = jax.jit(jax.vmap(distributions.wishart_sample))(
        jax.random.split(jax.random.key(2), 4), means, jnp.arange(3.0, 7.0)
    )
    assert per_mean.shape == (4, 2, 2)

"""Wishart and Gamma distributions in mean / degrees-of-freedom form (paper section IV-A).

A Wishart `W_D(W, nu)` is written here by its mean `E[M] = nu W` and its degrees of freedom
`nu > D - 1`, the two quantities the search's update law (eq. (7)) acts on; the scale is
`W = mean / nu`. The 1-D Wishart is the Gamma distribution with shape `nu / 2` and scale
`2 mean / nu`, used for the sharpness `l_k`; the `gamma_*` functions are the `D = 1` Wishart.

Arguments broadcast as in TFP/distrax: `mean (*batch, D, D)`, `dof (*batch,)`, and samples have
shape `(*sample_shape, *batch, D, D)`. Everything is jittable and vmappable and keeps the dtype of
`mean` (float32 unless x64 is on).

Sampling (Bartlett decomposition). With `L = chol(mean)` and the Bartlett factor scaled by
`1/sqrt(nu)`, `T_ii = sqrt(chi2(nu - i + 1) / nu)`, `T_ij ~ N(0, 1/nu)` for `i > j`, the matrix
`B B^T` with `B = L T` is `W_D(mean / nu, nu)`. Working with `chol(mean)` and `T ~ I` rather than
`chol(W)` keeps every intermediate near the scale of the mean, so neither large nor small `nu`
overflows or underflows. The chi-square draws are `2 Gamma((nu - i + 1) / 2)` from Marsaglia and
Tsang's rejection sampler, vectorised (one loop for all draws) and with its acceptance test
written without the O(nu) cancellation of the textbook form, so it stays exact in float32 for
dof 1e7 (KS-tested against scipy). The returned sample is

    S = P + tau (tr(P) I - P),   P = sym(B B^T),   T_ii^2 floored at tau,   tau = 32 eps(dtype)

(`tau` = 3.8e-6 in float32), where `sym(X) = (X + X^T) / 2` is exactly symmetric in floating
point and both products run at `Precision.HIGHEST` (no TF32 on GPUs). In words: each eigenvalue
of `P` gains `tau` times the sum of the others, and for D = 1 the sample is `mean * T_11^2`.

Guarantee. In exact arithmetic, for D >= 2, `lambda_min(S) >= tau (tr(P) - lambda_min(P)) >=
tau lambda_max(P)`, so every sample has condition number at most `(1 + (D - 1) tau) / tau`
(2.6e5 in float32) whatever the mean, dof or chi-square draws; for D = 1, `S >= tau * mean`.
The float32 eigenvalues of the stability checks (`imogic_jax.symmetric_eigenvalues`: LAPACK's
on a CPU, a Jacobi method elsewhere) err by at most about 3e-7 lambda_max on such matrices
(LAPACK, measured for D <= 6; the Jacobi method stays within 4e-7 on harder ones), an order of
magnitude below the floor. Hence, for every mean whose Cholesky factor exists in the working
dtype (tested: SPD means with condition number up to 1e6, D in {1, 2, 3, 6}) and every dof in
[D + 1, 1e7], each sample is finite, exactly symmetric and positive definite as
`imogic_jax.policy.is_stable` checks it (smallest eigenvalue of the symmetric part, in float32,
> 0); the tests assert that the computed smallest
eigenvalue is at least `tau lambda_max / 2` (D >= 2) and `S >= tau mean` (D = 1).

The floors are needed: exact Wishart samples at dof = D + 1 around a mean of condition number
1e6 have median condition numbers of 2e6-5e6 (D = 2-6) and a heavy tail beyond, which float32
cannot hold as positive definite: 1.0 %, 3.2 % and 3.4 % of scipy's samples for D = 2, 3, 6,
rounded to float32, fail `is_stable`. Their price is a bias: eigenvalues below
`tau lambda_max`, which float32 cannot resolve reliably anyway, are lifted, and the samples'
mean is `(1 - tau) mean + tau tr(mean) I`, a relative change of at most `(D - 1) tau`
(1.9e-5 for D = 6, none for D = 1) and under 5 % of the sampling standard deviation
`~ sqrt(2 / nu)` for every dof up to 1e7. The diagonal floor acts on a sample with probability
at most about `(D + 1) tau / 2` (at dof = D + 1; far less above). `wishart_log_prob` and
`wishart_entropy` are those of the exact Wishart.

Log-density and entropy are written so that no term grows with `nu` (Stirling remainders and
`log1p` forms replace differences of O(nu ln nu) terms), so they stay accurate in float32 up to
dof 1e7, where the textbook formula loses every digit.
"""

from collections.abc import Sequence

import jax
import jax.numpy as jnp
import jax.scipy.special
import numpy as np
import scipy.special

from imogic_jax.policy import namespace

_FLOOR_IN_EPS = 32  # tau = 32 eps(dtype): see the module docstring
_SERIES_THRESHOLD = 8.0  # Stirling series used for x >= 8 (truncation error < 1e-11)
_GAMMA_DOF_STEP = 100.0  # the authors' finite-difference step for gamma
_HIGHEST = jax.lax.Precision.HIGHEST


def _floor(dtype) -> np.floating:
    return _FLOOR_IN_EPS * jnp.finfo(dtype).eps


def _as_float(mean, dof) -> tuple[jax.Array, jax.Array]:
    mean = jnp.asarray(mean)
    mean = mean.astype(jnp.result_type(mean.dtype, jnp.float32))
    return mean, jnp.asarray(dof, mean.dtype)


def _special(xp):
    """Ln Gamma and psi of the namespace `xp` (SciPy's for NumPy)."""
    module = scipy.special if xp is np else jax.scipy.special
    return module.gammaln, module.digamma


def _lgamma_remainder(x):
    """The remainder ln Gamma(x) - [(x - 1/2) ln x - x + ln(2 pi) / 2], O(1/x) (A-S 6.1.41)."""
    xp = namespace(x)
    gammaln, _ = _special(xp)
    inv = 1.0 / x
    inv2 = inv * inv
    series = inv * (1 / 12 - inv2 * (1 / 360 - inv2 * (1 / 1260 - inv2 / 1680)))
    direct = gammaln(x) - ((x - 0.5) * xp.log(x) - x + 0.5 * xp.log(2 * xp.pi))
    return xp.where(x >= _SERIES_THRESHOLD, series, direct)


def _digamma_remainder(x):
    """psi(x) - [ln x - 1/(2x)], O(1/x^2) (Abramowitz-Stegun 6.3.18)."""
    xp = namespace(x)
    _, digamma = _special(xp)
    inv = 1.0 / x
    inv2 = inv * inv
    series = -inv2 * (1 / 12 - inv2 * (1 / 120 - inv2 * (1 / 252 - inv2 / 240)))
    direct = digamma(x) - (xp.log(x) - 0.5 * inv)
    return xp.where(x >= _SERIES_THRESHOLD, series, direct)


def _half_dofs(dof, dim: int) -> tuple:
    """The arguments of Gamma_D(nu/2): a = nu/2, c_i = (i - 1)/2, a_i = a - c_i; (..., D)."""
    xp = namespace(dof)
    a = 0.5 * dof[..., None]
    c = 0.5 * xp.arange(dim, dtype=dof.dtype)
    return a, c, a - c


def _log_det(matrix: jax.Array) -> jax.Array:
    return 2.0 * jnp.sum(jnp.log(jnp.diagonal(jnp.linalg.cholesky(matrix), 0, -2, -1)), -1)


def _entropy_unit_determinant(dof, dim: int):
    """Wishart entropy for a mean with |mean| = 1: H(mean, nu) = (D+1)/2 ln|mean| + this.

    The closed form H = (D+1)/2 ln|W| + D(D+1)/2 ln 2 + ln Gamma_D(nu/2)
    - (nu-D-1)/2 psi_D(nu/2) + nu D/2 with W = mean/nu, after Stirling's series is substituted
    for ln Gamma and psi so that the O(nu ln nu) terms cancel analytically.
    """
    xp = namespace(dof)
    a, c, a_i = _half_dofs(dof, dim)
    b = a - 0.5 * (dim + 1)  # (nu - D - 1) / 2
    e = 0.5 * dim - c  # (D - i + 1) / 2
    terms = (
        e * xp.log(a_i)
        + c
        + 0.5 * xp.log(2 * xp.pi)
        + _lgamma_remainder(a_i)
        + 0.5 * b / a_i
        - b * _digamma_remainder(a_i)
    )
    return (
        xp.sum(terms, -1)
        + 0.25 * dim * (dim - 1) * xp.log(xp.pi)
        - 0.5 * dim * (dim + 1) * xp.log(a[..., 0])
    )


def _standard_gamma(
    key: jax.Array, concentration: jax.Array, shape: tuple[int, ...], dtype
) -> jax.Array:
    """Gamma(concentration, 1) draws of `shape` (Marsaglia and Tsang, ACM TOMS 26(3), 2000).

    All draws share one rejection loop; each repeats until its own proposal is accepted, so
    each is exact. Shapes below 1 are boosted: Gamma(a) = Gamma(a + 1) U^(1/a).
    """
    a = jnp.broadcast_to(jnp.asarray(concentration, dtype), shape)
    d = jnp.where(a < 1, a + 1, a) - 1 / 3
    c = jax.lax.rsqrt(9 * d)
    key_loop, key_boost = jax.random.split(key)

    def propose(carry):
        key, sample, accepted = carry
        key, key_normal, key_uniform = jax.random.split(key, 3)
        x = jax.random.normal(key_normal, shape, dtype)
        t = c * x
        log_uniform = jnp.log1p(-jax.random.uniform(key_uniform, shape, dtype))
        # x^2/2 + d (1 - v + ln v) for v = (1 + t)^3, with no O(d) terms left to cancel.
        log_ratio = 0.5 * x * x + d * (3 * (jnp.log1p(t) - t) - 3 * t * t - t * t * t)
        accept = ~accepted & (t > -1) & (log_uniform < log_ratio)
        return key, jnp.where(accept, d * (1 + t) ** 3, sample), accepted | accept

    init = (key_loop, jnp.zeros(shape, dtype), jnp.zeros(shape, bool))
    _, sample, _ = jax.lax.while_loop(lambda carry: ~jnp.all(carry[2]), propose, init)
    boost = jnp.exp(jnp.log1p(-jax.random.uniform(key_boost, shape, dtype)) / a)
    return jnp.where(a < 1, sample * boost, sample)


def wishart_sample(
    key: jax.Array, mean: jax.Array, dof: jax.Array, sample_shape: Sequence[int] = ()
) -> jax.Array:
    """Samples a Wishart with the given mean and degrees of freedom (Bartlett decomposition).

    The sample is floored as described in the module docstring, which guarantees that it is
    exactly symmetric and numerically positive definite in the working dtype.

    Args:
        key: a PRNG key.
        mean: `(*batch, D, D)` SPD mean `E[S] = dof * W`.
        dof: `(*batch,)` degrees of freedom, `> D - 1` (tested SPD for `D + 1 <= dof <= 1e7`).
        sample_shape: leading shape of the samples.

    Returns:
        `(*sample_shape, *batch, D, D)` samples in the dtype of `mean`.
    """
    mean, dof = _as_float(mean, dof)
    dim = mean.shape[-1]
    shape = (*sample_shape, *jnp.broadcast_shapes(mean.shape[:-2], dof.shape))
    tau = _floor(mean.dtype)
    key_chi2, key_normal = jax.random.split(key)
    shapes = (dof[..., None] - jnp.arange(dim, dtype=dof.dtype)) / 2  # chi2(nu - i + 1) / 2
    chi2 = 2.0 * _standard_gamma(key_chi2, shapes, (*shape, dim), mean.dtype)
    diagonal = jnp.sqrt(jnp.maximum(chi2 / dof[..., None], tau))
    below = jax.random.normal(key_normal, (*shape, dim, dim), mean.dtype)
    bartlett = jnp.tril(below, -1) * jax.lax.rsqrt(dof)[..., None, None]
    bartlett = bartlett + diagonal[..., None] * jnp.eye(dim, dtype=mean.dtype)
    factor = jnp.matmul(jnp.linalg.cholesky(mean), bartlett, precision=_HIGHEST)  # B = L T
    product = jnp.matmul(factor, jnp.swapaxes(factor, -1, -2), precision=_HIGHEST)
    symmetric = 0.5 * (product + jnp.swapaxes(product, -1, -2))
    trace = jnp.trace(symmetric, axis1=-2, axis2=-1)[..., None, None]
    return symmetric + tau * (trace * jnp.eye(dim, dtype=mean.dtype) - symmetric)


def wishart_log_prob(x: jax.Array, mean: jax.Array, dof: jax.Array) -> jax.Array:
    """Log-density of the Wishart `W_D(mean / dof, dof)` at the SPD matrix `x`.

    ln p(x) = (nu-D-1)/2 ln|x| - tr(W^-1 x)/2 - nu D/2 ln 2 - nu/2 ln|W| - ln Gamma_D(nu/2),
    evaluated through the whitened Cholesky factor `C = chol(mean)^-1 chol(x)` (the Bartlett
    factor of `x` divided by `sqrt(nu)`), in which the O(nu) terms cancel analytically.

    Args:
        x: `(*batch, D, D)` SPD matrices.
        mean: `(*batch, D, D)` SPD means.
        dof: `(*batch,)` degrees of freedom `> D - 1`.

    Returns:
        `(*batch,)` log-densities.
    """
    mean, dof = _as_float(mean, dof)
    x = jnp.asarray(x, mean.dtype)
    dim = mean.shape[-1]
    batch = jnp.broadcast_shapes(x.shape[:-2], mean.shape[:-2])
    chol_mean = jnp.broadcast_to(jnp.linalg.cholesky(mean), (*batch, dim, dim))
    chol_x = jnp.broadcast_to(jnp.linalg.cholesky(x), (*batch, dim, dim))
    whitened = jax.lax.linalg.triangular_solve(chol_mean, chol_x, left_side=True, lower=True)
    diag_sq = jnp.diagonal(whitened, 0, -2, -1) ** 2
    # ln|P| - tr(P) + D for P = C C^T, as a sum of terms that vanish at P = I.
    deviation = jnp.sum(jnp.log1p(diag_sq - 1.0) - (diag_sq - 1.0), -1) - jnp.sum(
        jnp.tril(whitened, -1) ** 2, (-2, -1)
    )
    log_det_x = _log_det(mean) + jnp.sum(jnp.log(diag_sq), -1)
    a, c, a_i = _half_dofs(dof, dim)
    # nu D/2 ln(nu/2) - nu D/2 - ln Gamma_D(nu/2), with Stirling's series for ln Gamma.
    normaliser = jnp.sum(
        -a * jnp.log1p(-c / a)
        + (c + 0.5) * jnp.log(a_i)
        - c
        - 0.5 * jnp.log(2 * jnp.pi)
        - _lgamma_remainder(a_i),
        -1,
    ) - 0.25 * dim * (dim - 1) * jnp.log(jnp.pi)
    return a[..., 0] * deviation - 0.5 * (dim + 1) * log_det_x + normaliser


def wishart_entropy(mean: jax.Array, dof: jax.Array) -> jax.Array:
    """Differential entropy of the Wishart `W_D(mean / dof, dof)`.

    H = (D+1)/2 ln|W| + D(D+1)/2 ln 2 + ln Gamma_D(nu/2) - (nu-D-1)/2 psi_D(nu/2) + nu D/2,
    evaluated in a form that stays accurate in float32 for large `nu`.

    Args:
        mean: `(*batch, D, D)` SPD means.
        dof: `(*batch,)` degrees of freedom `> D - 1`.

    Returns:
        `(*batch,)` entropies.
    """
    mean, dof = _as_float(mean, dof)
    dim = mean.shape[-1]
    return 0.5 * (dim + 1) * _log_det(mean) + _entropy_unit_determinant(dof, dim)


def entropy_gamma(dim: int, dof) -> np.ndarray:
    """The constant gamma = -d ln(nu) / dH of eq. (7b), estimated as the authors do.

    A finite difference with the mean held fixed: `gamma = -ln(nu2/nu1) / (H(nu2) - H(nu1))`
    with `nu1 = dof`, `nu2 = dof + 100`. The entropy difference does not depend on the mean.
    Values at `dof = D + 1`: 2.53, 0.83, 0.41, 0.12 for D = 1, 2, 3, 6; the limit for large
    `dof` is `4 / (D (D + 1))`.

    Evaluated in NumPy float64 (it is computed once per factor at initialisation): in float32
    the entropy difference, some 1e-5 of the entropy at dof 1e7, keeps only a few digits, and
    gamma came out 15 % high for D = 6 there.

    Args:
        dim: the Wishart dimension D (1 for the Gamma of a scalar).
        dof: `(*batch,)` degrees of freedom `> D - 1`, up to 1e7.

    Returns:
        `(*batch,)` positive float64 constants.
    """
    dof = np.asarray(dof, np.float64)
    entropy_drop = _entropy_unit_determinant(dof + _GAMMA_DOF_STEP, dim)
    entropy_drop = entropy_drop - _entropy_unit_determinant(dof, dim)
    return -np.log1p(_GAMMA_DOF_STEP / dof) / entropy_drop


def gamma_sample(
    key: jax.Array, mean: jax.Array, dof: jax.Array, sample_shape: Sequence[int] = ()
) -> jax.Array:
    """Samples the 1-D Wishart: a Gamma with shape `dof / 2` and scale `2 mean / dof`.

    Args:
        key: a PRNG key.
        mean: `(*batch,)` positive means.
        dof: `(*batch,)` degrees of freedom `> 0` (tested positive for `2 <= dof <= 1e7`).
        sample_shape: leading shape of the samples.

    Returns:
        `(*sample_shape, *batch)` positive samples, each at least `tau * mean` (module
        docstring; 3.8e-6 in float32).
    """
    return wishart_sample(key, jnp.asarray(mean)[..., None, None], dof, sample_shape)[..., 0, 0]


def gamma_log_prob(x: jax.Array, mean: jax.Array, dof: jax.Array) -> jax.Array:
    """Log-density of the Gamma with shape `dof / 2` and scale `2 mean / dof`; `(*batch,)`."""
    return wishart_log_prob(
        jnp.asarray(x)[..., None, None], jnp.asarray(mean)[..., None, None], dof
    )


def gamma_entropy(mean: jax.Array, dof: jax.Array) -> jax.Array:
    """Entropy of the Gamma with shape `dof / 2` and scale `2 mean / dof`; `(*batch,)`."""
    return wishart_entropy(jnp.asarray(mean)[..., None, None], dof)

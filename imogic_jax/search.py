"""Stability-guaranteed policy search: Algorithm 1 of Khader et al., in evosax style.

Three tiers, as in evosax: `SearchConfig` is the static structure (K, D, N_s, N_e, block
layout); `SearchParams` holds traced hyperparameters, so that many betas can be vmapped in one
program; `SearchState` is the sampling distribution q(theta | Phi) of eq. (8):

    attractors [mu_1; ...; mu_K] ~ N(attractor_mean, attractor_cov)
    S0, D0, S_k, D_k             ~ Wishart(mean, dof)   (6-D block-diagonal: two 3x3 Wisharts)
    l_k                          ~ 1-D Wishart (a Gamma) (mean, dof)

`ask(key, state, params)` samples `N_s` parameter sets, each satisfying the stability
conditions of eq. (6) as `policy.is_stable` checks them (see `imogic_jax.distributions` for the
numerical guarantee). `tell(population, returns, state, params)` is lines 5-9 of Alg. 1: the
`N_e` best returns are the elites; the Gaussian is refitted by maximum likelihood and every
Wishart/Gamma factor follows the update law eq. (7),

    mean <- mean of the elites                                            (7a)
    dof  <- min(max_dof, dof * exp(gamma * beta * (R_e - R_b) / |R_b|))    (7b)

with `R_e` the elites' mean return and `R_b` the mean return of all samples. Returns are negative
costs, hence `|R_b|`: with `R_b` as printed in the paper the dof would shrink. Since
`R_e >= R_b`, no dof ever falls.

Equation numbers are those of the paper (Khader et al., arXiv:2004.10886), where the update
law is eq. (7) and the sampling distribution eq. (8); docs/method.md lists them all.

Every function on states is pure and jittable; `jax.jit(jax.vmap(ask))` and
`jax.jit(jax.vmap(tell))` run independent searches (states, keys, and `SearchParams` such as
several betas) in one program. The initialisers validate concrete inputs and are not jittable.
"""

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from imogic_jax.arrays import Array
from imogic_jax.distributions import entropy_gamma, wishart_entropy, wishart_sample
from imogic_jax.hold import HoldSpec, certificate
from imogic_jax.impedance_design import structured_critical_damping
from imogic_jax.policy import IMogicParams, is_stable, namespace
from imogic_jax.validation import is_int, is_number, require

# The positive-definite factors, named as the fields of `IMogicParams` they sample.
FACTORS = ("base_stiffness", "base_damping", "stiffness", "damping", "sharpness")
_BLOCK_DIM = 3  # 6-D arm: translation and rotation blocks
STABILITY_MODES = ("hold", "continuous")
_MEAN_SEARCH_STEPS = 10  # bisection steps of the mean safeguard
_MAX_DOF_LIMIT = 1e7  # largest dof at which the samplers are tested positive definite

# Defaults of the initialisers and of `make_params` (also those of the training configuration).
DEFAULT_ATTRACTOR_VARIANCE_FLOOR = 1e-6  # m^2 (rad^2)
DEFAULT_MAX_DOF = _MAX_DOF_LIMIT
DEFAULT_INFORMATIVE_DOF = 30.0  # paper, section V-B
DEFAULT_SHARPNESS_DOF = 20.0  # the authors' value for l_k
DEFAULT_SHARPNESS = 1.0  # mean of l_k
DEFAULT_ATTRACTOR_VARIANCE = 1.0  # uninformative: covariance of the attractors, x I


@dataclasses.dataclass(frozen=True)
class SearchConfig:
    """Static structure of a search; hashable, and a static (leafless) pytree node.

    Attributes:
        num_components: K >= 0, the number of i-MOGIC mixture components.
        dim: D >= 1, the dimension of the policy's state s.
        num_samples: N_s, the population size of one iteration.
        num_elites: N_e, with 1 <= N_e < N_s.
        block_diagonal: sample every 6x6 matrix as two independent 3x3 Wisharts (translation
            and rotation), as the authors do for the arm; only with dim == 6.
        stability: what every sampled set satisfies. "hold": eq. (6) and the hold certificate
            (`imogic_jax.hold`) at `SearchParams.hold`, by rejection (exact samples of the
            distribution restricted to the certified set), and the distribution's mean stays
            certified; "continuous": eq. (6) only, the paper's sampler.
        max_draw_rounds: the rejection's cap: after this many rounds of N_s draws without N_s
            certified sets, `ask` marks the state exhausted (the trainer stops).
        rounds_per_step: how many rounds of the rejection `ask` draws and checks at once (one
            vmapped step of its loop). Speed only: the population and the draws are the same
            for every value. On a GPU, where a round is one short launch over the batch, several
            save most of the loop's steps; on a CPU each round costs its work, and one avoids
            drawing rounds that are not needed.
    """

    num_components: int
    dim: int
    num_samples: int = 15
    num_elites: int = 3
    block_diagonal: bool = False
    stability: str = "hold"
    max_draw_rounds: int = 1000
    rounds_per_step: int = 1

    def __post_init__(self):
        require(
            is_int(self.num_components) and self.num_components >= 0,
            "SearchConfig.num_components", self.num_components, "an integer K >= 0",
        )
        require(is_int(self.dim) and self.dim >= 1, "SearchConfig.dim", self.dim,
                 "an integer D >= 1")
        require(is_int(self.num_samples) and self.num_samples >= 2,
                 "SearchConfig.num_samples", self.num_samples, "an integer N_s >= 2")
        require(
            is_int(self.num_elites) and 1 <= self.num_elites < self.num_samples,
            "SearchConfig.num_elites", self.num_elites,
            f"an integer with 1 <= num_elites < num_samples = {self.num_samples}",
        )
        require(
            isinstance(self.block_diagonal, bool) and (not self.block_diagonal or self.dim == 6),
            "SearchConfig.block_diagonal", self.block_diagonal,
            f"False, or True only with dim == 6 (got dim = {self.dim})",
        )
        require(self.stability in STABILITY_MODES, "SearchConfig.stability", self.stability,
                f"one of {STABILITY_MODES}")
        require(is_int(self.max_draw_rounds) and self.max_draw_rounds >= 1, "SearchConfig.max_draw_rounds",
                self.max_draw_rounds, "an integer >= 1")
        require(is_int(self.rounds_per_step) and self.rounds_per_step >= 1, "SearchConfig.rounds_per_step",
                self.rounds_per_step, "an integer >= 1")

    @property
    def num_blocks(self) -> int:
        """B, the number of independent Wishart blocks of each D x D matrix."""
        return self.dim // _BLOCK_DIM if self.block_diagonal else 1

    @property
    def block_dim(self) -> int:
        """The dimension d = D / B of each Wishart block."""
        return self.dim // self.num_blocks


jax.tree_util.register_static(SearchConfig)


class SearchParams(NamedTuple):
    """Traced hyperparameters of `ask` and `tell` (vmap adds a leading axis)."""

    beta: Array  # ()  exploitation rate beta > 0 of eq. (7b)
    attractor_variance_floor: Array  # ()  added to the attractors' MLE covariance, x I
    max_dof: Array  # ()  upper bound on every dof
    hold: HoldSpec | None  # the hold certificate's period and mobility bound (stability="hold")


def make_params(
    *,
    beta: float = 1.0,
    attractor_variance_floor: float = DEFAULT_ATTRACTOR_VARIANCE_FLOOR,
    max_dof: float = DEFAULT_MAX_DOF,
    hold: HoldSpec | None = None,
) -> SearchParams:
    """Validated `SearchParams` from concrete values.

    Args:
        beta: the rate beta of eq. (7b); the paper uses 1 (block tasks) and 10 (peg).
        attractor_variance_floor: added as `floor * I` to the maximum-likelihood covariance of the
            elite attractors, which is singular whenever N_e <= K * D (N_e = 3 and K * D up to
            16 in the paper). In squared units of s (m^2, rad^2): the default 1e-6 keeps a
            standard deviation of 1 mm (1 mrad) in the directions the elites do not span.
        max_dof: bound on every dof, which otherwise overflows to inf within about 20 iterations
            on log-shaped rewards (docs/method.md). It should exceed the initial dofs;
            at most 1e7, the range in which samples are tested positive definite.
        hold: the hold certificate's spec (`hold.make_hold_spec`, or
            `initialization.hold_spec(task)`), which a search with stability="hold" needs.

    Returns:
        The parameters (float32 leaves).
    """
    for name, value in (("beta", beta), ("attractor_variance_floor", attractor_variance_floor)):
        require(is_number(value) and value > 0, name, value, "a finite number > 0")
    require(is_number(max_dof) and 2.0 <= max_dof <= _MAX_DOF_LIMIT, "max_dof", max_dof,
             f"a number with 2 <= max_dof <= {_MAX_DOF_LIMIT:g}")
    require(hold is None or isinstance(hold, HoldSpec), "hold", type(hold).__name__,
            "None or a hold.HoldSpec (hold.make_hold_spec)")
    return jax.device_put(SearchParams(beta=_float32(beta), attractor_variance_floor=_float32(attractor_variance_floor),
                                       max_dof=_float32(max_dof), hold=hold))


class WishartFactor(NamedTuple):
    """Wishart distributions of a batch of d x d SPD matrices, in mean / dof form."""

    mean: Array  # (*batch, d, d)  E[M] = dof * W
    dof: Array  # (*batch,)        nu > d - 1
    gamma: Array  # ()             -d ln(nu)/dH of eq. (7b), at the initial dof


class SearchState(NamedTuple):
    """The sampling distribution of eq. (8); B blocks of size d per matrix ((1, D) or (2, 3))."""

    attractor_mean: Array  # (K * D,)       mean of [mu_1; ...; mu_K]
    attractor_cov: Array  # (K * D, K * D)  its covariance
    base_stiffness: WishartFactor  # mean (B, d, d), dof (B,)        S0
    base_damping: WishartFactor  # mean (B, d, d), dof (B,)          D0
    stiffness: WishartFactor  # mean (K, B, d, d), dof (K, B)        S_k
    damping: WishartFactor  # mean (K, B, d, d), dof (K, B)          D_k
    sharpness: WishartFactor  # mean (K, 1, 1), dof (K,)             l_k (1-D Wishart = Gamma)
    iteration: Array  # ()  number of completed iterations (`tell` calls)
    best_return: Array  # ()  best single return seen by `tell` (-inf before any finite one)
    best_params: IMogicParams  # the parameter set that achieved it (the mean before that)
    draws: Array  # ()  candidates the last `ask` drew (N_s when none was rejected)
    exhausted: Array  # ()  bool: the last `ask` hit max_draw_rounds; its population is NaN
    config: SearchConfig  # static


def _split_blocks(matrices, num_blocks: int):
    """The diagonal blocks (..., B, d, d) of (..., D, D) numpy or jax matrices."""
    *batch, dim, _ = matrices.shape
    size = dim // num_blocks
    blocks = matrices.reshape(*batch, num_blocks, size, num_blocks, size)
    blocks = blocks.diagonal(axis1=-4, axis2=-2)  # (..., d, d, B)
    rank = blocks.ndim
    return blocks.transpose(*range(rank - 3), rank - 1, rank - 3, rank - 2)


def _assemble_blocks(blocks: Array) -> Array:
    """The block-diagonal (..., B d, B d) matrices of numpy or jax blocks (..., B, d, d), exactly."""
    *batch, num_blocks, size, _ = blocks.shape
    xp = namespace(blocks)
    on_diagonal = xp.eye(num_blocks, dtype=bool)[:, None, :, None]  # (B, 1, B, 1)
    full = xp.where(on_diagonal, blocks[..., :, :, None, :], xp.zeros((), blocks.dtype))  # (..., B, d, B, d)
    return full.reshape(*batch, num_blocks * size, num_blocks * size)


def _as_matrices(name: str, values: jax.Array, num_blocks: int) -> jax.Array:
    """An `IMogicParams` field (*lead, ...) in its factor's layout (*lead, *batch, d, d)."""
    return values[..., None, None] if name == "sharpness" else _split_blocks(values, num_blocks)


def _as_params(name: str, matrices: Array) -> Array:
    """Inverse of `_as_matrices`."""
    return matrices[..., 0, 0] if name == "sharpness" else _assemble_blocks(matrices)


def _spd(name: str, value, dim: int, *, allow_scalar: bool) -> np.ndarray:
    """`value` as a validated (D, D) float64 SPD matrix (a scalar means `value * I`)."""
    matrix = np.asarray(value, np.float64)
    allowed = f"a symmetric positive definite ({dim}, {dim}) matrix (D = {dim})"
    if allow_scalar:
        allowed += " or a positive scalar"
        if matrix.ndim == 0:
            matrix = matrix * np.eye(dim)
    require(matrix.shape == (dim, dim), f"{name} (shape)", matrix.shape, allowed)
    scale = np.max(np.abs(matrix), initial=0.0)
    symmetric = np.all(np.isfinite(matrix)) and np.all(np.abs(matrix - matrix.T) <= 1e-6 * scale)
    matrix = 0.5 * (matrix + matrix.T)
    require(symmetric and _cholesky_exists(matrix), name, np.asarray(value).tolist(),
             allowed + ", positive definite in float32 too (its Cholesky factor must exist)")
    return matrix


def _check_block_diagonal(config: SearchConfig, name: str, matrix: np.ndarray) -> None:
    if config.block_diagonal:
        require(not np.any(matrix[:_BLOCK_DIM, _BLOCK_DIM:]), name, matrix.tolist(),
                 "a block-diagonal matrix (no translation-rotation coupling) when "
                 "block_diagonal=True")


def _cholesky_exists(matrix: np.ndarray) -> bool:
    try:
        np.linalg.cholesky(matrix)
        np.linalg.cholesky(matrix.astype(np.float32))
    except np.linalg.LinAlgError:
        return False
    return True


def _make_state(
    config: SearchConfig,
    *,
    base_stiffness: np.ndarray,
    base_damping: np.ndarray,
    stiffness: np.ndarray,
    damping: np.ndarray,
    dof: float,
    sharpness: float,
    sharpness_dof: float,
    attractor_variances: np.ndarray,
) -> SearchState:
    """A state from validated (D, D) means, the matrices' dof and the attractors' (D,) variances."""
    num_blocks, size, num = config.num_blocks, config.block_dim, config.num_components
    matrix_gamma = _float32(entropy_gamma(size, dof))

    def matrix_factor(mean: np.ndarray, batch: tuple[int, ...]) -> WishartFactor:
        return WishartFactor(
            mean=_float32(np.broadcast_to(_split_blocks(mean, num_blocks), (*batch, num_blocks, size, size))),
            dof=_float32(np.full((*batch, num_blocks), dof)),
            gamma=matrix_gamma,
        )

    attractor_mean = _float32(np.zeros(num * config.dim))
    factors = {
        "base_stiffness": matrix_factor(base_stiffness, ()),
        "base_damping": matrix_factor(base_damping, ()),
        "stiffness": matrix_factor(stiffness, (num,)),
        "damping": matrix_factor(damping, (num,)),
        "sharpness": WishartFactor(
            mean=_float32(np.full((num, 1, 1), sharpness)),
            dof=_float32(np.full((num,), sharpness_dof)),
            gamma=_float32(entropy_gamma(1, sharpness_dof)),
        ),
    }
    return jax.device_put(SearchState(
        attractor_mean=attractor_mean,
        attractor_cov=_float32(np.diag(np.tile(attractor_variances, num))),
        base_stiffness=factors["base_stiffness"],
        base_damping=factors["base_damping"],
        stiffness=factors["stiffness"],
        damping=factors["damping"],
        sharpness=factors["sharpness"],
        iteration=np.zeros((), np.int32),
        best_return=np.full((), -np.inf, np.float32),
        best_params=_mean_params(config, attractor_mean, factors),
        draws=np.zeros((), np.int32),
        exhausted=np.zeros((), bool),
        config=config,
    ))


def _float32(values) -> np.ndarray:
    """Built in NumPy (float64), rounded to float32 once.

    Moved to the device with the whole state: `jax.device_put` of host arrays is a copy, where
    `jnp.asarray` compiles a program per shape.
    """
    return np.asarray(values, np.float32)


def _check_positive(name: str, value) -> None:
    require(is_number(value) and value > 0, name, value, "a finite number > 0")


def _check_dof(name: str, value, dim: int) -> None:
    require(is_number(value) and value > dim - 1, name, value,
             f"a finite number > {dim - 1} (Wishart dimension {dim} minus 1)")


def init_uninformative(
    config: SearchConfig,
    *,
    stiffness=1.0,
    damping=1.0,
    attractor_variance: float = DEFAULT_ATTRACTOR_VARIANCE,
    sharpness: float = DEFAULT_SHARPNESS,
) -> SearchState:
    """The uninformative initialisation of the block tasks (paper section V-A).

    Every Wishart at the least informative dof, `d + 1` (d = D, or 3 per block when
    block-diagonal), the sharpness Gammas at dof 2 (the 1-D Wishart's D + 1), attractors
    ~ N(0, attractor_variance * I). `gamma` of each factor is `entropy_gamma` at its dof.

    Args:
        config: the search structure.
        stiffness: mean of S0 and of every S_k: a positive scalar (times I) or a (D, D) SPD
            matrix (block-diagonal when `config.block_diagonal`).
        damping: mean of D0 and of every D_k, as `stiffness`; e.g. `impedance_design.critical_damping(m I, s I)`
            for the authors' block script (base stiffness 10, damping 2 sqrt(m s)).
        attractor_variance: variance of each attractor coordinate, > 0.
        sharpness: mean of every l_k, > 0.

    Returns:
        The initial `SearchState` (iteration 0).
    """
    stiffness = _spd("stiffness", stiffness, config.dim, allow_scalar=True)
    damping = _spd("damping", damping, config.dim, allow_scalar=True)
    _check_block_diagonal(config, "stiffness", stiffness)
    _check_block_diagonal(config, "damping", damping)
    _check_positive("attractor_variance", attractor_variance)
    _check_positive("sharpness", sharpness)
    return _make_state(
        config,
        base_stiffness=stiffness,
        base_damping=damping,
        stiffness=stiffness,
        damping=damping,
        dof=config.block_dim + 1.0,
        sharpness=sharpness,
        sharpness_dof=2.0,
        attractor_variances=np.full(config.dim, attractor_variance),
    )


def init_informative(
    config: SearchConfig,
    *,
    inertia,
    base_stiffness,
    initial_position,
    dof: float = DEFAULT_INFORMATIVE_DOF,
    sharpness_dof: float = DEFAULT_SHARPNESS_DOF,
    sharpness: float = DEFAULT_SHARPNESS,
) -> SearchState:
    """The informative initialisation of the peg task (paper section V-B).

    `E[D0]` critically damps `E[S0]` for the inertia, `E[S_k] = E[S0] / 4` with `E[D_k]` its
    critical damping; the attractors have mean 0 (the goal) and a diagonal covariance under
    which `initial_position` is one Mahalanobis unit from the goal: with n non-zero
    coordinates, each has variance `n * s_i^2` and so contributes 1/n. Zero coordinates do not
    enter that distance; they get the smallest of those variances, so the attractors explore
    them no more widely than any displaced coordinate. When `config.block_diagonal`, the damping
    of each block is critical for the matching diagonal block of the inertia (the blocks are
    independent, so translation-rotation coupling of M cannot be represented).

    Args:
        config: the search structure.
        inertia: `(D, D)` SPD (task-space) inertia at the start.
        base_stiffness: `(D, D)` SPD mean of S0 (block-diagonal when `config.block_diagonal`),
            e.g. diag(200, 200, 200, 4, 4, 4) for the peg.
        initial_position: `(D,)` start state s relative to the goal, not all zero.
        dof: initial dof of every Wishart, > d - 1 (the paper: 30).
        sharpness_dof: initial dof of every l_k, > 0 (the authors: 20).
        sharpness: mean of every l_k, > 0.

    Returns:
        The initial `SearchState` (iteration 0).
    """
    inertia = _spd("inertia", inertia, config.dim, allow_scalar=False)
    base_stiffness = _spd("base_stiffness", base_stiffness, config.dim, allow_scalar=False)
    _check_block_diagonal(config, "base_stiffness", base_stiffness)
    position = np.asarray(initial_position, np.float64)
    require(position.shape == (config.dim,), "initial_position (shape)", position.shape,
             f"({config.dim},) (D = {config.dim})")
    require(np.all(np.isfinite(position)) and np.any(position != 0), "initial_position",
             position.tolist(), "finite, and not the goal (all zeros)")
    _check_dof("dof", dof, config.block_dim)
    _check_dof("sharpness_dof", sharpness_dof, 1)
    _check_positive("sharpness", sharpness)

    def critical(stiffness: np.ndarray) -> np.ndarray:
        return structured_critical_damping(inertia, stiffness, num_blocks=config.num_blocks)

    displaced = position != 0
    variances = np.sum(displaced) * position**2
    variances[~displaced] = np.min(variances[displaced])
    return _make_state(
        config,
        base_stiffness=base_stiffness,
        base_damping=critical(base_stiffness),
        stiffness=base_stiffness / 4.0,
        damping=critical(base_stiffness / 4.0),
        dof=dof,
        sharpness=sharpness,
        sharpness_dof=sharpness_dof,
        attractor_variances=variances,
    )


def check_state(state: SearchState, params: SearchParams) -> None:
    """Raises ValueError unless `state` (from a file, say) can only yield stable samples.

    Every Wishart/Gamma mean must be finite and positive definite, every dof finite, above d - 1 and at most
    `params.max_dof`, the attractors' mean finite and covariance positive semi-definite, and the
    best-so-far parameters stable (eq. (6)). Leaves may carry leading batch axes (several
    searches).
    """
    for name in FACTORS:
        factor = getattr(state, name)
        mean, dof = np.asarray(factor.mean, np.float64), np.asarray(factor.dof, np.float64)
        if mean.size == 0:
            continue
        size = mean.shape[-1]
        require(np.all(np.isfinite(mean)) and np.all(np.linalg.eigvalsh(mean) > 0), f"{name} mean",
                 "non-finite or not positive definite", "finite SPD matrices")
        require(np.all(np.isfinite(dof)) and np.all(dof > size - 1) and np.all(dof <= float(np.max(params.max_dof))),
                 f"{name} dof", dof.tolist(), f"finite numbers in ({size - 1}, max_dof]")
    covariance = np.asarray(state.attractor_cov, np.float64)
    require(np.all(np.isfinite(state.attractor_mean)) and np.all(np.isfinite(covariance))
             and (covariance.size == 0 or np.all(np.linalg.eigvalsh(covariance) >= 0)),
             "attractor distribution", "non-finite or indefinite", "a finite mean and a PSD covariance")
    best = jax.tree.map(lambda leaf: np.asarray(leaf, np.float64), state.best_params)
    leading = np.shape(state.best_return)
    for index in np.ndindex(leading):
        require(bool(is_stable(jax.tree.map(lambda leaf, i=index: leaf[i], best))),
                f"best_params{list(index) if index else ''}", "violates eq. (6)", "a stable parameter set")


def mean_params(state: SearchState) -> IMogicParams:
    """The mean of the sampling distribution as one parameter set (stable: every mean is SPD).

    Args:
        state: a `SearchState`, possibly with leading batch axes.

    Returns:
        `IMogicParams` with the same leading axes.
    """
    return _mean_params(state.config, state.attractor_mean, {name: getattr(state, name) for name in FACTORS})


def _mean_params(config: SearchConfig, attractor_mean: Array, factors: dict[str, WishartFactor]) -> IMogicParams:
    means = {name: _as_params(name, factor.mean) for name, factor in factors.items()}
    return IMogicParams(
        base_stiffness=means["base_stiffness"],
        base_damping=means["base_damping"],
        stiffness=means["stiffness"],
        damping=means["damping"],
        attractors=attractor_mean.reshape(*attractor_mean.shape[:-1], config.num_components, config.dim),
        sharpness=means["sharpness"],
    )


def ask(
    key: jax.Array, state: SearchState, params: SearchParams
) -> tuple[IMogicParams, SearchState]:
    """Samples a population from q(theta | Phi), eq. (8) (Alg. 1 line 4).

    With `stability="continuous"` every member is one draw of the distribution. With "hold"
    rounds of N_s draws are made until N_s of them pass the hold certificate at `params.hold`,
    and the population is the first N_s that pass, in draw order (rejection sampling: the
    members are independent exact samples of the distribution restricted to the certified set,
    and N_s over the draws up to the last member estimates that set's probability). The draws
    are pooled: a round's certified draws fill any members still open, so a population needs
    about 1 / p rounds at acceptance p, not the ln(N_s) / p or so that the slowest of N_s
    members drawing alone would. Round 0 draws with `key` itself, so a population that needs no
    redraw equals the continuous sampler's.

    Args:
        key: a PRNG key; round r > 0 of the rejection draws with fold_in(key, r).
        state: the distribution.
        params: `params.hold` for the hold certificate (unused with "continuous").

    Returns:
        `IMogicParams` with a leading `(N_s,)` axis: base_stiffness, base_damping
        `(N_s, D, D)`, stiffness, damping `(N_s, K, D, D)`, attractors `(N_s, K, D)`, sharpness
        `(N_s, K)`; every member passes `policy.is_stable` (and with "hold", the certificate).
        The state, with `draws` (the candidates drawn up to the last member's) and `exhausted`
        (the cap was hit: the members left open are NaN, which every check refuses).
    """
    config = state.config
    num = config.num_samples
    if config.stability == "continuous":
        return _draw(key, state), state._replace(draws=jnp.asarray(num, jnp.int32), exhausted=jnp.asarray(False))
    spec = _hold_spec(params)
    certified = jax.vmap(lambda member: certificate(member, spec).certified)

    def admit(population, filled, draws, candidates, passes, drawn) -> tuple[IMogicParams, jax.Array, jax.Array]:
        # The certified candidates (leaves (C, ...), passes (C,), in draw order) fill the members
        # not yet filled, in order; `draws` counts the candidates up to the one that fills the
        # last member, or all `drawn` while the population is still short.
        order = jnp.cumsum(passes)
        slots = jnp.where(passes, filled + order - 1, num)  # num and above: not needed, dropped
        population = jax.tree.map(lambda members, new: members.at[slots].set(new, mode="drop"), population,
                                  candidates)
        needed = num - filled
        counted = jnp.where(order[-1] >= needed, jnp.argmax(order >= needed) + 1, drawn)
        return population, jnp.minimum(filled + order[-1], num), draws + counted.astype(jnp.int32)

    def redraw(carry):
        # Rounds r .. r + M - 1 at once (M = rounds_per_step), in draw order (round, member), as M
        # single rounds in turn would be; rounds at or past the cap are not drawn and pass nothing.
        round_, population, filled, draws = carry
        rounds = round_ + jnp.arange(config.rounds_per_step)
        candidates = jax.vmap(lambda r: _draw(_round_key(key, r), state))(rounds)  # leaves (M, N_s, ...)
        passes = jax.vmap(certified)(candidates) & (rounds < config.max_draw_rounds)[:, None]  # (M, N_s)
        flat = jax.tree.map(lambda leaf: leaf.reshape(-1, *leaf.shape[2:]), candidates)
        drawn = jnp.sum(rounds < config.max_draw_rounds) * num
        return round_ + config.rounds_per_step, *admit(population, filled, draws, flat, passes.reshape(-1), drawn)

    def unfinished(carry):
        round_, _, filled, _ = carry
        return (round_ < config.max_draw_rounds) & (filled < num)

    # Round 0 is the loop's first step, not a step of its own before the loop: the sampler's
    # program then holds the draws and the certificate once (it loads from the compilation
    # cache in about half the time), and its populations are the same.
    shapes = jax.eval_shape(_draw, key, state)
    empty = jax.tree.map(lambda leaf: jnp.full(leaf.shape, jnp.nan, leaf.dtype), shapes)  # NaN: refused by every check
    start = (jnp.asarray(0), empty, jnp.asarray(0), jnp.asarray(0, jnp.int32))
    _, population, filled, draws = jax.lax.while_loop(unfinished, redraw, start)
    return population, state._replace(draws=draws, exhausted=filled < num)


def _round_key(key: jax.Array, round_: jax.Array) -> jax.Array:
    """The key of rejection round `round_`: `key` itself for round 0, fold_in(key, round_) after."""
    return jnp.where(round_ == 0, key, jax.random.fold_in(key, round_))


def _hold_spec(params: SearchParams) -> HoldSpec:
    if params.hold is None:
        raise ValueError("a search with SearchConfig.stability='hold' needs SearchParams.hold: "
                         "make_params(hold=initialization.hold_spec(task)) (or hold.make_hold_spec), "
                         "or SearchConfig(stability='continuous') for the paper's sampler")
    return params.hold


def mean_certificate(state: SearchState, params: SearchParams):
    """The hold certificate of the distribution's mean (the policy a run deploys)."""
    return certificate(mean_params(state), _hold_spec(params))


def _draw(key: jax.Array, state: SearchState) -> IMogicParams:
    """N_s independent draws of the distribution: the attractors and every factor."""
    config = state.config
    num = config.num_samples
    key_attractors, key_factors = jax.random.split(key)
    attractors = jax.random.multivariate_normal(
        key_attractors, state.attractor_mean, state.attractor_cov, (num,), method="svd"
    )
    samples = _sample_factors(key_factors, {name: getattr(state, name) for name in FACTORS}, num)
    attractors = attractors.reshape(num, config.num_components, config.dim)
    return IMogicParams(
        attractors=attractors,
        **{name: _as_params(name, matrices) for name, matrices in samples.items()},
    )


def _sample_factors(
    key: jax.Array, factors: dict[str, WishartFactor], num: int
) -> dict[str, jax.Array]:
    """`num` samples (num, *batch, d, d) of every factor, in one Wishart draw per block size d.

    One draw (one rejection loop) per size rather than per factor: same distribution, a
    fraction of the compile time.
    """
    sizes = sorted({factor.mean.shape[-1] for factor in factors.values()})
    keys = dict(zip(sizes, jax.random.split(key, len(sizes)), strict=True))
    samples = {}
    for size in sizes:
        group = {name: factor for name, factor in factors.items() if factor.mean.shape[-1] == size}
        means = jnp.concatenate([factor.mean.reshape(-1, size, size) for factor in group.values()])
        dofs = jnp.concatenate([factor.dof.reshape(-1) for factor in group.values()])
        drawn = wishart_sample(keys[size], means, dofs, (num,))  # (num, sum of batches, d, d)
        ends = np.cumsum([factor.dof.size for factor in group.values()])
        for (name, factor), part in zip(group.items(), jnp.split(drawn, ends[:-1], axis=1),
                                        strict=True):
            samples[name] = part.reshape(num, *factor.dof.shape, size, size)
    return samples


def _weighted_mean(weights: jax.Array, values: jax.Array) -> jax.Array:
    """sum_m w_m values_m over the leading axis; a zero weight excludes a value, even NaN."""
    weights = weights.reshape(weights.shape + (1,) * (values.ndim - 1))
    return jnp.sum(jnp.where(weights > 0, weights * values, 0.0), axis=0)


def _mean_or_zero(values: Array) -> jax.Array:
    return jnp.sum(values) / max(values.size, 1)


def tell(
    population: IMogicParams, returns: jax.Array, state: SearchState, params: SearchParams
) -> tuple[SearchState, dict]:
    """Updates the distribution from the population's returns (Alg. 1 lines 5-9).

    - Elites: the `N_e` highest finite returns. Non-finite returns (diverged rollouts) rank last
      and never reach the distribution: not as elites (with fewer than `N_e` finite returns,
      only the finite ones are elites), not in `R_b`.
    - Every Wishart/Gamma factor by eq. (7): mean <- elite mean;
      dof <- min(max_dof, dof exp(gamma beta A)) with A = max(0, R_e - R_b) / |R_b| (the max
      only guards rounding; A = 0 when R_b = 0). For the sharpness the authors scale the rate
      so that all factors shrink at the same rate: beta_l = beta gamma_S / gamma_l, with
      gamma_S that of the base stiffness.
    - Attractors: maximum-likelihood mean and covariance of the elites (normalised by the
      number of elites), plus `attractor_variance_floor * I`.
    - With no finite return the distribution is returned unchanged; `iteration` still advances
      (it counts iterations) and `metrics["update_skipped"]` is True.
    - Best-so-far: `best_return` and `best_params` take the population's best finite return and
      its parameter set when it beats `best_return` (as evosax's strategies keep theirs).
    - With stability="hold", the mean safeguard: when the updated means (the deployed policy)
      fail the hold certificate, every mean (the factors' and the attractors') moves only part
      of the way from the old means, old + t (new - old) with the largest t in [0, 1] that a
      bisection finds certified (the old means are; t = 0 keeps them). The factors are convex
      in their means, so each stays SPD; the dof follow eq. (7b) unchanged.

    Args:
        population: the `IMogicParams` from `ask`, leading axis `(N_s,)`.
        returns: `(N_s,)` returns (higher is better; typically negative costs).
        state: the distribution that sampled `population`.
        params: the hyperparameters.

    Returns:
        The new state and a dict of scalars: `return_mean` (R_b) and `return_elite` (R_e), NaN
        when skipped; `dof` (factor -> mean dof over components and blocks) and `entropy`
        (factor -> entropy summed over components and blocks) of the new state, without the
        per-component factors when K = 0; `attractor_std` (mean of sqrt(diag(cov))) and
        `sharpness_std` (mean Gamma std over k), 0 when K = 0; `num_finite`;
        `update_skipped`; `acceptance_rate`, N_s over the candidates the `ask` of `population`
        drew (1 with "continuous"); `mean_step`, the safeguard's t (1: the full update).
    """
    config = state.config
    attractor_size = config.num_components * config.dim
    finite = jnp.isfinite(returns)
    num_finite = jnp.sum(finite)
    _, elite = jax.lax.top_k(jnp.where(finite, returns, -jnp.inf), config.num_elites)
    weights = finite[elite] / jnp.maximum(jnp.sum(finite[elite]), 1)  # (N_e,)
    return_base = jnp.sum(jnp.where(finite, returns, 0.0)) / jnp.maximum(num_finite, 1)
    return_elite = _weighted_mean(weights, returns[elite])
    advantage = jnp.where(
        return_base != 0,
        jnp.maximum(return_elite - return_base, 0.0) / jnp.abs(return_base),
        0.0,
    )
    betas = dict.fromkeys(FACTORS, params.beta)
    betas["sharpness"] = params.beta * state.base_stiffness.gamma / state.sharpness.gamma
    factors = {
        name: _update_factor(
            getattr(state, name),
            _as_matrices(name, getattr(population, name)[elite], config.num_blocks),
            weights,
            betas[name] * advantage,
            params.max_dof,
        )
        for name in FACTORS
    }
    attractors = population.attractors[elite].reshape(config.num_elites, attractor_size)
    attractor_mean = _weighted_mean(weights, attractors)
    deviations = attractors - attractor_mean
    covariance = _weighted_mean(weights, deviations[:, :, None] * deviations[:, None, :])
    updated = state._replace(
        attractor_mean=attractor_mean,
        attractor_cov=covariance
        + params.attractor_variance_floor * jnp.eye(attractor_size, dtype=covariance.dtype),
        base_stiffness=factors["base_stiffness"],
        base_damping=factors["base_damping"],
        stiffness=factors["stiffness"],
        damping=factors["damping"],
        sharpness=factors["sharpness"],
    )
    skipped = num_finite == 0
    updated, mean_step = _safeguard_mean(state, updated, params)
    new_state = jax.tree.map(lambda old, new: jnp.where(skipped, old, new), state, updated)
    # Best-so-far, as evosax keeps it: the best finite return of any `tell` and its parameters.
    finite_returns = jnp.where(finite, returns, -jnp.inf)
    best_index = jnp.argmax(finite_returns)
    improved = finite_returns[best_index] > state.best_return
    new_state = new_state._replace(
        iteration=state.iteration + 1,
        best_return=jnp.where(improved, finite_returns[best_index], state.best_return),
        best_params=jax.tree.map(lambda new, old: jnp.where(improved, new[best_index], old),
                                 population, state.best_params),
    )
    metrics = {
        "return_mean": jnp.where(skipped, jnp.nan, return_base),
        "return_elite": jnp.where(skipped, jnp.nan, return_elite),
        "num_finite": num_finite,
        "update_skipped": skipped,
        "acceptance_rate": config.num_samples / jnp.maximum(state.draws, 1),
        "mean_step": jnp.where(skipped, 1.0, mean_step),
        **_distribution_metrics(new_state),
    }
    return new_state, metrics


def _safeguard_mean(old: SearchState, new: SearchState, params: SearchParams) -> tuple[SearchState, jax.Array]:
    """The update with its means moved by the largest certified fraction t (see `tell`)."""
    if old.config.stability == "continuous":
        return new, jnp.ones(())
    spec = _hold_spec(params)

    def moved(fraction):
        def mean(old_leaf, new_leaf):
            return old_leaf + fraction * (new_leaf - old_leaf)

        factors = {name: getattr(new, name)._replace(mean=mean(getattr(old, name).mean, getattr(new, name).mean))
                   for name in FACTORS}
        return new._replace(attractor_mean=mean(old.attractor_mean, new.attractor_mean),
                            base_stiffness=factors["base_stiffness"], base_damping=factors["base_damping"],
                            stiffness=factors["stiffness"], damping=factors["damping"],
                            sharpness=factors["sharpness"])

    def certified(fraction):
        return certificate(mean_params(moved(fraction)), spec).certified

    def bisection_step(_, bracket):
        low, high = bracket
        middle = 0.5 * (low + high)
        ok = certified(middle)
        return jnp.where(ok, middle, low), jnp.where(ok, high, middle)

    full = certified(jnp.ones(()))
    # A loop, not unrolled: the update's program then holds one certificate of the bisection,
    # not ten, and loads from the compilation cache in a quarter of the time or less (BENCHMARKS.md).
    low, _ = jax.lax.fori_loop(0, _MEAN_SEARCH_STEPS, bisection_step, (jnp.zeros(()), jnp.ones(())))
    step = jnp.where(full, 1.0, low)
    return jax.tree.map(lambda full_leaf, part: jnp.where(full, full_leaf, part), new, moved(low)), step


def _update_factor(
    factor: WishartFactor,
    elites: jax.Array,
    weights: jax.Array,
    rate: Array,
    max_dof: Array,
) -> WishartFactor:
    """Eq. (7) for one factor; `elites` (N_e, *batch, d, d), `rate` = beta (R_e - R_b) / |R_b|."""
    return factor._replace(
        mean=_weighted_mean(weights, elites),  # eq. (7a)
        # eq. (7b); the bound never lowers a dof that already exceeds it
        dof=jnp.maximum(factor.dof, jnp.minimum(max_dof, factor.dof * jnp.exp(factor.gamma * rate))),
    )


def _distribution_metrics(state: SearchState) -> dict:
    present = [(name, getattr(state, name)) for name in FACTORS if getattr(state, name).dof.size]
    sharpness = state.sharpness
    gamma_std = sharpness.mean[..., 0, 0] * jnp.sqrt(2.0 / sharpness.dof)  # 2 W sqrt(nu / 2)
    return {
        "dof": {name: jnp.mean(factor.dof) for name, factor in present},
        "entropy": {name: jnp.sum(wishart_entropy(factor.mean, factor.dof))
                    for name, factor in present},
        "attractor_std": _mean_or_zero(jnp.sqrt(jnp.diagonal(state.attractor_cov))),
        "sharpness_std": _mean_or_zero(gamma_std),
    }

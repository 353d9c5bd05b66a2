"""The stability-guaranteed search (Alg. 1): validation, the two initialisations, positive
definiteness of every sample from `ask`, and `tell` on a synthetic objective with a known
optimum, with non-finite returns, under jit and under vmap over betas."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.stats
from hypothesis import given, settings
from hypothesis import strategies as st

from imogic_jax import search
from imogic_jax.impedance_design import critical_damping
from imogic_jax.policy import is_stable

# The paper's sampler (eq. (6) only); tests/test_certified_search.py tests stability="hold".
SMALL = search.SearchConfig(num_components=1, dim=2, stability="continuous")  # N_s = 15, N_e = 3
ARM = search.SearchConfig(num_components=2, dim=6, block_diagonal=True, stability="continuous")
PARAMS = search.make_params()

ask = jax.jit(search.ask)
tell = jax.jit(search.tell)
batched_ask = jax.jit(jax.vmap(search.ask))
batched_tell = jax.jit(jax.vmap(search.tell))

# The synthetic objective: distance of each parameter from a known target.
TARGET_STIFFNESS = jnp.array([[30.0, 0.0], [0.0, 5.0]])
TARGET_DAMPING = jnp.array([[4.0, 1.0], [1.0, 3.0]])
TARGET_ATTRACTOR = jnp.array([0.3, -0.2])
TARGET_SHARPNESS = 2.0


@jax.jit
def synthetic_return(population) -> jax.Array:
    """Minus the relative distances of every parameter from its target; (..., N_s)."""

    def distance(x, target):
        return jnp.sqrt(jnp.sum((x - target) ** 2, axis=(-2, -1))) / jnp.linalg.norm(target)

    return -(
        distance(population.base_stiffness, TARGET_STIFFNESS)
        + distance(population.base_damping, TARGET_DAMPING)
        + jnp.sum(distance(population.stiffness, TARGET_STIFFNESS / 4), -1)
        + jnp.sum(distance(population.damping, TARGET_DAMPING / 2), -1)
        + jnp.sum(jnp.linalg.norm(population.attractors - TARGET_ATTRACTOR, axis=-1), -1)
        + jnp.sum(jnp.abs(population.sharpness - TARGET_SHARPNESS), -1) / TARGET_SHARPNESS
    )


def stack(trees):
    return jax.tree.map(lambda *leaves: jnp.stack(leaves), *trees)


BATCH_PARAMS = stack([PARAMS] * 3)


def small_state() -> search.SearchState:
    return search.init_uninformative(SMALL, stiffness=10.0, damping=2.0)


@pytest.fixture(scope="module")
def beta_run():
    """Three independent searches with beta = 1, 3, 10 in one jit(vmap), 20 iterations."""
    states = stack([small_state()] * 3)
    params = stack([search.make_params(beta=beta) for beta in (1.0, 3.0, 10.0)])
    history, cache_sizes = [], []
    for iteration in range(20):
        keys = jax.random.split(jax.random.key(iteration), 3)
        population, states = batched_ask(keys, states, params)
        returns = synthetic_return(population)
        states, metrics = batched_tell(population, returns, states, params)
        history.append((population, returns, states, jax.device_get(metrics)))
        cache_sizes.append((batched_ask._cache_size(), batched_tell._cache_size()))
    return history, cache_sizes


# -- validation ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "kwargs,field",
    [
        (dict(num_components=-1, dim=2), "num_components"),
        (dict(num_components=1, dim=0), "dim"),
        (dict(num_components=1, dim=2, num_samples=1, num_elites=1), "num_samples"),
        (dict(num_components=1, dim=2, num_elites=0), "num_elites"),
        (dict(num_components=1, dim=2, num_samples=15, num_elites=15), "num_elites"),
        (dict(num_components=1, dim=3, block_diagonal=True), "block_diagonal"),
        (dict(num_components=1, dim=2, stability="discrete"), "stability"),
        (dict(num_components=1, dim=2, max_draw_rounds=0), "max_draw_rounds"),
    ],
)
def test_config_rejects_bad_values_naming_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        search.SearchConfig(**kwargs)


@pytest.mark.parametrize(
    "kwargs,field",
    [
        (dict(beta=0.0), "beta"),
        (dict(beta=-1.0), "beta"),
        (dict(beta=float("nan")), "beta"),
        (dict(attractor_variance_floor=0.0), "attractor_variance_floor"),
        (dict(max_dof=1.0), "max_dof"),
        (dict(max_dof=1e8), "max_dof"),
        (dict(max_dof=float("inf")), "max_dof"),
    ],
)
def test_make_params_rejects_bad_values_naming_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        search.make_params(**kwargs)


COUPLED = np.eye(6) + 0.1 * (np.ones((6, 6)) - np.eye(6))  # SPD, but not block-diagonal


@pytest.mark.parametrize(
    "config,kwargs,field",
    [
        (SMALL, dict(stiffness=-1.0), "stiffness"),
        (SMALL, dict(stiffness=np.eye(3)), "stiffness"),
        (SMALL, dict(stiffness=[[1.0, 2.0], [2.0, 1.0]]), "stiffness"),  # indefinite
        (SMALL, dict(damping=[[1.0, 0.5], [0.0, 1.0]]), "damping"),  # not symmetric
        (SMALL, dict(damping=float("nan")), "damping"),
        (SMALL, dict(attractor_variance=0.0), "attractor_variance"),
        (SMALL, dict(sharpness=-1.0), "sharpness"),
        (ARM, dict(stiffness=COUPLED), "stiffness"),
    ],
)
def test_init_uninformative_rejects_bad_values_naming_the_field(config, kwargs, field):
    with pytest.raises(ValueError, match=field):
        search.init_uninformative(config, **kwargs)


INFORMATIVE = dict(inertia=2.0 * np.eye(2), base_stiffness=np.diag([200.0, 100.0]),
                   initial_position=np.array([0.1, -0.05]))


@pytest.mark.parametrize(
    "config,changes,field",
    [
        (SMALL, dict(dof=1.0), "dof"),  # dof <= D - 1
        (ARM, dict(dof=2.0, inertia=np.eye(6), base_stiffness=np.eye(6),
                   initial_position=np.ones(6)), "dof"),  # <= 3 - 1 per block
        (SMALL, dict(sharpness_dof=0.0), "sharpness_dof"),
        (SMALL, dict(initial_position=np.ones(3)), "initial_position"),
        (SMALL, dict(initial_position=np.zeros(2)), "initial_position"),
        (SMALL, dict(inertia=-np.eye(2)), "inertia"),
        (SMALL, dict(base_stiffness=np.eye(6)), "base_stiffness"),
        (ARM, dict(inertia=np.eye(6), base_stiffness=COUPLED, initial_position=np.ones(6)),
         "base_stiffness"),
        (SMALL, dict(sharpness=0.0), "sharpness"),
    ],
)
def test_init_informative_rejects_bad_values_naming_the_field(config, changes, field):
    with pytest.raises(ValueError, match=field):
        search.init_informative(config, **(INFORMATIVE | changes))


# -- initialisation --------------------------------------------------------------------------


def test_uninformative_init_matches_the_paper():
    state = search.init_uninformative(SMALL, stiffness=10.0, damping=np.diag([2.0, 3.0]),
                                      attractor_variance=0.5, sharpness=1.5)
    np.testing.assert_allclose(state.base_stiffness.mean, [10.0 * np.eye(2)])
    np.testing.assert_allclose(state.damping.mean, [[np.diag([2.0, 3.0])]])
    for name in ("base_stiffness", "base_damping", "stiffness", "damping"):
        factor = getattr(state, name)
        np.testing.assert_array_equal(factor.dof, np.full(factor.dof.shape, 3.0))  # D + 1
        assert float(factor.gamma) == pytest.approx(0.83, abs=5e-3)
    np.testing.assert_array_equal(state.sharpness.dof, [2.0])
    np.testing.assert_allclose(state.sharpness.mean, [[[1.5]]])
    assert float(state.sharpness.gamma) == pytest.approx(2.53, abs=5e-3)
    np.testing.assert_array_equal(state.attractor_mean, np.zeros(2))
    np.testing.assert_allclose(state.attractor_cov, 0.5 * np.eye(2))
    assert int(state.iteration) == 0

    arm = search.init_uninformative(ARM)
    assert arm.base_stiffness.mean.shape == (2, 3, 3)
    assert arm.stiffness.mean.shape == (2, 2, 3, 3)
    np.testing.assert_array_equal(arm.stiffness.dof, np.full((2, 2), 4.0))  # 3 + 1 per block
    assert float(arm.stiffness.gamma) == pytest.approx(0.41, abs=5e-3)
    assert arm.attractor_cov.shape == (12, 12)


def test_informative_init_matches_the_paper():
    state = search.init_informative(SMALL, **INFORMATIVE)
    stiffness = state.base_stiffness.mean[0]
    np.testing.assert_allclose(stiffness, np.diag([200.0, 100.0]))
    critical = 2 * np.sqrt(2.0 * np.diag([200.0, 100.0]))  # 2 sqrt(m s) per axis
    np.testing.assert_allclose(state.base_damping.mean[0], critical, rtol=1e-6)
    np.testing.assert_allclose(state.stiffness.mean[0, 0], stiffness / 4, rtol=1e-6)
    np.testing.assert_allclose(state.damping.mean[0, 0], state.base_damping.mean[0] / 2, rtol=1e-6)
    np.testing.assert_array_equal(state.base_stiffness.dof, [30.0])
    np.testing.assert_array_equal(state.sharpness.dof, [20.0])
    position = INFORMATIVE["initial_position"]
    assert position @ np.linalg.solve(state.attractor_cov, position) == pytest.approx(1.0)


def test_informative_init_of_the_arm_is_block_critical_and_handles_zero_coordinates():
    rng = np.random.default_rng(1)
    a = rng.normal(size=(6, 6))
    inertia = a @ a.T + np.eye(6)  # coupled translation and rotation
    stiffness = np.diag([200.0, 200.0, 200.0, 4.0, 4.0, 4.0])
    position = np.array([0.1, 0.0, 0.05, 0.0, 0.0, 0.0])
    state = search.init_informative(ARM, inertia=inertia, base_stiffness=stiffness,
                                    initial_position=position)
    damping = search.mean_params(state).base_damping
    assert not np.any(damping[:3, 3:]) and not np.any(damping[3:, :3])
    for block in (slice(0, 3), slice(3, 6)):
        np.testing.assert_allclose(
            damping[block, block], critical_damping(inertia[block, block], stiffness[block, block]), rtol=1e-5)
    covariance = np.asarray(state.attractor_cov, np.float64)
    for k in range(2):  # each attractor: one Mahalanobis unit from the goal
        block = covariance[6 * k:6 * k + 6, 6 * k:6 * k + 6]
        assert position @ np.linalg.solve(block, position) == pytest.approx(1.0, rel=1e-6)
    variances = np.diag(covariance)[:6]
    np.testing.assert_allclose(variances, [0.02, 0.005, 0.005, 0.005, 0.005, 0.005], rtol=1e-6)
    assert bool(jax.jit(is_stable)(search.mean_params(state)))


# -- ask: every sample passes is_stable ------------------------------------------------------


def random_spd(rng, dim: int, size: int) -> np.ndarray:
    """SPD matrices with condition numbers up to 1e6, random orientation and scale."""
    rotations, _ = np.linalg.qr(rng.normal(size=(size, dim, dim)))
    exponents = rng.uniform(0, 6, (size, 1)) * np.linspace(0, 1, dim)
    eigenvalues = 10.0 ** (rng.uniform(-2, 2, (size, 1)) - exponents)
    return (rotations * eigenvalues[:, None, :]) @ np.swapaxes(rotations, -1, -2)


def random_state(template: search.SearchState, seed: int, dof_kind: str) -> search.SearchState:
    """`template` with every factor at random means (condition up to 1e6) and dofs at
    d + 1, at 1e7, or log-uniform in between."""
    rng = np.random.default_rng(seed)

    def randomised(factor):
        size, shape = factor.mean.shape[-1], factor.dof.shape
        lowest = size + 1.0
        u = {"lowest": 0.0, "highest": 1.0, "mixed": rng.uniform(0, 1, shape)}[dof_kind]
        means = random_spd(rng, size, int(np.prod(shape))).reshape(factor.mean.shape)
        return factor._replace(
            mean=jnp.asarray(means, jnp.float32),
            dof=jnp.asarray(np.broadcast_to(lowest * (1e7 / lowest) ** u, shape), jnp.float32),
        )

    return template._replace(**{name: randomised(getattr(template, name))
                                for name in search.FACTORS})


@jax.jit
def count_unstable(population) -> jax.Array:
    return jnp.sum(~jax.vmap(is_stable)(population))


@settings(max_examples=20, deadline=None)
@given(
    config=st.sampled_from([SMALL, ARM]),
    seed=st.integers(0, 2**31 - 1),
    dof_kind=st.sampled_from(["lowest", "highest", "mixed"]),
)
def test_every_sample_from_ask_is_stable(config, seed, dof_kind):
    """Three random states per example, through the vmapped ask the searches use."""
    template = search.init_uninformative(config)
    states = stack([random_state(template, seed + i, dof_kind) for i in range(3)])
    population, _ = batched_ask(jax.random.split(jax.random.key(seed), 3), states, BATCH_PARAMS)
    population = jax.tree.map(lambda leaf: leaf.reshape(-1, *leaf.shape[2:]), population)
    violations = int(count_unstable(population))
    print(f"{config.dim}-D, dof {dof_kind}: {violations} of {3 * config.num_samples} unstable")
    assert violations == 0
    num, K, D = 3 * config.num_samples, config.num_components, config.dim
    assert population.base_stiffness.shape == (num, D, D)
    assert population.stiffness.shape == (num, K, D, D)
    assert population.attractors.shape == (num, K, D)
    assert population.sharpness.shape == (num, K)


def test_block_diagonal_samples_have_no_coupling_and_tell_keeps_the_blocks():
    state = search.init_informative(ARM, inertia=np.eye(6), base_stiffness=np.eye(6),
                                    initial_position=np.ones(6))
    keys = jax.random.split(jax.random.key(0), 3)
    population, _ = batched_ask(keys, stack([state] * 3), BATCH_PARAMS)
    population = jax.tree.map(lambda leaf: leaf[0], population)
    for matrices in (population.base_stiffness, population.damping):
        assert not np.any(matrices[..., :3, 3:]) and not np.any(matrices[..., 3:, :3])
    returns = -jnp.sum(population.base_stiffness**2, axis=(1, 2))
    new_state, metrics = tell(population, returns, state, PARAMS)
    assert new_state.stiffness.dof.shape == (2, 2)
    assert bool(jnp.all(jax.vmap(is_stable)(population)))
    assert np.all(np.asarray(new_state.base_stiffness.dof) > 30.0)


def test_no_components_work_end_to_end():
    config = search.SearchConfig(num_components=0, dim=1, stability="continuous")
    state = search.init_uninformative(config)
    population, _ = ask(jax.random.key(0), state, PARAMS)
    assert population.stiffness.shape == (15, 0, 1, 1) and population.sharpness.shape == (15, 0)
    new_state, metrics = tell(population, -population.base_stiffness[:, 0, 0], state, PARAMS)
    assert set(metrics["dof"]) == set(metrics["entropy"]) == {"base_stiffness", "base_damping"}
    assert float(metrics["attractor_std"]) == float(metrics["sharpness_std"]) == 0.0
    assert float(new_state.base_stiffness.dof[0]) > 2.0


# -- tell -------------------------------------------------------------------------------------


def test_tell_improves_the_return_and_grows_every_dof_monotonically(beta_run):
    history, _ = beta_run
    first_returns, last_returns = history[0][1], history[-1][1]
    assert np.all(np.mean(last_returns, -1) > np.mean(first_returns, -1) + 1.0)
    for name in search.FACTORS:
        dofs = np.array([np.asarray(getattr(states, name).dof) for _, _, states, _ in history])
        assert np.all(np.diff(dofs, axis=0) >= 0), name
        assert np.all(dofs[-1] > 5 * dofs[0]), name
    metrics = history[-1][3]
    assert not np.any(metrics["update_skipped"])
    assert np.all(metrics["return_elite"] >= metrics["return_mean"])
    # Best-so-far is the best return of any iteration, and its parameters achieved it.
    best = np.max([np.max(returns, axis=-1) for _, returns, _, _ in history], axis=0)
    np.testing.assert_array_equal(history[-1][2].best_return, best)
    np.testing.assert_allclose(synthetic_return(history[-1][2].best_params), best, rtol=1e-6)
    final = search.mean_params(history[-1][2])
    assert np.all(np.asarray(synthetic_return(final)) > float(synthetic_return(
        search.mean_params(small_state()))) + 1.0)


def test_higher_beta_grows_dof_faster(beta_run):
    history, _ = beta_run
    dof = np.asarray(history[-1][3]["dof"]["base_stiffness"])
    assert dof[0] < dof[1] < dof[2]
    # The sharpness' rate is scaled by gamma_S / gamma_l: every factor grows by the same ratio.
    states = history[-1][2]
    np.testing.assert_allclose(states.sharpness.dof[:, 0] / 2.0,
                               states.base_stiffness.dof[:, 0] / 3.0, rtol=1e-4)


def test_jitted_ask_and_tell_compile_once(beta_run):
    _, cache_sizes = beta_run
    assert cache_sizes[1:] == cache_sizes[:-1]  # no call after the first compiled anything


def test_metrics_describe_the_new_state(beta_run):
    history, _ = beta_run
    population, returns, states, metrics = history[0]
    np.testing.assert_allclose(metrics["return_mean"], np.mean(returns, -1), rtol=1e-5)
    elite = np.sort(np.asarray(returns), -1)[:, -3:]
    np.testing.assert_allclose(metrics["return_elite"], elite.mean(-1), rtol=1e-5)
    np.testing.assert_allclose(metrics["dof"]["stiffness"], states.stiffness.dof[:, 0, 0])
    entropy = [
        scipy.stats.wishart(df=dof, scale=mean / dof).entropy()
        for mean, dof in zip(np.asarray(states.base_stiffness.mean[:, 0], np.float64),
                             np.asarray(states.base_stiffness.dof[:, 0], np.float64), strict=True)
    ]
    np.testing.assert_allclose(metrics["entropy"]["base_stiffness"], entropy, rtol=1e-5)
    np.testing.assert_allclose(metrics["attractor_std"],
                               np.sqrt(np.diagonal(states.attractor_cov, 0, 1, 2)).mean(-1))
    gamma_std = states.sharpness.mean[:, 0, 0, 0] * np.sqrt(2 / states.sharpness.dof[:, 0])
    np.testing.assert_allclose(metrics["sharpness_std"], gamma_std, rtol=1e-6)
    np.testing.assert_array_equal(metrics["num_finite"], 15)


@pytest.fixture(scope="module")
def small_population(beta_run):
    """One search's first population, reused by the tests of non-finite returns."""
    history, _ = beta_run
    return jax.tree.map(lambda leaf: leaf[0], history[0][0])


def float32(values) -> jax.Array:
    """Returns as a strongly typed float32 array (a weakly typed one would be a new jit key)."""
    return jnp.asarray(np.asarray(values, np.float32))


def elite_mean(values, members):
    return np.mean(np.asarray(values)[list(members)], axis=0)


def test_non_finite_returns_never_reach_the_distribution(small_population):
    state = small_state()
    returns = -np.arange(15.0)  # member 0 best
    returns[[0, 1, 14]] = np.nan, np.inf, -np.inf
    new_state, metrics = tell(small_population, float32(returns), state, PARAMS)
    elites = (2, 3, 4)
    np.testing.assert_allclose(new_state.base_stiffness.mean[0],
                               elite_mean(small_population.base_stiffness, elites), rtol=1e-6)
    np.testing.assert_allclose(new_state.sharpness.mean[:, 0, 0],
                               elite_mean(small_population.sharpness, elites), rtol=1e-6)
    np.testing.assert_allclose(new_state.attractor_mean,
                               elite_mean(small_population.attractors, elites).ravel(), rtol=1e-6)
    assert float(metrics["return_mean"]) == pytest.approx(-np.mean(np.arange(2.0, 14.0)))
    assert float(metrics["return_elite"]) == pytest.approx(-3.0)
    assert int(metrics["num_finite"]) == 12 and not bool(metrics["update_skipped"])
    assert all(np.all(np.isfinite(leaf)) for leaf in jax.tree.leaves(new_state))


def test_fewer_finite_returns_than_elites_uses_only_the_finite_ones(small_population):
    state = small_state()
    returns = np.full(15, np.nan)
    returns[[5, 9]] = -2.0, -1.0
    new_state, metrics = tell(small_population, float32(returns), state, PARAMS)
    np.testing.assert_allclose(new_state.damping.mean[:, 0],
                               elite_mean(small_population.damping, (5, 9)), rtol=1e-6)
    deviation = np.asarray(small_population.attractors[5] - small_population.attractors[9]).ravel()
    expected_cov = np.outer(deviation, deviation) / 4 + 1e-6 * np.eye(2)  # MLE + floor
    np.testing.assert_allclose(new_state.attractor_cov, expected_cov, rtol=1e-5, atol=1e-9)
    assert float(metrics["return_elite"]) == pytest.approx(-1.5)


def test_all_non_finite_returns_leave_the_state_unchanged(small_population):
    state = small_state()
    returns = np.full(15, np.nan)
    returns[3] = np.inf
    new_state, metrics = tell(small_population, float32(returns), state, PARAMS)
    jax.tree.map(np.testing.assert_array_equal, new_state._replace(iteration=state.iteration), state)
    assert int(new_state.iteration) == 1
    assert bool(metrics["update_skipped"]) and int(metrics["num_finite"]) == 0
    assert np.isnan(metrics["return_mean"]) and np.isnan(metrics["return_elite"])


def test_zero_mean_return_leaves_dof_unchanged(small_population):
    state = small_state()
    new_state, metrics = tell(small_population, float32(np.zeros(15)), state, PARAMS)
    np.testing.assert_array_equal(new_state.base_stiffness.dof, state.base_stiffness.dof)
    assert all(np.all(np.isfinite(leaf)) for leaf in jax.tree.leaves(new_state))

"""The certified sampler (stability="hold"): every sampled set passes the hold certificate,
exactly a sample of the distribution restricted to the certified set; acceptance is reported;
the cap fails loudly; the mean safeguard keeps the deployed mean certified."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from imogic_jax import hold, policy, search

MASS, PERIOD = 2.04, 0.01
SPEC = hold.make_hold_spec(PERIOD, np.eye(2) / MASS, MASS * np.eye(2), physics_step=0.002)
HOLD = search.SearchConfig(num_components=1, dim=2)
PARAMS = search.make_params(hold=SPEC)

ask = jax.jit(search.ask)
tell = jax.jit(search.tell)
certify = jax.jit(jax.vmap(lambda p: hold.certificate(p, SPEC)))


def block_state(config=HOLD, stiffness=10.0, damping=9.0):
    return search.init_uninformative(config, stiffness=stiffness, damping=damping)


def test_every_sampled_set_passes_the_certificate_and_the_acceptance_is_reported():
    config = search.SearchConfig(num_components=1, dim=2, num_samples=2000)
    population, state = ask(jax.random.key(0), block_state(config), PARAMS)
    result = certify(population)
    assert bool(jnp.all(result.certified)) and not bool(state.exhausted)
    acceptance = 2000 / int(state.draws)
    # The continuous sampler's share of certified draws, measured on fresh draws: the same rate.
    continuous = search.SearchConfig(num_components=1, dim=2, num_samples=2000, stability="continuous")
    draws, _ = ask(jax.random.key(1), block_state(continuous), PARAMS)
    share = float(jnp.mean(certify(draws).certified))
    print(f"acceptance {acceptance:.3f}; certified share of the paper's samples {share:.3f}")
    assert 0.2 < acceptance < 0.95 and acceptance == pytest.approx(share, abs=0.04)


def test_without_rejections_the_population_is_the_paper_s():
    """A distribution whose every draw is certified: round 0 uses the key itself."""
    calm = block_state(stiffness=10.0, damping=9.0)._replace(
        attractor_cov=1e-6 * jnp.eye(2))  # attractors at the goal: H_0 = S0
    for name in search.FACTORS:
        factor = getattr(calm, name)
        calm = calm._replace(**{name: factor._replace(dof=jnp.full_like(factor.dof, 1e4))})
    continuous = calm._replace(config=search.SearchConfig(num_components=1, dim=2, stability="continuous"))
    held, state = ask(jax.random.key(5), calm, PARAMS)
    paper, _ = ask(jax.random.key(5), continuous, PARAMS)
    assert int(state.draws) == HOLD.num_samples
    jax.tree.map(np.testing.assert_array_equal, held, paper)


def test_the_samples_are_the_restricted_distribution():
    """Rejection keeps the draws' law on the certified set: the accepted base stiffnesses'
    mean equals the mean of the paper's draws that pass the certificate."""
    config = search.SearchConfig(num_components=1, dim=2, num_samples=4000)
    held, _ = ask(jax.random.key(2), block_state(config), PARAMS)
    continuous = search.SearchConfig(num_components=1, dim=2, num_samples=4000, stability="continuous")
    draws, _ = ask(jax.random.key(3), block_state(continuous), PARAMS)
    passed = np.asarray(certify(draws).certified)
    for name in ("base_stiffness", "base_damping"):
        mean_held = np.asarray(getattr(held, name)).mean(axis=0)
        mean_passed = np.asarray(getattr(draws, name))[passed].mean(axis=0)
        spread = np.asarray(getattr(draws, name))[passed].std(axis=0) / np.sqrt(passed.sum())
        assert np.all(np.abs(mean_held - mean_passed) < 5 * spread + 1e-6), name


@st.composite
def search_states(draw):
    """Random block search states: means of stiffness 1-3000 N/m, damping 1-150 N s/m in random
    orientations, dof 3-1000, attractors within 0.5 m."""
    def spd(low, high):
        angle = draw(st.floats(0, np.pi))
        rotation = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
        values = [draw(st.floats(low, high)) for _ in range(2)]
        return rotation @ np.diag(values) @ rotation.T

    state = search.init_uninformative(HOLD, stiffness=spd(1.0, 3000.0), damping=spd(1.0, 150.0))
    dof = draw(st.floats(3.0, 1000.0))
    for name in search.FACTORS:
        factor = getattr(state, name)
        state = state._replace(**{name: factor._replace(dof=jnp.full_like(factor.dof, dof))})
    mean = jnp.asarray(draw(st.lists(st.floats(-0.5, 0.5), min_size=2, max_size=2)), jnp.float32)
    return state._replace(attractor_mean=mean)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(state=search_states(), seed=st.integers(0, 2**31 - 1))
def test_no_uncertified_set_is_ever_drawn(state, seed):
    """Property over random search states: every member is certified, or the state says the
    cap was hit and the member is NaN (which every check refuses); never an uncertified set."""
    config = search.SearchConfig(num_components=1, dim=2, max_draw_rounds=50)
    population, after = ask(jax.random.key(seed), state._replace(config=config), PARAMS)
    result = certify(population)
    finite = np.all(np.isfinite(np.asarray(population.base_stiffness)), axis=(1, 2))
    assert np.all(np.asarray(result.certified) == finite)
    assert bool(after.exhausted) == (not finite.all())


def test_the_learned_task1_shape_is_never_drawn():
    """Around the hold-unstable learned Task 1 policy (damping's weak axis along the stiff axis),
    the certified sampler draws only sets that pass, so none like it."""
    stiffness = np.diag([3300.0, 1.0])
    damping = np.array([[0.1, 0.0], [0.0, 150.0]])
    config = search.SearchConfig(num_components=1, dim=2, num_samples=500)
    state = search.init_uninformative(config, stiffness=stiffness, damping=damping)
    population, after = ask(jax.random.key(4), state, PARAMS)
    result = certify(population)
    finite = np.isfinite(np.asarray(population.base_damping)).all(axis=(1, 2))
    print(f"drawn {int(after.draws)} candidates for 500 members; certified {int(np.sum(result.certified))}")
    assert np.all(np.asarray(result.certified)[finite])
    stiff_axis_damping = np.asarray(population.base_damping)[finite][:, 0, 0]
    assert np.all(stiff_axis_damping >= 0.5 * PERIOD * 3300.0 * 0.5)  # far above the learned 0.1


def test_the_cap_marks_the_state_exhausted():
    config = search.SearchConfig(num_components=1, dim=2, max_draw_rounds=3)
    hopeless = search.init_uninformative(config, stiffness=np.diag([5e4, 5e4]), damping=np.diag([1.0, 1.0]))
    population, state = ask(jax.random.key(0), hopeless, PARAMS)
    assert bool(state.exhausted)
    assert np.all(np.isnan(np.asarray(population.base_stiffness)))
    assert not bool(jnp.any(jax.vmap(policy.is_stable)(population)))


def test_hold_needs_a_spec():
    with pytest.raises(ValueError, match="needs SearchParams.hold"):
        search.ask(jax.random.key(0), block_state(), search.make_params())


def test_the_mean_safeguard_keeps_the_mean_certified():
    """Two certified elites whose mean is not: H_0 is bilinear in S_k and mu_k, so a stiff
    component near the goal and a soft one far away average to a stiff one far away, whose
    curvature jump at the goal (2 S_k mu_k mu_k^T S_k) the base damping cannot absorb."""
    config = search.SearchConfig(num_components=1, dim=2, num_samples=3, num_elites=2)
    state = search.init_uninformative(config, stiffness=10.0, damping=9.0)
    base = dict(base_stiffness=10.0 * np.eye(2), base_damping=9.0 * np.eye(2), damping=np.eye(2)[None],
                sharpness=np.ones(1))
    members = [policy.IMogicParams(stiffness=k * np.eye(2)[None], attractors=np.array([[x, 0.0]]), **base)
               for k, x in ((1000.0, 0.001), (0.1, 1.0), (1.0, 0.0))]
    population = jax.tree.map(lambda *leaves: jnp.asarray(np.stack(leaves), jnp.float32), *members)
    assert bool(jnp.all(certify(population).certified))
    returns = jnp.array([-1.0, -1.0, -5.0])  # the first two are the elites
    unguarded, _ = tell(population, returns, state._replace(config=search.SearchConfig(
        num_components=1, dim=2, num_samples=3, num_elites=2, stability="continuous")), PARAMS)
    assert not bool(hold.certificate(search.mean_params(unguarded), SPEC).certified)
    guarded, metrics = tell(population, returns, state, PARAMS)
    assert 0.0 < float(metrics["mean_step"]) < 1.0
    assert bool(hold.certificate(search.mean_params(guarded), SPEC).certified)
    # Only the means moved part of the way; the dofs follow eq. (7b) as without the safeguard.
    np.testing.assert_array_equal(guarded.stiffness.dof, unguarded.stiffness.dof)


@pytest.mark.parametrize(("max_draw_rounds", "stiffness", "exhausted"), [(7, 3000.0, True), (1000, 30.0, False)])
def test_drawing_several_rounds_at_once_gives_the_same_population_and_counts(max_draw_rounds, stiffness, exhausted):
    """rounds_per_step is speed only: the same members, draws and cap, also when the cap (7)
    falls inside a step of 4 rounds."""
    def sample(rounds_per_step):
        config = search.SearchConfig(num_components=1, dim=2, num_samples=40, max_draw_rounds=max_draw_rounds,
                                     rounds_per_step=rounds_per_step)
        # About a third of the draws certified (stiffness 30; members need several rounds), or
        # one in two thousand (3000: the cap is hit).
        state = block_state(config, stiffness=stiffness, damping=9.0)
        return ask(jax.random.key(2), state, PARAMS)

    (one, one_state), (four, four_state) = sample(1), sample(4)
    assert int(one_state.draws) > 2 * 40
    for a, b in zip(jax.tree.leaves(one), jax.tree.leaves(four), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert int(one_state.draws) == int(four_state.draws)
    assert bool(one_state.exhausted) == bool(four_state.exhausted) == exhausted


def test_the_population_is_the_first_certified_draws_in_draw_order():
    """The pooled rejection: round r's draws are the paper's sampler with fold_in(key, r) (round 0
    with the key itself); the members are the first N_s that pass, taken round by round and
    member by member, and `draws` counts the candidates up to the last member's."""
    config = search.SearchConfig(num_components=1, dim=2, num_samples=40)
    state = block_state(config, stiffness=30.0, damping=9.0)  # about a third certified
    population, after = ask(jax.random.key(4), state, PARAMS)
    assert not bool(after.exhausted) and int(after.draws) > 2 * 40
    continuous = state._replace(config=search.SearchConfig(num_components=1, dim=2, num_samples=40,
                                                           stability="continuous"))
    rounds = [ask(jax.random.key(4) if r == 0 else jax.random.fold_in(jax.random.key(4), r), continuous, PARAMS)[0]
              for r in range(int(after.draws) // 40 + 1)]
    pooled = jax.tree.map(lambda *leaves: np.concatenate([np.asarray(leaf) for leaf in leaves]), *rounds)
    passes = np.asarray(certify(pooled).certified)
    first = np.flatnonzero(passes)[:40]
    assert len(first) == 40 and int(after.draws) == first[-1] + 1
    for got, want in zip(jax.tree.leaves(population), jax.tree.leaves(pooled), strict=True):
        np.testing.assert_array_equal(np.asarray(got), want[first])

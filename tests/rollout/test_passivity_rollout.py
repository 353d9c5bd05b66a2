"""The passivity layer in MuJoCo rollouts: a learned, hold-unstable block Task 1 policy (stored
as a fixture) diverges in free motion without the layer and keeps V <= V_0 with it, on both
engines; in the slot the tank's bound holds and nothing diverges."""

import json
from pathlib import Path

import jax
import numpy as np
import pytest

from imogic_jax import hold, policy, search
from imogic_jax.initialization import hold_spec, initial_search_state
from imogic_jax.rollout import Layer, rollout
from imogic_jax.tasks import make_task

FIXTURE = Path(__file__).resolve().parents[1] / "fixtures" / "task1_hold_unstable_policy.json"
SECONDS = 10.0


@pytest.fixture(scope="module")
def unstable() -> policy.IMogicParams:
    stored = json.loads(FIXTURE.read_text())
    return policy.IMogicParams(**{name: np.asarray(value, np.float32) for name, value in stored["policy"].items()})


@pytest.fixture(scope="module")
def free_task():
    return make_task("block_task1", contacts=False)


def one(params):
    return jax.tree.map(lambda leaf: np.asarray(leaf)[None], params)


def test_the_fixture_is_hold_unstable_and_fails_the_certificate(unstable, free_task):
    spec = hold_spec(free_task)
    assert bool(policy.is_stable(unstable))  # eq. (6) holds: stable in continuous time
    assert not bool(hold.certificate(unstable, spec).certified)
    radius = hold.held_radius(unstable.base_stiffness, unstable.base_damping, free_task.goal_inertia(), 0.01,
                              substeps=5, plant_damping=free_task.plant_damping())
    assert radius > 1.01


def test_without_the_layer_it_diverges_in_free_motion(unstable, free_task):
    horizon = round(SECONDS / free_task.timing.control_dt)
    result = rollout(free_task, one(unstable), free_task.initial_qpos()[None], backend="native", horizon=horizon,
                     layer=Layer(gate=False))
    energy = np.asarray(result.lyapunov[0])
    grown = np.nanmax(energy) / energy[0]
    assert bool(result.diverged[0]) or grown > 1e6, grown


@pytest.mark.parametrize("backend,seconds", [("native", SECONDS), ("mjx", 3.0)])
def test_with_the_layer_v_never_rises_above_v0(unstable, free_task, backend, seconds):
    horizon = round(seconds / free_task.timing.control_dt)
    result = jax.device_get(rollout(free_task, one(unstable), free_task.initial_qpos()[None], backend=backend,
                                    horizon=horizon, layer=Layer(tank_capacity=0.0)))
    energy = result.lyapunov[0]
    assert not result.diverged[0]
    assert np.max(energy) <= energy[0] * (1.0 + 1e-6)  # float32 rounding of V, none more
    assert energy[-1] < 0.5 * energy[0]  # and it moves towards the goal
    assert result.gate_fraction[0] > 0.5  # by gating most of the steps


def test_in_the_slot_the_tank_bounds_the_controller_s_energy_and_nothing_diverges(unstable):
    task = make_task("block_task1")
    config = search.SearchConfig(num_components=1, dim=2, num_samples=15, num_elites=3)
    spec = hold_spec(task)
    state = initial_search_state(task, config, hold=spec)
    sampled, _ = search.ask(jax.random.PRNGKey(3), state, search.make_params(hold=spec))
    params = jax.tree.map(lambda a, b: np.concatenate([np.asarray(a), np.asarray(b)[None]]), sampled, unstable)
    capacity = 5e-4
    result = jax.device_get(rollout(task, params, task.initial_qpos()[None], backend="native",
                                    layer=Layer(tank_capacity=capacity)))
    assert not np.any(result.diverged)
    initial = result.lyapunov[:, 0]
    # sum_t delta_t <= Z_0 - min_t Z_t: what the controller put in came from the tank.
    bound = (capacity - np.minimum(result.tank_min, 0.0)) * initial
    assert np.all(result.energy_output <= bound + 1e-5 * initial)
    print(f"tank minimum / V_0: {np.min(result.tank_min):.2e}; gate fraction: max {np.max(result.gate_fraction):.3f}")


def test_the_gate_s_fallback_gives_the_same_step_behind_a_branch_or_without(unstable):
    # The native engine skips the fallback behind a branch when every wrench fits; the Warp engine
    # runs it at every step (a GPU would read the branch's predicate back to the host).
    from mujoco import mjx

    from imogic_jax.rollout.mjx_engine import readings_from_mjx
    from imogic_jax.rollout.step import batched_control_step, initial_tank

    task = make_task("block_task1")
    model = mjx.put_model(task.model)
    rng = np.random.default_rng(0)
    count = 8
    qpos = task.initial_qpos() + rng.uniform(-0.05, 0.05, (count, 2))
    qvel = rng.uniform(-2.0, 2.0, (count, 2))
    data = jax.vmap(lambda q, v: mjx.make_data(model).replace(qpos=q, qvel=v))(qpos, qvel)
    readings = jax.vmap(readings_from_mjx, in_axes=(None, 0, None, None))(model, data, task.site_id, task.body_id)
    params = jax.tree.map(lambda leaf: np.repeat(np.asarray(leaf)[None], count, axis=0), unstable)
    layer = Layer(tank_capacity=1e-3)
    wrench = np.zeros((count, task.dim), np.float32)
    tank = jax.vmap(lambda r: initial_tank(task, r))(readings)
    outputs = {}
    for skip in (True, False):
        step = jax.jit(lambda *args, skip=skip: batched_control_step(task, layer, *args, skip_unneeded_fallback=skip))
        _, first_wrench, first_tank, _ = step(params, readings, wrench, tank, True, False)
        outputs[skip] = jax.device_get(step(params, readings, first_wrench, first_tank, False, False))
    acted = outputs[True][3].gate_acted
    assert 0 < acted.sum() < count  # some wrenches fit the tank and some do not: the branch's case
    for behind_branch, without in zip(jax.tree.leaves(outputs[True]), jax.tree.leaves(outputs[False]), strict=True):
        np.testing.assert_array_equal(behind_branch, without)

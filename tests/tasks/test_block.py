"""The 2-D block insertion tasks: construction, contact fidelity, outcomes of scripted policies,
start-state validation and the Lyapunov function along a trajectory.

Simulation here is a plain loop of `mujoco.mj_step` over a few MjData in lockstep, with the task
and policy functions jitted and vmapped over them, as the rollout engines use them.
"""

import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from imogic_jax import policy
from imogic_jax.tasks import Observation, make_task
from imogic_jax.tasks.base import readings_from_mjdata
from imogic_jax.tasks.block import GOAL, BlockInsertion, BlockReward

MASS = 2.04  # kg: block 2 kg plus 0.04 armature per slide joint
# The largest force the policies apply, for the penetration test: a stiff 2000 N/m spring at
# Task 3's start distance |(0.50, -0.20)| = 0.54 m gives 1077 N.
LARGEST_FORCE = 1100.0  # N
MAX_PENETRATION = 0.2e-3  # m


@pytest.fixture(scope="module")
def tasks() -> dict[int, BlockInsertion]:
    return {variant: BlockInsertion(variant) for variant in (1, 2, 3)}


@pytest.fixture(scope="module")
def fine_tasks() -> dict[int, BlockInsertion]:
    """Tasks 1 and 2 with the physics step halved (10 substeps of 1 ms)."""
    return {variant: BlockInsertion(variant, num_substeps=10) for variant in (1, 2)}


def _critical_damping(stiffness: np.ndarray) -> np.ndarray:
    """2 sqrt(M S) for a diagonal stiffness and the block's isotropic inertia."""
    return 2.0 * np.sqrt(MASS * stiffness)


def spring_damper(stiffness_xy: tuple[float, float]) -> policy.IMogicParams:
    """A critically damped spring-damper to the goal, as i-MOGIC with one idle component
    (zero stiffness: alpha = 0, so it adds nothing) to share K = 1 with the other policies."""
    stiffness = np.diag(stiffness_xy)
    return policy.IMogicParams(
        base_stiffness=stiffness,
        base_damping=_critical_damping(stiffness),
        stiffness=np.zeros((1, 2, 2)),
        damping=np.zeros((1, 2, 2)),
        attractors=np.zeros((1, 2)),
        sharpness=np.ones(1),
    )


def around_lower_wall() -> policy.IMogicParams:
    """Task 2 by hand: one component, stiff along x and active at the start, throws the block
    left past the lower wall while the stiff-in-y base spring lifts it to the slot axis; once
    the component falls silent (alpha_1 = 0 inside the ellipse through the origin and
    2 mu_1), the soft-in-x base spring slides the aligned block in."""
    base = np.diag([60.0, 2000.0])
    component = np.diag([200.0, 30.0])
    attractor = np.array([-0.4, 0.0])
    start = np.array([0.0, -0.6])
    alpha_start = start @ component @ (start - 2.0 * attractor)
    return policy.IMogicParams(
        base_stiffness=base,
        base_damping=_critical_damping(base),
        stiffness=component[None],
        damping=0.5 * _critical_damping(component)[None],
        attractors=attractor[None],
        # w_1 = alpha exp(-l alpha^2 / 4) is largest at alpha = sqrt(2 / l): at the start.
        sharpness=np.array([2.0 / alpha_start**2]),
    )


def _stack(trees):
    return jax.tree.map(lambda *leaves: jnp.stack([jnp.asarray(x) for x in leaves]), *trees)


@functools.cache
def _control_step(task: BlockInsertion):
    """Jitted over a batch: readings -> (ctrl, observation, V) for i-MOGIC params and a
    per-simulation hold point (the policy's origin relative to the goal; 0 to insert)."""

    def step(params, hold, readings):
        observation = task.observe(readings)
        s = observation.s - hold
        ctrl = task.command(readings, observation, policy.wrench(params, s, observation.sd))
        return ctrl, observation, policy.lyapunov(params, s, observation.sd, observation.inertia)

    return jax.jit(jax.vmap(step))


def simulate(task, params_list, starts, holds=None):
    """Runs each (params, start, hold) for the task's horizon with a plain mj_step loop.

    Returns the final observations (batched), the Lyapunov values (horizon + 1, num) at the
    control steps and the deepest penetration (m) each simulation reached.
    """
    num = len(params_list)
    holds = jnp.zeros((num, 2)) if holds is None else jnp.asarray(holds)
    step = _control_step(task)
    params = _stack(params_list)
    datas = [mujoco.MjData(task.model) for _ in range(num)]
    for data, start in zip(datas, starts, strict=True):
        data.qpos[:] = start
    values, penetration = [], np.zeros(num)

    def control():
        readings = _stack(
            [readings_from_mjdata(task.model, d, task.site_id) for d in datas]
        )
        ctrl, observation, value = step(params, holds, readings)
        values.append(np.asarray(value))
        return np.asarray(ctrl), observation

    for _ in range(task.timing.horizon):
        ctrl, _ = control()
        for i, data in enumerate(datas):
            data.ctrl[:] = ctrl[i]
            for _ in range(task.timing.num_substeps):
                mujoco.mj_step(task.model, data)
                if data.ncon:
                    penetration[i] = max(penetration[i], -data.contact.dist[: data.ncon].min())
    _, observation = control()
    return observation, np.array(values), penetration


def outcomes(task, cases):
    """Final position errors (m) and success flags of (params, start) cases."""
    observation, _, _ = simulate(task, [p for p, _ in cases], [s for _, s in cases])
    errors = np.asarray(jax.vmap(task.position_error)(observation))
    return errors, np.asarray(jax.vmap(task.success)(observation))


# -- construction -----------------------------------------------------------------------------


@pytest.mark.parametrize("variant", [1, 2, 3])
def test_construction(tasks, variant):
    task = tasks[variant]
    assert task.name == f"block_task{variant}"
    assert make_task(task.name).name == task.name
    assert task.dim == 2 and task.model.nq == task.model.nv == task.model.nu == 2
    assert task.timing.control_dt == 0.01
    assert task.timing.num_substeps * task.model.opt.timestep == pytest.approx(0.01)
    assert task.timing.horizon == (100 if variant == 1 else 200)
    assert task.model.site(task.site_id).name == "block_centre"
    assert task.model.body(task.body_id).name == "block"
    half_height = 0.04975 if variant == 1 else 0.049
    np.testing.assert_allclose(task.model.geom("block").size[:2], [0.05, half_height])
    assert task.model.opt.gravity.tolist() == [0.0, 0.0, 0.0]
    assert not task.model.actuator_ctrllimited.any()
    mjx.put_model(task.model)


def test_observation(tasks):
    task = tasks[2]
    data = mujoco.MjData(task.model)
    data.qpos[:] = [0.25, -0.40]
    data.qvel[:] = [0.3, -0.2]
    readings = readings_from_mjdata(task.model, data, task.site_id)
    observation = jax.jit(task.observe)(jax.tree.map(jnp.asarray, readings))
    assert [x.shape for x in observation[:3]] == [(2,), (2,), (2, 2)] and observation.jacobian is None
    np.testing.assert_allclose(observation.s, [0.25 - GOAL[0], -0.40 - GOAL[1]], atol=1e-6)
    np.testing.assert_allclose(observation.sd, [0.3, -0.2], atol=1e-6)
    np.testing.assert_allclose(observation.inertia, MASS * np.eye(2), rtol=1e-6)
    assert task.position_error(observation).shape == ()
    terms = jax.jit(task.reward_terms)(observation, jnp.array([30.0, 40.0]), jnp.array(False))
    assert set(terms) == {"distance", "force"}
    assert all(term.shape == () for term in terms.values())
    np.testing.assert_allclose(terms["force"], -1e-6 * 2500.0, rtol=1e-5)
    np.testing.assert_allclose(jax.jit(task.command)(readings, observation, jnp.ones(2)), 1.0)


def test_reward_weights(tasks):
    task = tasks[1]
    at_goal = Observation(s=jnp.zeros(2), sd=jnp.zeros(2), inertia=jnp.eye(2))
    away = at_goal._replace(s=jnp.array([0.006, 0.008]))  # 10 mm off
    no_force = jnp.zeros(2)
    def reward(observation, is_final):
        return sum(task.reward_terms(observation, no_force, jnp.array(is_final)).values())

    assert reward(at_goal, False) == 0.0
    step = reward(away, False)
    np.testing.assert_allclose(step, -(1e-4 + 2.0 * np.log(1e-4 / 1e-5 + 1.0)), rtol=1e-5)
    np.testing.assert_allclose(reward(away, True), 20.0 * step, rtol=1e-6)
    # log1p keeps the digits near the goal: 0.1 mm off, against the float64 value.
    near = at_goal._replace(s=jnp.array([1e-4, 0.0], jnp.float32))
    expected = -(1e-8 + 2.0 * np.log1p(1e-8 / 1e-5))
    np.testing.assert_allclose(reward(near, False), expected, rtol=1e-6)
    with pytest.raises(ValueError, match="BlockReward.force_weight"):
        BlockReward(force_weight=-1.0)


@pytest.mark.parametrize("variant", [0, 4, "1"])
def test_bad_variant(variant):
    with pytest.raises(ValueError, match="variant must be 1, 2 or 3"):
        BlockInsertion(variant)


# -- contact fidelity -------------------------------------------------------------------------


def _press(task, start, force, seconds=0.3) -> float:
    """Resting penetration (m) of the block pushed by a constant force, from rest."""
    data = mujoco.MjData(task.model)
    data.qpos[:] = start
    data.ctrl[:] = force
    for _ in range(round(seconds / task.model.opt.timestep)):
        mujoco.mj_step(task.model, data)
    assert data.ncon > 0 and np.abs(data.qvel).max() < 1e-6, "not at rest in contact"
    return -data.contact.dist[: data.ncon].min()


@pytest.mark.parametrize("variant", [1, 2])
def test_resting_penetration(tasks, variant):
    task = tasks[variant]
    f = LARGEST_FORCE
    presses = {
        "upper wall, left face": ([0.29, 0.05], [f, 0.0]),
        "lower wall, underside": ([0.40, -0.40], [0.0, f]),
        "back wall, outer face": ([0.61, -0.30], [-f, 0.0]),
        "slot bottom": ([0.40, -0.10], [f, 0.0]),
        "slot side": ([0.40, -0.10], [0.0, f]),
    }
    for where, (start, force) in presses.items():
        assert 0.0 < _press(task, start, force) < MAX_PENETRATION, where


@pytest.mark.parametrize("variant", [1, 2])
def test_push_in_does_not_jam(tasks, variant):
    """An aligned block at the slot mouth, pushed straight in with 40 N, reaches the slot
    bottom; so does one already 1 cm in and pressed against either slot side with 10 N."""
    task = tasks[variant]
    for start_x, sideways in ((0.299, 0.0), (0.31, 10.0), (0.31, -10.0)):
        data = mujoco.MjData(task.model)
        data.qpos[:] = [start_x, GOAL[1]]
        data.ctrl[:] = [40.0, sideways]
        for _ in range(round(0.5 / task.model.opt.timestep)):
            mujoco.mj_step(task.model, data)
        assert abs(data.qpos[0] - GOAL[0]) < 1e-4, f"stuck at x = {data.qpos[0]} ({sideways} N)"


# -- scripted policies ------------------------------------------------------------------------

TASK1_START = (0.10, 0.20)
TASK2_START = (0.40, -0.70)


def _fixed_cases(variant):
    """(params, start, expected success) that succeed or fail with a wide margin."""
    if variant == 1:
        return [
            (spring_damper((100.0, 3000.0)), TASK1_START, True),  # y aligned long before x
            (spring_damper((100.0, 100.0)), TASK1_START, False),  # diagonal: stuck on a corner
            (spring_damper((1000.0, 100.0)), TASK1_START, False),  # x first: hits the wall face
        ]
    return [
        (around_lower_wall(), TASK2_START, True),
        (spring_damper((300.0, 300.0)), TASK2_START, False),  # straight up under the wall
    ]


@pytest.mark.parametrize("variant", [1, 2])
def test_scripted_policies(tasks, variant):
    task = tasks[variant]
    cases = _fixed_cases(variant)
    errors, success = outcomes(task, [(p, s) for p, s, _ in cases])
    assert success.tolist() == [expected for _, _, expected in cases], errors
    # The successes end well inside the tolerance, the failures far outside it.
    assert np.all(np.where(success, errors < 0.005, errors > 0.05)), errors


@pytest.mark.parametrize("variant", [1, 2])
def test_halved_timestep_keeps_outcomes(tasks, fine_tasks, variant):
    cases = [(p, s) for p, s, _ in _fixed_cases(variant)]
    errors, success = outcomes(tasks[variant], cases)
    fine_errors, fine_success = outcomes(fine_tasks[variant], cases)
    assert success.tolist() == fine_success.tolist(), (errors, fine_errors)
    np.testing.assert_allclose(errors[success], fine_errors[success], atol=1e-3)


def test_holding_away_fails(tasks):
    """A spring-damper that holds the block 0.3 m before the slot, on its axis."""
    task = tasks[1]
    hold = np.array([-0.3, 0.0])
    observation, _, _ = simulate(task, [spring_damper((300.0, 300.0))], [TASK1_START], [hold])
    assert not bool(jax.vmap(task.success)(observation)[0])
    np.testing.assert_allclose(jax.vmap(task.position_error)(observation)[0], 0.3, atol=0.01)


# -- start states -----------------------------------------------------------------------------


def test_initial_qpos(tasks):
    for variant, start in ((1, (0.10, 0.20)), (2, (0.40, -0.70)), (3, (0.90, -0.30))):
        np.testing.assert_allclose(tasks[variant].initial_qpos(), start)
        tasks[variant].validate_initial_qpos(tasks[variant].initial_qpos())
        tasks[variant].validate_initial_qpos(np.array(GOAL))  # inserted: touches, no overlap


@pytest.mark.parametrize("variant", [1, 2, 3])
def test_sample_initial_qpos(tasks, variant):
    task = tasks[variant]
    starts = task.sample_initial_qpos(np.random.default_rng(0), 64)
    assert starts.shape == (64, 2)
    task.validate_initial_qpos(starts)
    distance = np.linalg.norm(starts - task.initial_qpos(), axis=-1)
    assert distance.max() <= task.start_radius and distance.min() < task.start_radius
    assert len(np.unique(starts, axis=0)) == 64


def test_sample_rejects_walls():
    """Around a nominal start near the walls, a wide disc must be cut back to free space."""
    task = BlockInsertion(3, start_radius=0.5)
    starts = task.sample_initial_qpos(np.random.default_rng(1), 200)
    task.validate_initial_qpos(starts)


def test_bad_initial_qpos(tasks):
    task = tasks[2]
    with pytest.raises(ValueError, match=r"\(0\.4000, -0\.2500\).*inside the lower wall"):
        task.validate_initial_qpos(np.array([0.40, -0.25]))
    with pytest.raises(ValueError, match=r"inside the back wall.*0\.40000 < x < 0\.60000"):
        task.validate_initial_qpos(np.array([[0.10, 0.20], [0.56, 0.0]]))
    with pytest.raises(ValueError, match=r"\(2\.0000, 0\.0000\) m is outside") as info:
        task.validate_initial_qpos(np.array([2.0, 0.0]))
    assert "-0.20 <= x <= 1.20, -1.00 <= y <= 0.60" in str(info.value)
    with pytest.raises(ValueError, match="shape"):
        task.validate_initial_qpos(np.zeros(3))
    with pytest.raises(ValueError, match="not finite"):
        task.validate_initial_qpos(np.array([np.nan, 0.0]))


# -- stability --------------------------------------------------------------------------------


def test_lyapunov_decreases_in_free_motion(tasks):
    """V = 1/2 sd^T M sd + Phi(s) along the hand-made Task 2 policy, which never touches a
    wall, is non-increasing at every control step. In continuous time dV/dt = -sd^T Dbar sd
    minus the joint damping; holding the force for 10 ms could add energy, but does not here.
    The tolerance is float32 rounding of V."""
    task = tasks[2]
    params = around_lower_wall()
    assert policy.is_stable(jax.tree.map(jnp.asarray, params))
    _, values, penetration = simulate(task, [params], [TASK2_START])
    assert penetration[0] == 0.0, "the trajectory touched a wall"
    values = values[:, 0]
    assert values[-1] < 1e-6 * values[0]
    assert np.max(np.diff(values)) <= 1e-6 * values[0], np.max(np.diff(values))

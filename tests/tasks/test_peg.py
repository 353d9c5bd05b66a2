"""The peg-in-hole task: the model, MJX's acceptance of it, the task functions, scripted fixed
policies (what inserts and what does not), the Lyapunov function in free motion, contact
penetration, timestep convergence, and start states.

Rollouts are plain Python loops of mj_step: each control step reads `Readings` from MjData, runs
the jitted observe -> i-MOGIC wrench -> command, and holds the torques for `num_substeps`.
"""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from imogic_jax import policy
from imogic_jax.rollout.mjx_engine import readings_from_mjx
from imogic_jax.tasks import make_task
from imogic_jax.tasks.base import Observation, as_jax, readings_from_mjdata
from imogic_jax.tasks.peg import PegInHole, PegReward

TIMESTEPS = (0.002, 0.001)

# name: (translational stiffness (N/m), rotational stiffness (N m/rad), attractor in s).
# The anisotropic springs insert the peg (docs/tasks.md); the isotropic one lands
# the peg on the rim; "held_above" keeps it 10 cm above the table, away from the hole.
POLICIES = {
    "lateral_1000": ((1000.0, 1000.0, 50.0), 20.0, (0.0, 0.0, 0.0)),
    "lateral_2000": ((2000.0, 2000.0, 100.0), 20.0, (0.0, 0.0, 0.0)),
    "isotropic_1000": ((1000.0, 1000.0, 1000.0), 20.0, (0.0, 0.0, 0.0)),
    "held_above": ((1000.0, 1000.0, 300.0), 20.0, (0.1, 0.1, 0.1)),
}
INSERTING = ("lateral_1000", "lateral_2000")


def spring_damper(task, translation, rotation) -> policy.IMogicParams:
    """The task's scripted spring-damper (`PegInHole.axis_spring_damper`) as JAX arrays."""
    return jax.tree.map(jnp.asarray, task.axis_spring_damper(translation, rotation))


def make_controller(task):
    """The policy acting about `target`: u = wrench(params, s - target, sd)."""

    @jax.jit
    def control(readings, params, target):
        observation = task.observe(readings)
        wrench = policy.wrench(params, observation.s - target, observation.sd)
        return task.command(readings, observation, wrench), observation, wrench

    return control


def rollout(task, controller, params, target, qpos=None):
    """One episode; per control step the observation, the wrench, and the deepest contact
    penetration (m) and contact count over its physics steps; the final observation apart."""
    model = task.model
    data = mujoco.MjData(model)
    data.qpos[:] = task.initial_qpos() if qpos is None else qpos
    target = jnp.zeros(6).at[:3].set(jnp.asarray(target, jnp.float32))
    record = {"observation": [], "wrench": [], "penetration": [], "contacts": []}
    for _ in range(task.timing.horizon):
        readings = as_jax(readings_from_mjdata(model, data, task.site_id))
        ctrl, observation, wrench = controller(readings, params, target)
        data.ctrl[:] = ctrl
        penetration, contacts = 0.0, 0
        for _ in range(task.timing.num_substeps):
            mujoco.mj_step(model, data)
            if data.ncon:
                penetration = max(penetration, -data.contact.dist[: data.ncon].min())
                contacts = max(contacts, data.ncon)
        record["observation"].append(observation)
        record["wrench"].append(np.asarray(wrench))
        record["penetration"].append(penetration)
        record["contacts"].append(contacts)
    final = task.observe(as_jax(readings_from_mjdata(model, data, task.site_id)))
    record = {
        "observation": jax.tree.map(lambda *x: np.stack(x), *record["observation"]),
        "wrench": np.stack(record["wrench"]),
        "penetration": np.array(record["penetration"]),
        "contacts": np.array(record["contacts"]),
    }
    return record | {
        "final": final,
        "depth": float(task.insertion_depth(final)),
        "success": bool(task.success(final)),
    }


@pytest.fixture(scope="module")
def tasks():
    return {timestep: PegInHole(timestep=timestep) for timestep in TIMESTEPS}


@pytest.fixture(scope="module")
def task(tasks):
    return tasks[0.002]


@pytest.fixture(scope="module")
def controllers(tasks):
    return {timestep: make_controller(task) for timestep, task in tasks.items()}


@pytest.fixture(scope="module")
def outcomes(tasks, controllers):
    """Every scripted policy at both timesteps: {(name, timestep): rollout}."""
    results = {}
    for timestep, task in tasks.items():
        for name, (translation, rotation, target) in POLICIES.items():
            params = spring_damper(task, translation, rotation)
            results[name, timestep] = rollout(task, controllers[timestep], params, target)
    return results


# ---- model --------------------------------------------------------------------------------


def test_construction(task):
    model = task.model
    assert task.name == "peg_in_hole" and task.dim == 6
    assert (task.timing.control_dt, task.timing.num_substeps, task.timing.horizon) == (0.01, 5, 200)
    assert task.timing.duration == pytest.approx(2.0)
    assert (model.nq, model.nv, model.nu) == (7, 7, 7)
    assert model.site(task.site_id).name == "peg_tip"
    assert model.body(task.body_id).name == "peg"
    assert model.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    assert model.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC
    assert model.opt.gravity[2] == pytest.approx(-9.81)
    # Radians: the Panda's joint 4 range, not a few degrees.
    np.testing.assert_allclose(model.jnt_range[3], [-3.0718, -0.0698])
    np.testing.assert_allclose(model.actuator_gear[:, 0], 1.0)
    assert not model.actuator_ctrllimited.any()
    np.testing.assert_allclose(
        model.body_mass[1:8], [4.97, 0.65, 3.23, 3.59, 1.23, 1.67, 0.74], rtol=1e-6
    )
    # Only the explicit pairs collide: peg vs the four walls and the table.
    assert not (model.geom_contype | model.geom_conaffinity).any()
    pairs = {
        frozenset((model.geom(g1).name, model.geom(g2).name))
        for g1, g2 in zip(model.pair_geom1, model.pair_geom2, strict=True)
    }
    walls = ("wall_px", "wall_nx", "wall_py", "wall_ny", "table")
    assert pairs == {frozenset(("peg", other)) for other in walls}
    peg = model.geom("peg").id
    assert model.mesh_vertnum[model.geom_dataid[peg]] <= 32
    assert task.hole_half_width == pytest.approx(0.025)
    assert task.hole_depth == pytest.approx(0.030)
    np.testing.assert_allclose(task.goal.rotation, np.eye(3))


@pytest.mark.parametrize("timestep", [0.003, 0.0015, 0.0])
def test_timestep_must_divide_the_control_period_and_resolve_contacts(timestep):
    with pytest.raises(ValueError, match="timestep"):
        PegInHole(timestep=timestep)


def test_peg_is_a_24mm_prism_50mm_long_at_the_tip(task):
    model, data = task.model, mujoco.MjData(task.model)
    data.qpos[:] = task.initial_qpos()
    mujoco.mj_kinematics(model, data)
    peg = model.geom("peg").id
    mesh = model.geom_dataid[peg]
    start = model.mesh_vertadr[mesh]
    local = model.mesh_vert[start : start + model.mesh_vertnum[mesh]]
    world = local @ data.geom_xmat[peg].reshape(3, 3).T + data.geom_xpos[peg]
    # Relative to the tip site (axes = world at the start, z up along the peg).
    tip = (world - data.site_xpos[task.site_id]) @ data.site_xmat[task.site_id].reshape(3, 3)
    np.testing.assert_allclose(tip.min(0), [-0.024, -0.024, 0.0], atol=1e-6)
    np.testing.assert_allclose(tip.max(0), [0.024, 0.024, 0.050], atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(tip[:, :2], axis=1), 0.024, atol=1e-6)


def test_mjx_accepts_the_model_and_reads_the_same_observation(task):
    mjx_model = mjx.put_model(task.model)
    data = mujoco.MjData(task.model)
    data.qpos[:] = task.initial_qpos()
    data.qvel[:] = np.random.default_rng(0).normal(scale=0.3, size=7)
    expected = task.observe(
        as_jax(readings_from_mjdata(task.model, data, task.site_id))
    )
    observe = jax.jit(
        lambda d: task.observe(readings_from_mjx(mjx_model, d, task.site_id, task.body_id))
    )
    observed = observe(mjx.put_data(task.model, data))
    np.testing.assert_allclose(observed.s, expected.s, atol=1e-5)
    np.testing.assert_allclose(observed.sd, expected.sd, atol=1e-5)
    np.testing.assert_allclose(observed.inertia, expected.inertia, rtol=1e-4, atol=1e-4)


# ---- task functions -----------------------------------------------------------------------


def test_shapes_and_dtypes(task):
    data = mujoco.MjData(task.model)
    data.qpos[:] = task.initial_qpos()
    readings = as_jax(readings_from_mjdata(task.model, data, task.site_id))
    observation = task.observe(readings)
    assert observation.s.shape == observation.sd.shape == (6,)
    assert observation.inertia.shape == (6, 6)
    assert observation.s.dtype == jnp.float32
    assert task.command(readings, observation, jnp.zeros(6)).shape == (task.model.nu,)
    terms = task.reward_terms(observation, jnp.zeros(6), jnp.asarray(False))
    assert set(terms) == {"position", "rotation", "velocity", "force"}
    assert all(term.shape == () for term in terms.values())
    assert task.success(observation).shape == () and task.success(observation).dtype == bool
    assert task.position_error(observation).shape == ()


def test_initial_state_and_inertia(task):
    # The tip 10 cm to the side of and 5 cm above the rim (which is 30 mm above the goal).
    np.testing.assert_allclose(np.asarray(task.start_observation().s), [0.0, 0.10, 0.08, 0.0, 0.0, 0.0], atol=1e-5)
    inertia = task.start_observation().inertia
    assert inertia.shape == (6, 6)
    np.testing.assert_allclose(inertia, inertia.T)
    assert np.linalg.eigvalsh(inertia).min() > 0
    assert task.position_error(Observation(jnp.asarray(np.asarray(task.start_observation().s)), None, None)) == (
        pytest.approx(np.hypot(0.10, 0.08), rel=1e-5)
    )


def test_reward_terms_follow_the_authors_shape(task):
    default = task.reward_terms
    task = make_task("peg_in_hole", reward=PegReward(force_weight=0.0))
    with pytest.raises(ValueError, match="PegReward.velocity_weight"):
        PegReward(velocity_weight=float("nan"))
    with pytest.raises(ValueError, match="PegReward.log_offset"):
        PegReward(log_offset=0.0)
    observation = Observation(
        s=jnp.array([0.01, 0.0, 0.0, 0.1, 0.0, 0.0]), sd=jnp.full(6, 0.1), inertia=jnp.eye(6)
    )
    wrench = jnp.ones(6)
    terms = task.reward_terms(observation, wrench, jnp.asarray(False))
    # shape(d) = d^2 + 2 log(d^2 + 1e-5) - 2 log(1e-5)
    np.testing.assert_allclose(terms["position"], -(1e-4 + 2 * np.log(11.0)), rtol=1e-5)
    np.testing.assert_allclose(terms["rotation"], -(1e-2 + 2 * np.log(1001.0)), rtol=1e-5)
    np.testing.assert_allclose(terms["velocity"], -0.1 * 0.06, rtol=1e-5)
    assert terms["force"] == 0.0
    final = task.reward_terms(observation, wrench, jnp.asarray(True))
    np.testing.assert_allclose(final["position"], 20 * terms["position"], rtol=1e-6)
    np.testing.assert_allclose(final["rotation"], 20 * terms["rotation"], rtol=1e-6)
    assert final["velocity"] == terms["velocity"]
    np.testing.assert_allclose(default(observation, wrench, False)["force"], -0.01 * 6, rtol=1e-6)


def test_success_needs_depth_and_the_opening(task):
    def success(x, y, z):
        return bool(task.success(Observation(jnp.array([x, y, z, 0, 0, 0.0]), None, None)))

    assert success(0.0, 0.0, 0.0) and success(0.0005, -0.0005, 0.0099)
    assert not success(0.0, 0.0, 0.0101)  # 19.9 mm deep
    assert not success(0.0, 0.1, 0.0)  # on the table beside the walls, at the bottom's height


# ---- scripted policies ----------------------------------------------------------------------


@pytest.mark.parametrize("name", INSERTING)
def test_laterally_stiff_vertically_soft_springs_insert(outcomes, name):
    outcome = outcomes[name, 0.002]
    assert outcome["depth"] >= 0.020, outcome["depth"]
    assert outcome["success"]


def test_isotropic_spring_lands_on_the_rim(outcomes):
    outcome = outcomes["isotropic_1000", 0.002]
    assert not outcome["success"]
    assert outcome["depth"] < 0.005
    # Resting on the wall's top edge, a few mm off the axis.
    assert np.hypot(*np.asarray(outcome["final"].s[:2])) > 0.002
    assert outcome["contacts"][-1] > 0


def test_policy_held_above_the_table_fails(outcomes):
    outcome = outcomes["held_above", 0.002]
    assert not outcome["success"]
    assert outcome["contacts"].max() == 0
    np.testing.assert_allclose(outcome["final"].s[:3], [0.1, 0.1, 0.1], atol=2e-3)


@pytest.mark.parametrize("name", POLICIES)
def test_halving_the_timestep_keeps_the_outcome(outcomes, name):
    coarse, fine = outcomes[name, 0.002], outcomes[name, 0.001]
    assert coarse["success"] == fine["success"]
    assert abs(coarse["depth"] - fine["depth"]) < 0.002


def test_resting_penetration_is_below_0p2_mm(task, controllers, outcomes):
    """Peg pressed on the table beside the hole with 200 N (the largest force any scripted
    policy applies: lateral_2000's 2000 N/m at the 10 cm start offset), and the isotropic
    spring's peg resting on the rim; the deepest penetration over the last 0.5 s."""
    largest = max(np.abs(outcome["wrench"][:, :3]).max() for outcome in outcomes.values())
    assert largest <= 200.0 + 1e-3
    press = rollout(
        task,
        controllers[0.002],
        spring_damper(task, (2000.0, 2000.0, 4000.0), 20.0),
        (0.0, 0.1, -0.05),
    )
    np.testing.assert_allclose(press["wrench"][-1, 2], -200.0, rtol=1e-2)
    assert press["contacts"][-1] > 0
    for outcome in (press, outcomes["isotropic_1000", 0.002]):
        assert outcome["penetration"][-50:].max() < 2e-4


def test_lyapunov_function_does_not_increase_in_free_motion(task, controllers):
    """A fixed i-MOGIC policy with K = 2 and its attractor 15 cm above the goal (shifted: the
    policy's state is s - target, a stable policy of its own) never touches anything; its
    V = 1/2 sd^T Lambda sd + Phi(s - target) must fall at every control step, to float32
    rounding (1e-6 V(0))."""
    rng = np.random.default_rng(0)

    def spd_blocks(translation, rotation):
        blocks = []
        for scale in (translation, rotation):
            a = rng.normal(size=(3, 3))
            blocks.append(scale * (a @ a.T / 3 + 0.2 * np.eye(3)))
        return np.block([[blocks[0], np.zeros((3, 3))], [np.zeros((3, 3)), blocks[1]]])

    base = spring_damper(task, (1000.0, 1000.0, 300.0), 20.0)
    params = base._replace(
        stiffness=jnp.asarray(np.stack([spd_blocks(200, 4), spd_blocks(200, 4)]), jnp.float32),
        damping=jnp.asarray(np.stack([spd_blocks(20, 0.3), spd_blocks(20, 0.3)]), jnp.float32),
        attractors=jnp.asarray([[0, 0.05, 0.05, 0, 0, 0], [0.03, 0.08, 0.02, 0.05, 0, 0]]),
        sharpness=jnp.asarray([1e-2, 1e-3]),
    )
    target = np.array([0.0, 0.0, 0.15])
    outcome = rollout(task, controllers[0.002], params, target)
    assert outcome["contacts"].max() == 0
    observation = outcome["observation"]
    shift = np.concatenate([target, np.zeros(3)])
    assert np.asarray(policy.weights(params, observation.s[0] - shift)).max() > 0.1
    values = np.asarray(
        jax.vmap(policy.lyapunov, in_axes=(None, 0, 0, 0))(
            params, observation.s - shift, observation.sd, observation.inertia
        )
    )
    assert np.diff(values).max() <= 1e-6 * values[0]
    assert values[-1] < 1e-4 * values[0]


# ---- start states -------------------------------------------------------------------------


def test_bad_initial_states_raise(task):
    good = task.initial_qpos()
    task.validate_initial_qpos(good)

    def changed(joint, value):
        qpos = good.copy()
        qpos[joint] = value
        return qpos

    rim_of_wall = task.goal.position + np.array([0.0, 0.035, task.hole_depth - 0.005])
    cases = [
        (good[:6], "shape"),
        (changed(2, np.nan), "finite"),
        (changed(3, 0.0), "joint4"),
        (changed(1, good[1] + 0.25), "penetrates table"),
        (task.solve_ik(rim_of_wall), "penetrates wall_py"),
        (changed(0, good[0] + 1.0), "workspace"),
        (changed(6, good[6] + 1.0), "Euler"),
        (np.stack([good, good, changed(3, 0.0)]), "#2"),
    ]
    for qpos, message in cases:
        with pytest.raises(ValueError, match=message):
            task.validate_initial_qpos(qpos)


def test_start_validation_checks_each_distinct_start_once_and_names_its_row(task, monkeypatch):
    # The trainer rolls out copies of one start: validating them costs one kinematics and
    # collision pass, not one per rollout (it once took 7.5 s of a 10 s rollout of 32768 on a GPU).
    good = task.initial_qpos()
    other = task.sample_initial_qpos(np.random.default_rng(3), 1)[0]
    forwards = []
    original = mujoco.mj_fwdPosition
    monkeypatch.setattr(mujoco, "mj_fwdPosition", lambda m, d: (forwards.append(1), original(m, d)))
    task.validate_initial_qpos(np.stack([good] * 500 + [other] * 500 + [good]))
    assert len(forwards) == 2
    penetrating = good.copy()
    penetrating[1] += 0.25  # into the table
    tilted = good.copy()
    tilted[6] += 1.0
    with pytest.raises(ValueError, match="#3: the peg penetrates table"):
        task.validate_initial_qpos(np.stack([good, tilted, good, penetrating, penetrating]))
    with pytest.raises(ValueError, match="#1: the peg's XYZ Euler angles"):
        task.validate_initial_qpos(np.stack([good, tilted, good, tilted]).reshape(2, 2, -1))


def test_sampled_initial_states_are_valid_and_deterministic(task):
    qpos = task.sample_initial_qpos(np.random.default_rng(7), 8)
    assert qpos.shape == (8, 7)
    task.validate_initial_qpos(qpos)
    np.testing.assert_array_equal(qpos, task.sample_initial_qpos(np.random.default_rng(7), 8))
    data = mujoco.MjData(task.model)
    offsets = []
    for q in qpos:
        data.qpos[:] = q
        observation = task.observe(
            as_jax(readings_from_mjdata(task.model, data, task.site_id))
        )
        offsets.append(np.asarray(observation.s) - np.asarray(task.start_observation().s))
    offsets = np.array(offsets)
    assert np.all(np.abs(offsets[:, :3]) <= np.asarray(task.start_half_size) + 1e-5)
    assert np.abs(offsets[:, :3]).max() > 0.005
    np.testing.assert_allclose(offsets[:, 3:], 0.0, atol=1e-5)

"""Operational-space kinematics on the peg task's arm: Euler angles and their rate map, the
analytic Jacobian against finite differences of s, the task-space inertia, and the torque map
(gravity hold, dynamically consistent null-space damping).

All JAX computations run in float32, as the rollout engines do; tolerances are set for it.
"""

import copy

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from imogic_jax.tasks import operational_space as osc
from imogic_jax.tasks.base import as_jax, readings_from_mjdata
from imogic_jax.tasks.peg import PegInHole


@pytest.fixture(scope="module")
def task():
    return PegInHole()


def readings_at(task, qpos, qvel=None):
    data = mujoco.MjData(task.model)
    data.qpos[:] = qpos
    if qvel is not None:
        data.qvel[:] = qvel
    return as_jax(readings_from_mjdata(task.model, data, task.site_id))


def random_goal(rng) -> osc.GoalFrame:
    """A goal frame near the hole, turned so that its R_g^T terms are exercised."""
    rotation = Rotation.from_rotvec(rng.normal(scale=0.3, size=3)).as_matrix()
    return osc.GoalFrame(
        position=jnp.asarray([0.5, 0.05, 0.2] + rng.normal(scale=0.02, size=3), jnp.float32),
        rotation=jnp.asarray(rotation, jnp.float32),
    )


def test_euler_xyz_matches_scipy_and_round_trips():
    rng = np.random.default_rng(0)
    angles = rng.uniform(-1.5, 1.5, size=(64, 3))
    rotations = jax.vmap(osc.rotation_from_euler_xyz)(jnp.asarray(angles, jnp.float32))
    # scipy's upper-case "XYZ" is intrinsic: R = Rx Ry Rz.
    np.testing.assert_allclose(
        rotations, Rotation.from_euler("XYZ", angles).as_matrix(), atol=1e-6
    )
    np.testing.assert_allclose(jax.vmap(osc.euler_xyz)(rotations), angles, atol=2e-5)
    # Any rotation maps to angles with |phi_2| <= pi/2 that rebuild it.
    matrices = jnp.asarray(Rotation.random(64, random_state=1).as_matrix(), jnp.float32)
    recovered = jax.vmap(osc.euler_xyz)(matrices)
    assert np.all(np.abs(recovered[:, 1]) <= np.pi / 2 + 1e-6)
    np.testing.assert_allclose(
        jax.vmap(osc.rotation_from_euler_xyz)(recovered), matrices, atol=2e-5
    )


def test_euler_rate_map_gives_angular_velocity():
    rng = np.random.default_rng(1)
    for _ in range(8):
        angles = rng.uniform(-1.2, 1.2, size=3)
        rates = rng.normal(size=3)
        # omega^ = Rdot R^T, from a central difference in float64 of scipy's rotation.
        h = 1e-6
        rot = Rotation.from_euler("XYZ", angles).as_matrix()
        rot_dot = (
            Rotation.from_euler("XYZ", angles + h * rates).as_matrix()
            - Rotation.from_euler("XYZ", angles - h * rates).as_matrix()
        ) / (2 * h)
        skew = rot_dot @ rot.T
        omega = np.array([skew[2, 1], skew[0, 2], skew[1, 0]])
        rate_map = osc.euler_rate_map(jnp.asarray(angles, jnp.float32))
        np.testing.assert_allclose(rate_map @ rates, omega, atol=1e-5)
        np.testing.assert_allclose(
            osc.inverse_euler_rate_map(jnp.asarray(angles, jnp.float32)) @ rate_map,
            np.eye(3),
            atol=1e-5,
        )


def test_analytic_jacobian_matches_finite_difference_of_s(task):
    rng = np.random.default_rng(2)
    task_space = jax.jit(osc.task_space)
    for _ in range(4):
        goal = random_goal(rng)
        qpos = task.initial_qpos() + rng.normal(scale=0.2, size=7)
        qvel = rng.normal(size=7)
        h = 1e-3
        state = task_space(readings_at(task, qpos, qvel), goal)
        ahead = task_space(readings_at(task, qpos + h * qvel), goal).s
        behind = task_space(readings_at(task, qpos - h * qvel), goal).s
        # Float32 s (~0.3) differenced over 2h = 2e-3: about 1e-5 of rounding.
        np.testing.assert_allclose(state.sd, (ahead - behind) / (2 * h), atol=2e-4, rtol=1e-3)
        assert np.all(np.abs(state.s[3:]) < np.pi / 2)


def test_task_inertia_is_spd_and_inverts_the_mobility(task):
    rng = np.random.default_rng(3)
    for _ in range(4):
        qpos = task.initial_qpos() + rng.normal(scale=0.2, size=7)
        readings = readings_at(task, qpos)
        state = osc.task_space(readings, random_goal(rng))
        jac = np.asarray(state.jacobian, np.float64)
        mass = np.asarray(readings.mass_matrix, np.float64)
        expected = np.linalg.inv(jac @ np.linalg.solve(mass, jac.T))
        inertia = np.asarray(state.inertia, np.float64)
        np.testing.assert_allclose(inertia, inertia.T, atol=0)
        assert np.linalg.eigvalsh(inertia).min() > 0
        np.testing.assert_allclose(inertia, expected, rtol=1e-3, atol=1e-3 * np.abs(expected).max())


def test_null_space_damping_is_dynamically_consistent_and_dissipative(task):
    rng = np.random.default_rng(4)
    readings = readings_at(task, task.initial_qpos(), rng.normal(size=7))
    observation = task.observe(readings)
    jacobian = osc.analytic_jacobian(readings, task.goal, observation.s[3:])
    torque = osc.null_space_damping(readings, jacobian, observation.inertia, gain=10.0)
    mass = np.asarray(readings.mass_matrix, np.float64)
    # No task-space acceleration: J M^-1 tau_N = 0 (relative to the unprojected -k M qd).
    unprojected = np.linalg.norm(jacobian @ (10.0 * np.asarray(readings.qvel)))
    assert np.linalg.norm(jacobian @ np.linalg.solve(mass, torque)) < 1e-4 * unprojected
    assert float(np.asarray(readings.qvel) @ torque) < 0.0


def test_zero_wrench_holds_the_arm_against_gravity(task):
    """With the plant's gravity compensation (gravcomp), a zero wrench (tau = null-space damping,
    zero at rest) holds the start pose for 0.5 s; the same arm without it falls by 0.1 rad or more."""

    def drift(model):
        data = mujoco.MjData(model)
        data.qpos[:] = task.initial_qpos()
        command = jax.jit(lambda r: task.command(r, task.observe(r), jnp.zeros(6)))
        for _ in range(50):
            data.ctrl[:] = command(as_jax(readings_from_mjdata(model, data, task.site_id)))
            for _ in range(task.timing.num_substeps):
                mujoco.mj_step(model, data)
        return np.abs(data.qpos - task.initial_qpos()).max(), np.abs(data.qvel).max()

    held, speed = drift(task.model)
    assert held < 1e-5 and speed < 1e-4
    uncompensated = copy.deepcopy(task.model)
    uncompensated.body_gravcomp[:] = 0.0
    assert drift(uncompensated)[0] > 0.1

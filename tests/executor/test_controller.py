"""The executor's control law in NumPy against the rollout engines' JAX control step, its limits
and gravity option, and the passivity layer's bound in a closed NumPy loop on MuJoCo."""

import json
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import imogic_jax as ij
from imogic_jax import policy
from imogic_jax.executor.controller import Controller
from imogic_jax.executor.safety import Limits
from imogic_jax.rollout.step import Layer, control_step, initial_tank
from imogic_jax.tasks import make_task
from imogic_jax.tasks.base import as_jax, readings_from_mjdata

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures"
CHECKPOINTS = FIXTURES / "checkpoints"


@pytest.fixture(scope="module", params=["block_task1", "peg_in_hole"])
def deployed(request):
    task = make_task(request.param)
    params, _ = ij.load_policy(CHECKPOINTS / request.param, dtype=np.float64)
    return task, params


def limits_for(task, **changes) -> Limits:
    return Limits(**changes).for_task(task.safety_limits)


def states(task, count: int, seed: int = 0) -> list[tuple[np.ndarray, np.ndarray]]:
    """Random states near the start: the start's joints, perturbed, with random velocities."""
    rng = np.random.default_rng(seed)
    start = task.initial_qpos()
    return [(start + rng.normal(scale=0.02, size=start.shape), rng.normal(scale=0.1, size=task.model.nv))
            for _ in range(count)]


def test_the_numpy_maps_equal_the_jax_maps_of_training(deployed):
    task, _ = deployed
    data = mujoco.MjData(task.model)
    for qpos, qvel in states(task, 4):
        data.qpos[:], data.qvel[:] = qpos, qvel
        readings = readings_from_mjdata(task.model, data, task.site_id)
        host, traced = task.observe(readings), task.observe(as_jax(readings))
        assert isinstance(host.s, np.ndarray) and host.s.dtype == np.float64
        for name in ("s", "sd", "inertia"):
            np.testing.assert_allclose(getattr(host, name), np.asarray(getattr(traced, name)), rtol=2e-4, atol=1e-5)
        wrench = np.linspace(-5.0, 5.0, task.dim)
        np.testing.assert_allclose(task.command(readings, host, wrench),
                                   np.asarray(task.command(as_jax(readings), traced, jnp.asarray(wrench))),
                                   rtol=2e-4, atol=1e-4)
        host_model, traced_model = task.hold_model(readings, host), task.hold_model(as_jax(readings), traced)
        for host_leaf, traced_leaf in zip(host_model, traced_model, strict=True):  # float32 against float64
            np.testing.assert_allclose(host_leaf, np.asarray(traced_leaf), rtol=2e-3,
                                       atol=1e-5 * float(np.max(np.abs(host_leaf))) + 1e-12)


def test_two_ticks_of_the_controller_equal_two_control_steps_of_training(deployed):
    task, params = deployed
    controller = Controller(task, params, period=task.timing.control_dt, limits=limits_for(task))
    data = mujoco.MjData(task.model)
    traced_params = jax.tree.map(lambda leaf: jnp.asarray(leaf, jnp.float32), params)
    tank = None
    previous = jnp.zeros(task.dim)
    for index, (qpos, qvel) in enumerate(states(task, 2, seed=1)):
        tick = controller.tick(qpos, qvel)
        data.qpos[:], data.qvel[:] = qpos, qvel
        readings = as_jax(readings_from_mjdata(task.model, data, task.site_id))
        if tank is None:
            tank = initial_tank(task, readings)
        ctrl, previous, tank, record = control_step(task, Layer(), traced_params, readings, previous, tank,
                                                    jnp.asarray(index == 0), jnp.asarray(False))
        scale = max(1.0, float(np.max(np.abs(tick.torque))))
        np.testing.assert_allclose(tick.torque, np.asarray(ctrl), atol=2e-4 * scale)
        np.testing.assert_allclose(tick.lyapunov, float(record.lyapunov), rtol=2e-4)
        assert tick.gate_acted == bool(record.gate_acted)
        np.testing.assert_allclose(tick.tank_level, float(tank.level), rtol=2e-3, atol=1e-6 * abs(tick.lyapunov))


def test_wrench_and_torque_limits_clip_and_say_so(deployed):
    task, params = deployed
    qpos, qvel = states(task, 1, seed=2)[0]
    free = Controller(task, params, period=0.01, limits=limits_for(task), gate=False).tick(qpos, qvel)
    size = float(np.linalg.norm(free.wrench))
    scaled = Controller(task, params, period=0.01, limits=limits_for(task, wrench=0.5 * size),
                        gate=False).tick(qpos, qvel)
    assert scaled.wrench_clipped and not free.wrench_clipped
    np.testing.assert_allclose(scaled.wrench, 0.5 * free.wrench, rtol=1e-12)
    bound = 0.5 * float(np.max(np.abs(free.torque)))
    clipped = Controller(task, params, period=0.01, limits=limits_for(task, torque=bound),
                         gate=False).tick(qpos, qvel)
    assert clipped.torque_clipped and np.max(np.abs(clipped.torque)) == pytest.approx(bound)


def test_gravity_by_the_executor_adds_the_model_s_gravity_torque():
    task = make_task("peg_in_hole")
    params, _ = ij.load_policy(CHECKPOINTS / "peg_in_hole", dtype=np.float64)
    qpos, qvel = task.initial_qpos(), np.zeros(task.model.nv)
    by_robot = Controller(task, params, period=0.01, limits=limits_for(task)).tick(qpos, qvel)
    by_executor = Controller(task, params, period=0.01, limits=limits_for(task), gravity="executor").tick(qpos, qvel)
    data = mujoco.MjData(task.model)
    data.qpos[:] = qpos
    mujoco.mj_forward(task.model, data)
    np.testing.assert_allclose(by_executor.command - by_robot.command, data.qfrc_gravcomp, atol=1e-9)
    assert np.linalg.norm(data.qfrc_gravcomp) > 1.0  # the arm's weight is not nothing
    np.testing.assert_array_equal(by_executor.torque, by_robot.torque)  # the tank books the controller only
    with pytest.raises(ValueError, match="gravity"):
        Controller(task, params, period=0.01, limits=limits_for(task), gravity="both")


def _closed_loop(task, params, *, gate: bool, seconds: float, capacity: float) -> np.ndarray:
    """V at every tick of the NumPy controller holding its torques over MuJoCo's substeps."""
    controller = Controller(task, params, period=task.timing.control_dt, limits=limits_for(task, torque=1e9,
                                                                                            wrench=1e9),
                            gate=gate, tank_capacity=capacity)
    data = mujoco.MjData(task.model)
    data.qpos[:] = task.initial_qpos()
    energies = []
    for _ in range(round(seconds / task.timing.control_dt)):
        tick = controller.tick(data.qpos.copy(), data.qvel.copy())
        energies.append(tick.lyapunov)
        if not np.isfinite(tick.lyapunov) or abs(tick.lyapunov) > 1e12:
            break
        data.ctrl[:] = tick.command
        for _ in range(task.timing.num_substeps):
            mujoco.mj_step(task.model, data)
    return np.array(energies)


def test_the_numpy_layer_keeps_v_below_v0_for_a_hold_unstable_policy_in_free_motion():
    stored = json.loads((FIXTURES / "task1_hold_unstable_policy.json").read_text())
    unstable = policy.IMogicParams(**{name: np.asarray(value, np.float64) for name, value in stored["policy"].items()})
    task = make_task("block_task1", contacts=False)
    without = _closed_loop(task, unstable, gate=False, seconds=10.0, capacity=0.0)
    assert np.max(without) > 1e6 * without[0]  # diverges without the layer
    gated = _closed_loop(task, unstable, gate=True, seconds=10.0, capacity=0.0)
    assert np.max(gated) <= gated[0] * (1.0 + 1e-9)  # float64: V never above V_0 + Z_0
    assert gated[-1] < 0.5 * gated[0]


def test_resume_after_a_hold_books_nothing_for_the_gap_and_restart_refills_the_tank(deployed):
    task, params = deployed
    controller = Controller(task, params, period=0.01, limits=limits_for(task))
    (q0, v0), (q1, v1) = states(task, 2, seed=3)
    first = controller.tick(q0, v0)
    assert first.delta == 0.0 and first.tank_level == pytest.approx(controller.tank_capacity * first.lyapunov)
    controller.resume()
    after_gap = controller.tick(q1, v1)
    assert after_gap.delta == 0.0 and after_gap.tank_level == pytest.approx(first.tank_level)
    booked = controller.tick(q0, v0)
    expected = float(after_gap.torque @ (q0 - q1) + policy.potential_difference(params, after_gap.s, booked.s
                                                                                 - after_gap.s))
    assert booked.delta == pytest.approx(expected, rel=1e-9, abs=1e-12)
    controller.restart()
    assert controller.tick(q1, v1).delta == 0.0

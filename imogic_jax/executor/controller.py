"""The executor's control law at one tick, in float64 NumPy: the maps training runs under jit.

From measured joint positions and velocities to joint torques, through the task's own maps
(`Task.observe`, `Task.hold_model`, `Task.command` on MuJoCo's forward kinematics, analytic
Jacobian and mass matrix of the task's MJCF), the policy (`imogic_jax.policy`) and the passivity
layer (`imogic_jax.passivity`): the sequence of `imogic_jax.rollout.step.control_step`, for one
robot, with no JAX dispatch.

The policy's goal may be moved from the task's goal frame (`goal`, in the task's coordinates s):
the policy then sees s - goal. The executor's return moves between rollouts are such policies
(a spring-damper towards a waypoint), and a moved goal is how a rehearsal checks the workspace
stop.

Gravity: with `gravity="robot"` the robot compensates it (a torque-controlled arm's own 1 kHz
loop, and the simulated robot's MJCF `gravcomp`); with `gravity="executor"` the command adds the
model's gravity torque at the measured configuration (MuJoCo's `qfrc_gravcomp`, i.e. for the
bodies the task's MJCF marks with `gravcomp`), held with the rest, after the controller's torque
was clipped to `limits.torque` (the limit bounds the controller, not the robot's own load). Either
way the tank books only the controller's torque: gravity compensation is part of the plant
(docs/executor.md).
"""

from typing import NamedTuple

import mujoco
import numpy as np

from imogic_jax import passivity, policy
from imogic_jax.executor.safety import Limits
from imogic_jax.policy import IMogicParams
from imogic_jax.tasks.base import Observation, Task, readings_from_mjdata

GRAVITY_MODES = ("robot", "executor")


class Tick(NamedTuple):
    """What the controller computed at one tick (float64 NumPy)."""

    qpos: np.ndarray  # (nq,)    measured
    s: np.ndarray  # (D,)        the state in the task's goal frame
    sd: np.ndarray  # (D,)
    lyapunov: float  # V = 1/2 sd^T Lambda sd + Phi(s - goal)
    policy_wrench: np.ndarray  # (D,) u_p
    wrench: np.ndarray  # (D,)   the wrench applied: gated, then scaled to limits.wrench
    torque: np.ndarray  # (nv,)  the controller's joint torques, clipped to limits.torque
    command: np.ndarray  # (nv,) the torques sent: `torque`, plus gravity with gravity="executor"
    tank_level: float  # Z after booking the last period's delta
    delta: float  # the energy (P1) the controller put in over the last period (0 at the first tick)
    gate_acted: bool
    wrench_clipped: bool
    torque_clipped: bool
    observation: Observation  # the task's view (s, sd, Lambda), for success and the reward


class Controller:
    """One deterministic i-MOGIC policy behind the passivity layer, for one robot.

    Args:
        task: the robot's task (its MJCF gives the kinematics and the mass matrix).
        params: one parameter set, (D, D), (K, D, D), ... leaves; converted to float64.
        period: the control period T (s) the torques are held for.
        limits: the wrench and torque limits (`safety.Limits`).
        gate: whether the passivity layer gates the wrench (the observer records either way).
        tank_capacity: Z_0 = Z_max as a fraction of V_0.
        gravity: "robot" (the robot compensates gravity) or "executor" (the command adds it).
        goal: (D,) the policy's goal in the task's coordinates; the origin by default.
    """

    def __init__(self, task: Task, params: IMogicParams, *, period: float, limits: Limits, gate: bool = True,
                 tank_capacity: float = passivity.DEFAULT_TANK_CAPACITY, gravity: str = "robot", goal=None):
        if gravity not in GRAVITY_MODES:
            raise ValueError(f"gravity = {gravity!r} is not allowed; allowed: one of {GRAVITY_MODES}")
        if task.model.nu != task.model.nv:
            raise ValueError(f"task {task.name} has {task.model.nu} actuators for {task.model.nv} joints; the "
                             "robot protocol sends one torque per joint")
        self.task = task
        self.params = IMogicParams(*(np.asarray(leaf, np.float64) for leaf in params))
        self.period = float(period)
        self.limits = limits
        self._wrench_limit, self._torque_limit = limits.bound("wrench"), limits.bound("torque")
        self.gate = gate
        self.tank_capacity = float(tank_capacity)
        self.gravity = gravity
        self.goal = np.zeros(task.dim) if goal is None else np.asarray(goal, np.float64).reshape(task.dim)
        self._data = mujoco.MjData(task.model)
        self._tank: passivity.Tank | None = None
        self._reanchor = False
        self.initial_lyapunov: float | None = None

    def restart(self) -> None:
        """The next tick starts the tank afresh (full, at Z_0 = tank_capacity V there)."""
        self._tank = None
        self._reanchor = False
        self.initial_lyapunov = None

    def resume(self) -> None:
        """After the robot held by itself: keep the tank's level, book nothing for the gap.

        The next tick re-anchors the observer at the measured state; the energy of the gap was
        the robot's own hold's, not the controller's.
        """
        self._reanchor = self._tank is not None

    @property
    def tank_bound(self) -> float | None:
        """V_0 + Z_0, the bound V stays below in free motion (None before the first tick)."""
        if self.initial_lyapunov is None:
            return None
        return self.initial_lyapunov * (1.0 + self.tank_capacity)

    def tick(self, qpos: np.ndarray, qvel: np.ndarray) -> Tick:
        """The torques to hold for one period from the measured qpos (nq,) and qvel (nv,)."""
        data = self._data
        data.qpos[:] = qpos
        data.qvel[:] = qvel
        readings = readings_from_mjdata(self.task.model, data, self.task.site_id)
        observation = self.task.observe(readings)
        s = observation.s - self.goal
        params = self.params
        lyapunov = float(policy.lyapunov(params, s, observation.sd, observation.inertia))
        policy_wrench = policy.wrench(params, s, observation.sd)
        tank, delta = self._book(readings.qpos, s, lyapunov)
        wrench, acted = policy_wrench, False
        if self.gate:
            model = self.task.hold_model(readings, observation, period=self.period)
            gated = passivity.gate(params, s, model, policy_wrench, tank.level, self.period)
            wrench, acted = gated.wrench, bool(gated.acted)
        size = float(np.linalg.norm(wrench))
        wrench_clipped = size > self._wrench_limit
        if wrench_clipped:
            wrench = wrench * (self._wrench_limit / size)
        torque = np.asarray(self.task.command(readings, observation, wrench), np.float64)
        torque_clipped = bool(np.any(np.abs(torque) > self._torque_limit))
        if torque_clipped:
            torque = np.clip(torque, -self._torque_limit, self._torque_limit)
        self._tank = passivity.hand_over(tank, readings.qpos, s, torque)
        command = torque + data.qfrc_gravcomp if self.gravity == "executor" else torque
        return Tick(qpos=np.array(qpos, np.float64), s=np.asarray(observation.s), sd=np.asarray(observation.sd),
                    lyapunov=lyapunov,
                    policy_wrench=np.asarray(policy_wrench), wrench=np.asarray(wrench), torque=torque,
                    command=command, tank_level=float(self._tank.level), delta=delta, gate_acted=acted,
                    wrench_clipped=wrench_clipped, torque_clipped=torque_clipped, observation=observation)

    def _book(self, qpos, s, lyapunov: float) -> tuple[passivity.Tank, float]:
        """The tank after booking the last period (P1, P2); a fresh one at the first tick."""
        if self._tank is None:
            self.initial_lyapunov = lyapunov
            return passivity.start(self.tank_capacity * lyapunov, qpos, s, self.task.model.nv), 0.0
        if self._reanchor:  # resumed after a hold: book nothing for the gap
            self._reanchor = False
            return self._tank._replace(previous_qpos=qpos, previous_s=s), 0.0
        tank, delta = passivity.observe(self._tank, self.params, qpos, s)
        return tank, float(delta)

"""Before arming: the checkpoint, its task, its certificate at the executor's rate, the first command.

Everything that can refuse a deployment happens here, before the first command goes out: a
missing, unreadable or tampered checkpoint, one for another task or shape, one that fails eq. (6)
or the hold certificate at the executor's rate (recomputed in float64 by
`imogic_jax.deployment.load_policy`), and a first command outside the limits.
"""

from typing import Any, NamedTuple

import numpy as np

from imogic_jax.deployment import CheckpointError, load_policy
from imogic_jax.executor.config import ExecutorConfig
from imogic_jax.executor.controller import Controller, Tick
from imogic_jax.executor.safety import Limits, outside_workspace
from imogic_jax.policy import IMogicParams
from imogic_jax.tasks import Task, make_task


class ArmingError(RuntimeError):
    """The robot's state or the first command forbids arming."""


class Deployment(NamedTuple):
    """A checkpoint's policy, checked for the robot's task and rate."""

    task: Task
    params: IMogicParams  # float64 leaves
    meta: dict[str, Any]  # the checkpoint's meta item, its `certificate` recomputed at the rate
    tank_capacity: float
    limits: Limits  # the configuration's, with the task's where it leaves them to the task


def load_deployment(config: ExecutorConfig) -> Deployment:
    """The policy `config.policy` of `config.checkpoint`, checked against the robot's task.

    Raises:
        CheckpointError: naming what is missing, malformed, of another task or shape, or the
            failed stability condition.
    """
    params, meta = load_policy(config.checkpoint, which=config.policy, control_dt=config.period, dtype=np.float64)
    robot_task = config.robot.task or meta["task"]
    if meta["task"] != robot_task:
        raise CheckpointError(f"the checkpoint's policy is for task {meta['task']!r}, the robot's task is "
                              f"{robot_task!r}: refusing to arm")
    task = make_task(robot_task)
    if int(meta["D"]) != task.dim:
        raise CheckpointError(f"the checkpoint's policy has D = {meta['D']}, task {robot_task} has D = {task.dim}")
    if config.K is not None and int(meta["K"]) != config.K:
        raise CheckpointError(f"the checkpoint's policy has K = {meta['K']}, this deployment expects K = {config.K}")
    if config.goal is not None and len(config.goal) != task.dim:
        raise ValueError(f"goal = {list(config.goal)} is not allowed; allowed: {task.dim} coordinates (D of "
                         f"{robot_task})")
    capacity = config.tank_capacity
    if capacity is None:
        capacity = float(meta.get("config", {}).get("tank_capacity", 5e-4))
    return Deployment(task, params, meta, capacity, config.limits.for_task(task.safety_limits))


def workspace_box(task: Task, limits: Limits) -> tuple[np.ndarray, np.ndarray]:
    """The task's workspace box in s, grown by `limits.workspace_margin` on every side; (D,) each."""
    low, high = task.workspace_bounds()
    return low - limits.workspace_margin, high + limits.workspace_margin


def check_first_command(tick: Tick, limits: Limits, workspace: tuple[np.ndarray, np.ndarray]) -> None:
    """Refuses to arm if the first command, computed on the robot's current state, breaks a limit.

    Raises:
        ArmingError: naming the limit.
    """
    reason = outside_workspace(tick.s, *workspace)
    if reason is not None:
        raise ArmingError(f"the robot is outside the workspace before arming ({reason}): refusing to arm")
    size = float(np.linalg.norm(tick.policy_wrench))
    if size > limits.bound("wrench"):
        raise ArmingError(f"the first command's wrench |u| = {size:.4g} exceeds limits.wrench = "
                          f"{limits.bound('wrench'):g}: "
                          "refusing to arm")
    if tick.torque_clipped:
        raise ArmingError(f"the first command's joint torques exceed limits.torque = {limits.bound('torque'):g}: "
                          "refusing to arm")


def preview_first_tick(controller: Controller, qpos: np.ndarray, qvel: np.ndarray) -> Tick:
    """The controller's tick on the current state, leaving the controller as it was (fresh)."""
    tick = controller.tick(qpos, qvel)
    controller.restart()
    return tick

"""Before arming: the checkpoint, its task, its certificate at the executor's rate, the first command.

Everything that can refuse a deployment happens here, before the first command goes out: a
missing, unreadable or tampered checkpoint, one for another task or shape, one that fails eq. (6)
or the hold certificate at the executor's rate (recomputed in float64 by
`imogic_jax.deployment.load_policy`), and a first command outside the limits.
"""

from typing import Any, NamedTuple

import numpy as np

from imogic_jax.deployment import CheckpointError, certify, load_policy, task_hold_record
from imogic_jax.executor.config import ExecutorConfig
from imogic_jax.executor.controller import Controller, Tick
from imogic_jax.executor.safety import Limits, non_finite, outside_workspace, too_fast, wrong_size
from imogic_jax.passivity import DEFAULT_TANK_CAPACITY
from imogic_jax.policy import IMogicParams
from imogic_jax.tasks import Task, make_task
from imogic_jax.validation import is_number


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
        stored = meta.get("config", {}).get("tank_capacity", DEFAULT_TANK_CAPACITY)
        if not (is_number(stored) and 0 <= stored < 1):
            raise CheckpointError(f"the checkpoint's config.tank_capacity = {stored!r} is not allowed; allowed: a "
                                  "fraction of V_0 in [0, 1) (or set tank_capacity for this deployment)")
        capacity = float(stored)
    return Deployment(task, params, {**meta, "certificate": robot_certificate(task, params, meta, config.period)},
                      capacity, config.limits.for_task(task.safety_limits))


def robot_certificate(task: Task, params: IMogicParams, meta: dict[str, Any], period: float) -> dict[str, Any]:
    """The hold certificate at `period` with the inertias of the robot's own task model.

    `load_policy` certified the policy with the inertias the checkpoint stored; here they are
    computed again from the MJCF the executor runs, so that a checkpoint's `hold` item cannot
    vouch for a plant other than the robot's.

    Raises:
        CheckpointError: the policy fails the certificate for the robot's model.
    """
    stored = meta["certificate"]
    result = certify(params, task_hold_record(task, margin=float(meta["hold"]["margin"])), control_dt=period)
    if not result["certified"]:
        raise CheckpointError(
            f"the policy fails the hold certificate at {period * 1e3:g} ms for the robot's task model "
            f"({', '.join(result['failed'])}) although the checkpoint's own record certifies it (kappa "
            f"{stored['kappa']:.4g}): the checkpoint's hold item does not match task {task.name}; refusing to arm")
    return {**result, "checkpoint_kappa": stored["kappa"]}


def workspace_box(task: Task, limits: Limits) -> tuple[np.ndarray, np.ndarray]:
    """The task's workspace box in s, grown by `limits.workspace_margin` on every side; (D,) each."""
    low, high = task.workspace_bounds()
    return low - limits.workspace_margin, high + limits.workspace_margin


def check_state(qpos: np.ndarray, qvel: np.ndarray, task: Task) -> None:
    """Refuses to arm on a state of the wrong size or with a non-finite value.

    Raises:
        ArmingError: naming the value.
    """
    reason = wrong_size(qpos, qvel, task.model.nq, task.model.nv) or non_finite(qpos, qvel)
    if reason is not None:
        raise ArmingError(f"the robot's state before arming is unusable ({reason}): refusing to arm")


def check_first_command(tick: Tick, limits: Limits, workspace: tuple[np.ndarray, np.ndarray]) -> None:
    """Refuses to arm if the first command, computed on the robot's current state, breaks a limit.

    Raises:
        ArmingError: naming the limit.
    """
    reason = outside_workspace(tick.s, *workspace) or too_fast(tick.sd, limits)
    if reason is not None:
        raise ArmingError(f"the robot's state before arming breaks a limit ({reason}): refusing to arm")
    if not (np.all(np.isfinite(tick.command)) and np.isfinite(tick.lyapunov)):
        raise ArmingError("the first command is not finite: refusing to arm")
    size = float(np.linalg.norm(tick.policy_wrench))
    if size > limits.bound("wrench"):
        raise ArmingError(f"the first command's wrench |u| = {size:.4g} exceeds limits.wrench = "
                          f"{limits.bound('wrench'):g}: "
                          "refusing to arm")
    if tick.torque_clipped:
        raise ArmingError(f"the first command's joint torques exceed limits.torque = {limits.bound('torque'):g}: "
                          "refusing to arm")


def check_arming(controller: Controller, qpos: np.ndarray, qvel: np.ndarray, limits: Limits,
                 workspace: tuple[np.ndarray, np.ndarray]) -> None:
    """`check_state`, then `check_first_command` on the controller's tick at (qpos, qvel).

    The controller is left as it was (fresh): the loop's first tick starts its tank.

    Raises:
        ArmingError: naming what forbids arming.
    """
    check_state(qpos, qvel, controller.task)
    tick = controller.tick(qpos, qvel)
    controller.restart()
    check_first_command(tick, limits, workspace)

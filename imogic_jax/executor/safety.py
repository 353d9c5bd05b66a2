"""The executor's limits and the checks that stop it (docs/executor.md).

Every check maps a tick's numbers to a stop reason or None; `ClipMonitor` keeps what persists
across ticks (consecutive clipping). A stop always sends STOP, flushes the log and writes the
report.
"""

import dataclasses
from collections.abc import Mapping
from typing import Any

import numpy as np

from imogic_jax.validation import is_int, is_number, reject_unknown, require

TASK_LIMITS = ("speed", "angular_speed", "torque", "wrench")  # defaults that depend on the task


@dataclasses.dataclass(frozen=True)
class Limits:
    """What the executor allows; every bound is checked at every tick.

    Attributes:
        stale_periods: a state older than this many control periods: command HOLD.
        state_timeout_s: a state older than this, or none since the start: stop.
        speed: m/s, the largest translational speed |sd[:3]| (the block: |sd|).
        angular_speed: rad/s, the largest |sd[3:]| (6-D tasks).
        torque: the largest |tau_i| of a joint (N m, or N for a slide); larger ones are clipped.
        wrench: the largest |u| of the policy's wrench; larger ones are scaled down.
        (These four: None takes the task's `safety_limits`, sized for the simulated tasks; a real
        robot's are its own, and belong in its configuration.)
        clip_ticks: clipping for more consecutive ticks than this: stop.
        tank_deficit: a tank below -max(tank_deficit V_0, tank_floor) (the layer's bound broken
            by more than this): stop.
        tank_floor: J, the least deficit that stops, so that a start at rest near the goal
            (V_0 close to 0) is not stopped by rounding.
        workspace_margin: m (and rad), added on every side of the task's workspace box; the
            controlled point leaving the grown box: stop.
        contact_force: N; a measured force above it counts as contact (the report's energy
            bound is judged outside contact). Not a stop.
    """

    stale_periods: float = 2.0
    state_timeout_s: float = 0.1
    speed: float | None = None
    angular_speed: float | None = None
    torque: float | None = None
    wrench: float | None = None
    clip_ticks: int = 10
    tank_deficit: float = 0.1
    tank_floor: float = 1e-3
    workspace_margin: float = 0.05
    contact_force: float = 1.0

    def __post_init__(self):
        """Checks every bound; ValueError naming it."""
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if field.name == "clip_ticks":
                require(is_int(value) and value >= 1, f"limits.{field.name}", value, "an integer >= 1")
            elif field.name in TASK_LIMITS:
                require(value is None or (is_number(value) and value > 0), f"limits.{field.name}", value,
                        "null (the task's) or a finite number > 0")
            else:
                require(is_number(value) and value > 0, f"limits.{field.name}", value, "a finite number > 0")
        require(self.stale_periods >= 1, "limits.stale_periods", self.stale_periods, "at least 1 period")

    def for_task(self, task_limits: Mapping[str, float]) -> "Limits":
        """These limits with every None replaced by the task's (`Task.safety_limits`)."""
        values: dict[str, Any] = {name: task_limits[name] for name in TASK_LIMITS if getattr(self, name) is None}
        return dataclasses.replace(self, **values)

    def bound(self, name: str) -> float:
        """The value of one of `TASK_LIMITS`, which `for_task` has set."""
        value = getattr(self, name)
        if value is None:
            raise ValueError(f"limits.{name} is not set; Limits.for_task(task.safety_limits) sets the task's")
        return float(value)

    def check_period(self, period: float) -> None:
        """Checks the watchdog's times against the control period; ValueError naming the key."""
        require(self.state_timeout_s > self.stale_periods * period, "limits.state_timeout_s", self.state_timeout_s,
                f"more than limits.stale_periods x the control period = {self.stale_periods * period:g} s (a stale "
                "state must command HOLD before the timeout stops)")

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> "Limits":
        """From a config mapping; unknown keys are errors."""
        reject_unknown((f"limits.{key}" for key in values),
                       (f"limits.{field.name}" for field in dataclasses.fields(cls)), "config key")
        return cls(**values)


def outside_workspace(s: np.ndarray, low: np.ndarray, high: np.ndarray) -> str | None:
    """The reason to stop if s is outside the box [low, high] (the task's, grown by the margin)."""
    outside = np.flatnonzero((s < low) | (s > high))
    if outside.size:
        index = outside[0]
        return f"workspace: s[{index}] = {s[index]:.4f} outside [{low[index]:.4f}, {high[index]:.4f}]"
    return None


def too_fast(sd: np.ndarray, limits: Limits) -> str | None:
    """The reason to stop if the speed exceeds the limits."""
    speed = float(np.linalg.norm(sd[:3]))
    if speed > limits.bound("speed"):
        return f"speed: {speed:.3f} m/s above limits.speed = {limits.bound('speed'):g}"
    if sd.size > 3:
        angular = float(np.linalg.norm(sd[3:]))
        if angular > limits.bound("angular_speed"):
            return (f"angular speed: {angular:.3f} rad/s above limits.angular_speed = "
                    f"{limits.bound('angular_speed'):g}")
    return None


def tank_depleted(level: float, initial_lyapunov: float, limits: Limits) -> str | None:
    """The reason to stop if the tank fell below -max(limits.tank_deficit V_0, limits.tank_floor)."""
    floor = -max(limits.tank_deficit * abs(initial_lyapunov), limits.tank_floor)
    if level < floor:
        return (f"tank: level {level:.4g} J below -max(limits.tank_deficit V_0, limits.tank_floor) = {floor:.4g} J "
                "(the environment put in more energy than the passivity layer's bound allows)")
    return None


def non_finite_command(torque: np.ndarray) -> str | None:
    """The reason to stop if a computed torque is not finite (the protocol refuses to send it)."""
    bad = np.flatnonzero(~np.isfinite(torque))
    if bad.size:
        return f"non-finite command: torque[{bad[0]}] = {torque[bad[0]]}"
    return None


def wrong_size(qpos: np.ndarray, qvel: np.ndarray, nq: int, nv: int) -> str | None:
    """The reason to stop if a state does not have the task's nq positions and nv velocities."""
    if qpos.size != nq or qvel.size != nv:
        return f"state size: {qpos.size} positions and {qvel.size} velocities, the task has {nq} and {nv}"
    return None


def non_finite(qpos: np.ndarray, qvel: np.ndarray) -> str | None:
    """The reason to stop if a measured position or velocity is not finite."""
    for name, values in (("qpos", qpos), ("qvel", qvel)):
        bad = np.flatnonzero(~np.isfinite(values))
        if bad.size:
            return f"non-finite state: {name}[{bad[0]}] = {values[bad[0]]}"
    return None


class ClipMonitor:
    """Clipping that persists across ticks: a reason to stop after `limits.clip_ticks` in a row."""

    def __init__(self, limits: Limits):
        self.limits = limits
        self.consecutive = 0
        self.total = 0

    def update(self, clipped: bool) -> str | None:
        """Counts one tick; the reason to stop when clipping has lasted too long."""
        self.consecutive = self.consecutive + 1 if clipped else 0
        self.total += int(clipped)
        if self.consecutive > self.limits.clip_ticks:
            return (f"clipping: the wrench or the torques at their limits for {self.consecutive} ticks in a row "
                    f"(limits.clip_ticks = {self.limits.clip_ticks})")
        return None

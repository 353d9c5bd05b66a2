"""The executor's configuration as frozen dataclasses, validated where it enters.

Hydra composes `conf/executor.yaml` with the `robot` group (`conf/robot/{sim,udp}.yaml`) and
the `limits` group; `ExecutorConfig.from_dict` checks every value and names the key, so a bad
value fails before a checkpoint is read or a packet is sent. Training on a robot
(`backend=robot`) uses the same `RobotConfig` and `Limits`.
"""

import dataclasses
from collections.abc import Mapping
from typing import Any

from imogic_jax.deployment import POLICY_CHOICES
from imogic_jax.executor.controller import GRAVITY_MODES
from imogic_jax.executor.safety import Limits
from imogic_jax.executor.sim_robot import SimConfig
from imogic_jax.executor.transport import parse_address
from imogic_jax.validation import is_int, is_number, reject_unknown, require

ROBOT_KINDS = ("sim", "udp")
PASSIVITY_CHOICES = ("tank", "off")
# The simulated robot's options that the executor sets itself.
_SIM_OWN_KEYS = {"task", "executor", "port", "report_dir"}


@dataclasses.dataclass(frozen=True)
class RobotConfig:
    """Which robot, where, and what it needs from the executor.

    Attributes:
        kind: `sim` (the simulated robot, started in its own process) or `udp` (a robot or a
            bridge already running at `address`).
        task: the task the robot is set up for; None: the checkpoint's for the executor with
            kind = sim (whose task it chooses), the trained task for training. A checkpoint of
            another task is refused.
        address: `udp`: the robot's HOST:PORT, the only sender whose states are accepted.
        bind: the executor's HOST:PORT (port 0: any free one); loopback by default.
        gravity: `robot` (it compensates gravity itself) or `executor` (the command adds it).
        first_state_timeout_s: how long arming waits for the robot's first state.
        sim: `sim`: the simulated robot's options (`sim_robot.SimConfig`: start, faults, ...).
    """

    kind: str = "sim"
    task: str | None = None
    address: str = ""
    bind: str = "127.0.0.1:0"
    gravity: str = "robot"
    first_state_timeout_s: float = 30.0
    sim: Mapping[str, Any] = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        """Checks every value; ValueError naming the key."""
        require(self.kind in ROBOT_KINDS, "robot.kind", self.kind, f"one of {ROBOT_KINDS}")
        from imogic_jax.tasks import TASK_NAMES

        require(self.task is None or self.task in TASK_NAMES, "robot.task", self.task, f"null or one of {TASK_NAMES}")
        parse_address(self.bind, "robot.bind")
        if self.kind == "udp":
            parse_address(self.address, "robot.address")
        require(self.gravity in GRAVITY_MODES, "robot.gravity", self.gravity, f"one of {GRAVITY_MODES}")
        require(is_number(self.first_state_timeout_s) and self.first_state_timeout_s > 0,
                "robot.first_state_timeout_s", self.first_state_timeout_s, "a finite number of seconds > 0")
        own = sorted(_SIM_OWN_KEYS & set(self.sim))
        require(not own, "robot.sim", own, "simulated robot options other than those the executor sets "
                f"({sorted(_SIM_OWN_KEYS)})")
        self.sim_config()  # raises naming a bad option

    def sim_config(self, task: str = SimConfig.task) -> SimConfig:
        """The simulated robot's settings for `task` (its address set when it starts)."""
        known = {field.name for field in dataclasses.fields(SimConfig)} - _SIM_OWN_KEYS
        reject_unknown((f"robot.sim.{key}" for key in self.sim), (f"robot.sim.{key}" for key in known),
                       "simulated robot option")
        return SimConfig(task=task, **self.sim)

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> "RobotConfig":
        """From the composed `robot` group; unknown keys are errors."""
        values = dict(values)
        reject_unknown((f"robot.{key}" for key in values),
                       (f"robot.{field.name}" for field in dataclasses.fields(cls)), "config key")
        values["sim"] = dict(values.get("sim") or {})
        return cls(**values)


@dataclasses.dataclass(frozen=True)
class ExecutorConfig:
    """One deployment of a checkpoint on a robot.

    Attributes:
        checkpoint: a run directory, or its checkpoints/ directory.
        robot: which robot (`RobotConfig`).
        limits: the safety limits (`safety.Limits`).
        K: the number of components the robot's deployment expects; None: any.
        policy: `deploy` (what the run stored for deployment), `mean` (the distribution mean),
            `best_elite`, or an integer: that member of the checkpoint's last population.
        duration_s: how long the policy runs.
        rate_hz: the control rate; the hold certificate is re-verified at 1 / rate_hz.
        passivity: `tank` (the passivity layer gates the wrench) or `off` (it only records).
        tank_capacity: Z_0 = Z_max as a fraction of V_0; None: the training run's.
        goal: the policy's goal in the task's goal frame (D,), for rehearsals; None: the origin.
        stop_on_success: end the run at the first tick the task counts as achieved.
        realtime_priority: SCHED_FIFO priority of the loop (1..99), None: the default scheduler.
        cpu: the CPU the loop is pinned to, None: any.
        progress_s: a progress line every this many seconds (0: none).
    """

    checkpoint: str
    robot: RobotConfig = RobotConfig()
    limits: Limits = Limits()
    K: int | None = None
    policy: str | int = "deploy"
    duration_s: float = 5.0
    rate_hz: float = 100.0
    passivity: str = "tank"
    tank_capacity: float | None = None
    goal: tuple[float, ...] | None = None
    stop_on_success: bool = False
    realtime_priority: int | None = None
    cpu: int | None = None
    progress_s: float = 1.0

    def __post_init__(self):
        """Checks every value; ValueError naming the key."""
        require(isinstance(self.checkpoint, str) and bool(self.checkpoint), "checkpoint", self.checkpoint,
                "the path of a run directory or of its checkpoints/ (checkpoint=PATH)")
        require(self.robot.task is not None or self.robot.kind == "sim", "robot.task", self.robot.task,
                "the robot's task (one of the task names) with robot=udp: the executor checks the checkpoint "
                "against it")
        require(self.K is None or (is_int(self.K) and self.K >= 0), "K", self.K, "null or an integer >= 0")
        require(self.policy in POLICY_CHOICES or (is_int(self.policy) and int(self.policy) >= 0), "policy",
                self.policy, f"one of {POLICY_CHOICES}, or the index (>= 0) of a member of the last population")
        require(is_number(self.duration_s) and self.duration_s > 0, "duration_s", self.duration_s,
                "a finite number of seconds > 0")
        require(is_number(self.rate_hz) and 1.0 <= self.rate_hz <= 2000.0, "rate_hz", self.rate_hz,
                "a control rate in [1, 2000] Hz")
        require(self.passivity in PASSIVITY_CHOICES, "passivity", self.passivity, f"one of {PASSIVITY_CHOICES}")
        require(self.tank_capacity is None or (is_number(self.tank_capacity) and 0 <= self.tank_capacity < 1),
                "tank_capacity", self.tank_capacity, "null (the run's) or a fraction of V_0 in [0, 1)")
        require(self.goal is None or (isinstance(self.goal, tuple) and all(is_number(x) for x in self.goal)),
                "goal", self.goal, "null or D finite coordinates in the task's goal frame")
        require(isinstance(self.stop_on_success, bool), "stop_on_success", self.stop_on_success, "true or false")
        priority = self.realtime_priority
        require(priority is None or (is_int(priority) and 1 <= priority <= 99), "realtime_priority", priority,
                "null or an integer in [1, 99]")
        require(self.cpu is None or (is_int(self.cpu) and self.cpu >= 0), "cpu", self.cpu, "null or a CPU index >= 0")
        require(is_number(self.progress_s) and self.progress_s >= 0, "progress_s", self.progress_s,
                "a number of seconds >= 0")
        self.limits.check_period(self.period)

    @property
    def period(self) -> float:
        """The control period (s)."""
        return 1.0 / self.rate_hz

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> "ExecutorConfig":
        """From Hydra's composed (resolved, plain) dict; unknown keys are errors."""
        values = dict(values)
        robot = RobotConfig.from_dict(values.pop("robot", {}))
        limits = Limits.from_dict(dict(values.pop("limits", {})))
        reject_unknown(values, {field.name for field in dataclasses.fields(cls)} - {"robot", "limits"}, "config key")
        if values.get("goal") is not None:
            require(isinstance(values["goal"], list | tuple), "goal", values["goal"], "a list of D coordinates")
            values["goal"] = tuple(values["goal"])
        return cls(robot=robot, limits=limits, **values)

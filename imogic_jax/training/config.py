"""The training configuration as frozen dataclasses, validated where it enters.

Hydra composes `conf/`; `experiments/train.py` turns the result into a plain dict and calls
`TrainConfig.from_dict`, so the library never sees a `DictConfig`, and every bad value fails
here, naming the key and what is allowed, before anything is compiled.
"""

import dataclasses
from collections.abc import Mapping
from typing import Any

from imogic_jax import search
from imogic_jax.baselines.vices_config import VicesConfig
from imogic_jax.executor.config import RobotConfig
from imogic_jax.executor.safety import Limits
from imogic_jax.initialization import HOLD_MARGIN, INITS
from imogic_jax.rollout.backends import BACKENDS
from imogic_jax.rollout.devices import SHARDING
from imogic_jax.rollout.step import DEFAULT_TANK_CAPACITY, PASSIVITY_MODES
from imogic_jax.tasks import TASK_NAMES, task_options
from imogic_jax.training.distributed import DistributedConfig
from imogic_jax.validation import is_int, is_number, reject_unknown, require

DEPLOY_CHOICES = ("mean", "best_elite")
ALGOS = ("imogic", "vices")  # vices: the paper's deep-RL baseline, Brax PPO (imogic_jax.baselines)
TRAIN_BACKENDS = (*BACKENDS, "robot")  # robot: each rollout on a robot through the executor


def _require(condition: bool, key: str, value: Any, allowed: str) -> None:
    require(condition, f"config key {key!r}", value, allowed)


def _is_positive(value: Any) -> bool:
    return is_number(value) and value > 0


@dataclasses.dataclass(frozen=True)
class AlgoConfig:
    """Settings of the stability-guaranteed search beyond K and beta."""

    name: str = "imogic"
    attractor_variance_floor: float = search.DEFAULT_ATTRACTOR_VARIANCE_FLOOR  # floor of the attractors' cov.
    max_dof: float = search.DEFAULT_MAX_DOF  # bound on every Wishart/Gamma dof (they overflow otherwise)
    informative_dof: float = search.DEFAULT_INFORMATIVE_DOF  # paper, section V-B
    sharpness_dof: float = search.DEFAULT_SHARPNESS_DOF  # the authors' value for l_k
    sharpness: float = search.DEFAULT_SHARPNESS  # mean of l_k at initialisation
    attractor_variance: float = search.DEFAULT_ATTRACTOR_VARIANCE  # uninformative init: attractors' cov., x I
    max_draw_rounds: int = 1000  # the certified sampler's cap on rounds of redraws

    def __post_init__(self):
        """Checks every value; raises ValueError naming the key."""
        _require(self.name == "imogic", "algo.name", self.name, f"one of {ALGOS}")
        for key in ("attractor_variance_floor", "max_dof", "sharpness", "attractor_variance"):
            value = getattr(self, key)
            _require(_is_positive(value), f"algo.{key}", value, "a finite number > 0")
        for key in ("informative_dof", "sharpness_dof"):
            value = getattr(self, key)
            _require(value < self.max_dof, f"algo.{key}", value, f"below algo.max_dof = {self.max_dof}")
        _require(is_int(self.max_draw_rounds) and self.max_draw_rounds >= 1, "algo.max_draw_rounds",
                 self.max_draw_rounds, "an integer >= 1")


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """One training run (or `num_seeds` independent runs in one compiled program)."""

    task: str
    task_options: Mapping[str, Any]
    K: int
    beta: float
    num_samples: int = 15
    num_elites: int = 3
    iterations: int = 50
    seed: int = 0
    num_seeds: int = 1
    init: str = "uninformative"
    init_stiffness: float | None = 10.0  # N/m: mean base translational stiffness at initialisation;
    # None (informative init only): the paper's scheme, `impedance_design.reaching_stiffness`
    init_damping: float | None = None  # N s/m; None: critically damped for the task's inertia
    init_rotation_stiffness: float = 4.0  # N m/rad, 6-D tasks only (the authors' value)
    init_attractors: tuple[tuple[float, ...], ...] | None = None  # K points (goal frame): attractor mean
    backend: str = "auto"
    sharding: str = "auto"  # the rollout batch over this process's devices (imogic_jax.rollout.devices)
    stability: str = "hold"  # hold: eq. (6) and the hold certificate (imogic_jax.hold); continuous: eq. (6)
    hold_margin: float = HOLD_MARGIN  # the certificate's upper damping bound at this multiple of the period
    passivity: str = "tank"  # tank: the passivity layer's gate on the held wrench; off: the paper's
    tank_capacity: float = DEFAULT_TANK_CAPACITY  # Z_0 = Z_max as a fraction of V_0
    algo: AlgoConfig | VicesConfig = AlgoConfig()
    checkpoints_to_keep: int = 3
    checkpoint_every: int = 10  # iterations between checkpoints; the last and an interrupted one always
    deploy: str = "mean"
    num_random_starts: int = 5
    video: bool = True
    figures: bool = True
    resume: bool | str = False
    # The paper's stopping condition (sec. V-C): stop after an iteration with at least this many
    # successful rollouts (in every seed) once the mean return has plateaued: over the last
    # `stop_plateau_iterations` + 1 iterations (its last `stop_plateau_iterations` changes) it varied
    # by at most `stop_plateau_tolerance` of its size.
    stop_successes: int | None = None
    stop_plateau_iterations: int = 3
    stop_plateau_tolerance: float = 0.05
    # backend=robot only (None otherwise): the robot and the safety limits.
    robot: RobotConfig | None = None
    limits: Limits | None = None
    # One run over several processes (jax.distributed): the searches split among them.
    distributed: DistributedConfig = DistributedConfig()

    def __post_init__(self):
        """Checks every value; raises ValueError naming the key, the value and what is allowed."""
        _require(self.task in TASK_NAMES, "task", self.task, f"one of {', '.join(TASK_NAMES)}")
        task_options(self.task, self.task_options)  # raises naming a bad reward weight
        _require(is_int(self.K) and self.K >= 0, "K", self.K, "an integer >= 0 (0: a plain spring-damper)")
        _require(_is_positive(self.beta), "beta", self.beta, "a finite number > 0")
        _require(is_int(self.num_samples) and self.num_samples >= 2, "num_samples", self.num_samples,
                 "an integer >= 2")
        _require(is_int(self.num_elites) and 1 <= self.num_elites < self.num_samples, "num_elites",
                 self.num_elites, f"an integer in [1, num_samples - 1 = {self.num_samples - 1}]")
        _require(is_int(self.iterations) and self.iterations >= 1, "iterations", self.iterations,
                 "an integer >= 1")
        _require(is_int(self.seed) and self.seed >= 0, "seed", self.seed, "an integer >= 0")
        _require(is_int(self.num_seeds) and self.num_seeds >= 1, "num_seeds", self.num_seeds,
                 "an integer >= 1")
        # A seed is a 32-bit PRNG key: 2**32 and above would repeat the searches of seed - 2**32.
        _require(self.seed + self.num_seeds <= 2**32, "seed", self.seed,
                 f"an integer with seed + num_seeds <= 2**32 (num_seeds = {self.num_seeds})")
        _require(self.init in INITS, "init", self.init, f"one of {INITS}")
        _require(_is_positive(self.init_stiffness) or (self.init_stiffness is None and self.init == "informative"),
                 "init_stiffness", self.init_stiffness,
                 "a finite number > 0, or null with init=informative (computed by the paper's scheme)")
        _require(self.init_damping is None or (_is_positive(self.init_damping) and self.init == "uninformative"),
                 "init_damping", self.init_damping,
                 "null (critical damping), or a finite number > 0 with init=uninformative "
                 "(the informative init always damps critically)")
        _require(_is_positive(self.init_rotation_stiffness), "init_rotation_stiffness",
                 self.init_rotation_stiffness, "a finite number > 0")
        if self.init_attractors is not None:
            points = self.init_attractors
            _require(isinstance(points, tuple) and len(points) == self.K
                     and all(isinstance(p, tuple) and len(p) == len(points[0]) for p in points)
                     and all(is_number(x) for p in points for x in p), "init_attractors", points,
                     f"null, or K = {self.K} points of D finite coordinates each (goal frame)")
        _require(self.backend in TRAIN_BACKENDS, "backend", self.backend, f"one of {TRAIN_BACKENDS}")
        _require(self.sharding in SHARDING, "sharding", self.sharding, f"one of {SHARDING}")
        _require((self.robot is not None and self.limits is not None) == (self.backend == "robot"), "robot",
                 self.robot, "a robot and limits with backend=robot, none otherwise")
        if self.backend == "robot":  # every rollout on a robot is certified for the hold and behind the layer
            _require(self.stability == "hold", "stability", self.stability,
                     "hold with backend=robot (a robot runs every sampled policy held for a control period)")
            _require(self.passivity == "tank", "passivity", self.passivity,
                     "tank with backend=robot (the passivity layer bounds the energy in contact)")
        _require(self.stop_successes is None or (is_int(self.stop_successes)
                                                 and 1 <= self.stop_successes <= self.num_samples),
                 "stop_successes", self.stop_successes, f"null or an integer in [1, num_samples = {self.num_samples}]")
        _require(is_int(self.stop_plateau_iterations) and self.stop_plateau_iterations >= 1,
                 "stop_plateau_iterations", self.stop_plateau_iterations, "an integer >= 1")
        _require(is_number(self.stop_plateau_tolerance) and self.stop_plateau_tolerance >= 0,
                 "stop_plateau_tolerance", self.stop_plateau_tolerance, "a finite number >= 0")
        _require(self.stability in search.STABILITY_MODES, "stability", self.stability,
                 f"one of {search.STABILITY_MODES}")
        _require(is_number(self.hold_margin) and self.hold_margin >= 1, "hold_margin", self.hold_margin,
                 "a number >= 1 (the upper damping bound at hold_margin x the control period)")
        _require(self.passivity in PASSIVITY_MODES, "passivity", self.passivity, f"one of {PASSIVITY_MODES}")
        _require(is_number(self.tank_capacity) and 0 <= self.tank_capacity < 1, "tank_capacity",
                 self.tank_capacity, "a fraction of V_0 in [0, 1)")
        _require(is_int(self.checkpoints_to_keep) and self.checkpoints_to_keep >= 1,
                 "checkpoints_to_keep", self.checkpoints_to_keep, "an integer >= 1")
        _require(is_int(self.checkpoint_every) and self.checkpoint_every >= 1,
                 "checkpoint_every", self.checkpoint_every, "an integer >= 1 (iterations between checkpoints)")
        dist = self.distributed
        if dist.active and dist.num_processes is not None:
            _require(self.num_seeds % dist.num_processes == 0, "num_seeds", self.num_seeds,
                     f"a multiple of distributed.num_processes = {dist.num_processes}")
        if dist.active:
            _require(self.backend not in ("robot",) and not isinstance(self.algo, VicesConfig) and not self.resume,
                     "distributed.coordinator", dist.coordinator,
                     "null with backend=robot, algo=vices or resume (a multi-process run trains the search afresh)")
        if isinstance(self.algo, VicesConfig):
            _require(self.backend in ("auto", "mjx"), "backend", self.backend,
                     "auto or mjx with algo=vices (Brax's PPO steps a JAX environment: MJX)")
        _require(self.deploy in DEPLOY_CHOICES, "deploy", self.deploy, f"one of {DEPLOY_CHOICES}")
        _require(is_int(self.num_random_starts) and self.num_random_starts >= 0, "num_random_starts",
                 self.num_random_starts, "an integer >= 0")

    @property
    def search_algo(self) -> AlgoConfig:
        """The search's settings (`algo=imogic`); a TypeError for a run of another algorithm."""
        if not isinstance(self.algo, AlgoConfig):
            raise TypeError(f"this run trains algo={self.algo.name}, not the stability-guaranteed search")
        return self.algo

    @property
    def seeds(self) -> tuple[int, ...]:
        """The seeds of the run's searches."""
        return tuple(range(self.seed, self.seed + self.num_seeds))

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> "TrainConfig":
        """Builds the config from Hydra's composed (resolved, plain) dict.

        `values["task"]` is the task group's dict: `name` plus constructor options; `algo`,
        `backend`, `robot` and `limits` are their groups' dicts (the last two kept only with
        backend=robot). Unknown keys are errors.
        """
        values = dict(values)
        task = dict(values.pop("task"))
        algo = dict(values.pop("algo", {}))
        backend = values.pop("backend", "auto")
        if isinstance(backend, Mapping):
            backend = backend["name"]
        distributed = dict(values.pop("distributed", None) or {})
        _reject_unknown(distributed, {f.name for f in dataclasses.fields(DistributedConfig)}, "distributed.")
        values["distributed"] = DistributedConfig(**distributed)
        robot, limits = values.pop("robot", None), values.pop("limits", None)
        if backend == "robot":
            robot = {**(robot or {})}
            robot["task"] = robot.get("task") or task["name"]
            require(robot["task"] == task["name"], "config key 'robot.task'", robot["task"],
                    f"null or the task trained ({task['name']!r})")
            values["robot"] = RobotConfig.from_dict(robot)
            values["limits"] = Limits.from_dict(dict(limits or {}))
        _reject_unknown(values, {f.name for f in dataclasses.fields(cls)} - {"task", "task_options", "algo",
                                                                              "backend"}, "")
        if values.get("init_attractors") is not None:
            values["init_attractors"] = tuple(tuple(point) for point in values["init_attractors"])
        return cls(task=task.pop("name"), task_options=task, algo=_algo(algo), backend=backend, **values)

    @staticmethod
    def defaults() -> dict[str, Any]:
        """The keys that have a default, with it (JSON-ready)."""
        return {field.name: field.default for field in dataclasses.fields(TrainConfig)
                if field.default is not dataclasses.MISSING and not dataclasses.is_dataclass(field.default)}

    def to_dict(self) -> dict[str, Any]:
        """The config as JSON-ready nested dicts (the form stored with checkpoints)."""
        values = dataclasses.asdict(self)
        values["task_options"] = dict(self.task_options)
        return values

    @classmethod
    def from_stored(cls, values: Mapping[str, Any]) -> "TrainConfig":
        """Inverse of `to_dict`."""
        values = dict(values)
        algo = _algo(values.pop("algo"))
        values["distributed"] = DistributedConfig(**(values.get("distributed") or {}))
        if values.get("init_attractors") is not None:
            values["init_attractors"] = tuple(tuple(point) for point in values["init_attractors"])
        if values.get("robot") is not None:
            values["robot"] = RobotConfig(**values["robot"])
            values["limits"] = Limits(**values["limits"])
        return cls(algo=algo, **values)


def _algo(values: Mapping[str, Any]) -> AlgoConfig | VicesConfig:
    """The algorithm group's settings, by `name` (imogic when absent)."""
    values = dict(values)
    name = values.get("name", "imogic")
    _require(name in ALGOS, "algo.name", name, f"one of {ALGOS}")
    kind = VicesConfig if name == "vices" else AlgoConfig
    _reject_unknown(values, {f.name for f in dataclasses.fields(kind)}, "algo.")
    return kind(**values)


def _reject_unknown(values: Mapping[str, Any], known: set[str], prefix: str) -> None:
    reject_unknown((prefix + key for key in values), (prefix + key for key in known), "config key")



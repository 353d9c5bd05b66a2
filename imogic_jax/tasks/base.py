"""What a task is to imogic_jax: a MuJoCo model, a goal frame and pure maps.

The maps go between the simulator's quantities and the policy's state and force.

Both rollout engines (MJX and native `mujoco.batch`) read the same `Readings` from their
simulators and call the same task functions on them, so a result never depends on how the
physics was stepped. Task methods act on one simulation; the engines `vmap` them. The maps the
executor's real-time loop needs (`observe`, `command`, `hold_model`, `success`,
`position_error`) also take NumPy readings and compute in NumPy (`policy.namespace`), so a robot
runs the same formulas as training without JAX dispatch.
"""

import abc
import dataclasses
from collections.abc import Mapping
from types import MappingProxyType
from typing import Any, NamedTuple

import jax
import mujoco
import numpy as np

from imogic_jax.arrays import Array
from imogic_jax.passivity import HoldModel


class Readings(NamedTuple):
    """Simulator quantities a task reads at a control step, for one simulation."""

    qpos: Array  # (nq,)
    qvel: Array  # (nv,)
    site_pos: Array  # (3,)      world position of the task's control site
    site_rot: Array  # (3, 3)    world orientation of the control site (columns: site axes)
    jacp: Array  # (3, nv)       translational Jacobian of the control site
    jacr: Array  # (3, nv)       rotational Jacobian of the control site
    mass_matrix: Array  # (nv, nv) joint-space inertia M(q)
    bias: Array  # (nv,)         qfrc_bias: Coriolis, centrifugal and gravity forces
    passive: Array  # (nv,)      qfrc_passive: joint damping and the plant's gravity compensation


class Observation(NamedTuple):
    """The policy's view of one simulation: the goal is the origin of `s`."""

    s: Array  # (D,)        position (and XYZ Euler angles) relative to the goal frame
    sd: Array  # (D,)       time derivative of s
    inertia: Array  # (D, D) task-space inertia, for the Lyapunov function V
    jacobian: Array | None = None  # (D, nv) ds/dq where the task computed it (operational space)


@dataclasses.dataclass(frozen=True)
class Timing:
    """Episode timing: `horizon` control steps of `control_dt`, each `num_substeps` physics steps."""

    control_dt: float
    num_substeps: int
    horizon: int

    @property
    def duration(self) -> float:
        """The episode length (s)."""
        return self.control_dt * self.horizon


Wall = tuple[np.ndarray, np.ndarray]  # (centre (2,), half-size (2,)) of a box, in goal coordinates s


def readings_from_mjdata(model: mujoco.MjModel, data: mujoco.MjData, site_id: int) -> Readings:
    """Readings (NumPy, float64) of one simulation; runs the position and velocity stages first."""
    mujoco.mj_fwdPosition(model, data)
    mujoco.mj_fwdVelocity(model, data)
    jacp = np.zeros((3, model.nv))
    jacr = np.zeros((3, model.nv))
    mujoco.mj_jacSite(model, data, jacp, jacr, site_id)
    mass_matrix = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, data, mass_matrix)
    return Readings(
        qpos=data.qpos.copy(),
        qvel=data.qvel.copy(),
        site_pos=data.site_xpos[site_id].copy(),
        site_rot=data.site_xmat[site_id].reshape(3, 3).copy(),
        jacp=jacp,
        jacr=jacr,
        mass_matrix=mass_matrix,
        bias=data.qfrc_bias.copy(),
        passive=data.qfrc_passive.copy(),
    )


def as_jax(readings: Readings) -> Readings:
    """The readings as JAX arrays in JAX's default float type (one copy to the device)."""
    return jax.device_put(readings)


class Task(abc.ABC):
    """A manipulation task.

    Immutable after construction; hashed by identity, so that compiled rollouts can be cached
    per task.

    Subclasses set, in `__init__`: `name`, `model` (the compiled `mujoco.MjModel`), `dim` (D),
    `timing`, `site_id` and `body_id` (the control site and the body that carries it). All
    name-to-id look-ups happen there, never in the methods below.
    """

    name: str
    model: mujoco.MjModel
    dim: int
    timing: Timing
    site_id: int
    body_id: int
    # Constructor options for the starts of free-motion checks (contacts off), e.g. a wider disc.
    free_motion_options: Mapping[str, Any] = {}
    # The executor's default limits for this task (`executor.safety.Limits`): speed (m/s),
    # angular_speed (rad/s), torque (per joint, N m or N) and wrench (|u|), with room above what
    # the policies learned here use.
    safety_limits: Mapping[str, float] = {"speed": 2.0, "angular_speed": 6.0, "torque": 100.0, "wrench": 500.0}
    # The constraint solver MJX runs this task with, where it differs from the MJCF's (which the
    # native engine always uses): `iterations`, `ls_iterations`, `cone` ("pyramidal" or
    # "elliptic"). Chosen by measurement (BENCHMARKS.md): fewer Newton and line-search
    # iterations cost an accelerator far less time, and the success agreement with the native
    # engine must stay within the engines' agreement tests.
    mjx_solver: Mapping[str, Any] = MappingProxyType({})
    # What the MuJoCo Warp engine allocates per simulation: `contacts` and constraint `rows`
    # (contact rows: 2 (condim - 1) each for pyramidal cones, condim for elliptic; plus joint
    # limits). A rollout that reaches either raises instead of dropping contacts.
    warp_capacity: Mapping[str, int] = MappingProxyType({"contacts": 16, "rows": 64})

    @abc.abstractmethod
    def observe(self, readings: Readings) -> Observation:
        """State relative to the goal, its velocity, and the task-space inertia."""

    @abc.abstractmethod
    def command(self, readings: Readings, observation: Observation, wrench: Array) -> Array:
        """Actuator controls (nu,) that apply the policy's `wrench` (D,)."""

    @abc.abstractmethod
    def reward_terms(
        self, observation: Observation, wrench: Array, is_final: Array
    ) -> dict[str, Array]:
        """Weighted reward terms (scalars) of one control step; their sum is the reward."""

    @abc.abstractmethod
    def success(self, observation: Observation) -> Array:
        """Whether the task is achieved at this (final) observation, a boolean scalar."""

    @abc.abstractmethod
    def position_error(self, observation: Observation) -> Array:
        """Distance (m) of the controlled point from the goal, a scalar."""

    @abc.abstractmethod
    def initial_qpos(self) -> np.ndarray:
        """The task's nominal start configuration, (nq,)."""

    @abc.abstractmethod
    def sample_initial_qpos(self, rng: np.random.Generator, num: int) -> np.ndarray:
        """Random valid start configurations around the nominal one, (num, nq)."""

    @abc.abstractmethod
    def validate_initial_qpos(self, qpos: np.ndarray) -> None:
        """Raise ValueError naming the problem if a start configuration (..., nq) is not valid.

        A start is invalid outside the workspace or inside an obstacle.
        """

    def hold_model(self, readings: Readings, observation: Observation, period: float | None = None) -> HoldModel:
        """The predicted joint displacement over one hold of `period` (default: the control period).

        The passivity layer's gate needs it (`imogic_jax.passivity`).
        """
        raise NotImplementedError(f"task {self.name} has no hold model; the passivity layer needs one")

    def applied_torque(self, ctrl: Array) -> Array:
        """The joint torques (nv,) that controls `ctrl` (nu,) apply.

        `ctrl` itself for one gear-1 motor per joint, as every task here has.
        """
        return ctrl

    def inertia_samples(self) -> np.ndarray:
        """Lambda(q) (N, D, D) at N configurations spread over the workspace.

        The hold certificate's (C1) bounds the damping against these (`imogic_jax.hold`).
        """
        raise ValueError(f"task {self.name} has no inertia samples, which the hold certificate needs; "
                         "use stability=continuous, or give the task inertia_samples and goal_inertia")

    def goal_inertia(self) -> np.ndarray:
        """Lambda (D, D) at the goal, where the certificate's local conditions linearise."""
        raise ValueError(f"task {self.name} has no goal inertia, which the hold certificate needs")

    def workspace_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(low, high) (D,) of the box in s the task is meant to stay in; the executor stops outside it."""
        raise NotImplementedError(f"task {self.name} has no workspace bounds, which the executor needs")

    def return_waypoints(self, s: np.ndarray) -> list[np.ndarray]:  # noqa: ARG002 (tasks with obstacles use it)
        """Waypoints (D,) in s of a collision-free way from `s` (D,) back to the start.

        The start itself is excluded. Learning on a robot moves through them between rollouts;
        none by default (a straight way back).
        """
        return []

    def plant_damping(self) -> np.ndarray:
        """The plant's own damping in task space at the goal (D, D), for the held radii; none."""
        return np.zeros((self.dim, self.dim))

    @property
    def walls_in_goal_frame(self) -> list[Wall]:
        """Obstacles a 2-D figure draws, as boxes in the policy's coordinates s; none by default."""
        return []

    def observation_at(self, qpos: np.ndarray, qvel: np.ndarray | None = None) -> Observation:
        """The observation of the configuration `qpos` (nq,) with velocity `qvel` (nv,; rest by default)."""
        data = mujoco.MjData(self.model)
        data.qpos[:] = qpos
        if qvel is not None:
            data.qvel[:] = qvel
        return self.observe(as_jax(readings_from_mjdata(self.model, data, self.site_id)))

    def start_observation(self) -> Observation:
        """The observation at the nominal start, at rest (the informative initialisation's input)."""
        return self.observation_at(self.initial_qpos())

"""What a task is to imogic_jax: a MuJoCo model, a goal frame, and pure JAX maps between the
simulator's quantities and the policy's state and force.

Both rollout engines (MJX and native `mujoco.batch`) read the same `Readings` from their
simulators and call the same task functions on them, so a result never depends on how the
physics was stepped. Task methods act on one simulation; the engines `vmap` them.
"""

import abc
import dataclasses
from typing import NamedTuple

import jax
import mujoco
import numpy as np


class Readings(NamedTuple):
    """Simulator quantities a task reads at a control step, for one simulation."""

    qpos: jax.Array  # (nq,)
    qvel: jax.Array  # (nv,)
    site_pos: jax.Array  # (3,)      world position of the task's control site
    site_rot: jax.Array  # (3, 3)    world orientation of the control site (columns: site axes)
    jacp: jax.Array  # (3, nv)       translational Jacobian of the control site
    jacr: jax.Array  # (3, nv)       rotational Jacobian of the control site
    mass_matrix: jax.Array  # (nv, nv) joint-space inertia M(q)
    bias: jax.Array  # (nv,)         qfrc_bias: Coriolis, centrifugal and gravity forces


class Observation(NamedTuple):
    """The policy's view of one simulation: the goal is the origin of `s`."""

    s: jax.Array  # (D,)        position (and XYZ Euler angles) relative to the goal frame
    sd: jax.Array  # (D,)       time derivative of s
    inertia: jax.Array  # (D, D) task-space inertia, for the Lyapunov function V


@dataclasses.dataclass(frozen=True)
class Timing:
    """Episode timing: `horizon` control steps of `control_dt`, each `num_substeps` physics steps."""

    control_dt: float
    num_substeps: int
    horizon: int

    @property
    def duration(self) -> float:
        return self.control_dt * self.horizon


class Task(abc.ABC):
    """A manipulation task. Immutable after construction; hashed by identity, so that compiled
    rollouts can be cached per task.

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

    @abc.abstractmethod
    def observe(self, readings: Readings) -> Observation:
        """State relative to the goal, its velocity, and the task-space inertia."""

    @abc.abstractmethod
    def command(self, readings: Readings, observation: Observation, wrench: jax.Array) -> jax.Array:
        """Actuator controls (nu,) that apply the policy's `wrench` (D,)."""

    @abc.abstractmethod
    def reward_terms(
        self, observation: Observation, wrench: jax.Array, is_final: jax.Array
    ) -> dict[str, jax.Array]:
        """Weighted reward terms (scalars) of one control step; their sum is the reward."""

    @abc.abstractmethod
    def success(self, observation: Observation) -> jax.Array:
        """Whether the task is achieved at this (final) observation, a boolean scalar."""

    @abc.abstractmethod
    def position_error(self, observation: Observation) -> jax.Array:
        """Distance (m) of the controlled point from the goal, a scalar."""

    @abc.abstractmethod
    def initial_qpos(self) -> np.ndarray:
        """The task's nominal start configuration, (nq,)."""

    @abc.abstractmethod
    def sample_initial_qpos(self, rng: np.random.Generator, num: int) -> np.ndarray:
        """Random valid start configurations around the nominal one, (num, nq)."""

    @abc.abstractmethod
    def validate_initial_qpos(self, qpos: np.ndarray) -> None:
        """Raise ValueError naming the problem if a start configuration (..., nq) is outside the
        workspace or inside an obstacle."""

    def reward(self, observation: Observation, wrench: jax.Array, is_final: jax.Array) -> jax.Array:
        return sum(self.reward_terms(observation, wrench, is_final).values())

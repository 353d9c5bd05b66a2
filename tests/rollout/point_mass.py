"""A tiny `Task` for the rollout tests: a 1 kg sphere on two slide joints in the plane, and a
channel that it must enter.

Gravity is off (a top-down view, as the block task). The channel runs along +x between two
boxes, its entrance at x = 0.2, 5 mm of clearance on either side of the sphere; the goal is
its centre at (0.35, 0) inside it. Starts lie left of the obstacles (x <= 0.15), so a policy
that arrives misaligned hits the face beside the entrance and may stay there, held by
friction: outcomes depend on the impedance, as in the block insertion.
"""

from typing import override

import jax.numpy as jnp
import mujoco
import numpy as np

from imogic_jax.arrays import Array
from imogic_jax.hold import substep_map
from imogic_jax.passivity import HoldModel
from imogic_jax.tasks.base import Observation, Readings, Task, Timing

_XML = """
<mujoco model="point_mass">
  <compiler angle="radian"/>
  <option timestep="0.002" gravity="0 0 0" integrator="implicitfast" cone="elliptic"/>
  <default><geom friction="0.5"/></default>
  <worldbody>
    <geom name="left" type="box" pos="0.3 0.085 0" size="0.1 0.05 0.05"/>
    <geom name="right" type="box" pos="0.3 -0.085 0" size="0.1 0.05 0.05"/>
    <geom name="back" type="box" pos="0.45 0 0" size="0.05 0.135 0.05"/>
    <body name="mass">
      <joint name="x" type="slide" axis="1 0 0" damping="1"/>
      <joint name="y" type="slide" axis="0 1 0" damping="1"/>
      <geom name="sphere" type="sphere" size="0.03" mass="1"/>
      <site name="centre"/>
    </body>
  </worldbody>
  <actuator>
    <motor joint="x"/>
    <motor joint="y"/>
  </actuator>
</mujoco>
"""

GOAL = np.array([0.35, 0.0])
MAX_START_X = 0.15


class PointMass(Task):
    def __init__(self, *, horizon: int = 100):
        self.name = "point_mass"
        self.model = mujoco.MjModel.from_xml_string(_XML)
        self.dim = 2
        self.timing = Timing(control_dt=0.01, num_substeps=5, horizon=horizon)
        self.site_id = self.model.site("centre").id
        self.body_id = self.model.body("mass").id
        # The slides are the axes of s: the hold model is MuJoCo's substeps of a 1 kg mass.
        free, forced = substep_map(np.eye(2), np.diag(self.model.dof_damping), 0.01, 5)
        self._per_velocity, self._per_force = free[:2, 2:], forced[:2]

    @override
    def hold_model(self, readings: Readings, observation: Observation) -> HoldModel:
        dtype = readings.qvel.dtype
        return HoldModel(jnp.asarray(self._per_velocity, dtype) @ readings.qvel, jnp.asarray(self._per_force, dtype),
                         jnp.eye(2, dtype=dtype), jnp.zeros(2, dtype))

    @override
    def observe(self, readings: Readings) -> Observation:
        jacobian = readings.jacp[:2]
        inverse_inertia = jacobian @ jnp.linalg.solve(readings.mass_matrix, jacobian.T)
        return Observation(
            s=readings.site_pos[:2] - GOAL,
            sd=jacobian @ readings.qvel,
            inertia=jnp.linalg.inv(inverse_inertia),
        )

    @override
    def command(self, readings: Readings, observation: Observation, wrench: Array):
        return readings.jacp[:2].T @ wrench + readings.bias

    @override
    def reward_terms(self, observation: Observation, wrench: Array, is_final: Array):
        distance = jnp.linalg.norm(observation.s)
        return {
            "distance": -jnp.where(is_final, 20.0, 1.0) * distance,
            "force": -1e-6 * jnp.sum(wrench**2),
        }

    @override
    def success(self, observation: Observation) -> Array:
        return self.position_error(observation) < 0.01

    @override
    def position_error(self, observation: Observation) -> Array:
        return jnp.linalg.norm(observation.s)

    @override
    def initial_qpos(self) -> np.ndarray:
        return np.array([0.0, 0.1])

    @override
    def sample_initial_qpos(self, rng: np.random.Generator, num: int) -> np.ndarray:
        return self.initial_qpos() + rng.uniform([-0.1, -0.25], [0.1, 0.05], size=(num, 2))

    @override
    def validate_initial_qpos(self, qpos: np.ndarray) -> None:
        qpos = np.asarray(qpos)
        if qpos.shape[-1:] != (2,):
            raise ValueError(f"a point-mass configuration is (x, y), got shape {qpos.shape}")
        if not np.all(np.isfinite(qpos)):
            raise ValueError("initial positions must be finite")
        if np.any(qpos[..., 0] > MAX_START_X):
            raise ValueError(f"starts must lie left of the channel, x <= {MAX_START_X}")

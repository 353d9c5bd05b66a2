"""The 2-D block insertions of Khader et al., section V-A (Tasks 1, 2 and 3).

A 2 kg block, moved in the plane by a force `u` (N) along x and y, is to be pushed into a slot
between three walls. The state `s` is the block centre relative to the goal (the fully
inserted position), so the policy's goal is the origin.

| task | start (m)     | clearance | episode | path                                      |
|------|---------------|-----------|---------|-------------------------------------------|
| 1    | (0.10, 0.20)  | 0.5 mm    | 1 s     | diagonally down to the slot mouth         |
| 2    | (0.40, -0.70) | 2 mm      | 2 s     | round the lower wall, then into the slot  |
| 3    | (0.90, -0.30) | 2 mm      | 2 s     | round the back wall and the lower wall    |

Geometry and contact settings are in `assets/block_insertion.xml` (why each setting, there).
"""

import dataclasses
from pathlib import Path
from types import MappingProxyType
from typing import override

import jax.numpy as jnp
import mujoco
import numpy as np

from imogic_jax.arrays import Array
from imogic_jax.hold import substep_map
from imogic_jax.passivity import HoldModel
from imogic_jax.policy import namespace
from imogic_jax.tasks.base import Observation, Readings, Task, Timing, Wall
from imogic_jax.tasks.rewards import RewardWeights, final_factor, force_cost, log_shaped_cost

MODEL_PATH = Path(__file__).parent / "assets" / "block_insertion.xml"

CONTROL_DT = 0.01  # s: the paper's 100 Hz control
GOAL = (0.40, -0.10)  # block centre fully inserted (m)
BLOCK_HALF_WIDTH = 0.05  # m, along x (the insertion direction)
SUCCESS_TOLERANCE = 0.01  # m: 10 mm from the goal is at least 90% of the slot depth inside

# Block half-size along y: the slot is 0.10 m wide.
BLOCK_HALF_HEIGHT = {1: 0.04975, 2: 0.049, 3: 0.049}  # 0.5 mm and 2 mm total clearance
START = {1: (0.10, 0.20), 2: (0.40, -0.70), 3: (0.90, -0.30)}
HORIZON = {1: 100, 2: 200, 3: 200}  # control steps: 1 s and 2 s

# Where a start may lie (block centre, m): the walls' surroundings, with at least 0.3 m to spare
# around each task's start.
WORKSPACE_LOW = (-0.20, -1.00)
WORKSPACE_HIGH = (1.20, 0.60)
# Waypoints (block centre, m) of a collision-free way back from the slot to each task's start:
# out of the slot, then around the lower wall (Task 2) and the back wall (Task 3).
RETURN_PATH = {1: ((0.25, -0.10),), 2: ((0.25, -0.10), (0.20, -0.55)),
               3: ((0.25, -0.10), (0.20, -0.55), (0.75, -0.55))}

WALLS = ("upper_wall", "lower_wall", "back_wall")


@dataclasses.dataclass(frozen=True)
class BlockReward(RewardWeights):
    """Weights of the block's per-step reward (`rewards.RewardWeights`), a negative cost.

        r = -c shape(d) - force_weight |u|^2,    c = final_weight at the last step, else 1

    with `d` the distance (m) of the block centre from the goal and `u` the force (N).

    The paper states "Euclidean distance plus quadratic action cost" without weights. `shape`
    and the x20 at the last step are the authors' peg-in-hole reward, applied to the block:
    with these weights and `1e-6 |u|^2`, a NumPy prototype of the method learned the paper's
    Tasks 1 and 2; plain distance with `1e-4 |u|^2` learned nothing, because the force cost
    punished the stiffness an insertion needs (docs/tasks.md). With `1e-6`, a 100 N push costs
    0.01 per step against 4.8 for being 10 mm off. Checked on this model with a NumPy version of
    the method (15 samples, 50 iterations, 10 seeds; mean success over the last 5 iterations):
    Task 1 (K = 1) 0.70, Task 2 (K = 8) 0.59, single seeds ranging from 0 to 1; with
    final_weight 1 (no terminal emphasis), 0.67 and 0.48.
    """


class BlockInsertion(Task):
    """Task `variant` (1, 2 or 3) of the paper's 2-D block insertion.

    Args:
      variant: 1 (0.5 mm clearance, 1 s), 2 or 3 (2 mm clearance, 2 s); see the module table.
      reward: weights of the reward terms.
      start_radius: radius (m) of the disc around the nominal start from which
        `sample_initial_qpos` draws.
      num_substeps: physics steps per 10 ms control step; None keeps the model's 2 ms step (5).
        Changing it changes only the timestep, not the contact parameters (for convergence
        checks).
    """

    free_motion_options = {"start_radius": 0.3}  # free-motion checks start up to 0.3 m away
    # Learned Task 1 policies push with up to about 900 N and hit the slot at up to 12 m/s.
    safety_limits = {"speed": 20.0, "angular_speed": 1.0, "torque": 2000.0, "wrench": 2000.0}
    # MJX with 4 Newton and 8 line-search iterations and pyramidal cones: the native engine's
    # success on 96 of 96 contact-rich rollouts (the sets of tests/rollout/test_block.py) and on
    # every rollout of benchmarks.throughput's policy sets, several times faster than the MJCF's
    # 20 / 50 / elliptic (BENCHMARKS.md).
    mjx_solver = MappingProxyType({"iterations": 4, "ls_iterations": 8, "cone": "pyramidal"})

    def __init__(
        self,
        variant: int,
        *,
        reward: BlockReward = BlockReward(),
        start_radius: float = 0.05,
        num_substeps: int | None = None,
        contacts: bool = True,
    ):
        if isinstance(variant, bool) or variant not in START:
            raise ValueError(f"block insertion variant must be 1, 2 or 3, got {variant!r}")
        if not start_radius >= 0.0:
            raise ValueError(f"start_radius must be >= 0 (m), got {start_radius}")
        spec = mujoco.MjSpec.from_file(str(MODEL_PATH))
        half_height = BLOCK_HALF_HEIGHT[variant]
        spec.geom("block").size = [BLOCK_HALF_WIDTH, half_height, spec.geom("block").size[2]]
        if num_substeps is None:
            num_substeps = round(CONTROL_DT / spec.option.timestep)
        elif not (isinstance(num_substeps, int) and num_substeps >= 1):
            raise ValueError(f"num_substeps must be a positive int, got {num_substeps!r}")
        spec.option.timestep = CONTROL_DT / num_substeps
        if not contacts:  # free motion: the walls stay in the picture but nothing collides
            spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
        self.model = spec.compile()

        self.variant = variant
        self.name = f"block_task{variant}"
        self.dim = 2
        self.timing = Timing(
            control_dt=CONTROL_DT, num_substeps=num_substeps, horizon=HORIZON[variant]
        )
        self.site_id = self.model.site("block_centre").id
        self.body_id = self.model.body("block").id
        self.reward_weights = reward
        self.start_radius = start_radius
        self.goal = np.array(GOAL)
        self.block_half_size = np.array([BLOCK_HALF_WIDTH, half_height])
        # Each wall as the box its block centre must stay out of: the wall grown by the block.
        self._keep_out = {
            wall: (
                self.model.geom(wall).pos[:2].copy(),
                self.model.geom(wall).size[:2] + self.block_half_size,
            )
            for wall in WALLS
        }
        # The hold model is exact: the slide joints are the axes of s, with a constant inertia
        # (mass and armature) and joint damping, integrated as MuJoCo's implicitfast does.
        data = mujoco.MjData(self.model)
        mujoco.mj_forward(self.model, data)
        self._inertia = np.zeros((self.model.nv, self.model.nv))
        mujoco.mj_fullM(self.model, data, self._inertia)
        self._plant_damping = np.diag(self.model.dof_damping)
        self._hold_maps: dict[float, tuple[np.ndarray, np.ndarray]] = {}
        self._hold_map(CONTROL_DT)

    def _hold_map(self, period: float) -> tuple[np.ndarray, np.ndarray]:
        """The displacement per unit velocity (2, 2) and per unit force (2, 2) over a hold of `period`.

        The period must be a whole number of the model's physics steps.
        """
        if period not in self._hold_maps:
            step = self.model.opt.timestep
            substeps = round(period / step)
            if substeps < 1 or abs(substeps * step - period) > 1e-9 * period:
                raise ValueError(f"hold period {period} s is not allowed; allowed: a whole number of the "
                                 f"{step} s physics step")
            free, forced = substep_map(self._inertia, self._plant_damping, period, substeps)
            self._hold_maps[period] = (free[:2, 2:], forced[:2])
        return self._hold_maps[period]

    @override
    def hold_model(self, readings: Readings, observation: Observation, period: float | None = None) -> HoldModel:
        """Exact in free motion: MuJoCo's implicitfast substeps of the block over the period."""
        per_velocity, per_force = self._hold_map(CONTROL_DT if period is None else period)
        qvel = readings.qvel
        xp, dtype = namespace(qvel), qvel.dtype
        return HoldModel(
            drift=xp.asarray(per_velocity, dtype) @ qvel,
            response=xp.asarray(per_force, dtype),
            jacobian=xp.eye(2, dtype=dtype),
            torque_offset=xp.zeros(2, dtype),
        )

    @override
    def workspace_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """The block centre's workspace relative to the goal (m), (2,) each."""
        return np.asarray(WORKSPACE_LOW) - self.goal, np.asarray(WORKSPACE_HIGH) - self.goal

    @override
    def return_waypoints(self, s: np.ndarray) -> list[np.ndarray]:
        """The task's way back (`RETURN_PATH`), from the waypoint nearest to `s` on.

        None when the start is nearer than every waypoint.
        """
        path = [np.asarray(point) - self.goal for point in RETURN_PATH[self.variant]]
        start = self.initial_qpos() - self.goal
        distances = [np.linalg.norm(point - s) for point in path]
        if np.linalg.norm(start - s) <= min(distances):
            return []
        return path[int(np.argmin(distances)):]

    @override
    def inertia_samples(self) -> np.ndarray:
        """M = 2.04 I kg (block and armature), the same everywhere: (1, 2, 2)."""
        return self._inertia[None].copy()

    @override
    def goal_inertia(self) -> np.ndarray:
        """M = 2.04 I kg."""
        return self._inertia.copy()

    @override
    def plant_damping(self) -> np.ndarray:
        """The slide joints' damping, 1 N s/m per axis."""
        return self._plant_damping.copy()

    @property
    @override
    def walls_in_goal_frame(self) -> list[Wall]:
        """Each wall as (centre (2,), half-size (2,)) in the policy's coordinates s (for plots)."""
        return [
            (self.model.geom(wall).pos[:2] - self.goal, self.model.geom(wall).size[:2].copy())
            for wall in WALLS
        ]

    # -- the policy's view ------------------------------------------------------------------

    @override
    def observe(self, readings: Readings) -> Observation:
        # The slide joints are the x and y axes (site Jacobian = identity), so the task-space
        # inertia is the joint-space one: block mass plus joint armature on the diagonal.
        xp = namespace(readings.site_pos)
        return Observation(
            s=readings.site_pos[:2] - xp.asarray(self.goal, readings.site_pos.dtype),
            sd=readings.jacp[:2] @ readings.qvel,
            inertia=readings.mass_matrix,
        )

    @override
    def command(self, readings: Readings, observation: Observation, wrench: Array) -> Array:
        return wrench  # motors of gear 1 on the x and y slides: ctrl is the force in N

    # -- reward and outcome -----------------------------------------------------------------

    @override
    def reward_terms(
        self, observation: Observation, wrench: Array, is_final: Array
    ) -> dict[str, Array]:
        weights = self.reward_weights
        return {
            "distance": -final_factor(weights, is_final) * log_shaped_cost(jnp.sum(observation.s**2), weights),
            "force": -force_cost(wrench, weights),
        }

    @override
    def position_error(self, observation: Observation) -> Array:
        return namespace(observation.s).linalg.norm(observation.s)

    @override
    def success(self, observation: Observation) -> Array:
        return self.position_error(observation) <= SUCCESS_TOLERANCE

    # -- start states -----------------------------------------------------------------------

    @override
    def initial_qpos(self) -> np.ndarray:
        return np.array(START[self.variant])  # qpos is the block centre: the body is at the origin

    @override
    def sample_initial_qpos(self, rng: np.random.Generator, num: int) -> np.ndarray:
        """Starts drawn uniformly from the disc of `start_radius` around the nominal one; (num, 2).

        Starts that overlap a wall or leave the workspace are drawn again.
        """
        nominal = self.initial_qpos()
        accepted = np.empty((0, 2))
        while len(accepted) < num:
            radius = self.start_radius * np.sqrt(rng.uniform(size=num))
            angle = rng.uniform(0.0, 2.0 * np.pi, size=num)
            candidates = nominal + radius[:, None] * np.stack([np.cos(angle), np.sin(angle)], -1)
            valid = self._in_workspace(candidates) & ~np.any(self._overlaps(candidates), axis=0)
            accepted = np.concatenate([accepted, candidates[valid]])
        return accepted[:num]

    @override
    def validate_initial_qpos(self, qpos: np.ndarray) -> None:
        qpos = np.asarray(qpos, dtype=float)
        if qpos.ndim == 0 or qpos.shape[-1] != self.model.nq:
            raise ValueError(
                f"{self.name} start qpos must have shape (..., 2): the block centre (x, y) in m; "
                f"got shape {qpos.shape}"
            )
        positions = qpos.reshape(-1, 2)
        if not np.all(np.isfinite(positions)):
            bad = positions[~np.all(np.isfinite(positions), axis=-1)][0]
            raise ValueError(f"{self.name} start {_format(bad)} is not finite")
        outside = ~self._in_workspace(positions)
        if np.any(outside):
            (low_x, low_y), (high_x, high_y) = WORKSPACE_LOW, WORKSPACE_HIGH
            raise ValueError(
                f"{self.name} start {_format(positions[outside][0])} is outside the workspace: "
                f"the block centre must lie within {low_x:.2f} <= x <= {high_x:.2f}, "
                f"{low_y:.2f} <= y <= {high_y:.2f} (m)"
            )
        overlaps = self._overlaps(positions)  # (num_walls, num_positions)
        if np.any(overlaps):
            wall_index, position_index = np.argwhere(overlaps)[0]
            wall = WALLS[wall_index]
            (centre_x, centre_y), (reach_x, reach_y) = self._keep_out[wall]
            raise ValueError(
                f"{self.name} start {_format(positions[position_index])} puts the block inside "
                f"the {wall.replace('_', ' ')}: its centre must stay outside "
                f"{centre_x - reach_x:.5f} < x < {centre_x + reach_x:.5f}, "
                f"{centre_y - reach_y:.5f} < y < {centre_y + reach_y:.5f} (m)"
            )

    def _in_workspace(self, positions: np.ndarray) -> np.ndarray:
        return np.all((positions >= WORKSPACE_LOW) & (positions <= WORKSPACE_HIGH), axis=-1)

    def _overlaps(self, positions: np.ndarray) -> np.ndarray:
        """Whether the block at each position (num, 2) overlaps each wall: (num_walls, num).

        Touching is allowed (the goal touches the back wall); 1 nm absorbs rounding.
        """
        return np.stack(
            [
                np.all(np.abs(positions - centre) < reach - 1e-9, axis=-1)
                for centre, reach in self._keep_out.values()
            ]
        )


def _format(position: np.ndarray) -> str:
    return f"(x, y) = ({position[0]:.4f}, {position[1]:.4f}) m"

"""The 7-DOF peg-in-hole task of Khader et al. (RA-L 2021, sec. V-B).

A Panda-like arm (`assets/arm7.xml`) holds a cylindrical peg (radius 24 mm, 50 mm long) pointing
down, 10 cm to the side of and 5 cm above a square hole (inner half-width 25 mm, 30 mm deep), and
must insert it at least 20 mm within 2 s at 100 Hz. The policy acts in operational space
(`operational_space.py`): s is the peg tip's position and XYZ Euler angles relative to a goal
frame at the centre of the hole's bottom, with the world's axes (z up), so that the nominal
peg-down orientation has Euler angles 0.
"""

import dataclasses
from pathlib import Path
from types import MappingProxyType
from typing import override

import jax.numpy as jnp
import mujoco
import numpy as np

from imogic_jax.arrays import Array
from imogic_jax.passivity import HoldModel
from imogic_jax.policy import IMogicParams, namespace
from imogic_jax.tasks import operational_space
from imogic_jax.tasks.base import Observation, Readings, Task, Timing
from imogic_jax.tasks.rewards import RewardWeights, final_factor, force_cost, log_shaped_cost

ASSET = Path(__file__).parent / "assets" / "arm7.xml"

_WALLS = ("wall_px", "wall_nx", "wall_py", "wall_ny")


@dataclasses.dataclass(frozen=True)
class PegReward(RewardWeights):
    """Weights of the authors' peg reward (`rewards.RewardWeights`, after Levine et al. 2016).

        r = -c [shape(|position error|) + shape(|Euler angles|)] - velocity_weight |sd|^2
            - force_weight |u|^2,    c = final_weight at the last step, else 1,

    distances in m and rad, sd in m/s and rad/s, the wrench u in N and N m.
    """

    force_weight: float = 0.01
    velocity_weight: float = 0.1


class PegInHole(Task):
    """Peg-in-hole with a 7-DOF arm in operational space (D = 6).

    Args:
      reward: the reward weights.
      timestep: the physics step (s); it must divide the 10 ms control period and be at most
        2 ms, so that the contacts' 4 ms solref time constant spans two steps or more.
      null_space_gain: decay rate (1/s) of the arm's null-space (self-motion) velocity under the
        controller's null-space damping; 10/s settles the elbow in about 0.3 s and, times the
        10 ms control period, stays far below the zero-order hold's stability limit of 2.

    The task-space inertia Lambda of `start_observation()` couples translation and rotation
    strongly at the peg tip (Lambda_xx = 10 kg, but a force along x meets an apparent inertia
    1 / (Lambda^-1)_xx = 2.1 kg). Per-axis critical damping from the diagonal of Lambda therefore
    overdamps in the sense that matters under the 10 ms zero-order hold: with isotropic 2000 N/m
    it gives dt * max eig(Lambda^-1 D) = 2.06 > 2 and the arm goes unstable; from the apparent
    inertias it is 1.09.
    """

    control_dt = 0.01
    horizon = 200
    # The peg's mesh against four walls and the floor of the hole, elliptic cones (3 rows each).
    warp_capacity = MappingProxyType({"contacts": 32, "rows": 128})
    success_depth = 0.02  # m below the hole's rim
    # Nominal start of the peg tip relative to the centre of the hole's rim (m, goal-frame axes).
    start_offset = (0.0, 0.10, 0.05)
    # sample_initial_qpos draws the tip uniformly within +- this box (m) around the nominal start.
    start_half_size = (0.02, 0.02, 0.02)
    # validate_initial_qpos's workspace: the tip's goal-frame position within this box (m; z = 0
    # is the hole's bottom and the table top) and every Euler angle within +- pi/4, well inside
    # the +- pi/2 where the Euler-angle rate map is invertible.
    workspace_low = (-0.2, -0.2, 0.0)
    workspace_high = (0.2, 0.2, 0.25)
    workspace_max_angle = np.pi / 4
    # The IK's preferred posture in the null space: elbow up, wrist above the peg.
    rest_posture = (0.0, -0.3, 0.0, -2.2, 0.0, 1.9, 0.0)

    def __init__(
        self,
        *,
        reward: PegReward = PegReward(),
        timestep: float = 0.002,
        null_space_gain: float = 10.0,
        contacts: bool = True,
    ):
        num_substeps = round(self.control_dt / timestep) if timestep > 0.0 else 0
        if not 0.0 < timestep <= 0.002 or abs(num_substeps * timestep - self.control_dt) > 1e-12:
            raise ValueError(
                f"timestep {timestep} s must divide the control period {self.control_dt} s and be"
                " at most 0.002 s (the contacts' solref time constant is 0.004 s)"
            )
        self.name = "peg_in_hole"
        self.reward_weights = reward
        self.null_space_gain = null_space_gain
        self.model = mujoco.MjModel.from_xml_path(str(ASSET))
        self.model.opt.timestep = timestep
        if not contacts:  # free motion: the hole and the table stay in the picture, nothing collides
            self.model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
        self.dim = 6
        self.timing = Timing(
            control_dt=self.control_dt, num_substeps=num_substeps, horizon=self.horizon
        )
        self.site_id = self.model.site("peg_tip").id
        self.body_id = int(self.model.site_bodyid[self.site_id])
        self._joint_range = self.model.jnt_range.copy()  # (nq, 2): every joint is a limited hinge

        data = mujoco.MjData(self.model)
        mujoco.mj_kinematics(self.model, data)
        goal_id = self.model.site("goal").id
        self.goal = operational_space.GoalFrame(
            position=data.site_xpos[goal_id].copy(),
            rotation=data.site_xmat[goal_id].reshape(3, 3).copy(),
        )
        walls = [self.model.geom(name).id for name in _WALLS]
        # The walls are boxes aligned with the goal frame: the opening's half-width is the
        # inner faces' distance from the hole's axis, the depth the walls' top above the goal.
        centres = (data.geom_xpos[walls] - self.goal.position) @ self.goal.rotation
        half_sizes = self.model.geom_size[walls]
        self.hole_half_width = float(np.min(np.max(np.abs(centres[:, :2]) - half_sizes[:, :2], 1)))
        self.hole_depth = float(np.max(centres[:, 2] + half_sizes[:, 2]))

        rim = self.goal.position + self.goal.rotation @ np.array([0.0, 0.0, self.hole_depth])
        self._start_tip = rim + self.goal.rotation @ np.asarray(self.start_offset)
        self._initial_qpos = self.solve_ik(self._start_tip, start=np.asarray(self.rest_posture))
        self.validate_initial_qpos(self._initial_qpos)
        self._inertia_samples: np.ndarray | None = None

    # ---- the policy's interface -------------------------------------------------------------

    @override
    def observe(self, readings: Readings) -> Observation:
        task = operational_space.task_space(readings, self.goal)
        return Observation(s=task.s, sd=task.sd, inertia=task.inertia, jacobian=task.jacobian)

    @override
    def command(self, readings: Readings, observation: Observation, wrench: Array) -> Array:
        """Motor controls (nu = nv, gear 1): tau = J_A^T u - k_N M qd_N (gravity: the plant's)."""
        jacobian = self._jacobian(readings, observation)
        return operational_space.joint_torque(
            readings, jacobian, observation.inertia, wrench, null_space_gain=self.null_space_gain
        )

    @override
    def hold_model(self, readings: Readings, observation: Observation, period: float | None = None) -> HoldModel:
        """First order with M(q) frozen over the period (default: the control period).

        dq = T qd + (T^2 / 2) M^-1 (tau - bias + passive), tau = J_A^T u + tau_N; the gate's
        misprediction is O(T^3), and the tank books it.
        """
        jacobian = self._jacobian(readings, observation)
        null_space = operational_space.null_space_damping(
            readings, jacobian, observation.inertia, gain=self.null_space_gain)
        period = self.control_dt if period is None else period
        solve = operational_space.cholesky_solver(readings.mass_matrix)
        acceleration = solve(null_space - readings.bias + readings.passive)
        return HoldModel(
            drift=period * readings.qvel + 0.5 * period**2 * acceleration,
            response=0.5 * period**2 * solve(jacobian.T),
            jacobian=jacobian,
            torque_offset=null_space,
        )

    def axis_spring_damper(self, translation, rotation: float) -> IMogicParams:
        """A fixed spring-damper about the goal (K = 0), the scripted policy of the contact tests.

        S0 = diag(translation (3,), N/m; rotation x 3, N m/rad) and D0 critically damped per axis
        for the apparent inertia 1 / (Lambda^-1)_ii at the start (the inertia a force along axis i
        meets; Lambda_ii overstates it, and its critical damping exceeds the 100 Hz hold's limit).
        Laterally stiff, vertically soft springs insert the peg; an isotropic one lands it on the
        rim (docs/tasks.md).
        """
        stiffness = np.array([*translation, rotation, rotation, rotation], np.float64)
        apparent = 1.0 / np.diag(np.linalg.inv(self.start_observation().inertia))
        return IMogicParams(
            base_stiffness=np.diag(stiffness).astype(np.float32),
            base_damping=np.diag(2.0 * np.sqrt(stiffness * apparent)).astype(np.float32),
            stiffness=np.zeros((0, 6, 6), np.float32),
            damping=np.zeros((0, 6, 6), np.float32),
            attractors=np.zeros((0, 6), np.float32),
            sharpness=np.zeros((0,), np.float32),
        )

    def _jacobian(self, readings: Readings, observation: Observation) -> Array:
        if observation.jacobian is not None:
            return observation.jacobian
        return operational_space.analytic_jacobian(readings, self.goal, observation.s[3:])

    @override
    def workspace_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """The tip's workspace box in the goal frame (m) and +-`workspace_max_angle` (rad), (6,) each."""
        angle = np.full(3, self.workspace_max_angle)
        return (np.concatenate([self.workspace_low, -angle]), np.concatenate([self.workspace_high, angle]))

    @override
    def return_waypoints(self, s: np.ndarray) -> list[np.ndarray]:
        """Straight up to the start's height, upright (out of the hole first), when below it."""
        start = np.asarray(self._start_tip - self.goal.position) @ self.goal.rotation
        if s[2] >= start[2]:
            return []
        return [np.array([s[0], s[1], start[2], 0.0, 0.0, 0.0])]

    @override
    def inertia_samples(self) -> np.ndarray:
        """Lambda(q) (33, 6, 6) at the start and at 32 configurations in the workspace box.

        The tip is uniform in the box, the peg pointing down (IK); computed once, on first use,
        in about 1 s.
        """
        if self._inertia_samples is None:
            rng = np.random.default_rng(0)
            offsets = rng.uniform(self.workspace_low, self.workspace_high, size=(32, 3))
            targets = self.goal.position + offsets @ np.asarray(self.goal.rotation).T
            configurations = [self.initial_qpos(), *(self.solve_ik(target) for target in targets)]
            self._inertia_samples = np.array([np.asarray(self.observation_at(q).inertia, np.float64)
                                              for q in configurations])
        return self._inertia_samples.copy()

    @override
    def goal_inertia(self) -> np.ndarray:
        """Lambda with the tip at the goal (the hole's bottom), pointing down (IK)."""
        goal_qpos = self.solve_ik(np.asarray(self.goal.position))
        return np.asarray(self.observation_at(goal_qpos).inertia, np.float64)

    @override
    def reward_terms(
        self, observation: Observation, wrench: Array, is_final: Array
    ) -> dict[str, Array]:
        weights = self.reward_weights
        final = final_factor(weights, is_final)
        return {
            "position": -final * log_shaped_cost(jnp.sum(observation.s[:3] ** 2), weights),
            "rotation": -final * log_shaped_cost(jnp.sum(observation.s[3:] ** 2), weights),
            "velocity": -weights.velocity_weight * jnp.sum(observation.sd**2),
            "force": -force_cost(wrench, weights),
        }

    def insertion_depth(self, observation: Observation) -> Array:
        """Depth (m) of the peg tip below the hole's rim; negative above it."""
        return self.hole_depth - observation.s[2]

    @override
    def success(self, observation: Observation) -> Array:
        """Inserted at least 20 mm: the tip that deep below the rim and within the opening.

        A tip below the rim's height outside the walls is on the table, not in the hole.
        """
        xp = namespace(observation.s)
        inside = xp.all(xp.abs(observation.s[:2]) <= self.hole_half_width)
        return inside & (self.insertion_depth(observation) >= self.success_depth)

    @override
    def position_error(self, observation: Observation) -> Array:
        return namespace(observation.s).linalg.norm(observation.s[:3])

    # ---- start states -----------------------------------------------------------------------

    @override
    def initial_qpos(self) -> np.ndarray:
        """The peg pointing down, 10 cm beside (+y) and 5 cm above the rim's centre; (nq,).

        Solved by IK at construction.
        """
        return self._initial_qpos.copy()

    @override
    def sample_initial_qpos(self, rng: np.random.Generator, num: int) -> np.ndarray:
        """The peg pointing down, its tip uniform in +- `start_half_size` around the start; (num, nq).

        Each is solved by IK from `initial_qpos()`.
        """
        half = np.asarray(self.start_half_size)
        offsets = rng.uniform(-half, half, size=(num, 3))  # goal-frame axes
        targets = self._start_tip + offsets @ self.goal.rotation.T
        qpos = np.stack([self.solve_ik(target) for target in targets])
        self.validate_initial_qpos(qpos)
        return qpos

    @override
    def validate_initial_qpos(self, qpos: np.ndarray) -> None:
        """Raise ValueError naming a problem found in start configurations (..., nq).

        The problems, checked in this order over all configurations: a joint outside its range,
        the peg penetrating a wall or the table, the tip outside the workspace box
        (`workspace_low`, `workspace_high`, `workspace_max_angle`). Each distinct configuration is
        checked once, so a batch of copies of one start (as the trainer rolls out) costs one
        forward of the kinematics and collision; the error names a row where the problem occurs.
        """
        qpos = np.asarray(qpos, dtype=float)
        nq = self.model.nq
        if qpos.shape[-1:] != (nq,):
            raise ValueError(f"initial qpos must have shape (..., {nq}), got {qpos.shape}")
        flat = qpos.reshape(-1, nq)
        if not np.all(np.isfinite(flat)):
            raise ValueError("initial qpos must be finite")
        distinct, first_rows = np.unique(flat, axis=0, return_index=True)
        in_row_order = np.argsort(first_rows)
        distinct, first_rows = distinct[in_row_order], first_rows[in_row_order]  # (M, nq), (M,)
        low, high = self._joint_range.T
        outside = (distinct < low) | (distinct > high)  # (M, nq)
        if outside.any():
            index = np.flatnonzero(outside.any(axis=1))[0]
            j = np.flatnonzero(outside[index])[0]
            raise ValueError(
                f"initial qpos #{first_rows[index]}: joint{j + 1} = {distinct[index, j]:.4f} rad is "
                f"outside its range [{low[j]:.4f}, {high[j]:.4f}]"
            )
        tip_positions, tip_rotations = self._tips_in_free_space(distinct, first_rows)
        self._check_workspace(tip_positions, tip_rotations, first_rows)

    def _tips_in_free_space(self, distinct: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The tip site's positions (M, 3) and rotations (M, 3, 3) at configurations (M, nq).

        Raises ValueError if the peg penetrates a wall or the table at one (`rows`: their row numbers).
        """
        data = mujoco.MjData(self.model)
        positions = np.empty((len(distinct), 3))
        rotations = np.empty((len(distinct), 3, 3))
        for index, q in enumerate(distinct):
            data.qpos[:] = q
            mujoco.mj_fwdPosition(self.model, data)
            depths = -data.contact.dist[: data.ncon]  # (ncon,)
            if np.any(depths > 0.0):
                deepest = int(np.argmax(depths))
                names = [self.model.geom(g).name for g in data.contact.geom[deepest]]
                raise ValueError(
                    f"initial qpos #{rows[index]}: the peg penetrates {names[1 - names.index('peg')]} by "
                    f"{depths[deepest] * 1e3:.2f} mm; start it in free space"
                )
            positions[index] = data.site_xpos[self.site_id]
            rotations[index] = data.site_xmat[self.site_id].reshape(3, 3)
        return positions, rotations

    def _check_workspace(self, tip_positions: np.ndarray, tip_rotations: np.ndarray, rows: np.ndarray) -> None:
        """Raise ValueError if a tip (positions (M, 3), rotations (M, 3, 3)) is outside the workspace box."""
        positions = (tip_positions - self.goal.position) @ self.goal.rotation  # (M, 3), goal frame
        angles = operational_space.euler_xyz(self.goal.rotation.T @ tip_rotations)  # (M, 3)
        low, high = np.asarray(self.workspace_low), np.asarray(self.workspace_high)
        outside = np.any((positions < low) | (positions > high), axis=1)
        if outside.any():
            index = np.flatnonzero(outside)[0]
            raise ValueError(
                f"initial qpos #{rows[index]}: the peg tip at {np.round(positions[index], 4).tolist()} m "
                f"(goal frame) is outside the workspace box {list(self.workspace_low)} .. "
                f"{list(self.workspace_high)}"
            )
        tilted = np.any(np.abs(angles) > self.workspace_max_angle, axis=1)
        if tilted.any():
            index = np.flatnonzero(tilted)[0]
            raise ValueError(
                f"initial qpos #{rows[index]}: the peg's XYZ Euler angles {np.round(angles[index], 3).tolist()} "
                f"rad exceed +-{self.workspace_max_angle:.4f} rad from pointing down"
            )

    def solve_ik(self, tip_position: Array, *, start: Array | None = None) -> np.ndarray:
        """Joint positions (nq,) that put the peg tip at `tip_position` (3,), pointing down.

        The orientation is the goal frame's; the result is not checked for validity.

        Damped least squares on the 6-D pose error plus a step towards `rest_posture` projected
        onto the Jacobian's null space, from `start` (default: `initial_qpos()`); deterministic,
        about 30 iterations from a nearby start. Joint limits are enforced by clipping.
        """
        model, site = self.model, self.site_id
        data = mujoco.MjData(model)
        jacp, jacr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
        target_rot = self.goal.rotation
        rest = np.asarray(self.rest_posture)
        q = (self._initial_qpos if start is None else np.asarray(start, dtype=float)).copy()
        for _ in range(200):
            data.qpos[:] = q
            mujoco.mj_kinematics(model, data)
            mujoco.mj_comPos(model, data)
            mujoco.mj_jacSite(model, data, jacp, jacr, site)
            rot = data.site_xmat[site].reshape(3, 3)
            error = np.concatenate(
                [
                    tip_position - data.site_xpos[site],
                    0.5 * np.sum(np.cross(rot.T, target_rot.T), axis=0),
                ]
            )
            jac = np.vstack([jacp, jacr])
            step = jac.T @ np.linalg.solve(jac @ jac.T + 1e-6 * np.eye(6), error)
            null = np.eye(model.nv) - np.linalg.pinv(jac) @ jac
            step += null @ (0.5 * (rest - q))
            q = np.clip(q + step, *self._joint_range.T)
            if np.linalg.norm(step) < 1e-9:
                return q
        raise RuntimeError(f"IK for the peg tip at {tip_position} did not converge: {error}")

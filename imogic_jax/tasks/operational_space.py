"""Operational-space kinematics and control of a redundant arm relative to a fixed goal frame.

Siciliano, Sciavicco, Villani, Oriolo, "Robotics: Modelling, Planning and Control", Springer
2009: sec. 3.6 (the analytic Jacobian and the Euler-angle rate map), sec. 7.8 and 9.2.2
(operational-space dynamics and control in the goal frame).

The task state is the pose of a control site relative to the goal frame,

    s = [R_g^T (p - p_g); phi],   phi = XYZ Euler angles of R_g^T R          (D = 6)

with R_g^T R = Rx(phi_1) Ry(phi_2) Rz(phi_3). Its rate is sd = J_A(q) qd with the analytic
Jacobian J_A = [R_g^T J_p; T(phi)^-1 R_g^T J_r], where T maps Euler rates to the angular
velocity expressed in the goal frame (sec. 3.6), and the task-space inertia is
Lambda = (J_A M^-1 J_A^T)^-1 (sec. 7.8). The joint torque that applies a task-space wrench u is

    tau = J_A^T u - k_N M qd_N,   qd_N = (I - Jbar J_A) qd,   Jbar = M^-1 J_A^T Lambda

with gravity compensated by the plant at every physics step (the model's `gravcomp`, as a
torque-controlled arm compensates it itself at 1 kHz). The last term damps the motion in the
null space of J_A (the elbow's self-motion of a 7-DOF arm); it is projected with the dynamically
consistent null-space projector (I - J_A^T Jbar^T), so it produces no task-space acceleration.
Scaled by M, its gain k_N is a decay rate (1/s) of the null-space velocity qd_N.

Why gravity only, and not all of qfrc_bias = C(q, qd) qd + g(q). With gravity compensated, the
arm in continuous time satisfies d/dt (1/2 qd^T M qd + Phi) = sd^T u + qd^T tau_N + dPhi/dt =
-sd^T Dbar sd - k_N |qd_N|_M^2 <= 0: passive, with the joint-space kinetic energy (which bounds
the task-space one from above). Compensating the Coriolis and centrifugal forces too adds
qd^T C qd = 1/2 qd^T Mdot qd, of either sign, so that holding `qfrc_bias` is not passive even
in continuous time; held for 10 ms, the gravity part of it also lags the arm. Measured on 20
policies of the peg's initial distribution in free motion (MuJoCo, 2 s each; the energy balance
V_{j+1} - V_j <= delta_j of `imogic_jax.passivity`): holding qfrc_bias broke the balance by up to
2.8e-3 V_0 per control step, while gravity compensation by the plant kept every step's balance
below -7e-8 V_0 (dissipative, as the semi-implicit integrator is), so the passivity layer's
bound holds exactly in simulation. Holding the wrench and recomputing J_A(q)^T u at every
physics step was not needed for that, and a 100 Hz torque interface could not do it.

Euler-angle range: the branch with cos(phi_2) >= 0 is taken, phi_2 in [-pi/2, pi/2], continuous
around phi = 0. As in Khader et al. (sec. V-B), the goal frame is oriented like the control site
at the task's nominal orientation, so that phi stays near 0 and well inside +-pi/2 (T is
singular at phi_2 = +-pi/2); the task keeps start orientations inside that range.

Every function acts on one simulation's `Readings`; engines `vmap` them. Each computes with the
namespace of its inputs (`policy.namespace`): `jax.numpy` under jit (the Cholesky solves of
`small_cholesky.solver`: SciPy's on the CPU, written out on accelerators), NumPy (float64) in the
executor's real-time loop.
"""

from collections.abc import Callable
from types import ModuleType
from typing import NamedTuple

import numpy as np

from imogic_jax import small_cholesky
from imogic_jax.arrays import Array
from imogic_jax.policy import namespace
from imogic_jax.tasks.base import Readings


class GoalFrame(NamedTuple):
    """A frame fixed in the world (NumPy or JAX arrays)."""

    position: Array  # (3,)   world position of the origin
    rotation: Array  # (3, 3) world orientation (columns: the frame's axes)


class TaskSpace(NamedTuple):
    """The task-space quantities of one simulation at one instant."""

    s: Array  # (6,)          goal-frame position and XYZ Euler angles of the control site
    sd: Array  # (6,)         time derivative of s
    jacobian: Array  # (6, nv) analytic Jacobian J_A
    inertia: Array  # (6, 6)  task-space inertia Lambda


def cholesky_solver(matrix: Array) -> Callable[[Array], Array]:
    """The map rhs -> matrix^-1 rhs for a symmetric positive definite `matrix`, factored once (JAX or NumPy)."""
    if namespace(matrix) is np:  # float64 LU: for these small matrices faster than SciPy's wrappers
        return lambda rhs: np.linalg.solve(matrix, rhs)
    return small_cholesky.solver(matrix)


def rotation_from_euler_xyz(angles: Array) -> Array:
    """R = Rx(phi_1) Ry(phi_2) Rz(phi_3) for angles (3,); returns (3, 3)."""
    xp = namespace(angles)
    (sa, sb, sc), (ca, cb, cc) = xp.sin(angles), xp.cos(angles)
    return xp.array(
        [
            [cb * cc, -cb * sc, sb],
            [ca * sc + sa * sb * cc, ca * cc - sa * sb * sc, -sa * cb],
            [sa * sc - ca * sb * cc, sa * cc + ca * sb * sc, ca * cb],
        ]
    )


def euler_xyz(rotation: Array) -> Array:
    """XYZ Euler angles (..., 3) of rotation matrices (..., 3, 3), the branch with cos(phi_2) >= 0."""
    r = rotation
    xp = namespace(rotation)
    return xp.stack(
        [
            xp.arctan2(-r[..., 1, 2], r[..., 2, 2]),
            xp.arctan2(r[..., 0, 2], xp.hypot(r[..., 0, 0], r[..., 0, 1])),
            xp.arctan2(-r[..., 0, 1], r[..., 0, 0]),
        ],
        axis=-1,
    )


def euler_rate_map(angles: Array) -> Array:
    """T(phi) (3, 3) with omega = T(phi) phid, omega in the frame the angles are relative to.

    omega = e_x phid_1 + Rx(phi_1) e_y phid_2 + Rx(phi_1) Ry(phi_2) e_z phid_3 (sec. 3.6).
    """
    xp = namespace(angles)
    sa, sb, _ = xp.sin(angles)
    ca, cb, _ = xp.cos(angles)
    return xp.array([[1.0, 0.0, sb], [0.0, ca, -sa * cb], [0.0, sa, ca * cb]])


def inverse_euler_rate_map(angles: Array) -> Array:
    """T(phi)^-1 (3, 3) in closed form; singular at phi_2 = +-pi/2 (det T = cos phi_2)."""
    xp = namespace(angles)
    sa, sb, _ = xp.sin(angles)
    ca, cb, _ = xp.cos(angles)
    return xp.array([[cb, sa * sb, -ca * sb], [0.0, ca * cb, sa * cb], [0.0, -sa, ca]]) / cb


def pose(readings: Readings, goal: GoalFrame) -> Array:
    """The pose s (6,): goal-frame position and XYZ Euler angles of the control site."""
    xp = _namespace(readings)
    rotation_t = xp.asarray(goal.rotation).T
    position = rotation_t @ (readings.site_pos - xp.asarray(goal.position))
    return xp.concatenate([position, euler_xyz(rotation_t @ readings.site_rot)])


def analytic_jacobian(readings: Readings, goal: GoalFrame, angles: Array) -> Array:
    """J_A (6, nv) = [R_g^T J_p; T(phi)^-1 R_g^T J_r] at the Euler angles `angles` (3,)."""
    xp = _namespace(readings)
    rotation_t = xp.asarray(goal.rotation).T
    translational = rotation_t @ readings.jacp
    rotational = inverse_euler_rate_map(angles) @ (rotation_t @ readings.jacr)
    return xp.concatenate([translational, rotational], axis=0)


def task_inertia(mass_matrix: Array, jacobian: Array) -> Array:
    """Lambda = (J M^-1 J^T)^-1 (D, D), symmetric positive definite away from singularities."""
    xp = namespace(mass_matrix, jacobian)
    mobility = jacobian @ cholesky_solver(mass_matrix)(jacobian.T)  # J M^-1 J^T
    inertia = cholesky_solver(mobility)(xp.eye(jacobian.shape[0], dtype=mobility.dtype))
    return 0.5 * (inertia + inertia.T)


def task_space(readings: Readings, goal: GoalFrame) -> TaskSpace:
    """s, sd = J_A qd, J_A and Lambda of the control site relative to `goal`."""
    s = pose(readings, goal)
    jacobian = analytic_jacobian(readings, goal, s[3:])
    return TaskSpace(
        s=s,
        sd=jacobian @ readings.qvel,
        jacobian=jacobian,
        inertia=task_inertia(readings.mass_matrix, jacobian),
    )


def null_space_damping(
    readings: Readings, jacobian: Array, inertia: Array, *, gain: float
) -> Array:
    """-k_N M qd_N (nv,), the damping torque of the null-space motion.

    M qd_N = M (I - Jbar J) qd = M qd - J^T Lambda J qd, with Jbar = M^-1 J^T Lambda; the torque
    equals (I - J^T Jbar^T)(-k_N M qd), so that J M^-1 tau_N = 0.
    """
    momentum = readings.mass_matrix @ readings.qvel
    return -gain * (momentum - jacobian.T @ (inertia @ (jacobian @ readings.qvel)))


def joint_torque(
    readings: Readings,
    jacobian: Array,
    inertia: Array,
    wrench: Array,
    *,
    null_space_gain: float,
) -> Array:
    """The joint torque tau (nv,) = J_A^T u - k_N M qd_N for a task-space wrench u (6,)."""
    return jacobian.T @ wrench + null_space_damping(readings, jacobian, inertia, gain=null_space_gain)


def _namespace(readings: Readings) -> ModuleType:
    return namespace(readings.site_pos, readings.jacp)

"""The hold certificate: stability of an i-MOGIC policy as it runs, sampled and held.

Eq. (6) guarantees stability in continuous time. A robot (and each rollout engine) evaluates
the policy every control period T and holds the wrench in between (zero-order hold, ZOH),
which can inject energy. docs/stability.md derives what this module computes; in brief, with

    D_max = D0 + sum_k sqrt(2 / (e l_k)) D_k >= Dbar(s) everywhere                       (S7)
    H_0   = S0 + 2 sum_k S_k mu_k mu_k^T S_k, the largest stiffness the hold sees at the goal (S8)

the certificate is eq. (6) (C0) and three ratios below 1:

    (C1)  kappa       = max_i (T/2) lmax(U_i^1/2 D_max U_i^1/2),  U_i = Lambda(q_i)^-1 over the workspace
    (C2l) local_ratio = (T/2) lmax(D0^-1/2 H_0 D0^-1/2)
    (C3l) local_kappa = (T_u/2) lmax(M_g^-1/2 (D0 + (h/2) H_0) M_g^-1/2),  T_u = 2 T by default

(C1) is D_max < (2/T) Lambda(q) at every sampled configuration; (C2l) is D0 > (T/2) H_0, the
hold's half-period lag that acts as negative damping; (C3l) is D0 < (2/T_u) M_g at the goal,
tightened by the simulator's semi-implicit substeps (physics step h). (C2l) and (C3l) make the
linearisation at the goal, on both sides of every component's switching surface (where the
Hessian of Phi jumps from S0 up to at most H_0), satisfy D > (T/2) H and D < (2/T) M, which
make a discrete energy positive definite and decreasing (S5): the held loop is locally
asymptotically stable at the control period, with a factor T_u / T of margin against the fast
(overshooting) instability of an excessive damper. A factor-2 margin on (C2l) as well excluded
most solutions of block Task 1, whose insertions need light damping along the stiff axis
(docs/stability.md has the measurement).

What it does not cover: contact with an unknown environment (no held-force controller is
passive against every passive environment without physical damping, Colgate and Schenkel
1997), the energy a falling damping releases between ticks when D_k != 0 (the leak of (S6)),
and the global behaviour far from the goal. The passivity layer (`imogic_jax.passivity`)
bounds the energy in all of these cases.

`held_loop` and `held_radius` give the exact linearisation of the held loop, by the exact
ZOH discretisation or by the simulator's substeps, for the radii that reports print.
Everything is a pure function of arrays (NumPy or JAX: `policy.namespace`), jittable and
vmappable; `held_radius` of JAX arrays runs NumPy's eigenvalues on the host through
`jax.pure_callback`, as JAX has no non-symmetric eigensolver on GPUs.
"""

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg

from imogic_jax import small_cholesky
from imogic_jax.arrays import Array
from imogic_jax.policy import IMogicParams, is_stable, namespace
from imogic_jax.symmetric_eigenvalues import symmetric_eigenvalues, symmetric_part

# kappa and rho must stay this far below 1: margin against float32 rounding of the eigenvalues.
CERTIFICATE_TOLERANCE = 1e-3
_WEIGHT_PEAK = math.sqrt(2.0 / math.e)  # max_alpha alpha exp(-l alpha^2 / 4) = sqrt(2 / (e l))


class HoldSpec(NamedTuple):
    """What the certificate needs besides the parameters (traced leaves; vmap adds axes)."""

    period: Array  # ()            T (s): the control period, at which (C1) and (C2l) are checked
    upper_period: Array  # ()      T_u (s): the longer hold (C3l) is checked at (2 T)
    physics_step: Array  # ()      h (s): the simulator's step, for (C3l)'s substep term
    mobilities: Array  # (N, D, D) Lambda(q)^-1 at N configurations spread over the workspace
    goal_inertia: Array  # (D, D)  Lambda at the goal, where the local conditions linearise


class HoldCertificate(NamedTuple):
    """The hold certificate of one parameter set."""

    stable: Array  # ()          bool: eq. (6) (C0)
    kappa: Array  # ()           (C1): max_i (T/2) lmax(U_i^1/2 D_max U_i^1/2), U_i the mobilities
    local_ratio: Array  # ()     (C2l): (T/2) lmax(D0^-1/2 H_0 D0^-1/2)
    local_kappa: Array  # ()     (C3l): (T_u/2) lmax(M_g^-1/2 (D0 + (h/2) H_0) M_g^-1/2)
    certified: Array  # ()       bool: C0, and the three ratios at most 1 - CERTIFICATE_TOLERANCE


def make_hold_spec(period: float, mobilities, goal_inertia, *, upper_period: float | None = None,
                   physics_step: float = 0.0) -> HoldSpec:
    """A validated `HoldSpec` from concrete values (float32 leaves).

    Args:
        period: the control period T (s), finite and > 0.
        mobilities: `(N, D, D)` or `(D, D)` SPD inverse task-space inertias Lambda(q)^-1 over the
            workspace (the block: M^-1, constant).
        goal_inertia: `(D, D)` SPD Lambda at the goal.
        upper_period: T_u >= T, the period (C3l) is checked at; default 2 T.
        physics_step: h, >= 0 and at most T (0: the exact hold, no substep term).

    Returns:
        The spec.
    """
    from imogic_jax.validation import is_number, require

    require(is_number(period) and period > 0, "hold period", period, "a finite number of seconds > 0")
    upper_period = 2.0 * period if upper_period is None else upper_period
    require(is_number(upper_period) and upper_period >= period, "upper hold period", upper_period,
            f"a finite number of seconds >= the period {period}")
    require(is_number(physics_step) and 0.0 <= physics_step <= period, "physics step", physics_step,
            f"a number of seconds in [0, {period}]")
    mobilities = np.asarray(mobilities, np.float64)
    mobilities = mobilities[None] if mobilities.ndim == 2 else mobilities
    inertia = np.asarray(goal_inertia, np.float64)
    for name, matrices in (("mobilities", mobilities), ("goal inertia", inertia[None])):
        square = matrices.ndim == 3 and matrices.shape[1] == matrices.shape[2] == inertia.shape[-1]
        symmetric = square and np.all(np.isfinite(matrices)) and np.allclose(
            matrices, np.swapaxes(matrices, -1, -2), rtol=1e-6, atol=1e-12)
        require(symmetric and np.all(np.linalg.eigvalsh(matrices) > 0), name, np.round(matrices, 6).tolist(),
                "finite symmetric positive definite (D, D) matrices (the task-space inertia and its inverse)")
    # One copy to the device (`jnp.asarray` of host values compiles a program per shape).
    return jax.device_put(HoldSpec(*(np.asarray(value, np.float32)
                                     for value in (period, upper_period, physics_step, mobilities, inertia))))


def _einsum(xp, subscripts: str, *operands):
    """`einsum` at full float32 precision on every device.

    JAX's default lets a GPU compute float32 products in TensorFloat-32 (10-bit mantissa), an
    error of about 1e-3 relative: as large as the certificate's margin (CERTIFICATE_TOLERANCE).
    """
    if xp is np:
        return np.einsum(subscripts, *operands)
    return jnp.einsum(subscripts, *operands, precision=jax.lax.Precision.HIGHEST)


def _matmul(xp, first, second):
    """`first @ second` at full float32 precision on every device (see `_einsum`)."""
    if xp is np:
        return first @ second
    return jnp.matmul(first, second, precision=jax.lax.Precision.HIGHEST)


def damping_bound(params: IMogicParams):
    """D_max = D0 + sum_k sqrt(2 / (e l_k)) D_k (S7), an upper bound of Dbar(s); (D, D)."""
    xp = namespace(params)
    peaks = _WEIGHT_PEAK / xp.sqrt(params.sharpness)  # max_s w_k(s), (K,)
    return params.base_damping + _einsum(xp, "k,kij->ij", peaks, params.damping)


def goal_stiffness(params: IMogicParams):
    """H_0 = S0 + 2 sum_k S_k mu_k mu_k^T S_k (S8): the Hessian of Phi at the goal; (D, D).

    It is the Hessian on the side where every component is active; on any other side it is smaller.
    """
    xp = namespace(params)
    pulls = _einsum(xp, "kij,kj->ki", params.stiffness, params.attractors)  # S_k mu_k
    return params.base_stiffness + 2.0 * _einsum(xp, "ki,kj->ij", pulls, pulls)


def _cholesky(xp, matrix):
    """The Cholesky factor of the symmetric part; NaN where it is not positive definite.

    JAX's (`small_cholesky`: LAPACK on a CPU, written out elsewhere) gives NaN there; NumPy would
    raise, so its matrices are factored one by one.
    """
    if xp is np:
        try:
            return np.linalg.cholesky(symmetric_part(np, matrix))
        except np.linalg.LinAlgError:
            return np.full(np.shape(matrix), np.nan)
    return small_cholesky.cholesky(matrix)


def _whiten(xp, factor, matrix):
    """L^-1 sym(matrix) L^-T for the Cholesky factor L of a metric."""
    if xp is np:
        left = np.linalg.solve(factor, symmetric_part(np, matrix))
        return np.linalg.solve(factor, np.swapaxes(left, -1, -2))
    return small_cholesky.whiten(factor, matrix)


def _largest_eigenvalue(xp, matrix):
    """Lmax of the symmetric part; NaN for a matrix with a NaN (NumPy's eigvalsh would raise)."""
    if xp is np and not np.all(np.isfinite(matrix)):
        return np.nan
    return symmetric_eigenvalues(matrix)[..., -1]


def _largest_relative_eigenvalue(xp, matrix, metric):
    """lmax(L^-1 matrix L^-T) with metric = L L^T: the largest generalised eigenvalue.

    NaN when `metric` is not positive definite.
    """
    return _largest_eigenvalue(xp, _whiten(xp, _cholesky(xp, metric), matrix))


def certificate(params: IMogicParams, spec: HoldSpec, *, tolerance: float = CERTIFICATE_TOLERANCE
                ) -> HoldCertificate:
    """The closed-form hold certificate (C0), (C1), (C2l), (C3l) of one parameter set.

    Args:
        params: one parameter set (JAX or NumPy leaves).
        spec: the periods, the physics step, the workspace's mobilities, the goal inertia.
        tolerance: every ratio must not exceed 1 - tolerance.

    Returns:
        The certificate; `certified` is False for a set failing eq. (6) or any condition.
    """
    xp = namespace(params, spec)
    # (C1): kappa_i = (T/2) lmax(U_i^1/2 D_max U_i^1/2) = (T/2) lmax(L_i^T D_max L_i), U_i = L_i L_i^T.
    damping = symmetric_part(xp, damping_bound(params))
    factors = _cholesky(xp, spec.mobilities)
    scaled = _matmul(xp, _matmul(xp, xp.swapaxes(factors, -1, -2), damping), factors)
    kappa = 0.5 * spec.period * xp.max(_largest_eigenvalue(xp, scaled))
    stiffness = goal_stiffness(params)
    local_ratio = 0.5 * spec.period * _largest_relative_eigenvalue(xp, stiffness, params.base_damping)
    local_damping = params.base_damping + 0.5 * spec.physics_step * stiffness
    local_kappa = 0.5 * spec.upper_period * _largest_eigenvalue(
        xp, _whiten(xp, _cholesky(xp, spec.goal_inertia), local_damping))
    stable = is_stable(params)
    limit = 1.0 - tolerance
    # NaN (an indefinite D0) compares False: not certified.
    certified = stable & (kappa <= limit) & (local_ratio <= limit) & (local_kappa <= limit)
    return HoldCertificate(stable=stable, kappa=kappa, local_ratio=local_ratio, local_kappa=local_kappa,
                           certified=certified)


def held_loop(stiffness, damping, inertia, period: float, *, substeps: int | None = None,
              plant_damping=None) -> np.ndarray:
    """The one-period map x_{j+1} = A x_j of the held loop M sdd = u - C sd, u = -S s_j - D sd_j.

    x = (s, sd). With `substeps` None the plant is integrated exactly (ZOH: A = Phi - Gamma [S D]
    from the exponential of the augmented matrix, Van Loan's method); with n substeps it is the
    simulator's integrator, n steps of h = T / n of semi-implicit Euler with the plant damping
    implicit, (M + h C) v+ = M v + h u, s+ = s + h v+ (MuJoCo's implicitfast without contact).

    Args:
        stiffness: `(D, D)` S (e.g. S0 or H_0).
        damping: `(D, D)` D (e.g. D0).
        inertia: `(D, D)` SPD M.
        period: the hold period T (s).
        substeps: None (exact) or the number n of physics steps per period.
        plant_damping: `(D, D)` C (e.g. the block's joint damping); None is 0.

    Returns:
        `(2D, 2D)` float64 A.
    """
    stiffness, damping, inertia = (np.asarray(m, np.float64) for m in (stiffness, damping, inertia))
    dim = stiffness.shape[-1]
    plant = np.zeros((dim, dim)) if plant_damping is None else np.asarray(plant_damping, np.float64)
    gains = np.hstack([stiffness, damping])  # u = -[S D] x
    if substeps is None:
        inverse = np.linalg.inv(inertia)
        continuous = np.zeros((3 * dim, 3 * dim))
        continuous[:dim, dim:2 * dim] = np.eye(dim)
        continuous[dim:2 * dim, dim:2 * dim] = -inverse @ plant
        continuous[dim:2 * dim, 2 * dim:] = inverse
        transition = scipy.linalg.expm(continuous * period)
        return transition[:2 * dim, :2 * dim] - transition[:2 * dim, 2 * dim:] @ gains
    free, forced = substep_map(inertia, plant, period, substeps)
    return free - forced @ gains


def substep_map(inertia, plant_damping, period: float, substeps: int) -> tuple[np.ndarray, np.ndarray]:
    """The simulator's map over one hold: x_n = F x_0 + G u for x = (s, sd) and a held u.

    n steps of h = T / n of semi-implicit Euler with the plant damping C implicit:
    (M + h C) v+ = M v + h u, s+ = s + h v+ (MuJoCo's implicitfast without contact).

    Args:
        inertia: `(D, D)` SPD M.
        plant_damping: `(D, D)` C.
        period: T (s).
        substeps: n.

    Returns:
        F `(2D, 2D)` and G `(2D, D)`, float64; the displacement over the hold is
        F[:D, D:] sd_0 + G[:D] u.
    """
    inertia, plant = np.asarray(inertia, np.float64), np.asarray(plant_damping, np.float64)
    dim = inertia.shape[-1]
    step = period / substeps
    implicit = np.linalg.inv(inertia + step * plant)  # (M + h C)^-1
    substep = np.block([[np.eye(dim), step * implicit @ inertia], [np.zeros((dim, dim)), implicit @ inertia]])
    forcing = np.vstack([step**2 * implicit, step * implicit])
    free, forced = np.eye(2 * dim), np.zeros((2 * dim, dim))
    for _ in range(substeps):
        free, forced = substep @ free, substep @ forced + forcing
    return free, forced


def _radius_numpy(stiffness, damping, inertia, period, substeps, plant_damping) -> np.ndarray:
    loop = held_loop(stiffness, damping, inertia, float(period), substeps=substeps, plant_damping=plant_damping)
    return np.asarray(np.max(np.abs(np.linalg.eigvals(loop))))


def held_radius(stiffness, damping, inertia, period, *, substeps: int | None = None, plant_damping=None):
    """Spectral radius of `held_loop`: < 1, the held loop is stable; > 1, it diverges.

    NumPy inputs give a float64 scalar; JAX inputs (under jit or vmap too) a float32 scalar from
    NumPy's eigenvalues on the host. Arguments as for `held_loop`.
    """
    if namespace(stiffness, damping, inertia, period) is np:
        return _radius_numpy(stiffness, damping, inertia, period, substeps, plant_damping)
    plant = jnp.zeros_like(stiffness) if plant_damping is None else plant_damping

    def host(s, d, m, t, c):
        return _radius_numpy(s, d, m, t, substeps, c).astype(np.float32)

    return jax.pure_callback(host, jax.ShapeDtypeStruct((), jnp.float32), stiffness, damping, inertia,
                             jnp.asarray(period, jnp.float32), plant, vmap_method="sequential")


class GoalRadii(NamedTuple):
    """Radii of the held linearisations at the goal, on both sides of the switching surfaces."""

    inactive: Array  # ()  (S0, D0): where every mixture component is off
    active: Array  # ()    (H_0, D0): where all are on (the largest stiffness the goal sees)


def goal_radii(params: IMogicParams, inertia, period, *, substeps: int | None = None,
               plant_damping=None) -> GoalRadii:
    """`held_radius` of (S0, D0) and (H_0, D0) with inertia `inertia` (the goal's) at `period`."""
    return GoalRadii(
        inactive=held_radius(params.base_stiffness, params.base_damping, inertia, period, substeps=substeps,
                             plant_damping=plant_damping),
        active=held_radius(goal_stiffness(params), params.base_damping, inertia, period, substeps=substeps,
                           plant_damping=plant_damping),
    )

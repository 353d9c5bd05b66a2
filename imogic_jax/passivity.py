"""The passivity layer: an energy observer and tank with a delay-free gate on the held wrench.

Between two control steps j and j + 1 the actuators apply the held joint torques tau_j, so the
energy the controller (the policy, with the potential Phi as its storage) puts into the robot is

    delta_j = tau_j^T (q_{j+1} - q_j) + Phi(s_{j+1}) - Phi(s_j)                           (P1)

(Stramigioli, Secchi, van der Schaft, Fantuzzi, IEEE T-RO 2005: with a held force the energy of
a sample period follows from the position samples). With gravity compensated by the plant,
V_{j+1} - V_j = delta_j + W_env - W_loss for V = 1/2 qd^T M(q) qd + Phi(s), W_loss >= 0; MuJoCo's
semi-implicit substeps lose energy too, so the identity holds as an inequality in simulation.
The observer books delta_j into a tank (Ferraguti, Secchi, Fantuzzi, ICRA 2013),

    Z_{j+1} = min(Z_max, Z_j - delta_j),    Z_0 = Z_max,                                  (P2)

and the gate predicts the next delta before applying a wrench, with the task's linear hold
model dq(u) = p + P u (`HoldModel`): dhat(u) = tau(u)^T dq(u) + Phi(s + J dq(u)) - Phi(s),
tau(u) = J^T u + tau_0. It applies the policy's wrench u_p when dhat(u_p) <= Z_j; otherwise the
blend u = u_s + lam (u_p - u_s) with the largest lam in [0, 1] (a grid search refined to 1/512)
for which dhat(u) <= Z_j, from a safe wrench u_s:

- the discrete-gradient wrench u_dg = -gbar(s, s + ds) - Dbar(s) ds / T with ds = J dq(u_dg)
  (Gonzalez 1996; McLachlan, Quispel, Robidoux 1999), for which gbar^T ds = Phi(s + ds) - Phi(s)
  exactly and so dhat(u_dg) = -ds^T Dbar ds / T + tau_0^T dq <= tau_0^T dq: the policy's own
  springs and dampers, integrated so that they dissipate; solved by fixed-point iterations;
- or, if that fails the budget, the brake u_0 with J dq(u_0) = 0.

With an exact hold model (the block) and no contact, delta_j = dhat_j <= Z_j, so the tank never
empties and V_t <= V_0 + Z_0 at every control step, for any parameters, with no delay. In contact
the prediction misses the environment; the observer books the true delta one step later, Z can
dip below 0 by one step's misprediction, and the gate then dissipates until Z >= 0 again.
docs/stability.md has the derivations, and what the layer does to behaviour.

Pure functions of arrays, NumPy or JAX (`policy.namespace`): the rollout engines vmap them in
float32; a real-time loop evaluates them in float64 NumPy. Iteration counts are fixed, so that
under `jit` every branch is computed and selected with `where`.
"""

from typing import NamedTuple

import jax
import numpy as np

from imogic_jax import small_lu
from imogic_jax.arrays import Array
from imogic_jax.policy import IMogicParams, impedance, namespace, potential_difference, potential_gradient

DEFAULT_TANK_CAPACITY = 5e-4  # Z_0 = Z_max as a fraction of V_0 (P2)
DISCRETE_GRADIENT_ITERATIONS = 4
# The blend's fraction lam is the largest feasible point of a grid of BLEND_POINTS, refined
# BLEND_STAGES times inside the last bracket (resolution BLEND_POINTS^-BLEND_STAGES = 1/512). Each
# stage is one evaluation of all its candidates: on a CPU, few large programs beat many small ones.
BLEND_POINTS = 8
BLEND_STAGES = 3


class HoldModel(NamedTuple):
    """The predicted joint displacement over one hold, linear in the held wrench u (D,)."""

    drift: Array  # (nv,)      p: dq at u = 0
    response: Array  # (nv, D) P: d(dq)/du
    jacobian: Array  # (D, nv) J: ds = J dq (to first order)
    torque_offset: Array  # (nv,) tau_0: joint torques besides J^T u (e.g. null-space damping)


class Tank(NamedTuple):
    """The observer's memory and the tank of one simulation."""

    level: Array  # ()           Z_j, J
    capacity: Array  # ()        Z_max, J
    previous_qpos: Array  # (nq,) q_{j-1}
    previous_torque: Array  # (nv,) tau_{j-1}, held since
    previous_s: Array  # (D,)    s_{j-1}


class Gate(NamedTuple):
    """What the gate did at one control step."""

    wrench: Array  # (D,)       the wrench to apply
    acted: Array  # ()          bool: it differs from the policy's
    relative_change: Array  # () |u - u_p| / |u_p| (0 where |u_p| = 0)
    predicted_energy: Array  # () dhat(u)


def start(capacity, qpos, s, torque_dim: int) -> Tank:
    """The tank before the first control step: full (Z_0 = Z_max = `capacity`)."""
    xp = namespace(qpos, s)
    return Tank(level=capacity + 0.0 * s[0], capacity=capacity + 0.0 * s[0], previous_qpos=qpos,
                previous_torque=xp.zeros(torque_dim, dtype=s.dtype), previous_s=s)


def observe(tank: Tank, params: IMogicParams, qpos, s, *, potential_change=None) -> tuple[Tank, Array]:
    """Books the last step's delta (P1) into the tank (P2); returns the tank and delta.

    `potential_change`: Phi(s) - Phi(s_prev) if already computed (`potential_difference`).
    """
    if potential_change is None:
        potential_change = potential_difference(params, tank.previous_s, s - tank.previous_s)
    delta = tank.previous_torque @ (qpos - tank.previous_qpos) + potential_change
    xp = namespace(delta)
    return tank._replace(level=xp.minimum(tank.capacity, tank.level - delta)), delta


def hand_over(tank: Tank, qpos, s, torque) -> Tank:
    """Remembers this step's state and the torque it holds, for the next `observe`."""
    return tank._replace(previous_qpos=qpos, previous_torque=torque, previous_s=s)


def displacement(model: HoldModel, wrench):
    """dq(u) = p + P u, the predicted joint displacement over the hold; (nv,)."""
    return model.drift + model.response @ wrench


def predicted_energy(params: IMogicParams, s, model: HoldModel, wrench, *, potential_change=None) -> Array:
    """dhat(u) = tau(u)^T dq(u) + Phi(s + J dq(u)) - Phi(s) for the held wrench u.

    `potential_change`: the last term if already computed.
    """
    moved = displacement(model, wrench)
    torque = model.jacobian.T @ wrench + model.torque_offset
    if potential_change is None:
        potential_change = potential_difference(params, s, model.jacobian @ moved)
    return torque @ moved + potential_change


def _predicted_energies(params: IMogicParams, s, model: HoldModel, wrenches) -> Array:
    """`predicted_energy` of each row of `wrenches` (N, D), in one evaluation under JAX."""
    if namespace(wrenches) is np:
        return np.array([predicted_energy(params, s, model, wrench) for wrench in wrenches])
    return jax.vmap(predicted_energy, in_axes=(None, None, None, 0))(params, s, model, wrenches)


def _discrete_gradient(params: IMogicParams, s, step):
    """gbar(s, s + ds) = grad Phi(m) + [dPhi - grad Phi(m)^T ds] ds / |ds|^2, m = s + ds / 2."""
    xp = namespace(s, step)
    midpoint = potential_gradient(params, s + 0.5 * step)
    squared = step @ step
    correction = (potential_difference(params, s, step) - midpoint @ step) / xp.where(squared > 0, squared, 1.0)
    return midpoint + xp.where(squared > 0, correction, 0.0) * step


def gate(params: IMogicParams, s, model: HoldModel, policy_wrench, level, period, policy_energy=None) -> Gate:
    """The wrench to hold for one period T.

    The policy's when its predicted delta fits the tank level, else the largest blend towards it
    from a safe wrench that fits (module docstring).

    Args:
        params: the i-MOGIC parameters.
        s: (D,) the state.
        model: the task's hold model at this state.
        policy_wrench: (D,) u_p.
        level: () Z_j after `observe`.
        period: () T (s).
        policy_energy: () `predicted_energy` of `policy_wrench` where the caller has it: the
            decision then rests on the caller's number, the one it used to skip the gate.

    Returns:
        The `Gate`.
    """
    xp = namespace(params, s, policy_wrench)
    if policy_energy is None:
        policy_energy = predicted_energy(params, s, model, policy_wrench)
    fits = policy_energy <= level
    if xp is np and fits:  # a real-time loop skips the fallback; under jit both branches run
        return Gate(policy_wrench, np.asarray(False), np.zeros(()), policy_energy)
    _, damping = impedance(params, s)
    task_response = model.jacobian @ model.response  # ds/du
    task_drift = model.jacobian @ model.drift
    # u = -(I + Dbar J P / T)^-1 (gbar(s, s + ds(u)) + Dbar J p / T), iterated from u_p; the
    # matrix does not change between iterations.
    inverse = small_lu.inverse(xp.eye(s.shape[-1], dtype=s.dtype) + damping @ task_response / period)
    damping_drift = damping @ task_drift / period
    gradient_wrench = policy_wrench
    for _ in range(DISCRETE_GRADIENT_ITERATIONS):
        step = task_drift + task_response @ gradient_wrench
        gradient_wrench = -inverse @ (_discrete_gradient(params, s, step) + damping_drift)
    gradient_energy = predicted_energy(params, s, model, gradient_wrench)
    brake = -small_lu.solve(task_response, task_drift)
    brake_energy = predicted_energy(params, s, model, brake)
    use_gradient = (gradient_energy <= level) | (gradient_energy <= brake_energy)
    safe = xp.where(use_gradient, gradient_wrench, brake)
    safe_fits = xp.where(use_gradient, gradient_energy, brake_energy) <= level
    low, width = 0.0 * level, 1.0
    fractions = xp.arange(1, BLEND_POINTS + 1, dtype=s.dtype) / BLEND_POINTS
    for _ in range(BLEND_STAGES):
        candidates = low + width * fractions  # (BLEND_POINTS,)
        wrenches = safe + candidates[:, None] * (policy_wrench - safe)
        feasible = _predicted_energies(params, s, model, wrenches) <= level
        low = xp.max(xp.where(feasible, candidates, low))  # the largest feasible point, or low itself
        width = width / BLEND_POINTS
    blended = safe + xp.where(safe_fits, xp.minimum(low, 1.0), 0.0) * (policy_wrench - safe)
    wrench = xp.where(fits, policy_wrench, blended)
    size = xp.sqrt(policy_wrench @ policy_wrench)
    change = xp.sqrt((wrench - policy_wrench) @ (wrench - policy_wrench)) / xp.where(size > 0, size, 1.0)
    return Gate(wrench=wrench, acted=~fits, relative_change=change,
                predicted_energy=predicted_energy(params, s, model, wrench))

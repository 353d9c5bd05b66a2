"""Stability of an i-MOGIC policy as it actually runs: sampled and held at the control rate.

Eq. (6) guarantees stability in continuous time. A controller on a robot (and in the rollout
engines) evaluates the policy every `control_dt` and holds the force in between (zero-order
hold), which can inject energy: a stiff, strongly damped policy that is stable in continuous
time can be unstable at 100 Hz. This module measures that for the linear part of the policy.

Near the goal every mixture weight w_k(s) vanishes with s (alpha_k = O(|s|)), so in the
half-spaces where the components are inactive the policy is the spring-damper (S0, D0). The
sampled-data loop of a mass M with that spring-damper is

    x_{j+1} = (Phi - Gamma [S0, D0]) x_j,   x = (s, sd),
    Phi = exp(A h), Gamma = int_0^h exp(A t) dt B,   A = [[0, I], [0, 0]], B = [[0], [M^-1]],

and its spectral radius must be below 1 for the goal to stay stable: a necessary condition for
the held policy (Franklin, Powell, Workman, "Digital Control of Dynamic Systems", ch. 4).
"""

import numpy as np
import scipy.linalg


def hold_spectral_radius(stiffness, damping, inertia, control_dt: float) -> float:
    """Spectral radius of the zero-order-hold loop of M sdd = -S s - D sd at period `control_dt`.

    Args:
        stiffness: `(D, D)` S (e.g. the base stiffness S0).
        damping: `(D, D)` D (e.g. D0).
        inertia: `(D, D)` SPD (task-space) inertia M.
        control_dt: the hold period h (s), > 0.

    Returns:
        The spectral radius; < 1: the held loop is stable, > 1: it diverges.
    """
    stiffness, damping, inertia = (np.asarray(m, np.float64) for m in (stiffness, damping, inertia))
    dim = stiffness.shape[-1]
    continuous = np.zeros((3 * dim, 3 * dim))
    continuous[:dim, dim : 2 * dim] = np.eye(dim)
    continuous[dim : 2 * dim, 2 * dim :] = np.linalg.inv(inertia)
    # exp of the augmented matrix gives Phi and Gamma at once (Van Loan's method).
    transition = scipy.linalg.expm(continuous * control_dt)
    phi, gamma = transition[: 2 * dim, : 2 * dim], transition[: 2 * dim, 2 * dim :]
    closed_loop = phi - gamma @ np.hstack([stiffness, damping])
    return float(np.max(np.abs(np.linalg.eigvals(closed_loop))))

"""NumPy twin of `imogic_jax.policy.wrench` and `lyapunov`, for the real-time executor.

A 100 Hz control loop on a robot evaluates one deterministic policy per tick: a JAX call would
pay a dispatch (and, on a first call, a compile) every tick, where NumPy costs microseconds.
The formulas are the same as in `imogic_jax.policy` (eq. (3) of Khader et al.); tests hold the
two to float32 agreement.
"""

from typing import NamedTuple

import numpy as np

from imogic_jax.policy import IMogicParams


class NumpyParams(NamedTuple):
    """`IMogicParams` as float64 NumPy arrays; same fields and shapes."""

    base_stiffness: np.ndarray  # (D, D)
    base_damping: np.ndarray  # (D, D)
    stiffness: np.ndarray  # (K, D, D)
    damping: np.ndarray  # (K, D, D)
    attractors: np.ndarray  # (K, D)
    sharpness: np.ndarray  # (K,)


def to_numpy(params: IMogicParams) -> NumpyParams:
    return NumpyParams(*(np.asarray(leaf, dtype=np.float64) for leaf in params))


def _alpha_and_exponent(params: NumpyParams, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    stiff_s = params.stiffness @ s  # (K, D)
    alpha = np.maximum(0.0, np.einsum("ki,ki->k", stiff_s, s - 2.0 * params.attractors))
    return alpha, params.sharpness * alpha**2 / 4.0


def wrench(params: NumpyParams, s: np.ndarray, sd: np.ndarray) -> np.ndarray:
    """u(s, sd) of eq. (3), (D,)."""
    alpha, exponent = _alpha_and_exponent(params, s)
    w = alpha * np.exp(-exponent)
    springs = np.einsum("kij,kj->ki", params.stiffness, s - params.attractors)
    dampers = params.damping @ sd
    return -params.base_stiffness @ s - params.base_damping @ sd - w @ (springs + dampers)


def lyapunov(params: NumpyParams, s: np.ndarray, sd: np.ndarray, inertia: np.ndarray) -> float:
    """V(s, sd) = 1/2 sd^T M sd + Phi(s)."""
    _, exponent = _alpha_and_exponent(params, s)
    mixture = -np.expm1(-exponent) / params.sharpness
    return float(0.5 * sd @ inertia @ sd + 0.5 * s @ params.base_stiffness @ s + mixture.sum())

"""Impedance design rules for initialising a search.

Critical damping and the paper's reaching stiffness (section V-B); NumPy, float64, for concrete
inputs.
"""

import numpy as np
import scipy.linalg

from imogic_jax.validation import require


def _matrix_power(matrix: np.ndarray, power: float) -> np.ndarray:
    eigenvalues, vectors = np.linalg.eigh(0.5 * (matrix + np.swapaxes(matrix, -1, -2)))
    return (vectors * eigenvalues[..., None, :] ** power) @ np.swapaxes(vectors, -1, -2)


def critical_damping(inertia, stiffness) -> np.ndarray:
    """The damping that critically damps `stiffness` for `inertia`.

    D = 2 M^{1/2} (M^{-1/2} S M^{-1/2})^{1/2} M^{1/2}, the unique SPD D with D M^{-1} D = 4 S
    (2 sqrt(m s) in 1-D).

    Args:
        inertia: `(..., D, D)` SPD inertia M.
        stiffness: `(..., D, D)` SPD stiffness S.

    Returns:
        `(..., D, D)` float64 SPD damping.
    """
    inertia = np.asarray(inertia, np.float64)
    stiffness = np.asarray(stiffness, np.float64)
    square = inertia.ndim >= 2 and inertia.shape[-1] == inertia.shape[-2]
    require(square and inertia.shape == stiffness.shape,
            "critical_damping shapes", (inertia.shape, stiffness.shape),
            "two (..., D, D) arrays of one shape")
    root, inverse_root = _matrix_power(inertia, 0.5), _matrix_power(inertia, -0.5)
    return 2.0 * root @ _matrix_power(inverse_root @ stiffness @ inverse_root, 0.5) @ root


def structured_critical_damping(inertia, stiffness, *, num_blocks: int) -> np.ndarray:
    """`critical_damping` per diagonal block of `num_blocks` equal blocks.

    This is the structure of a block-diagonal search: the coupling of M between blocks is
    dropped. With `num_blocks` 1 it is `critical_damping` of the whole matrix.

    Args:
        inertia: `(D, D)` SPD inertia.
        stiffness: `(D, D)` SPD stiffness, block-diagonal when `num_blocks` > 1.
        num_blocks: B, a divisor of D.

    Returns:
        `(D, D)` float64 SPD block-diagonal damping.
    """
    inertia = np.asarray(inertia, np.float64)
    stiffness = np.asarray(stiffness, np.float64)
    size = inertia.shape[-1] // num_blocks
    blocks = [slice(b * size, (b + 1) * size) for b in range(num_blocks)]
    return scipy.linalg.block_diag(*(critical_damping(inertia[b, b], stiffness[b, b]) for b in blocks))


def reaching_stiffness(inertia, duration: float, *, residual: float = 0.01) -> np.ndarray:
    """The paper's informative base stiffness (section V-B).

    Per axis, the stiffness of a critically damped spring-damper that brings a start at rest to
    `residual` of its distance from the goal in `duration` seconds of free motion.

    A critically damped axis decays as (1 + w t) exp(-w t); w T solves (1 + w T) exp(-w T) =
    `residual` (6.64 for 1 %), and k_i = M_ii w^2 with M_ii the diagonal of the inertia.

    Args:
        inertia: `(D, D)` SPD (task-space) inertia at the start.
        duration: the episode length T (s), > 0.
        residual: the fraction of the start distance left at T, in (0, 1).

    Returns:
        `(D, D)` diagonal float64 stiffness.
    """
    require(0.0 < residual < 1.0, "residual", residual, "a number in (0, 1)")
    require(duration > 0.0, "duration", duration, "a number > 0 (s)")
    import scipy.optimize  # here: 0.13 s of every training's start-up otherwise, for informative runs only

    omega_t = scipy.optimize.brentq(lambda x: (1.0 + x) * np.exp(-x) - residual, 1e-9, 100.0)
    return np.diag(np.diag(np.asarray(inertia, np.float64)) * (omega_t / duration) ** 2)

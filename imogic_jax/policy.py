"""The i-MOGIC variable-impedance policy (Khansari-Zadeh, Kronander, Billard, RSS 2014).

A state-dependent mixture of spring-dampers around the goal (the origin of `s`):

    alpha_k(s) = max(0, s^T S_k (s - 2 mu_k))
    beta_k(s)  = exp(-l_k alpha_k^2 / 4)
    w_k(s)     = alpha_k beta_k
    u = -S0 s - D0 sd - sum_k w_k(s) [S_k (s - mu_k) + D_k sd]       eq. (3) of Khader et al.

with potential `Phi(s) = 1/2 s^T S0 s + sum_k (1 - beta_k(s)) / l_k`, so that
`u = -grad Phi(s) - Dbar(s) sd`, and Lyapunov function `V = 1/2 sd^T M sd + Phi(s)`.
Globally asymptotically stable in free motion (gravity compensated) under eq. (6):
`S0 = S0^T > 0, D0 > 0, S_k = S_k^T >= 0, D_k >= 0, l_k > 0`. docs/method.md derives it.

Every function here acts on one parameter set and one state; `jax.vmap` adds population and
state axes. K = 0 (a plain spring-damper) works throughout: the sums over k are empty.

One implementation serves JAX and NumPy: each function computes with the namespace of its
inputs (`jax.numpy` when any input is a JAX array or tracer, else `numpy`). A real-time loop on
a robot therefore evaluates the same formulas in float64 NumPy, in microseconds and with no JAX
dispatch, as training evaluates under `jit`.
"""

from types import ModuleType
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from imogic_jax.symmetric_eigenvalues import symmetric_eigenvalues


class IMogicParams(NamedTuple):
    """Parameters theta of eq. (5); `D = dim(s)`, `K` = number of mixture components.

    Leaves are JAX or NumPy arrays; batch axes (a population) lead every leaf.
    """

    base_stiffness: Any  # (D, D)     S^0
    base_damping: Any  # (D, D)       D^0
    stiffness: Any  # (K, D, D)       S^k
    damping: Any  # (K, D, D)         D^k
    attractors: Any  # (K, D)         s^k (mu_k)
    sharpness: Any  # (K,)            l^k

    @property
    def dim(self) -> int:
        """D, the dimension of the state s."""
        return self.base_stiffness.shape[-1]

    @property
    def num_components(self) -> int:
        """K, the number of mixture components."""
        return self.sharpness.shape[-1]

    @staticmethod
    def shapes(num_components: int, dim: int, leading: tuple[int, ...] = ()) -> "IMogicParams":
        """The shape of every leaf for K = `num_components`, D = `dim` and batch axes `leading`."""
        k, d = num_components, dim
        return IMogicParams(
            base_stiffness=(*leading, d, d),
            base_damping=(*leading, d, d),
            stiffness=(*leading, k, d, d),
            damping=(*leading, k, d, d),
            attractors=(*leading, k, d),
            sharpness=(*leading, k),
        )


_HOST_TYPES = (np.ndarray, np.float64, np.float32, float, int, bool)


def namespace(*arrays: Any) -> ModuleType:
    """`jax.numpy` if any of `arrays` (or of their leaves) is a JAX array or tracer, else `numpy`."""
    return jnp if _has_jax_leaf(arrays) else np


def _has_jax_leaf(tree: Any) -> bool:
    # NumPy arrays first, by exact type: a real-time loop asks this many times per tick.
    if type(tree) in _HOST_TYPES:
        return False
    if type(tree) is tuple or isinstance(tree, tuple | list):  # NamedTuples (parameters, readings) too
        for leaf in tree:  # noqa: SIM110 (a loop: any() over a generator costs a real-time loop microseconds)
            if type(leaf) not in _HOST_TYPES and _has_jax_leaf(leaf):
                return True
        return False
    return any(isinstance(leaf, jax.Array) for leaf in jax.tree.leaves(tree))


# Batched products as matmuls, not einsum: the same contractions under jit, and NumPy evaluates
# them several times faster on the small arrays of a real-time loop.
def _matrix_rows(matrices, vectors) -> Any:
    """M_k v_k for matrices (K, D, D) and vectors (K, D): (K, D)."""
    return (matrices @ vectors[..., None])[..., 0]


def _row_dots(first, second) -> Any:
    """a_k . b_k for rows (K, D) each: (K,)."""
    return (first[..., None, :] @ second[..., :, None])[..., 0, 0]


def _alpha(xp: ModuleType, params: IMogicParams, s) -> Any:
    """alpha_k(s) = max(0, s^T S_k (s - 2 mu_k)), shape (K,)."""
    stiff_s = params.stiffness @ s  # S_k s (S_k symmetric)
    return xp.maximum(0.0, _row_dots(stiff_s, s - 2.0 * params.attractors))


def weights(params: IMogicParams, s) -> Any:
    """Mixing weights w_k(s) = alpha_k exp(-l_k alpha_k^2 / 4), shape (K,)."""
    xp = namespace(params, s)
    alpha = _alpha(xp, params, s)
    return alpha * xp.exp(-params.sharpness * alpha**2 / 4.0)


def potential(params: IMogicParams, s) -> Any:
    """Phi(s) = 1/2 s^T S0 s + sum_k (1 - beta_k(s)) / l_k, a scalar; Phi(0) = 0."""
    xp = namespace(params, s)
    alpha = _alpha(xp, params, s)
    # -expm1(-x) = 1 - exp(-x) without cancellation for the small alpha near the goal.
    mixture = -xp.expm1(-params.sharpness * alpha**2 / 4.0) / params.sharpness
    return 0.5 * s @ params.base_stiffness @ s + xp.sum(mixture)


def potential_difference(params: IMogicParams, s, ds) -> Any:
    """Phi(s + ds) - Phi(s), a scalar, without the cancellation of subtracting two potentials.

    The quadratic part is ds^T S0 (s + ds / 2); component k contributes
    -beta_k(s) expm1(-l_k (alpha_k'^2 - alpha_k^2) / 4) / l_k with alpha_k'^2 - alpha_k^2 =
    (alpha_k' - alpha_k)(alpha_k' + alpha_k), and alpha_k' - alpha_k = ds^T S_k (2 s + ds - 2 mu_k)
    wherever alpha_k is positive at both states. An energy observer adds these differences up
    over thousands of control steps, where float32 differences of Phi would accumulate rounding.
    """
    xp = namespace(params, s, ds)
    before = _row_dots(params.stiffness @ s, s - 2.0 * params.attractors)
    change = _row_dots(params.stiffness @ ds, 2.0 * s + ds - 2.0 * params.attractors)
    alpha, alpha_next = xp.maximum(0.0, before), xp.maximum(0.0, before + change)
    alpha_step = xp.where((before > 0.0) & (before + change > 0.0), change, alpha_next - alpha)
    beta = xp.exp(-params.sharpness * alpha**2 / 4.0)
    beta_next = xp.exp(-params.sharpness * alpha_next**2 / 4.0)
    exponent = params.sharpness * alpha_step * (alpha_next + alpha) / 4.0  # beta_next = beta exp(-exponent)
    # Where beta_next > e beta the plain difference loses nothing (and expm1 could overflow).
    close = -beta * xp.expm1(-xp.maximum(exponent, -1.0))
    mixture = xp.where(exponent >= -1.0, close, beta - beta_next) / params.sharpness
    return ds @ params.base_stiffness @ (s + 0.5 * ds) + xp.sum(mixture)


def potential_gradient(params: IMogicParams, s) -> Any:
    """Grad Phi(s) = S0 s + sum_k w_k S_k (s - mu_k), (D,): minus the wrench at rest."""
    return -wrench(params, s, s * 0.0)


def impedance(params: IMogicParams, s) -> tuple[Any, Any]:
    """Combined stiffness Sbar = S0 + sum_k w_k S_k and damping Dbar = D0 + sum_k w_k D_k.

    Returns two (D, D) matrices: the impedance the policy presents at `s` (Fig. 6b-c).
    """
    xp = namespace(params, s)
    w = weights(params, s)
    stiffness = params.base_stiffness + xp.einsum("k,kij->ij", w, params.stiffness)
    damping = params.base_damping + xp.einsum("k,kij->ij", w, params.damping)
    return stiffness, damping


def wrench(params: IMogicParams, s, sd) -> Any:
    """The policy's force/torque u(s, sd), eq. (3); shape (D,)."""
    w = weights(params, s)
    springs = _matrix_rows(params.stiffness, s - params.attractors)  # S_k (s - mu_k)
    dampers = params.damping @ sd  # D_k sd
    return -params.base_stiffness @ s - params.base_damping @ sd - w @ (springs + dampers)


def lyapunov(params: IMogicParams, s, sd, inertia) -> Any:
    """V(s, sd) = 1/2 sd^T M sd + Phi(s), with M the (task-space) inertia (D, D); a scalar."""
    return 0.5 * sd @ inertia @ sd + potential(params, s)


def _eigenvalue_range(xp: ModuleType, matrices) -> tuple[Any, Any]:
    """Smallest eigenvalue of the symmetric part, and its largest |eigenvalue|, per matrix."""
    eigenvalues = symmetric_eigenvalues(matrices)
    return eigenvalues[..., 0], xp.max(xp.abs(eigenvalues), axis=-1)


def _is_symmetric(xp: ModuleType, matrices, rtol: float) -> Any:
    asymmetry = xp.max(xp.abs(matrices - xp.swapaxes(matrices, -1, -2)), axis=(-2, -1))
    return xp.all(asymmetry <= rtol * xp.max(xp.abs(matrices), axis=(-2, -1)))


def is_stable(params: IMogicParams, *, rtol: float = 1e-6) -> Any:
    """Whether `params` satisfy the stability conditions of eq. (6), as a boolean scalar.

    Numerically, with eigenvalues of the symmetric parts computed in the arrays' dtype:
    - every entry is finite;
    - S0 and S_k are symmetric: max |M - M^T| <= rtol * max |M| (the sampler makes them exactly
      symmetric; the tolerance admits matrices that went through a file or another library);
    - S0 and D0 are positive definite: smallest eigenvalue > 0;
    - S_k and D_k are positive semi-definite up to rounding: smallest eigenvalue
      >= -rtol * largest |eigenvalue|;
    - every l_k > 0.
    Damping matrices need not be symmetric: only their symmetric part dissipates energy.
    """
    xp = namespace(params)
    finite = xp.all(xp.asarray([xp.all(xp.isfinite(leaf)) for leaf in params]))
    base_min, _ = _eigenvalue_range(xp, xp.stack([params.base_stiffness, params.base_damping]))
    base_ok = xp.all(base_min > 0.0)
    mixture_min, mixture_max = _eigenvalue_range(
        xp, xp.concatenate([params.stiffness, params.damping], axis=0)
    )
    mixture_ok = xp.all(mixture_min >= -rtol * mixture_max)
    symmetric = _is_symmetric(xp, params.base_stiffness, rtol) & _is_symmetric(xp, params.stiffness, rtol)
    sharp_ok = xp.all(params.sharpness > 0.0)
    return finite & base_ok & mixture_ok & symmetric & sharp_ok

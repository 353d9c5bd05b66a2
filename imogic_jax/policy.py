"""The i-MOGIC variable-impedance policy (Khansari-Zadeh, Kronander, Billard, RSS 2014).

A state-dependent mixture of spring-dampers around the goal (the origin of `s`):

    alpha_k(s) = max(0, s^T S_k (s - 2 mu_k))
    beta_k(s)  = exp(-l_k alpha_k^2 / 4)
    w_k(s)     = alpha_k beta_k
    u = -S0 s - D0 sd - sum_k w_k(s) [S_k (s - mu_k) + D_k sd]       eq. (3) of Khader et al.

with potential `Phi(s) = 1/2 s^T S0 s + sum_k (1 - beta_k(s)) / l_k`, so that
`u = -grad Phi(s) - Dbar(s) sd`, and Lyapunov function `V = 1/2 sd^T M sd + Phi(s)`.
Globally asymptotically stable in free motion (gravity compensated) under eq. (6):
`S0 = S0^T > 0, D0 > 0, S_k = S_k^T >= 0, D_k >= 0, l_k > 0`.

Every function here acts on one parameter set and one state; `jax.vmap` adds population and
state axes. K = 0 (a plain spring-damper) works throughout: the sums over k are empty.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp


class IMogicParams(NamedTuple):
    """Parameters theta of eq. (5); `D = dim(s)`, `K` = number of mixture components."""

    base_stiffness: jax.Array  # (D, D)     S^0
    base_damping: jax.Array  # (D, D)       D^0
    stiffness: jax.Array  # (K, D, D)       S^k
    damping: jax.Array  # (K, D, D)         D^k
    attractors: jax.Array  # (K, D)         s^k (mu_k)
    sharpness: jax.Array  # (K,)            l^k

    @property
    def dim(self) -> int:
        return self.base_stiffness.shape[-1]


def _alpha(params: IMogicParams, s: jax.Array) -> jax.Array:
    """alpha_k(s) = max(0, s^T S_k (s - 2 mu_k)), shape (K,)."""
    stiff_s = jnp.einsum("kij,j->ki", params.stiffness, s)  # S_k s (S_k symmetric)
    return jnp.maximum(0.0, jnp.einsum("ki,ki->k", stiff_s, s - 2.0 * params.attractors))


def weights(params: IMogicParams, s: jax.Array) -> jax.Array:
    """Mixing weights w_k(s) = alpha_k exp(-l_k alpha_k^2 / 4), shape (K,)."""
    alpha = _alpha(params, s)
    return alpha * jnp.exp(-params.sharpness * alpha**2 / 4.0)


def potential(params: IMogicParams, s: jax.Array) -> jax.Array:
    """Phi(s) = 1/2 s^T S0 s + sum_k (1 - beta_k(s)) / l_k, a scalar; Phi(0) = 0."""
    alpha = _alpha(params, s)
    # -expm1(-x) = 1 - exp(-x) without cancellation for the small alpha near the goal.
    mixture = -jnp.expm1(-params.sharpness * alpha**2 / 4.0) / params.sharpness
    return 0.5 * s @ params.base_stiffness @ s + jnp.sum(mixture)


def impedance(params: IMogicParams, s: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Combined stiffness Sbar = S0 + sum_k w_k S_k and damping Dbar = D0 + sum_k w_k D_k.

    Returns two (D, D) matrices: the impedance the policy presents at `s` (Fig. 6b-c).
    """
    w = weights(params, s)
    stiffness = params.base_stiffness + jnp.einsum("k,kij->ij", w, params.stiffness)
    damping = params.base_damping + jnp.einsum("k,kij->ij", w, params.damping)
    return stiffness, damping


def wrench(params: IMogicParams, s: jax.Array, sd: jax.Array) -> jax.Array:
    """The policy's force/torque u(s, sd), eq. (3); shape (D,)."""
    w = weights(params, s)
    springs = jnp.einsum("kij,kj->ki", params.stiffness, s - params.attractors)  # S_k (s - mu_k)
    dampers = jnp.einsum("kij,j->ki", params.damping, sd)  # D_k sd
    return (
        -params.base_stiffness @ s
        - params.base_damping @ sd
        - jnp.einsum("k,ki->i", w, springs + dampers)
    )


def lyapunov(params: IMogicParams, s: jax.Array, sd: jax.Array, inertia: jax.Array) -> jax.Array:
    """V(s, sd) = 1/2 sd^T M sd + Phi(s), with M the (task-space) inertia (D, D); a scalar."""
    return 0.5 * sd @ inertia @ sd + potential(params, s)


def _eigenvalue_range(matrices: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Smallest eigenvalue of the symmetric part, and its largest |eigenvalue|, per matrix."""
    symmetric = 0.5 * (matrices + jnp.swapaxes(matrices, -1, -2))
    eigenvalues = jnp.linalg.eigvalsh(symmetric)
    return eigenvalues[..., 0], jnp.max(jnp.abs(eigenvalues), axis=-1)


def _is_symmetric(matrices: jax.Array, rtol: float) -> jax.Array:
    asymmetry = jnp.max(jnp.abs(matrices - jnp.swapaxes(matrices, -1, -2)), axis=(-2, -1))
    return jnp.all(asymmetry <= rtol * jnp.max(jnp.abs(matrices), axis=(-2, -1)))


def is_stable(params: IMogicParams, *, rtol: float = 1e-6) -> jax.Array:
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
    finite = jnp.all(jnp.array([jnp.all(jnp.isfinite(leaf)) for leaf in params]))
    base_min, _ = _eigenvalue_range(jnp.stack([params.base_stiffness, params.base_damping]))
    base_ok = jnp.all(base_min > 0.0)
    mixture_min, mixture_max = _eigenvalue_range(
        jnp.concatenate([params.stiffness, params.damping], axis=0)
    )
    mixture_ok = jnp.all(mixture_min >= -rtol * mixture_max)
    symmetric = _is_symmetric(params.base_stiffness, rtol) & _is_symmetric(params.stiffness, rtol)
    sharp_ok = jnp.all(params.sharpness > 0.0)
    return finite & base_ok & mixture_ok & symmetric & sharp_ok

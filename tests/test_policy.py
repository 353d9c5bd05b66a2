"""i-MOGIC policy: the gradient identity, the potential's shape, stability of a point mass under
the policy, the stability test of eq. (6), and evaluation on NumPy inputs."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from imogic_jax import policy


def random_spd(rng: np.random.Generator, dim: int, low: float, high: float) -> np.ndarray:
    """An SPD matrix with eigenvalues uniform in [low, high] and a random orientation."""
    q, _ = np.linalg.qr(rng.normal(size=(dim, dim)))
    return (q * rng.uniform(low, high, size=dim)) @ q.T


def random_params(rng: np.random.Generator, num_components: int, dim: int) -> policy.IMogicParams:
    def components(low, high):
        return np.array([random_spd(rng, dim, low, high) for _ in range(num_components)]).reshape(
            num_components, dim, dim
        )

    return policy.IMogicParams(
        base_stiffness=jnp.asarray(random_spd(rng, dim, 3.0, 100.0), jnp.float32),
        base_damping=jnp.asarray(random_spd(rng, dim, 3.0, 20.0), jnp.float32),
        stiffness=jnp.asarray(components(0.0, 50.0), jnp.float32),
        damping=jnp.asarray(components(0.0, 10.0), jnp.float32),
        attractors=jnp.asarray(rng.normal(size=(num_components, dim)), jnp.float32),
        sharpness=jnp.asarray(rng.uniform(0.1, 10.0, size=num_components), jnp.float32),
    )


def stack(params_list):
    return jax.tree.map(lambda *leaves: jnp.stack(leaves), *params_list)


CASES = [(0, 2), (1, 2), (3, 3), (8, 2), (16, 6)]


@pytest.mark.parametrize("num_components,dim", CASES)
def test_wrench_is_minus_potential_gradient_minus_damping(num_components, dim):
    rng = np.random.default_rng(num_components * 10 + dim)
    params = random_params(rng, num_components, dim)
    states = jnp.asarray(rng.normal(size=(64, dim)), jnp.float32)
    velocities = jnp.asarray(rng.normal(size=(64, dim)), jnp.float32)

    def identity(s, sd):
        _, damping = policy.impedance(params, s)
        return -jax.grad(policy.potential, argnums=1)(params, s) - damping @ sd

    expected = jax.vmap(identity)(states, velocities)
    actual = jax.vmap(policy.wrench, in_axes=(None, 0, 0))(params, states, velocities)
    np.testing.assert_allclose(actual, expected, rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("num_components,dim", CASES)
def test_potential_is_zero_at_goal_and_increases_outwards(num_components, dim):
    rng = np.random.default_rng(100 + num_components * 10 + dim)
    params = random_params(rng, num_components, dim)
    assert policy.potential(params, jnp.zeros(dim)) == 0.0
    # Radii from 1 mm to 10 m: s . grad Phi(s) > 0 away from the goal (the goal is the only
    # equilibrium of free motion).
    directions = rng.normal(size=(256, dim))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    radii = np.geomspace(1e-3, 10.0, 256)[:, None]
    states = jnp.asarray(directions * radii, jnp.float32)
    gradients = jax.vmap(jax.grad(policy.potential, argnums=1), in_axes=(None, 0))(params, states)
    radial = jnp.sum(states * gradients, axis=1)
    assert jnp.all(radial > 0.0), float(radial.min())
    assert jnp.all(jax.vmap(policy.potential, in_axes=(None, 0))(params, states) > 0.0)


def test_zero_components_is_a_plain_spring_damper():
    rng = np.random.default_rng(0)
    params = random_params(rng, 0, 3)
    s, sd = jnp.asarray(rng.normal(size=(2, 3)), jnp.float32)
    np.testing.assert_allclose(
        policy.wrench(params, s, sd), -params.base_stiffness @ s - params.base_damping @ sd, rtol=1e-6
    )
    assert policy.weights(params, s).shape == (0,)
    assert bool(policy.is_stable(params))


@functools.partial(jax.jit, static_argnames=("num_steps",))
def _simulate_point_mass(params, inertia, s0, *, num_steps, dt):
    """Frictionless point mass M sdd = u(s, sd), symplectic (semi-implicit) Euler."""

    def step(carry, _):
        s, sd = carry
        sd = sd + dt * jnp.linalg.solve(inertia, policy.wrench(params, s, sd))
        s = s + dt * sd
        return (s, sd), policy.lyapunov(params, s, sd, inertia)

    (s, _), energies = jax.lax.scan(step, (s0, jnp.zeros_like(s0)), None, length=num_steps)
    return s, jnp.concatenate([policy.lyapunov(params, s0, jnp.zeros_like(s0), inertia)[None], energies])


@pytest.mark.parametrize("num_components", [0, 1, 4, 16])
def test_point_mass_energy_decreases_and_converges(num_components):
    rng = np.random.default_rng(7 + num_components)
    dim, num_policies = 2, 16
    params = stack([random_params(rng, num_components, dim) for _ in range(num_policies)])
    inertia = jnp.asarray(np.stack([random_spd(rng, dim, 1.0, 3.0) for _ in range(num_policies)]), jnp.float32)
    s0 = jnp.asarray(rng.normal(size=(num_policies, dim)), jnp.float32)
    simulate = jax.vmap(functools.partial(_simulate_point_mass, num_steps=40_000, dt=1e-3))
    final, energies = simulate(params, inertia, s0)
    increases = jnp.diff(energies, axis=1)
    # Symplectic Euler's energy error is O(dt^2) per step relative to V; float32 adds rounding.
    assert jnp.all(increases <= 1e-4 * energies[:, :1]), float((increases / energies[:, :1]).max())
    assert jnp.all(jnp.linalg.norm(final, axis=1) < 1e-2), np.asarray(jnp.linalg.norm(final, axis=1))


def test_vmap_over_population_and_states_matches_loop():
    rng = np.random.default_rng(3)
    population = [random_params(rng, 4, 3) for _ in range(5)]
    states = jnp.asarray(rng.normal(size=(7, 3)), jnp.float32)
    batched = jax.jit(
        jax.vmap(jax.vmap(policy.wrench, in_axes=(None, 0, 0)), in_axes=(0, None, None))
    )(stack(population), states, states)
    for index, params in enumerate(population):
        for row, s in enumerate(states):
            np.testing.assert_allclose(batched[index, row], policy.wrench(params, s, s), rtol=1e-5, atol=1e-5)


def test_is_stable_accepts_stable_and_rejects_each_violation():
    rng = np.random.default_rng(11)
    params = random_params(rng, 3, 3)
    assert bool(policy.is_stable(params))
    assert bool(jax.jit(jax.vmap(policy.is_stable))(stack([params, params])).all())
    indefinite = jnp.diag(jnp.array([1.0, 1.0, -1e-3]))
    negative_semidefinite = jnp.diag(jnp.array([1.0, 0.0, -1e-2]))
    violations = {
        "base stiffness indefinite": params._replace(base_stiffness=indefinite),
        "base stiffness singular": params._replace(base_stiffness=jnp.diag(jnp.array([1.0, 1.0, 0.0]))),
        "base damping indefinite": params._replace(base_damping=indefinite),
        "base stiffness asymmetric": params._replace(
            base_stiffness=params.base_stiffness + jnp.triu(jnp.ones((3, 3)), 1)
        ),
        "component stiffness indefinite": params._replace(
            stiffness=params.stiffness.at[1].set(negative_semidefinite)
        ),
        "component damping indefinite": params._replace(damping=params.damping.at[2].set(negative_semidefinite)),
        "sharpness zero": params._replace(sharpness=params.sharpness.at[0].set(0.0)),
        "sharpness negative": params._replace(sharpness=params.sharpness.at[0].set(-1.0)),
        "nan attractor": params._replace(attractors=params.attractors.at[0, 0].set(jnp.nan)),
        "inf damping": params._replace(damping=params.damping.at[0, 0, 0].set(jnp.inf)),
    }
    for name, bad in violations.items():
        assert not bool(policy.is_stable(bad)), name
    # A zero component matrix is allowed (S_k, D_k only need to be semi-definite).
    assert bool(policy.is_stable(params._replace(stiffness=params.stiffness.at[0].set(0.0))))


@pytest.mark.parametrize("num_components,dim", [(0, 2), (2, 6), (16, 2)])
def test_numpy_inputs_evaluate_in_numpy_float64_and_agree_with_jax(num_components, dim):
    rng = np.random.default_rng(5)
    params = random_params(rng, num_components, dim)
    twin = jax.tree.map(lambda leaf: np.asarray(leaf, np.float64), params)
    inertia = random_spd(rng, dim, 1.0, 3.0)
    for _ in range(50):
        s, sd = rng.normal(size=(2, dim)) * rng.uniform(0.01, 2.0)
        s32, sd32 = jnp.asarray(s, jnp.float32), jnp.asarray(sd, jnp.float32)
        expected = np.asarray(policy.wrench(params, s32, sd32))
        actual = policy.wrench(twin, s, sd)
        assert type(actual) is np.ndarray and actual.dtype == np.float64  # no JAX dispatch
        np.testing.assert_allclose(actual, expected, rtol=1e-4, atol=1e-4 * np.abs(expected).max())
        expected_v = float(policy.lyapunov(params, s32, sd32, jnp.asarray(inertia, jnp.float32)))
        actual_v = policy.lyapunov(twin, s, sd, inertia)
        assert isinstance(actual_v, np.floating)
        np.testing.assert_allclose(actual_v, expected_v, rtol=1e-4)
    assert isinstance(policy.is_stable(twin), np.bool_) and bool(policy.is_stable(twin))

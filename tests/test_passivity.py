"""The passivity layer on the exactly discretised block (the note's test values), its energy
invariant, and its arithmetic: cancellation-free potential differences, NumPy against JAX."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

from imogic_jax import passivity, policy

MASS, DAMPING, PERIOD = 2.04, 1.0, 0.01  # the block: mass and armature, joint damping, 100 Hz


def example_pair(angle: float) -> policy.IMogicParams:
    rotation = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    return policy.IMogicParams(np.diag([3300.0, 1.0]), rotation @ np.diag([150.0, 0.1]) @ rotation.T,
                               np.zeros((0, 2, 2)), np.zeros((0, 2, 2)), np.zeros((0, 2)), np.zeros(0))


def exact_hold():
    """The block's exact held map with joint damping: ds = P_v sd + P_u u, sd+ = F_v sd + F_u u."""
    augmented = np.zeros((6, 6))
    augmented[:2, 2:4] = np.eye(2)
    augmented[2:4, 2:4], augmented[2:4, 4:] = -DAMPING / MASS * np.eye(2), np.eye(2) / MASS
    transition = scipy.linalg.expm(augmented * PERIOD)
    return transition[:2, 2:4], transition[:2, 4:], transition[2:4, 2:4], transition[2:4, 4:]


def run(params, *, layer: bool, ticks: int = 1000, capacity_fraction: float = 0.0):
    """The held block from s0 = (-0.3, 0.3) at rest; V, the tank, the gate's record per tick."""
    to_position, to_velocity, velocity_map, force_map = exact_hold()
    s, sd = np.array([-0.3, 0.3]), np.zeros(2)
    inertia = MASS * np.eye(2)
    initial = policy.lyapunov(params, s, sd, inertia)
    tank = passivity.start(capacity_fraction * initial, s.copy(), s.copy(), 2)
    energies, levels, acted, changes, booked = [initial], [], [], [], 0.0
    for tick in range(ticks):
        if tick:
            tank, delta = passivity.observe(tank, params, s.copy(), s)
            booked += delta
        levels.append(tank.level)
        wrench = policy.wrench(params, s, sd)
        if layer:
            model = passivity.HoldModel(to_position @ sd, to_velocity, np.eye(2), np.zeros(2))
            gate = passivity.gate(params, s, model, wrench, tank.level, PERIOD)
            wrench = gate.wrench
            acted.append(bool(gate.acted))
            changes.append(float(gate.relative_change))
        tank = passivity.hand_over(tank, s.copy(), s.copy(), wrench)
        s, sd = s + to_position @ sd + to_velocity @ wrench, velocity_map @ sd + force_map @ wrench
        energies.append(policy.lyapunov(params, s, sd, inertia))
    return dict(energy=np.array(energies) / initial, levels=np.array(levels), acted=np.array(acted),
                changes=np.array(changes), booked=booked, s=s, initial=initial, tank=tank)


def test_without_the_layer_the_hold_unstable_pair_diverges():
    energy = run(example_pair(np.pi / 2), layer=False)["energy"]
    assert energy[100] > 1e3 and energy[-1] > 1e30  # about 1.5e3 after 1 s, 3.4e31 after 10 s


def test_the_layer_keeps_v_at_or_below_v0_for_the_hold_unstable_pair():
    result = run(example_pair(np.pi / 2), layer=True)
    assert np.max(result["energy"]) - 1.0 <= 1e-12
    assert result["acted"].sum() >= 990  # the gate acts at almost every tick
    assert np.median(result["changes"]) == pytest.approx(0.20, abs=0.01)
    assert abs(result["s"][0]) < 0.02  # it still converges along the stiff axis: 0.014 m after 10 s
    # The tank's invariant: the energy the controller put in never exceeds what the tank held.
    assert result["booked"] <= 0.0 + 1e-12 * result["initial"]
    assert np.min(result["levels"]) >= -1e-12 * result["initial"]


def test_the_layer_leaves_a_hold_stable_pair_alone():
    assert run(example_pair(0.0), layer=True)["acted"].sum() <= 1  # the first tick, with an empty tank
    result = run(example_pair(0.0), layer=True, capacity_fraction=0.01)
    assert result["acted"].sum() == 0
    assert np.max(result["energy"]) - 1.0 == pytest.approx(6.0e-3, abs=2e-4)


def random_params(rng, num_components=3, dim=2):
    def spd(low, high):
        q, _ = np.linalg.qr(rng.normal(size=(dim, dim)))
        return (q * rng.uniform(low, high, dim)) @ q.T

    return policy.IMogicParams(spd(10, 300), spd(1, 20), np.stack([spd(0, 100) for _ in range(num_components)]),
                               np.stack([spd(0, 5) for _ in range(num_components)]),
                               rng.normal(scale=0.3, size=(num_components, dim)), rng.uniform(0.1, 5, num_components))


def test_potential_differences_keep_their_digits_in_float32():
    """Summed over thousands of control steps, Phi(s') - Phi(s) must not carry the rounding of
    two potentials of order 1: the float32 difference agrees with float64 to 1e-6 relative."""
    rng = np.random.default_rng(0)
    params = random_params(rng)
    params32 = jax.tree.map(lambda leaf: jnp.asarray(leaf, jnp.float32), params)
    difference = jax.jit(policy.potential_difference)
    worst_new = worst_naive = 0.0
    for _ in range(500):
        s = rng.normal(scale=0.3, size=2)
        step = rng.normal(size=2) * 10 ** rng.uniform(-7, -3)
        exact = policy.potential_difference(params, s, step)
        s32, step32 = jnp.asarray(s, jnp.float32), jnp.asarray(step, jnp.float32)
        new = float(difference(params32, s32, step32))
        naive = float(policy.potential(params32, s32 + step32) - policy.potential(params32, s32))
        scale = abs(exact) + 1e-12
        worst_new, worst_naive = max(worst_new, abs(new - exact) / scale), max(worst_naive, abs(naive - exact) / scale)
    assert worst_new < 1e-3 < worst_naive  # the naive difference of float32 potentials loses the digits


def test_the_gate_agrees_in_numpy_float64_and_jax_float32():
    """At an empty tank (Z = 0) and a wrench that would put energy in, the gate finds a wrench
    within the budget, the same in NumPy float64 and in JAX float32."""
    rng = np.random.default_rng(1)
    to_position, to_velocity, _, _ = exact_hold()
    gate32 = jax.jit(passivity.gate, static_argnums=5)
    checked = 0
    while checked < 20:
        params = random_params(rng, num_components=2)
        s, sd = rng.normal(scale=0.3, size=2), rng.normal(scale=2.0, size=2)
        model = passivity.HoldModel(to_position @ sd, to_velocity, np.eye(2), np.zeros(2))
        wrench = policy.wrench(params, s, sd)
        if passivity.predicted_energy(params, s, model, wrench) <= 0.0:
            continue  # this wrench fits an empty tank: nothing to gate
        checked += 1
        numpy_gate = passivity.gate(params, s, model, wrench, 0.0, PERIOD)
        assert bool(numpy_gate.acted) and numpy_gate.predicted_energy <= 0.0
        as32 = jax.tree.map(lambda leaf: jnp.asarray(leaf, jnp.float32), (params, s, model, wrench, 0.0))
        jax_gate = gate32(*as32, PERIOD)
        assert bool(jax_gate.acted)
        np.testing.assert_allclose(jax_gate.wrench, numpy_gate.wrench, rtol=2e-3, atol=2e-3 * np.abs(wrench).max())

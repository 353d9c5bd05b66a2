"""Impedance design rules: critical damping, its block structure, the reaching stiffness."""

import numpy as np
import pytest

from imogic_jax.impedance_design import critical_damping, reaching_stiffness, structured_critical_damping


def test_critical_damping():
    assert critical_damping([[2.0]], [[50.0]])[0, 0] == pytest.approx(2 * np.sqrt(100.0))
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(2, 4, 4))
    inertia, stiffness = a @ a.T + np.eye(4), b @ b.T + np.eye(4)
    damping = critical_damping(inertia, stiffness)
    np.testing.assert_allclose(damping, damping.T, atol=1e-10)
    np.testing.assert_allclose(damping @ np.linalg.solve(inertia, damping), 4 * stiffness,
                               rtol=1e-8)
    assert np.all(np.linalg.eigvalsh(damping) > 0)



def test_structured_critical_damping_damps_each_block_and_drops_the_coupling():
    rng = np.random.default_rng(3)
    a = rng.normal(size=(6, 6))
    inertia = a @ a.T + np.eye(6)
    stiffness = np.diag([200.0, 100.0, 50.0, 4.0, 4.0, 4.0])
    damping = structured_critical_damping(inertia, stiffness, num_blocks=2)
    assert not np.any(damping[:3, 3:]) and not np.any(damping[3:, :3])
    np.testing.assert_allclose(damping[3:, 3:], critical_damping(inertia[3:, 3:], stiffness[3:, 3:]))
    np.testing.assert_allclose(structured_critical_damping(inertia, stiffness, num_blocks=1),
                               critical_damping(inertia, stiffness))


def test_reaching_stiffness_brings_a_critically_damped_start_to_one_percent():
    inertia = np.diag([2.0, 8.0])
    stiffness = reaching_stiffness(inertia, 2.0)
    omega = np.sqrt(np.diag(stiffness) / np.diag(inertia))
    np.testing.assert_allclose((1 + omega * 2.0) * np.exp(-omega * 2.0), 0.01, rtol=1e-9)
    with pytest.raises(ValueError, match="residual"):
        reaching_stiffness(inertia, 2.0, residual=1.5)

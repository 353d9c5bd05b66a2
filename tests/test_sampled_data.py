"""The zero-order-hold spectral radius against a direct simulation of the held loop."""

import numpy as np
import pytest

from imogic_jax.sampled_data import hold_spectral_radius


def simulate_held_loop(stiffness, damping, inertia, control_dt, num_periods, substeps=2000):
    """Fine semi-implicit Euler of M sdd = u with u = -S s - D sd held over each period."""
    dim = len(stiffness)
    s, sd = np.ones(dim) / np.sqrt(dim), np.zeros(dim)
    dt = control_dt / substeps
    inverse = np.linalg.inv(inertia)
    for _ in range(num_periods):
        u = -stiffness @ s - damping @ sd
        for _ in range(substeps):
            sd = sd + dt * inverse @ u
            s = s + dt * sd
    return np.linalg.norm(np.concatenate([s, sd]))


@pytest.mark.parametrize(
    "stiffness,damping,mass,control_dt,stable",
    [
        (100.0, 2 * np.sqrt(100.0 * 2.0), 2.0, 0.01, True),  # a soft critically damped spring
        (1e4, 10.0, 2.0, 0.01, False),  # stiff and lightly damped: the hold injects energy
        (100.0, 500.0, 2.0, 0.01, False),  # damping * dt / m = 2.5 > 2: the held damper overshoots
        (1e4, 10.0, 2.0, 0.001, True),  # the same stiff spring held ten times shorter
    ],
)
def test_radius_tells_whether_the_held_loop_grows(stiffness, damping, mass, control_dt, stable):
    S, D, M = (np.eye(2) * value for value in (stiffness, damping, mass))
    radius = hold_spectral_radius(S, D, M, control_dt)
    assert (radius < 1.0) == stable, radius
    if not stable:
        periods = 60
        growth = simulate_held_loop(S, D, M, control_dt, periods) ** (1.0 / periods)
        assert growth == pytest.approx(radius, rel=0.05)

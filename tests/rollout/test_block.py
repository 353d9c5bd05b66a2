"""Both engines on the paper's block insertion (Task 1: 0.5 mm clearance, 1 s)."""

import jax
import numpy as np
import pytest

from imogic_jax.rollout import make_rollout, stability_report
from imogic_jax.tasks import make_task
from tests.rollout.rollout_helpers import (
    BLOCK_MASS,
    S_ATOL,
    SD_ATOL,
    V_ATOL,
    assert_free_motion_dissipates,
    block_contact_set,
    spring_dampers,
    success_agreement,
)

BATCH = 16
# The block's centre stays left of x = 0.29 m in free motion: its front face (0.05 m ahead)
# is then 1 cm short of the walls' front faces at x = 0.35 m.
FREE_MAX_X = 0.29
# Success agreement on contact-rich sets like the one below: 96 of 96 over six sets of 16 (30%
# successes), with MJX under the MJCF's solver and under the block's `mjx_solver` alike. Outcomes
# near the 10 mm threshold may flip between float32 and float64 physics, so 14 of 16 are
# required. (With the model's earlier solver caps, iterations 10 and ls_iterations 10, 90 of 96
# agreed: the line searches stopped short at the first impact on the slot's mouth, at different
# points in MuJoCo and MJX.)
MIN_AGREEMENT = 14 / 16


@pytest.fixture(scope="module")
def task():
    return make_task("block_task1")


def run_both(task, params, initial_qpos):
    return {
        backend: jax.block_until_ready(
            make_rollout(task, backend=backend, num_rollouts=BATCH)(params, initial_qpos)
        )
        for backend in ("native", "mjx")
    }


@pytest.fixture(scope="module")
def free_results(task):
    """Soft, overdamped policies with mixture components, started left of the walls."""
    rng = np.random.default_rng(0)
    stiffness = 10 ** rng.uniform(0.5, 1.3, size=(BATCH, 2))
    params = spring_dampers(stiffness, BLOCK_MASS, damping_ratio=2.0, num_components=2, rng=rng)
    initial_qpos = rng.uniform([-0.15, -0.5], [0.0, 0.4], size=(BATCH, 2))
    return run_both(task, params, initial_qpos)


@pytest.fixture(scope="module")
def contact_results(task):
    """Axis-aligned spring-dampers that reach and push into the slot within 1 s; laterally stiff
    ones align and slide in, the others jam at the mouth. Two inactive mixture components: K as
    in the free set, so that one program serves both."""
    return run_both(task, *block_contact_set(task, np.random.default_rng(0), BATCH))


def test_engines_agree_in_free_motion(task, free_results):
    native, mjx = free_results["native"], free_results["mjx"]
    assert np.max(native.s[..., 0]) + task.goal[0] < FREE_MAX_X  # no contact happened
    s_error = np.max(np.abs(native.s - mjx.s))
    sd_error = np.max(np.abs(native.sd - mjx.sd))
    v_error = np.max(np.abs(native.lyapunov - mjx.lyapunov))
    print(f"block free motion, MJX vs native: |ds| {s_error:.1e} m, |dsd| {sd_error:.1e} m/s, "
          f"|dV| {v_error:.1e} J")
    assert s_error < S_ATOL and sd_error < SD_ATOL and v_error < V_ATOL
    for result in free_results.values():
        assert_free_motion_dissipates(result)


def test_engines_agree_on_contact_outcomes(contact_results):
    native, mjx = contact_results["native"], contact_results["mjx"]
    agreement = success_agreement(native, mjx)
    print(f"block task 1 contact set: success agreement {agreement:.3f} over {BATCH} rollouts "
          f"(native {int(np.sum(native.success))}, MJX {int(np.sum(mjx.success))} successes)")
    assert agreement >= MIN_AGREEMENT
    assert 0 < np.sum(native.success) < BATCH
    # Contact-rich: most blocks end pressed against the slot's mouth or inside it.
    assert np.mean(np.abs(native.s[:, -1, 0]) < 0.11) > 0.5
    # In contact with passive walls V may dip and recover, but never exceeds V_0 (by 1 mJ).
    for backend, result in contact_results.items():
        assert stability_report(result, tolerance=1e-3).num_energy_increase == 0, backend

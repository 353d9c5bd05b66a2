"""Both engines on the 7-DOF peg-in-hole, over a couple of control steps (MJX on a CPU runs the
arm with its mesh peg at only ~4e3 physics steps/s)."""

import jax
import numpy as np
import pytest

from imogic_jax.policy import IMogicParams
from imogic_jax.rollout import make_rollout
from imogic_jax.tasks import make_task

BATCH = 4
HORIZON = 2


@pytest.fixture(scope="module")
def task():
    return make_task("peg_in_hole")


@pytest.fixture(scope="module")
def inputs(task):
    """Stiff-laterally, soft-vertically spring-dampers (they insert: docs/tasks.md), critically
    damped for the start's task-space inertia, with two mixture components each."""
    rng = np.random.default_rng(0)
    stiffness = np.array([1000.0, 1000.0, 50.0, 20.0, 20.0, 20.0]) * rng.uniform(
        0.5, 2.0, size=(BATCH, 1)
    )
    base_stiffness = np.einsum("bi,ij->bij", stiffness, np.eye(6))
    inertia = np.diag(np.diag(np.asarray(task.start_observation().inertia)))
    base_damping = 2.0 * np.sqrt(inertia @ base_stiffness)
    params = IMogicParams(
        base_stiffness=base_stiffness,
        base_damping=base_damping,
        stiffness=np.repeat(base_stiffness[:, None] / 4, 2, axis=1),
        damping=np.repeat(base_damping[:, None] / 2, 2, axis=1),
        attractors=rng.normal(scale=0.02, size=(BATCH, 2, 6)),
        sharpness=np.ones((BATCH, 2)),
    )
    return params, task.sample_initial_qpos(rng, BATCH)


@pytest.fixture(scope="module")
def results(task, inputs):
    return {
        backend: jax.block_until_ready(
            make_rollout(task, backend=backend, num_rollouts=BATCH, horizon=HORIZON)(*inputs)
        )
        for backend in ("native", "mjx")
    }


def test_native_engine_runs_the_peg(results):
    native = results["native"]
    assert native.s.shape == native.sd.shape == (BATCH, HORIZON + 1, 6)
    assert native.lyapunov.shape == (BATCH, HORIZON + 1)
    assert set(native.reward_terms) == {"position", "rotation", "velocity", "force"}
    assert not np.any(native.diverged)
    assert np.all(np.isfinite(native.total_return)) and np.all(native.force_max > 0)
    assert np.all(native.sd[:, 0] == 0.0) and np.any(native.sd[:, -1] != 0.0)  # starts at rest


def test_engines_agree_on_the_peg(results):
    native, mjx = results["native"], results["mjx"]
    s_error = np.max(np.abs(native.s - mjx.s))
    sd_error = np.max(np.abs(native.sd - mjx.sd))
    print(f"peg, {HORIZON} control steps, MJX vs native: |ds| {s_error:.1e}, "
          f"|dsd| {sd_error:.1e}")
    np.testing.assert_allclose(mjx.s, native.s, atol=1e-5)
    np.testing.assert_allclose(mjx.sd, native.sd, atol=1e-4)
    np.testing.assert_allclose(mjx.lyapunov, native.lyapunov, rtol=1e-4)
    np.testing.assert_allclose(mjx.total_return, native.total_return, rtol=1e-4)

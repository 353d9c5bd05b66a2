"""`summarize_records` and `stability_report` on hand-made records (B = 2, T = 3)."""

import jax.numpy as jnp
import numpy as np

from imogic_jax.rollout import StepRecord, stability_report, summarize_records


def records(healthy) -> StepRecord:
    steps = 4  # states t = 0..3
    return StepRecord(
        qpos=jnp.zeros((2, steps, 1)),
        s=jnp.broadcast_to(jnp.arange(steps, dtype=jnp.float32)[None, :, None], (2, steps, 1)),
        sd=jnp.zeros((2, steps, 1)),
        lyapunov=jnp.array([[5.0, 4.0, 4.5, 3.0], [5.0, 6.0, 2.0, 1.0]]),
        force=jnp.array([[1.0, 2.0, 3.0, 100.0], [1.0, 1.0, 1.0, 1.0]]),
        reward_terms={
            "distance": jnp.array([[100.0, -1.0, -2.0, -3.0], [100.0, -1.0, -1.0, -1.0]])
        },
        success=jnp.array([[False, False, False, True], [True, True, True, True]]),
        position_error=jnp.array([[3.0, 2.0, 1.0, 0.001], [0.0, 0.0, 0.0, 0.0]]),
        healthy=jnp.asarray(healthy),
        energy_output=jnp.array([[0.0, -1.0, 0.5, -1.5], [0.0, 1.0, -4.0, -1.0]]),
        tank_level=jnp.array([[0.01, 0.01, -0.49, 0.01], [0.01, -0.99, 0.01, 0.01]]),
        gate_acted=jnp.array([[False, True, False, True], [False, False, False, False]]),
        wrench_change=jnp.array([[0.0, 0.3, 0.0, 9.0], [0.0, 0.0, 0.0, 0.0]]),
    )


def test_summary_of_healthy_rollouts():
    result = summarize_records(records(np.ones((2, 4), bool)), decimation=2)
    # The record at t = 0 carries no reward: 100 is left out.
    np.testing.assert_array_equal(result.total_return, [-6.0, -3.0])
    np.testing.assert_array_equal(result.reward_terms["distance"], [-6.0, -3.0])
    np.testing.assert_array_equal(result.success, [True, True])
    np.testing.assert_allclose(result.final_error, [0.001, 0.0])
    np.testing.assert_array_equal(result.s[0, :, 0], [0.0, 2.0])  # t = 0, 2
    np.testing.assert_array_equal(result.energy_increase_max, [0.0, 1.0])
    np.testing.assert_array_equal(result.energy_step_max, [0.5, 1.0])
    # The wrench at the final state is never applied: 100 is left out.
    np.testing.assert_array_equal(result.force_max, [3.0, 1.0])
    report = stability_report(result, tolerance=0.5)
    assert report == (2, 1, 1.0, 0)
    # The layer's record: the energy balance, the tank's low relative to V_0, and the gate's work
    # over the applied wrenches (the final state's is never applied: 9.0 is left out).
    np.testing.assert_array_equal(result.energy_output, [-2.0, -4.0])
    np.testing.assert_allclose(result.tank_min, [-0.49 / 5.0, -0.99 / 5.0])
    np.testing.assert_allclose(result.gate_fraction, [1 / 3, 0.0])
    np.testing.assert_allclose(result.wrench_change_max, [0.3, 0.0])


def test_summary_of_a_diverged_rollout():
    healthy = np.ones((2, 4), bool)
    healthy[1, 2] = False  # unhealthy at t = 2; a later healthy record does not revive it
    result = summarize_records(records(healthy), decimation=1)
    np.testing.assert_array_equal(result.diverged, [False, True])
    assert result.total_return[1] == -np.inf and result.reward_terms["distance"][1] == -np.inf
    assert not result.success[1] and result.final_error[1] == np.inf
    assert result.energy_increase_max[1] == np.inf and result.force_max[1] == np.inf
    np.testing.assert_array_equal(np.isnan(result.lyapunov[1]), [False, False, True, True])
    np.testing.assert_array_equal(np.isnan(result.s[1, :, 0]), [False, False, True, True])
    assert result.total_return[0] == -6.0
    assert np.isnan(result.energy_output[1]) and np.isnan(result.gate_fraction[1])
    assert stability_report(result, tolerance=0.5) == (2, 0, 0.5, 1)

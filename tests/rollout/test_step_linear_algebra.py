"""The control step with the accelerators' written-out solves (`small_cholesky`, `small_lu`)
against LAPACK's, on the CPU: block Task 2, whose gate acts from the start (its two solves), and
the peg (the arm's Cholesky solves); the same records to float32's rounding, and no cuSOLVER or
cuBLAS solve left in the control step's program for a GPU."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from benchmarks.control_step import control_loop, start_readings
from benchmarks.throughput import LEARNED, learned_policies
from imogic_jax import small_cholesky
from imogic_jax.tasks import make_task

BATCH, HORIZON = 16, 20


@pytest.mark.parametrize("task_name", ["block_task2", "peg_in_hole"])
def test_the_written_out_solves_give_lapack_s_rollouts(task_name, monkeypatch):
    task = make_task(task_name)
    stored = learned_policies(LEARNED[task_name])  # a training run's policies (tests/fixtures/checkpoints)
    picks = np.arange(BATCH) % stored.sharpness.shape[0]
    params = jax.tree.map(lambda leaf: jnp.asarray(leaf[picks], jnp.float32), stored)
    readings = start_readings(task, BATCH)
    summaries, programs = {}, {}
    for method in small_cholesky.METHODS:
        monkeypatch.setattr(small_cholesky, "default_method", lambda method=method: method)
        run = control_loop(task, HORIZON, skip_unneeded_fallback=False)
        programs[method] = run.trace(params, readings).lower(lowering_platforms=("cuda",)).as_text()
        summaries[method] = jax.tree.map(np.asarray, run(params, readings))
    for library_call in ("cusolver", "triangular_solve"):
        assert library_call in programs["lapack"] and library_call not in programs["unrolled"]
    lapack, unrolled = summaries["lapack"], summaries["unrolled"]
    if task_name == "block_task2":
        assert np.max(lapack.gate_fraction) > 0.1  # the gate's solves decided wrenches
    for name in ("success", "diverged"):
        np.testing.assert_array_equal(getattr(unrolled, name), getattr(lapack, name))
    for name in ("total_return", "final_error", "s", "sd", "lyapunov", "force_max", "energy_output", "tank_min",
                 "gate_fraction", "wrench_change_max"):
        expected = getattr(lapack, name)
        scale = float(np.max(np.abs(expected)))
        np.testing.assert_allclose(getattr(unrolled, name), expected, rtol=1e-4, atol=1e-5 * scale, err_msg=name)

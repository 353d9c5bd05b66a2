"""The throughput benchmark runs and reports a positive rate (its numbers belong in BENCHMARKS.md,
not in tests)."""

from benchmarks.rollout_throughput import measure
from imogic_jax.tasks import make_task


def test_measure_reports_physics_steps_per_second():
    task = make_task("block_task1")
    result = measure(task, "native", batch=2, repeats=1)
    assert result["physics_steps_per_second"] > 0 and result["batch"] == 2
    assert result["seconds"] <= result["first_call_seconds"] + 1.0

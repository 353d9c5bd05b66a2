"""The control step alone: what the computation between two physics calls costs, per batch size.

    python -m benchmarks.control_step --task block_task2 --batch 15360 --out results/control_step
    python -m benchmarks.control_step --trace results/control_step/trace    # and its kernels by time
    python -m benchmarks.control_step --batch 4 --horizon 3 --repeats 1      # a smoke test

An engine alternates physics with `rollout.step.batched_control_step`: the task's observation,
the policy, the passivity layer (observer, tank and gate), the controls, the reward terms and the
step's record. On a GPU, a large share of the Warp engine's rollout is spent between its physics
calls (`benchmarks.warp_physics`, whose `--trace` traces the whole rollout); this benchmark
runs the control step without physics, so it can be timed and traced alone on any device. For
each `--batch`: `--horizon` control steps (the task's by default) in one jitted scan, and the
rollouts' summary, as an engine compiles them; the policies are the throughput benchmark's set
(the initial search distribution's samples and learned policies); the readings are those of
start states of the task's distribution with random joint velocities (MuJoCo C, float32 on the
device), moved at every step so that nothing is hoisted out of the loop. The gate's fallback
runs at every step (`skip_unneeded_fallback=False`), as the Warp engine runs it, or with
`--skip-unneeded-fallback` behind a branch as the native engine does.

Prints and writes `control_step.json` (with the device and versions) and `control_step.md` to
`--out`: seconds per control step (median of `--repeats` after the compiling call), and with
`--trace` the largest operations of the traced call (`benchmarks.trace_summary`).
"""

import argparse
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from jax import lax

from benchmarks.throughput import LEARNED, policy_set, positive_integer
from benchmarks.trace_summary import markdown as trace_markdown
from benchmarks.trace_summary import newest_trace, phase_operations, trace_events
from benchmarks.training_runs import machine, timed, write_outputs
from imogic_jax.policy import IMogicParams
from imogic_jax.rollout.step import DEFAULT_LAYER, batched_control_step, initial_tank
from imogic_jax.rollout.summary import Rollouts, summarize_records
from imogic_jax.runtime import configure_runtime
from imogic_jax.tasks import TASK_NAMES, make_task
from imogic_jax.tasks.base import Readings, Task, readings_from_mjdata

DISTINCT_STATES = 256  # start states read with MuJoCo C; larger batches cycle through them
START_SPEED = 0.1  # standard deviation of the start states' joint velocities (rad/s or m/s)
DRIFT = 1e-5  # per control step, added to the readings' positions and velocities
TRACE_PHASE = "control_step"  # benchmarks.trace_summary's window of the traced call


def start_readings(task: Task, batch: int, seed: int = 0) -> Readings:
    """Readings (batch, ...) float32 of start states with random joint velocities, cycled."""
    rng = np.random.default_rng(seed)
    qpos = task.sample_initial_qpos(rng, min(batch, DISTINCT_STATES))
    data = mujoco.MjData(task.model)
    distinct = []
    for state in qpos:
        data.qpos[:] = state
        data.qvel[:] = rng.normal(scale=START_SPEED, size=task.model.nv)
        distinct.append(readings_from_mjdata(task.model, data, task.site_id))
    picks = np.arange(batch) % len(distinct)
    return Readings(*(jnp.asarray(np.stack(field)[picks], jnp.float32) for field in zip(*distinct, strict=True)))


def control_loop(task: Task, horizon: int, skip_unneeded_fallback: bool):
    """The jitted scan of `horizon + 1` control steps over fixed readings that drift; -> Rollouts."""

    @jax.jit
    def run(params: IMogicParams, readings: Readings) -> Rollouts:
        def control(carry, step):
            wrench, tank = carry
            moved = readings._replace(qpos=readings.qpos + DRIFT * step, qvel=readings.qvel + DRIFT * step)
            _, wrench, tank, record = batched_control_step(
                task, DEFAULT_LAYER, params, moved, wrench, tank, step == 0, step == horizon,
                skip_unneeded_fallback=skip_unneeded_fallback)
            return (wrench, tank), record

        tank = jax.vmap(lambda r: initial_tank(task, r))(readings)
        wrench = jnp.zeros((readings.qpos.shape[0], task.dim), readings.qpos.dtype)
        _, records = lax.scan(control, (wrench, tank), jnp.arange(horizon + 1, dtype=readings.qpos.dtype))
        return summarize_records(jax.tree.map(lambda leaf: jnp.swapaxes(leaf, 0, 1), records), decimation=1)

    return run


def measure(task: Task, batch: int, horizon: int, repeats: int,
            skip_unneeded_fallback: bool) -> tuple[dict[str, Any], Callable[[], Rollouts]]:
    """One batch size's row (seconds per control step and of the compiling call), and its call."""
    params = jax.tree.map(lambda leaf: jnp.asarray(leaf, jnp.float32), policy_set(task, batch, LEARNED.get(task.name)))
    readings = start_readings(task, batch)
    run = control_loop(task, horizon, skip_unneeded_fallback)
    times = timed(lambda: run(params, readings), repeats)
    steps = horizon + 1
    row = {"batch": batch, "horizon": horizon, "first_call_s": times["first_s"], "loop_s": times["median_s"],
           "ms_per_control_step": 1e3 * times["median_s"] / steps,
           "ns_per_simulation_step": 1e9 * times["median_s"] / (steps * batch)}
    return row, lambda: run(params, readings)


def traced_operations(run, directory: Path, top: int) -> tuple[dict, str]:
    """Traces one call of `run` with jax.profiler; its phase's operations and their Markdown table."""
    from benchmarks.sweep_scale import PHASE_ANNOTATION

    with (jax.profiler.trace(str(directory), create_perfetto_trace=True),
          jax.profiler.TraceAnnotation(PHASE_ANNOTATION + TRACE_PHASE)):
        jax.block_until_ready(run())
    phases = phase_operations(trace_events(newest_trace(directory)))
    return phases, trace_markdown(phases, top)


def markdown(document: dict) -> str:
    lines = [f"Control step alone, {document['task']} ({document['machine']['device']}); gate's fallback "
             f"{'behind a branch' if document['skip_unneeded_fallback'] else 'at every step'}", "",
             "| batch | control steps | ms per control step | ns per simulation step | first call [s] |",
             "|---|---|---|---|---|"]
    lines += [f"| {row['batch']} | {row['horizon'] + 1} | {row['ms_per_control_step']:.3f} | "
              f"{row['ns_per_simulation_step']:.1f} | {row['first_call_s']:.2f} |" for row in document["rows"]]
    if document.get("trace"):
        lines += ["", f"Operations of one traced call at batch {document['rows'][-1]['batch']}:", "",
                  document["trace"]]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", choices=TASK_NAMES, default="block_task2")
    parser.add_argument("--batch", nargs="+", type=positive_integer, default=[15360])
    parser.add_argument("--horizon", type=positive_integer, default=None, help="control steps; the task's by default")
    parser.add_argument("--repeats", type=positive_integer, default=5)
    parser.add_argument("--skip-unneeded-fallback", action="store_true",
                        help="run the gate's fallback behind a branch (the native engine's way)")
    parser.add_argument("--trace", type=Path, default=None, help="trace one call at the last batch size here")
    parser.add_argument("--top", type=positive_integer, default=15, help="operations listed from the trace")
    parser.add_argument("--out", type=Path, default=Path("results/control_step"))
    args = parser.parse_args(argv)
    configure_runtime()
    task = make_task(args.task)
    horizon = args.horizon or task.timing.horizon
    document: dict[str, Any] = {"task": task.name, "machine": machine(),
                                "skip_unneeded_fallback": args.skip_unneeded_fallback, "rows": []}
    run = None
    for batch in args.batch:
        row, run = measure(task, batch, horizon, args.repeats, args.skip_unneeded_fallback)
        document["rows"].append(row)
        print(f"batch {batch}: {row['ms_per_control_step']:.3f} ms per control step", flush=True)
    if args.trace is not None and run is not None:
        document["operations"], document["trace"] = traced_operations(run, args.trace, args.top)
    write_outputs(args.out, "control_step", document, markdown(document))


if __name__ == "__main__":
    main()

"""The sharded engines against the plain ones on this machine's devices: same numbers, same speed.

    python -m benchmarks.sharding_check --engine warp --batch 16384 --out results/sharding
    python -m benchmarks.sharding_check --engine native --batch 60 --seeds 4   # on a CPU

Two measurements, each with `sharding=never` (one program on the default device) and
`sharding=always` (the batch split over all local devices with `jax.shard_map`, padded to divide;
on a machine with one device the sharded program on that device):

- **rollouts**: one engine's rollouts of `--batch` policies (the throughput benchmark's policy
  set), timed in alternation (`--repeats` each, medians, after a first call of each that
  compiles): physics steps/s of both and their ratio, and how far the results differ (the
  largest absolute difference of the returns, the fraction of rollouts whose success agrees);
- **training**: `python -m experiments.train` with `--seeds` searches for `--iterations`
  iterations under each setting (separate processes); whether every line of metrics.jsonl
  (wall times left out) is the same, and else the largest relative difference of `return_mean`.

Writes `sharding.json` (with the device and versions) and `sharding.md` to `--out`.
"""

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import jax
import numpy as np

from benchmarks.throughput import LEARNED, policy_set
from benchmarks.training_runs import machine, train_in_subprocess, write_outputs
from imogic_jax.rollout import make_rollout
from imogic_jax.runtime import configure_runtime
from imogic_jax.tasks import TASK_NAMES, make_task

SETTINGS = ("never", "always")


def compare_rollouts(task_name: str, engine: str, batch: int, repeats: int) -> dict[str, Any]:
    """Both settings' rollouts of the same policies, timed in alternation."""
    task = make_task(task_name)
    params = policy_set(task, batch, LEARNED.get(task_name))
    starts = np.tile(task.initial_qpos(), (batch, 1))
    functions = {setting: make_rollout(task, backend=engine, num_rollouts=batch, sharding=setting)
                 for setting in SETTINGS}
    results, first_call, times = {}, {}, {setting: [] for setting in SETTINGS}
    for setting, function in functions.items():
        started = time.perf_counter()
        results[setting] = jax.device_get(jax.block_until_ready(function(params, starts)))
        first_call[setting] = time.perf_counter() - started
    for _ in range(repeats):
        for setting, function in functions.items():
            started = time.perf_counter()
            jax.block_until_ready(function(params, starts))
            times[setting].append(time.perf_counter() - started)
    steps = batch * task.timing.horizon * task.timing.num_substeps
    rate = {setting: steps / statistics.median(times[setting]) for setting in SETTINGS}
    plain, split = results["never"], results["always"]
    return {
        "task": task_name, "engine": engine, "batch": batch, "repeats": repeats,
        "physics_steps_per_second": rate, "ratio_sharded_to_plain": rate["always"] / rate["never"],
        "first_call_s": first_call,
        "return_max_abs_difference": float(np.max(np.abs(plain.total_return - split.total_return))),
        "identical": bool(all(np.array_equal(a, b) for a, b in zip(jax.tree.leaves(plain), jax.tree.leaves(split),
                                                                     strict=True))),
        "success_agreement": float(np.mean(plain.success == split.success)),
        "success_rate": {"never": float(np.mean(plain.success)), "always": float(np.mean(split.success))},
    }


def compare_training(task_name: str, engine: str, seeds: int, iterations: int) -> dict[str, Any]:
    """Both settings' training metrics, each run in its own process."""
    walls, runs = {}, {}
    with tempfile.TemporaryDirectory() as directory:
        for setting in SETTINGS:
            walls[setting], records = train_in_subprocess(
                [f"task={task_name}", f"backend={engine}", f"num_seeds={seeds}", f"iterations={iterations}",
                 f"sharding={setting}"], Path(directory) / setting)
            runs[setting] = [{key: value for key, value in record.items() if key != "wall_s"} for record in records]
    plain, split = (np.array([record["return_mean"] for record in runs[s]], float) for s in SETTINGS)
    return {
        "task": task_name, "engine": engine, "seeds": seeds, "iterations": iterations,
        "process_wall_s": walls,
        "metrics_identical": runs["never"] == runs["always"],
        "return_mean_max_relative_difference": float(np.max(np.abs(plain - split) / np.maximum(np.abs(plain), 1e-12))),
        "final_success_rate": {s: [r["success_rate"] for r in runs[s][-seeds:]] for s in SETTINGS},
    }


def markdown(document: dict[str, Any]) -> str:
    rollouts, training = document["rollouts"], document["training"]
    rate = rollouts["physics_steps_per_second"]
    return "\n".join([
        f"Device: {document['device']}; {len(jax.local_devices())} local device(s)", "",
        "| measurement | sharding=never | sharding=always | comparison |", "|---|---|---|---|",
        f"| {rollouts['task']} {rollouts['engine']} rollouts of {rollouts['batch']}: physics steps/s "
        f"(median of {rollouts['repeats']}) | {rate['never']:.3g} | {rate['always']:.3g} | "
        f"ratio {rollouts['ratio_sharded_to_plain']:.3f} |",
        f"| same rollouts: identical / largest return difference / success agreement | | | "
        f"{rollouts['identical']} / {rollouts['return_max_abs_difference']:.3g} / "
        f"{rollouts['success_agreement']:.3f} |",
        f"| training, {training['seeds']} searches x {training['iterations']} iterations: process wall time [s] | "
        f"{training['process_wall_s']['never']:.1f} | {training['process_wall_s']['always']:.1f} | |",
        f"| same metrics.jsonl (wall times aside) / largest relative return_mean difference | | | "
        f"{training['metrics_identical']} / {training['return_mean_max_relative_difference']:.3g} |",
    ])


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", choices=TASK_NAMES, default="block_task2")
    parser.add_argument("--engine", choices=("native", "mjx", "warp"), default="native")
    parser.add_argument("--batch", type=int, default=60)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--seeds", type=int, default=4, help="searches in the training comparison")
    parser.add_argument("--iterations", type=int, default=50)
    parser.add_argument("--out", type=Path, default=Path("results/sharding"))
    args = parser.parse_args(argv)
    if min(args.batch, args.repeats, args.seeds, args.iterations) < 1:
        parser.error("--batch, --repeats, --seeds and --iterations must be integers >= 1")
    configure_runtime()
    document = {**machine(), "rollouts": compare_rollouts(args.task, args.engine, args.batch, args.repeats)}
    print(json.dumps(document["rollouts"]), flush=True)
    document["training"] = compare_training(args.task, args.engine, args.seeds, args.iterations)
    print(json.dumps(document["training"]), flush=True)
    write_outputs(args.out, "sharding", document, markdown(document))


if __name__ == "__main__":
    main()

"""Rollout throughput of the engines: physics steps per second, compile time excluded.

    python -m benchmarks.rollout_throughput --task block_task1 --backends native mjx --batch 15 128

Each measurement rolls out a batch of i-MOGIC policies sampled from the task's initial search
distribution for one full episode, after a warm-up call that compiles; it blocks until the
results are ready and reports the best of `--repeats` runs.
"""

import argparse
import json
import time

import jax
import numpy as np

from imogic_jax import search
from imogic_jax.impedance_design import structured_critical_damping
from imogic_jax.rollout import make_rollout
from imogic_jax.runtime import configure_runtime
from imogic_jax.tasks import TASK_NAMES, make_task
from imogic_jax.training.records import device_description, versions


def sample_policies(task, num: int, seed: int):
    config = search.SearchConfig(num_components=2, dim=task.dim, num_samples=num, num_elites=1,
                                 block_diagonal=task.dim == 6)
    state = search.init_uninformative(config, stiffness=100.0, damping=structured_critical_damping(
        np.eye(task.dim) * 2.0, np.eye(task.dim) * 100.0, num_blocks=config.num_blocks))
    population, _ = search.ask(jax.random.PRNGKey(seed), state, search.make_params())
    return population


def measure(task, backend: str, batch: int, repeats: int) -> dict:
    engine = make_rollout(task, backend=backend, num_rollouts=batch)
    params = sample_policies(task, batch, seed=0)
    starts = np.tile(task.initial_qpos(), (batch, 1))
    tick = time.perf_counter()
    jax.block_until_ready(engine(params, starts))
    compile_s = time.perf_counter() - tick
    best = np.inf
    for _ in range(repeats):
        tick = time.perf_counter()
        jax.block_until_ready(engine(params, starts))
        best = min(best, time.perf_counter() - tick)
    steps = batch * task.timing.horizon * task.timing.num_substeps
    return {"task": task.name, "backend": backend, "batch": batch, "seconds": best,
            "first_call_seconds": compile_s, "physics_steps_per_second": steps / best}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", choices=TASK_NAMES, default="block_task1")
    parser.add_argument("--backends", nargs="+", choices=("native", "mjx"), default=["native", "mjx"])
    parser.add_argument("--batch", nargs="+", type=int, default=[15, 128])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", help="also write the measurements to this file")
    args = parser.parse_args(argv)
    configure_runtime()
    task = make_task(args.task)
    print(f"device: {device_description()}; versions: {versions()}")
    results = []
    for backend in args.backends:
        for batch in args.batch:
            result = measure(task, backend, batch, args.repeats)
            results.append(result)
            rate, seconds, first = (result[key] for key in ("physics_steps_per_second", "seconds",
                                                            "first_call_seconds"))
            print(f"{task.name:12s} {backend:6s} batch {batch:6d}: {rate:10.3g} physics steps/s "
                  f"({seconds:.3f} s per batch; first call {first:.1f} s)")
    if args.json:
        with open(args.json, "w") as file:
            json.dump({"device": device_description(), "versions": versions(), "results": results}, file, indent=2)


if __name__ == "__main__":
    main()

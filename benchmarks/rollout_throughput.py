"""Rollout throughput of the engines: physics steps per second, compile time excluded.

    python -m benchmarks.rollout_throughput --task block_task1 --backends native mjx --batch 15 128

Each measurement rolls out a batch of certified i-MOGIC policies sampled from the task's initial
search distribution (the paper's settings) for one full episode, after a warm-up call that compiles; it blocks until the
results are ready and reports the best of `--repeats` runs.
"""

import argparse
import json
import time

import jax
import numpy as np

from imogic_jax import search
from imogic_jax.cli.train import compose_config
from imogic_jax.initialization import hold_spec, initial_search_state
from imogic_jax.rollout import PASSIVITY_MODES, Layer, make_rollout
from imogic_jax.runtime import configure_runtime
from imogic_jax.tasks import TASK_NAMES, make_task
from imogic_jax.training.records import device_description, versions


def sample_policies(task, num: int, seed: int):
    """`num` certified policies of the task's initial search distribution.

    The paper's settings (`conf/task/`): what the first iteration of a training run rolls out.
    """
    settings = compose_config(f"task={task.name}")
    config = search.SearchConfig(num_components=settings.K, dim=task.dim, num_samples=num, num_elites=1,
                                 block_diagonal=task.dim == 6)
    spec = hold_spec(task, margin=settings.hold_margin)
    state = initial_search_state(task, config, init=settings.init, stiffness=settings.init_stiffness,
                                 rotation_stiffness=settings.init_rotation_stiffness, hold=spec)
    population, _ = search.ask(jax.random.PRNGKey(seed), state, search.make_params(hold=spec))
    return population


def measure(task, backend: str, batch: int, repeats: int, passivity: str = "tank") -> dict:
    engine = make_rollout(task, backend=backend, num_rollouts=batch, layer=Layer.from_mode(passivity))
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
    return {"task": task.name, "backend": backend, "passivity": passivity, "batch": batch, "seconds": best,
            "first_call_seconds": compile_s, "physics_steps_per_second": steps / best}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", choices=TASK_NAMES, default="block_task1")
    parser.add_argument("--backends", nargs="+", choices=("native", "mjx"), default=["native", "mjx"])
    parser.add_argument("--batch", nargs="+", type=int, default=[15, 128])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--passivity", nargs="+", choices=PASSIVITY_MODES, default=["tank"],
                        help="the passivity layer's gate on (tank) or off (the observer only)")
    parser.add_argument("--json", help="also write the measurements to this file")
    args = parser.parse_args(argv)
    configure_runtime()
    task = make_task(args.task)
    print(f"device: {device_description()}; versions: {versions()}")
    results = []
    for backend in args.backends:
        for batch in args.batch:
            for passivity in args.passivity:
                result = measure(task, backend, batch, args.repeats, passivity)
                results.append(result)
                rate, seconds, first = (result[key] for key in ("physics_steps_per_second", "seconds",
                                                                "first_call_seconds"))
                print(f"{task.name:12s} {backend:6s} {passivity:4s} batch {batch:6d}: {rate:10.3g} physics steps/s "
                      f"({seconds:.3f} s per batch; first call {first:.1f} s)")
    if args.json:
        with open(args.json, "w") as file:
            json.dump({"device": device_description(), "versions": versions(), "results": results}, file, indent=2)


if __name__ == "__main__":
    main()

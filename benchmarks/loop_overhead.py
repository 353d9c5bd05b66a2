"""The training loop's own cost at many searches, with the rollouts taken out of it.

    python -m benchmarks.loop_overhead --num-seeds 1024 --iterations 20 --out results/loop_overhead

Runs `training.trainer.train` (the loop that `imogic-train` runs: certified sampling, guards,
update, records, checkpoints, exploration.npz, the final summary) for `--num-seeds` searches of
block Task 2, with a stand-in engine: one real batch of N_s rollouts of the native engine,
computed once and returned for every search at every call. What remains is what a faster engine
cannot remove. From the run's files and its console lines, stamped as they arrive:

- set-up: from the call to the first iteration (the trainer, the engine's stand-in);
- the first iteration (compiling or loading the sampler, guards and update) and the median of
  the later ones (`wall_s` of metrics.jsonl: ask, guards, stand-in, tell, records);
- between the iterations: the host's work outside them (metrics lines, exploration.npz,
  checkpoints), each gap and their sum (`loop_wall_s` less `training_wall_s`);
- after the loop: the final evaluation and summary (`wall_s` less `loop_wall_s`).

Writes `loop_overhead.json` (with the device and versions) and `loop_overhead.md` to `--out`.
"""

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks.training_runs import machine, write_outputs
from imogic_jax.cli.train import compose_config
from imogic_jax.rollout import Rollouts, make_rollout
from imogic_jax.runtime import configure_runtime
from imogic_jax.tasks import TASK_NAMES, make_task
from imogic_jax.training.trainer import train


class RepeatedBatch:
    """A stand-in engine: the rollouts of the first call's first N_s members, repeated for every row."""

    def __init__(self, task_name: str, config: Any):
        self._task = make_task(task_name)
        self._size = config.num_samples
        self._engine = make_rollout(self._task, backend="native", num_rollouts=self._size)
        self._batch: Rollouts | None = None

    def __call__(self, params: Any, initial_qpos: np.ndarray) -> Rollouts:
        """The batch of the first call, repeated to len(initial_qpos) rows."""
        rows = len(initial_qpos)
        if self._batch is None:
            first = jax.tree.map(lambda leaf: np.resize(np.asarray(leaf), (self._size, *leaf.shape[1:])), params)
            self._batch = self._engine(first, np.resize(initial_qpos, (self._size, initial_qpos.shape[1])))
        repeats = -(-rows // self._size)
        return jax.tree.map(lambda leaf: jnp.tile(leaf, (repeats,) + (1,) * (leaf.ndim - 1))[:rows], self._batch)


def run(task: str, num_seeds: int, iterations: int) -> dict[str, Any]:
    """One training loop with the stand-in engine; its times (s)."""
    config = compose_config(f"task={task}", f"num_seeds={num_seeds}", f"iterations={iterations}",
                            "video=false", "figures=false", f"checkpoint_every={min(10, iterations)}")
    stamps: list[tuple[float, str]] = []
    with tempfile.TemporaryDirectory() as directory:
        run_dir = Path(directory) / "run"
        started = time.perf_counter()
        summary = train(config, run_dir, log=lambda line: stamps.append((time.perf_counter() - started, line)),
                        engine=RepeatedBatch(task, config))
        total_s = time.perf_counter() - started
        walls = {}
        for line in (run_dir / "metrics.jsonl").read_text().splitlines():
            record = json.loads(line)
            walls[record["iteration"]] = record["wall_s"]
    assert summary is not None
    ends = [seconds for seconds, line in stamps if " it " in line]  # each iteration's progress line
    gaps = [ends[i] - ends[i - 1] - walls[i + 1] for i in range(1, len(ends))]
    return {
        "num_seeds": num_seeds, "rollouts_an_iteration": num_seeds * config.num_samples, "iterations": iterations,
        "set_up_s": ends[0] - walls[1], "first_iteration_s": walls[1],
        "iteration_s": statistics.median(walls[i] for i in sorted(walls)[1:]),
        "between_iterations_s": summary["loop_wall_s"] - summary["training_wall_s"],
        "gap_median_s": statistics.median(gaps), "gap_max_s": max(gaps),
        "after_loop_s": summary["wall_s"] - summary["loop_wall_s"], "total_s": total_s,
    }


COLUMNS = ("num_seeds", "rollouts_an_iteration", "set_up_s", "first_iteration_s", "iteration_s",
           "between_iterations_s", "gap_median_s", "gap_max_s", "after_loop_s", "total_s")


def markdown(document: dict[str, Any]) -> str:
    lines = [f"Device: {document['device']}; task {document['task']}, {document['iterations']} iterations, "
             "a stand-in engine (one native batch of N_s rollouts, repeated)", "",
             "| " + " | ".join(COLUMNS) + " |", "|---" * len(COLUMNS) + "|"]
    for row in document["rows"]:
        lines.append("| " + " | ".join(f"{row[key]:.3g}" if isinstance(row[key], float) else str(row[key])
                                       for key in COLUMNS) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", choices=TASK_NAMES, default="block_task2")
    parser.add_argument("--num-seeds", type=int, nargs="+", default=[64, 1024])
    parser.add_argument("--iterations", type=int, default=20)
    parser.add_argument("--out", type=Path, default=Path("results/loop_overhead"))
    args = parser.parse_args(argv)
    if any(n < 1 for n in args.num_seeds) or args.iterations < 2:
        parser.error("--num-seeds must be >= 1 and --iterations >= 2 (a first iteration and later ones)")
    configure_runtime()
    document = {**machine(), "task": args.task, "iterations": args.iterations, "rows": []}
    for num_seeds in args.num_seeds:
        document["rows"].append(run(args.task, num_seeds, args.iterations))
        print(json.dumps(document["rows"][-1]), flush=True)
    write_outputs(args.out, "loop_overhead", document, markdown(document))


if __name__ == "__main__":
    main()

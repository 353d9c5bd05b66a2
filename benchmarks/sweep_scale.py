"""Sweep scale: many independent paper-scale searches in one program, timed whole and by phase.

    python -m benchmarks.sweep_scale --num-seeds 64 --out results/sweep            # this CPU
    python -m benchmarks.sweep_scale --backend warp --num-seeds 64 1024 --out results/sweep_gpu

For each `--num-seeds` N (block Task 2 by default: N searches of 15 rollouts each, 15 N rollouts an
iteration):

- **the whole training**: `python -m experiments.train task=... num_seeds=N iterations=50
  video=false figures=false` in its own process, its process wall time (start-up, compilation
  and the final evaluation included), the iterations' time (`training_wall_s` of `summary.json`),
  the first iteration and the median of the others (`wall_s` of metrics.jsonl), the host's time
  between the iterations (`loop_wall_s` less `training_wall_s`) and after them (the final
  evaluation and summary: `wall_s` less `loop_wall_s`);
- **by phase** (in this process, `--phase-iterations` iterations after one that compiles,
  medians): the certified sampler (`ask`), the guards that re-check every sampled set (eq. (6)
  and the hold certificate), the rollouts, the update (`tell`) and the host's records
  (`Trainer.iteration_records`: the per-seed metrics lines), each with `block_until_ready`;
  with `--trace DIR`, the last of those iterations under `jax.profiler.trace` (a Perfetto trace
  in DIR/N/, each phase annotated), which `python -m benchmarks.trace_summary DIR/N` splits into
  the device's (or, on a CPU, XLA's) operations by phase. On the Warp engine on a GPU (jax 0.11.2,
  warp-lang 1.20.1, an H100, 2026-12-21) the traced rollout stopped with CUDA_ERROR_LAUNCH_FAILED
  while the same rollouts ran untraced; `benchmarks.warp_physics` splits that engine's time instead.

Writes `sweep.json` (with the device and versions) and `sweep.md` to `--out`.
"""

import argparse
import contextlib
import json
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax

from benchmarks.training_runs import machine, train_in_subprocess, write_outputs
from imogic_jax.cli.train import compose_config
from imogic_jax.runtime import configure_runtime
from imogic_jax.tasks import TASK_NAMES
from imogic_jax.training.trainer import Trainer, merge_seeds

PHASES = ("ask", "guards", "rollouts", "tell", "records")
PHASE_ANNOTATION = "sweep_phase_"  # + the phase: its window in a trace


def whole_training(task: str, backend: str, num_seeds: int, iterations: int) -> dict[str, Any]:
    """One full training run in its own process."""
    with tempfile.TemporaryDirectory() as directory:
        run_dir = Path(directory) / "run"
        process_s, records = train_in_subprocess([f"task={task}", f"backend={backend}", f"num_seeds={num_seeds}",
                                               f"iterations={iterations}"], run_dir)
        summary = json.loads((run_dir / "summary.json").read_text())
    walls = {record["iteration"]: record["wall_s"] for record in records}
    later = [walls[i] for i in sorted(walls)[1:]]
    return {"process_wall_s": process_s, "training_wall_s": summary["training_wall_s"],
            "first_iteration_s": walls[min(walls)], "iteration_s": statistics.median(later) if later else None,
            "between_iterations_s": summary["loop_wall_s"] - summary["training_wall_s"],
            "after_loop_s": summary["wall_s"] - summary["loop_wall_s"]}


def _timed(phase: str, call: Callable[[], Any]) -> tuple[float, Any]:
    started = time.perf_counter()
    with jax.profiler.TraceAnnotation(PHASE_ANNOTATION + phase):  # its window in a --trace
        result = jax.block_until_ready(call())
    return time.perf_counter() - started, result


def by_phase(task: str, backend: str, num_seeds: int, iterations: int, trace_dir: Path | None = None
             ) -> dict[str, float]:
    """Median seconds of each phase of an iteration, after a first iteration that compiles.

    With `trace_dir`, the last iteration runs under `jax.profiler.trace` (a Perfetto trace
    there, each phase annotated; `python -m benchmarks.trace_summary` reads it).
    """
    config = compose_config(f"task={task}", f"backend={backend}", f"num_seeds={num_seeds}", "video=false",
                            "figures=false")
    times: dict[str, list[float]] = {phase: [] for phase in PHASES}
    with tempfile.TemporaryDirectory() as directory:
        trainer = Trainer(config, Path(directory), log=lambda _line: None)
        try:
            state = trainer.fresh_state()
            for iteration in range(iterations + 1):
                traced = trace_dir is not None and iteration == iterations
                with (jax.profiler.trace(str(trace_dir), create_perfetto_trace=True) if traced
                      else contextlib.nullcontext()):
                    spent, state = _one_iteration(trainer, state, iteration)
                if iteration:  # the first compiles
                    for phase, seconds in spent.items():
                        times[phase].append(seconds)
        finally:
            trainer.close()
    return {phase: statistics.median(values) for phase, values in times.items()}


def _one_iteration(trainer: Trainer, state: Any, iteration: int) -> tuple[dict[str, float], Any]:
    """The training loop's iteration, phase by phase, each to completion; the seconds of each."""
    spent: dict[str, float] = {}
    spent["ask"], (population, state) = _timed("ask", lambda: trainer.ask(state, iteration))
    flat = merge_seeds(population)
    spent["guards"], (violations, uncertified) = _timed("guards", lambda: trainer.guard(flat, iteration))
    spent["rollouts"], rollouts = _timed("rollouts", lambda: trainer.engine(flat, trainer.initial_qpos))
    spent["tell"], (state, metrics) = _timed("tell", lambda: trainer.tell(population, rollouts, state))
    metrics = {**jax.device_get(metrics), "stability_violations": violations,
               "certificate_violations": uncertified}
    spent["records"], _ = _timed("records", lambda: [
        json.dumps(record) for record in trainer.iteration_records(metrics, rollouts, iteration + 1, 0.0)])
    return spent, state


def markdown(document: dict[str, Any]) -> str:
    lines = [f"Device: {document['device']}; task {document['task']}, backend {document['backend']}", "",
             "| searches | rollouts an iteration | process wall [s] | iterations [s] | first iteration [s] | "
             "iteration [s] | between iterations [s] | after them [s] | "
             + " | ".join(f"{phase} [s]" for phase in PHASES) + " |",
             "|---" * (8 + len(PHASES)) + "|"]
    for row in document["rows"]:
        whole, phases = row.get("whole") or {}, row.get("phases") or {}

        def cell(value):
            return "-" if value is None else f"{value:.3g}"

        lines.append(f"| {row['num_seeds']} | {row['num_seeds'] * 15} | {cell(whole.get('process_wall_s'))} | "
                     f"{cell(whole.get('training_wall_s'))} | {cell(whole.get('first_iteration_s'))} | "
                     f"{cell(whole.get('iteration_s'))} | {cell(whole.get('between_iterations_s'))} | "
                     f"{cell(whole.get('after_loop_s'))} | " + " | ".join(cell(phases.get(p)) for p in PHASES) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", choices=TASK_NAMES, default="block_task2")
    parser.add_argument("--backend", choices=("native", "native_loop", "mjx", "warp"), default="native")
    parser.add_argument("--num-seeds", nargs="+", type=int, default=[64])
    parser.add_argument("--iterations", type=int, default=50, help="of the whole training")
    parser.add_argument("--phase-iterations", type=int, default=3)
    parser.add_argument("--no-whole", dest="whole", action="store_false", help="only the phases")
    parser.add_argument("--trace", type=Path, default=None,
                        help="a jax.profiler trace of the last phase iteration, in TRACE/<searches>/ "
                             "(read it with python -m benchmarks.trace_summary)")
    parser.add_argument("--out", type=Path, default=Path("results/sweep"))
    args = parser.parse_args(argv)
    if min(*args.num_seeds, args.iterations, args.phase_iterations) < 1:
        parser.error("--num-seeds, --iterations and --phase-iterations must be integers >= 1")
    configure_runtime()
    document = {**machine(), "task": args.task, "backend": args.backend, "rows": []}
    for num_seeds in args.num_seeds:
        row: dict[str, Any] = {"num_seeds": num_seeds,
                               "phases": by_phase(args.task, args.backend, num_seeds, args.phase_iterations,
                                                   None if args.trace is None else args.trace / str(num_seeds))}
        print(json.dumps(row), flush=True)
        if args.whole:
            row["whole"] = whole_training(args.task, args.backend, num_seeds, args.iterations)
            print(json.dumps(row), flush=True)
        document["rows"].append(row)
        # After every row, so that a long run stopped early keeps what it measured.
        write_outputs(args.out, "sweep", document, markdown(document))


if __name__ == "__main__":
    main()

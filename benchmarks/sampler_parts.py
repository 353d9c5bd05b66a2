"""What the certified sampler of many searches costs, part by part, on this machine's default device.

    python -m benchmarks.sampler_parts --num-seeds 1024 --out results/sampler_parts

For N paper-scale searches (block Task 2 by default, the trainer's initial state and sampler
settings), medians over `--repeats` calls after one that compiles (`block_until_ready`):

- `iteration_keys`: the N PRNG keys of an iteration (`Trainer.iteration_keys`);
- `ask`: one `vmap(search.ask)` over the N searches (all rounds of the rejection), once with each
  way of the hold certificate's Cholesky factors and whitening (`imogic_jax.small_cholesky`:
  LAPACK, which off the CPU is cuSOLVER and cuBLAS, and the written-out forms);
- `draws`: one loop step's draws, `rounds_per_step` rounds of N_s draws for every search (the
  same distribution sampled without the certificate);
- `certificate`: the hold certificate of that step's N x rounds_per_step x N_s candidates, with
  each way again, and `is_stable` (eq. (6)) of the same candidates.

Writes `sampler_parts.json` (with the device and versions) and `sampler_parts.md` to `--out`.
"""

import argparse
import dataclasses
import tempfile
from pathlib import Path
from typing import Any

import jax

from benchmarks.training_runs import machine, timed, write_outputs
from imogic_jax import hold, policy, search, small_cholesky
from imogic_jax.cli.train import compose_config
from imogic_jax.runtime import configure_runtime
from imogic_jax.tasks import TASK_NAMES
from imogic_jax.training.trainer import Trainer


def parts(task: str, num_seeds: int, repeats: int) -> dict[str, Any]:
    """The timings of the module docstring, by name."""
    config = compose_config(f"task={task}", "backend=mjx", f"num_seeds={num_seeds}", "video=false", "figures=false")
    results: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as directory:
        trainer = Trainer(config, Path(directory), log=lambda _line: None)
        try:
            state, params = trainer.fresh_state(), trainer.search_params
            results["iteration_keys"] = timed(lambda: trainer.iteration_keys(1), repeats)
            keys = trainer.iteration_keys(1)
            # One loop step's draws: rounds_per_step rounds of N_s, drawn as one population of the
            # same distribution without the certificate (the paper's sampler).
            rounds = state.config.rounds_per_step
            drawing = state._replace(config=dataclasses.replace(
                state.config, stability="continuous", num_samples=rounds * state.config.num_samples))
            draw = jax.jit(jax.vmap(search.ask, in_axes=(0, 0, None)))
            results["draws"] = {**timed(lambda: draw(keys, drawing, params), repeats), "rounds_per_step": rounds}
            candidates = jax.tree.map(lambda leaf: leaf.reshape(-1, *leaf.shape[2:]), draw(keys, drawing, params)[0])
            stable = jax.jit(jax.vmap(policy.is_stable))
            results["is_stable"] = {**timed(lambda: stable(candidates), repeats),
                                    "candidates": int(candidates.sharpness.shape[0])}
            chosen = small_cholesky.default_method
            try:
                for method in small_cholesky.METHODS:
                    small_cholesky.default_method = lambda method=method: method  # read when traced
                    ask = jax.jit(jax.vmap(search.ask, in_axes=(0, 0, None)))
                    results[f"ask_{method}"] = timed(lambda ask=ask: ask(keys, state, params), repeats)
                    certified = jax.jit(jax.vmap(lambda member: hold.certificate(member, params.hold).certified))
                    results[f"certificate_{method}"] = timed(lambda c=certified: c(candidates), repeats)
            finally:
                small_cholesky.default_method = chosen
        finally:
            trainer.close()
    return results


def markdown(document: dict[str, Any]) -> str:
    lines = [f"Device: {document['device']}; task {document['task']}, {document['num_seeds']} searches", "",
             "| part | first call [s] | median [s] |", "|---|---|---|"]
    for name, timing in document["parts"].items():
        lines.append(f"| {name} | {timing['first_s']:.3g} | {timing['median_s']:.3g} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", choices=TASK_NAMES, default="block_task2")
    parser.add_argument("--num-seeds", type=int, default=64)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--out", type=Path, default=Path("results/sampler_parts"))
    args = parser.parse_args(argv)
    if min(args.num_seeds, args.repeats) < 1:
        parser.error("--num-seeds and --repeats must be integers >= 1")
    configure_runtime()
    document = {**machine(), "task": args.task, "num_seeds": args.num_seeds,
                "parts": parts(args.task, args.num_seeds, args.repeats)}
    write_outputs(args.out, "sampler_parts", document, markdown(document))
    print(markdown(document))


if __name__ == "__main__":
    main()

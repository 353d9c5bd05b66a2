"""What a training checkpoint costs: orbax saves of the search state, and of n small arrays.

    python -m benchmarks.checkpoint_cost --out results/checkpoint_cost

Two measurements, each the median of `--repeats` synchronous saves after a first one:

- **the search state** of a paper-scale block Task 2 run (its start state, with the meta item),
  as the trainer saves it (`Checkpointer.save`: host arrays) and as device arrays;
- **n arrays of (8, 3, 3)** float64 for each `--arrays` n, alone: how the cost grows per array.

Writes `checkpoint_cost.json` (with the device and versions) and `checkpoint_cost.md` to `--out`.
"""

import argparse
import itertools
import tempfile
from pathlib import Path
from typing import Any

import jax
import numpy as np
import orbax.checkpoint as ocp

from benchmarks.training_runs import machine, timed, write_outputs
from imogic_jax.cli.train import compose_config
from imogic_jax.runtime import configure_runtime
from imogic_jax.training.checkpoint import Checkpointer
from imogic_jax.training.trainer import Trainer


def median_save(directory: Path, state: Any, meta: dict[str, Any] | None, repeats: int) -> float:
    """Median seconds of `repeats` synchronous orbax saves of `state` (and `meta`), after a first."""
    items = ("state",) if meta is None else ("state", "meta")
    manager = ocp.CheckpointManager(directory, item_names=items, options=ocp.CheckpointManagerOptions(
        max_to_keep=3, enable_async_checkpointing=False))
    args = {"state": ocp.args.StandardSave(state), **({} if meta is None else {"meta": ocp.args.JsonSave(meta)})}
    steps = itertools.count()

    def save() -> None:
        manager.save(next(steps), args=ocp.args.Composite(**args))
        manager.wait_until_finished()

    seconds = timed(save, repeats)["median_s"]
    manager.close()
    return seconds


def search_state_saves(directory: Path, repeats: int) -> dict[str, Any]:
    """The paper-scale block Task 2 state saved by `Checkpointer.save`, and as device arrays."""
    config = compose_config("task=block_task2", "video=false", "figures=false")
    trainer = Trainer(config, directory / "run", log=lambda _line: None)
    try:
        state = trainer.fresh_state()
        meta = trainer.meta(state)
        checkpointer = Checkpointer(directory / "trainer", keep=3)
        iterations = itertools.count()
        trainer_s = timed(lambda: checkpointer.save(next(iterations), state, meta), repeats)["median_s"]
        checkpointer.close()
        return {"arrays": len(jax.tree.leaves(state)), "trainer_s": trainer_s,
                "device_arrays_s": median_save(directory / "device", state, meta, repeats)}
    finally:
        trainer.close()


def markdown(document: dict[str, Any]) -> str:
    state = document["search_state"]
    lines = [f"Device: {document['device']}", "",
             f"The paper-scale block Task 2 search state ({state['arrays']} arrays) with its meta item: "
             f"{state['trainer_s']:.3f} s a save as the trainer saves it (host arrays), "
             f"{state['device_arrays_s']:.3f} s as device arrays.", "",
             "| arrays of (8, 3, 3) | s a save |", "|---|---|"]
    lines += [f"| {row['arrays']} | {row['save_s']:.3f} |" for row in document["rows"]]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--arrays", nargs="+", type=int, default=[1, 10, 30, 100])
    parser.add_argument("--repeats", type=int, default=6)
    parser.add_argument("--out", type=Path, default=Path("results/checkpoint_cost"))
    args = parser.parse_args(argv)
    if min(*args.arrays, args.repeats) < 1:
        parser.error("--arrays and --repeats must be integers >= 1")
    configure_runtime()
    document: dict[str, Any] = {**machine(), "rows": []}
    with tempfile.TemporaryDirectory() as directory:
        document["search_state"] = search_state_saves(Path(directory), args.repeats)
        for count in args.arrays:
            arrays = {f"array_{index}": np.random.default_rng(index).random((8, 3, 3)) for index in range(count)}
            document["rows"].append({"arrays": count, "save_s": median_save(Path(directory) / f"n{count}", arrays,
                                                                           None, args.repeats)})
    write_outputs(args.out, "checkpoint_cost", document, markdown(document))


if __name__ == "__main__":
    main()

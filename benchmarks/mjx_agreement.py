"""Success agreement of MJX with the native engine on the block's contact-rich policy sets.

    python -m benchmarks.mjx_agreement --sets 6

Each set is the contact-rich set of the engines' agreement tests (`tests/rollout/test_block.py`,
built by `block_contact_set` from seed 0, 1, ...: 16 axis-aligned spring-dampers from random
starts that reach and push into the slot), rolled out on the native engine and on MJX under the
block's own solver settings (`Task.mjx_solver`, what training uses) and under the MJCF's alone.
Prints, per engine, on how many rollouts its success agrees with the native engine's.
"""

import argparse
import copy

import jax
import numpy as np

from imogic_jax.rollout import make_rollout
from imogic_jax.runtime import configure_runtime
from imogic_jax.tasks import make_task
from tests.rollout.rollout_helpers import block_contact_set

SET_SIZE = 16


def main(argv: list[str] | None = None) -> None:
    """Rolls out the sets and prints the counts."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sets", type=int, default=6, help="number of policy sets (seeds 0, 1, ...)")
    parser.add_argument("--task", default="block_task1", choices=("block_task1", "block_task2", "block_task3"))
    args = parser.parse_args(argv)
    if args.sets < 1:
        parser.error(f"--sets must be >= 1, got {args.sets}")
    configure_runtime()
    task = make_task(args.task)
    mjcf_solver = copy.copy(task)
    mjcf_solver.mjx_solver = {}
    engines = {"native": make_rollout(task, backend="native", num_rollouts=SET_SIZE),
               f"mjx, the task's solver {dict(task.mjx_solver)}": make_rollout(task, backend="mjx",
                                                                               num_rollouts=SET_SIZE),
               "mjx, the MJCF's solver": make_rollout(mjcf_solver, backend="mjx", num_rollouts=SET_SIZE)}
    agree = dict.fromkeys(engines, 0)
    successes = 0
    for seed in range(args.sets):
        params, starts = block_contact_set(task, np.random.default_rng(seed), SET_SIZE)
        success = {name: np.asarray(jax.block_until_ready(engine(params, starts)).success)
                   for name, engine in engines.items()}
        successes += int(success["native"].sum())
        for name in engines:
            agree[name] += int(np.sum(success[name] == success["native"]))
    total = args.sets * SET_SIZE
    print(f"{args.task}: {total} rollouts, {successes} succeed on the native engine")
    for name, count in agree.items():
        if name != "native":
            print(f"{name}: agrees with the native engine on {count} of {total}")


if __name__ == "__main__":
    main()

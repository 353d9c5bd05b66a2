"""The tasks of imogic_jax, by name: the paper's three 2-D block insertions and the 7-DOF
peg-in-hole."""

from imogic_jax.tasks.base import Observation, Readings, Task, Timing

TASK_NAMES = ("block_task1", "block_task2", "block_task3", "peg_in_hole")


def make_task(name: str, **options) -> Task:
    """Builds the task called `name`; `options` go to its constructor (reward weights, ...)."""
    if name.startswith("block_task") and name in TASK_NAMES:
        from imogic_jax.tasks.block import BlockInsertion

        return BlockInsertion(variant=int(name.removeprefix("block_task")), **options)
    if name == "peg_in_hole":
        from imogic_jax.tasks.peg import PegInHole

        return PegInHole(**options)
    raise ValueError(f"unknown task {name!r}; the tasks are {', '.join(TASK_NAMES)}")


__all__ = ["TASK_NAMES", "Observation", "Readings", "Task", "Timing", "make_task"]

"""The tasks of imogic_jax, by name: the paper's three 2-D block insertions and the 7-DOF
peg-in-hole."""

import dataclasses
from collections.abc import Mapping
from typing import Any

from imogic_jax.tasks.base import Observation, Readings, Task, Timing
from imogic_jax.validation import reject_unknown

TASK_NAMES = ("block_task1", "block_task2", "block_task3", "peg_in_hole")


def _with_reward(options: Mapping[str, Any], reward_class: type) -> dict[str, Any]:
    """Options with a `reward` mapping (as from a config file) turned into `reward_class`."""
    options = dict(options)
    weights = options.get("reward")
    if isinstance(weights, Mapping):
        reject_unknown(weights, (field.name for field in dataclasses.fields(reward_class)), "reward weight")
        options["reward"] = reward_class(**weights)
    return options


def make_task(name: str, **options) -> Task:
    """Builds the task called `name`; `options` go to its constructor (reward weights, ...)."""
    if name.startswith("block_task") and name in TASK_NAMES:
        from imogic_jax.tasks.block import BlockInsertion, BlockReward

        return BlockInsertion(variant=int(name.removeprefix("block_task")), **_with_reward(options, BlockReward))
    if name == "peg_in_hole":
        from imogic_jax.tasks.peg import PegInHole, PegReward

        return PegInHole(**_with_reward(options, PegReward))
    raise ValueError(f"unknown task {name!r}; the tasks are {', '.join(TASK_NAMES)}")


__all__ = ["TASK_NAMES", "Observation", "Readings", "Task", "Timing", "make_task"]

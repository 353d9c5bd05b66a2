"""The tasks of imogic_jax, by name: the paper's 2-D block insertions and 7-DOF peg-in-hole.

`make_task(name, **options)` builds one; `TASK_NAMES` lists the registry.
"""

from collections.abc import Callable, Mapping
from typing import Any

from imogic_jax.tasks.base import Observation, Readings, Task, Timing
from imogic_jax.tasks.rewards import RewardWeights
from imogic_jax.validation import reject_unknown


def _block(variant: int) -> Callable[..., Task]:
    def build(**options) -> Task:
        from imogic_jax.tasks.block import BlockInsertion

        return BlockInsertion(variant, **options)

    return build


def _peg(**options) -> Task:
    from imogic_jax.tasks.peg import PegInHole

    return PegInHole(**options)


def _block_reward() -> type[RewardWeights]:
    from imogic_jax.tasks.block import BlockReward

    return BlockReward


def _peg_reward() -> type[RewardWeights]:
    from imogic_jax.tasks.peg import PegReward

    return PegReward


# Name -> (constructor, its reward weights' class); each imports its module only when called.
_TASKS: dict[str, tuple[Callable[..., Task], Callable[[], type[RewardWeights]]]] = {
    "block_task1": (_block(1), _block_reward),
    "block_task2": (_block(2), _block_reward),
    "block_task3": (_block(3), _block_reward),
    "peg_in_hole": (_peg, _peg_reward),
}
TASK_NAMES = tuple(_TASKS)


def _check_name(name: str) -> None:
    if name not in _TASKS:
        raise ValueError(f"unknown task {name!r}; the tasks are {', '.join(TASK_NAMES)}")


def task_options(name: str, options: Mapping[str, Any]) -> dict[str, Any]:
    """The constructor options of task `name`, a `reward` mapping made its validated weights.

    Raises ValueError naming an unknown or bad weight (as from a config file).
    """
    _check_name(name)
    options = dict(options)
    weights = options.get("reward")
    if isinstance(weights, Mapping):
        reward_class = _TASKS[name][1]()
        reject_unknown(weights, reward_class.names(), "reward weight")
        options["reward"] = reward_class(**weights)
    return options


def make_task(name: str, **options) -> Task:
    """Builds the task called `name` (one of `TASK_NAMES`); `options` go to its constructor.

    Args:
        name: the task's name.
        **options: constructor options, e.g. `reward` (a mapping of weights or a
            `RewardWeights`).

    Returns:
        The task.
    """
    return _TASKS[name][0](**task_options(name, options))


__all__ = ["TASK_NAMES", "Observation", "Readings", "RewardWeights", "Task", "Timing", "make_task", "task_options"]

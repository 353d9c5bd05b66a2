"""imogic_jax: stability-guaranteed reinforcement learning of contact-rich manipulation.

The public API, in layers that only point down:

- the policy and its mathematics (`policy`, `distributions`, `search`, `impedance_design`):
  `IMogicParams`, `wrench`, `weights`, `potential`, `lyapunov`, `impedance`, `is_stable`;
  the search `SearchConfig`, `SearchParams`, `SearchState`, `make_params`,
  `init_uninformative`, `init_informative`, `ask`, `tell`, `mean_params`;
- tasks (`tasks`): `make_task`, `TASK_NAMES`, `Task`, and `initial_search_state`, the paper's
  initialisations for a task;
- rollouts (`rollout`): `make_rollout`, `rollout`, `Rollouts`;
- deployment (`deployment`): `load_policy`, `CheckpointError`;
- training (`training`): `TrainConfig`, `train`;
- `configure_runtime`, the compilation cache and log levels for entry points and notebooks.

    import imogic_jax as ij
    config = ij.SearchConfig(num_components=1, dim=2)
    state = ij.init_uninformative(config, stiffness=10.0)
    population, state = ij.ask(key, state, ij.make_params(beta=1.0))

Importing `imogic_jax` is cheap: each name imports its module on first use (PEP 562), so JAX,
MuJoCo, MJX, orbax and Hydra load only when a function needs them.
"""

import importlib
import importlib.metadata
from typing import TYPE_CHECKING, Any

__version__ = importlib.metadata.version("imogic_jax")

# Public name -> the module that defines it.
_EXPORTS = {
    "IMogicParams": "imogic_jax.policy",
    "wrench": "imogic_jax.policy",
    "weights": "imogic_jax.policy",
    "potential": "imogic_jax.policy",
    "lyapunov": "imogic_jax.policy",
    "impedance": "imogic_jax.policy",
    "is_stable": "imogic_jax.policy",
    "SearchConfig": "imogic_jax.search",
    "SearchParams": "imogic_jax.search",
    "SearchState": "imogic_jax.search",
    "make_params": "imogic_jax.search",
    "init_uninformative": "imogic_jax.search",
    "init_informative": "imogic_jax.search",
    "ask": "imogic_jax.search",
    "tell": "imogic_jax.search",
    "mean_params": "imogic_jax.search",
    "critical_damping": "imogic_jax.impedance_design",
    "reaching_stiffness": "imogic_jax.impedance_design",
    "make_task": "imogic_jax.tasks",
    "TASK_NAMES": "imogic_jax.tasks",
    "Task": "imogic_jax.tasks",
    "initial_search_state": "imogic_jax.initialization",
    "make_rollout": "imogic_jax.rollout",
    "rollout": "imogic_jax.rollout",
    "Rollouts": "imogic_jax.rollout",
    "load_policy": "imogic_jax.deployment",
    "CheckpointError": "imogic_jax.deployment",
    "TrainConfig": "imogic_jax.training.config",
    "train": "imogic_jax.training.trainer",
    "configure_runtime": "imogic_jax.runtime",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        value = getattr(importlib.import_module(_EXPORTS[name]), name)
        globals()[name] = value  # later look-ups skip this function
        return value
    raise AttributeError(f"module 'imogic_jax' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted([*globals(), *__all__])


if TYPE_CHECKING:
    from imogic_jax.deployment import CheckpointError, load_policy
    from imogic_jax.impedance_design import critical_damping, reaching_stiffness
    from imogic_jax.initialization import initial_search_state
    from imogic_jax.policy import IMogicParams, impedance, is_stable, lyapunov, potential, weights, wrench
    from imogic_jax.rollout import Rollouts, make_rollout, rollout
    from imogic_jax.runtime import configure_runtime
    from imogic_jax.search import (
        SearchConfig,
        SearchParams,
        SearchState,
        ask,
        init_informative,
        init_uninformative,
        make_params,
        mean_params,
        tell,
    )
    from imogic_jax.tasks import TASK_NAMES, Task, make_task
    from imogic_jax.training.config import TrainConfig
    from imogic_jax.training.trainer import train

"""Checkpoints of a training run, with orbax: the search state's arrays and the JSON meta item.

Every iteration, orbax saves two items under `<run>/checkpoints/<iteration>/`:
- `state`: the search state of every seed (leading axis num_seeds), best-so-far included;
- `meta`: JSON with the schema version, task, K, D, the configuration, the deterministic
  policy to deploy with its hold certificate, the distribution mean and the best elite, and the
  iteration's population with its returns (`imogic_jax.deployment`, which reads it without
  orbax).
"""

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import jax
import numpy as np
import orbax.checkpoint as ocp

from imogic_jax.deployment import CHECKPOINT_DIR, META_ITEM, SCHEMA_VERSION, CheckpointError, read_meta


class Checkpointer:
    """Saves and restores the training state of one run directory.

    Saves are synchronous, so that a kill between iterations never leaves a half-written latest
    checkpoint.
    """

    def __init__(self, run_dir: Path, *, keep: int):
        self.directory = Path(run_dir).absolute() / CHECKPOINT_DIR
        # Across processes (a jax.distributed run) process 0 alone writes: the others hold the same
        # gathered state and have no manager (orbax's would create the directory).
        self.writes = jax.process_index() == 0
        single = ocp.options.MultiprocessingOptions(primary_host=0, active_processes={0})
        self._manager = None if not self.writes else ocp.CheckpointManager(
            self.directory,
            options=ocp.CheckpointManagerOptions(
                max_to_keep=keep, enable_async_checkpointing=False,
                **({"multiprocessing_options": single} if jax.process_count() > 1 else {})),
            item_names=("state", META_ITEM),
        )

    def latest_iteration(self) -> int | None:
        """The newest saved iteration, or None (also on a process that does not write)."""
        return None if self._manager is None else self._manager.latest_step()

    def save(self, iteration: int, state: Any, meta: Mapping[str, Any]) -> None:
        """Writes checkpoint `iteration`: `state` (a pytree) and the JSON `meta` (process 0 only)."""
        if self._manager is None:
            return
        # As host arrays (a no-op for a caller that already holds them): orbax's NumPy handler
        # writes the same arrays without the device arrays' sharding metadata, 10-40 ms sooner a
        # save of the 27-array search state (benchmarks.checkpoint_cost), and `restore` reads them
        # as it reads the device arrays that earlier versions saved.
        self._manager.save(
            iteration,
            args=ocp.args.Composite(
                state=ocp.args.StandardSave(jax.device_get(state)),
                meta=ocp.args.JsonSave({"schema_version": SCHEMA_VERSION, "iteration": iteration, **meta}),
            ),
        )
        self._manager.wait_until_finished()

    def read_meta(self, iteration: int) -> dict[str, Any]:
        """The validated meta item of checkpoint `iteration`."""
        return read_meta(self.directory, iteration)

    def restore(self, iteration: int, like: Any = None) -> Any:
        """Restores the state item onto this machine's default device, as the pytree `like`.

        With `like` None, the stored structure of nested dicts.
        """
        target = None if like is None else jax.tree.map(np.asarray, like)
        if self._manager is None:
            raise CheckpointError("only process 0 of a multi-process run reads and writes checkpoints")
        try:
            restored = self._manager.restore(
                iteration, args=ocp.args.Composite(state=ocp.args.StandardRestore(target))
            )
        except Exception as error:  # orbax raises many types for damaged files
            raise CheckpointError(f"checkpoint {self.directory / str(iteration)} could not be restored "
                                  f"({type(error).__name__}: {error}); it is corrupted or was written by a "
                                  "run of another configuration") from error
        return jax.tree.map(jax.numpy.asarray, restored.state)

    def close(self) -> None:
        """Releases orbax's resources."""
        if self._manager is not None:
            self._manager.close()

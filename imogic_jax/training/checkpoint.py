"""Checkpoints of a training run, and the deployable policy they carry.

Every iteration, orbax saves two items under `<run>/checkpoints/<iteration>/`:
- `state`: the training state pytree (search distributions of every seed, best elites);
- `meta`: JSON with the schema version, task, K, D, the configuration, and the deterministic
  policy to deploy as nested lists. The executor on a robot reads only this item: no device
  layout, no JAX arrays, no training code needed to restore it.

A loaded policy is checked against the stability conditions (`policy.is_stable`); one that
fails is refused, so no code path runs unstable parameters from a file.
"""

import json
import logging
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import jax
import numpy as np
import orbax.checkpoint as ocp

from imogic_jax import policy

SCHEMA_VERSION = 1
CHECKPOINT_DIR = "checkpoints"

logging.getLogger("absl").setLevel(logging.WARNING)


class CheckpointError(ValueError):
    """A checkpoint that is missing, corrupted, or of another task or configuration."""


def params_to_json(params: policy.IMogicParams) -> dict[str, list]:
    return {name: np.asarray(leaf, dtype=np.float64).tolist() for name, leaf in params._asdict().items()}


def params_from_json(values: Mapping[str, Any], *, dim: int, num_components: int) -> policy.IMogicParams:
    """Parses and validates stored parameters: shapes against (K, D), then eq. (6)."""
    expected = {
        "base_stiffness": (dim, dim),
        "base_damping": (dim, dim),
        "stiffness": (num_components, dim, dim),
        "damping": (num_components, dim, dim),
        "attractors": (num_components, dim),
        "sharpness": (num_components,),
    }
    missing = sorted(set(expected) - set(values))
    if missing:
        raise CheckpointError(f"stored policy lacks {', '.join(missing)}; it needs {', '.join(expected)}")
    leaves = {}
    for name, shape in expected.items():
        leaf = np.asarray(values[name], dtype=np.float32).reshape(-1)
        if leaf.size != int(np.prod(shape)):
            raise CheckpointError(f"stored policy field {name!r} has {leaf.size} values; K={num_components}, "
                                  f"D={dim} needs shape {shape}")
        leaves[name] = leaf.reshape(shape)
    params = policy.IMogicParams(**leaves)
    if not bool(policy.is_stable(params)):
        raise CheckpointError("stored policy violates the stability conditions of eq. (6) "
                              "(S0, D0 > 0; S_k, D_k >= 0; l_k > 0): refusing to load it")
    return params


class Checkpointer:
    """Saves and restores the training state of one run directory (synchronously, so that a
    kill between iterations never leaves a half-written latest checkpoint)."""

    def __init__(self, run_dir: Path, *, keep: int):
        self.directory = Path(run_dir).absolute() / CHECKPOINT_DIR
        self._manager = ocp.CheckpointManager(
            self.directory,
            options=ocp.CheckpointManagerOptions(max_to_keep=keep, enable_async_checkpointing=False),
            item_names=("state", "meta"),
        )

    def latest_iteration(self) -> int | None:
        return self._manager.latest_step()

    def save(self, iteration: int, state: Any, meta: Mapping[str, Any]) -> None:
        self._manager.save(
            iteration,
            args=ocp.args.Composite(
                state=ocp.args.StandardSave(state),
                meta=ocp.args.JsonSave({"schema_version": SCHEMA_VERSION, "iteration": iteration, **meta}),
            ),
        )
        self._manager.wait_until_finished()

    def read_meta(self, iteration: int) -> dict[str, Any]:
        return read_meta(self.directory, iteration)

    def restore(self, iteration: int, like: Any = None) -> Any:
        """Restores the state item onto this machine's default device, as the pytree `like`
        (None: the stored structure of nested dicts)."""
        target = None if like is None else jax.tree.map(np.asarray, like)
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
        self._manager.close()


def read_meta(directory: Path, iteration: int) -> dict[str, Any]:
    """The meta item of checkpoint `iteration` under a checkpoints directory, validated."""
    path = Path(directory) / str(iteration) / "meta" / "metadata"
    try:
        meta = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as error:
        raise CheckpointError(f"checkpoint {path.parent.parent} has no readable meta item ({error}); "
                              "it is corrupted or not an imogic_jax checkpoint") from error
    if meta.get("schema_version") != SCHEMA_VERSION:
        raise CheckpointError(f"checkpoint {path.parent.parent} has schema version "
                              f"{meta.get('schema_version')!r}; this imogic_jax reads version {SCHEMA_VERSION}")
    return meta


def find_latest_meta(run_dir: Path) -> dict[str, Any]:
    """The meta item of the newest checkpoint under a run directory (or its checkpoints/)."""
    run_dir = Path(run_dir)
    directory = run_dir if run_dir.name == CHECKPOINT_DIR else run_dir / CHECKPOINT_DIR
    steps = sorted(int(path.name) for path in directory.glob("*") if path.name.isdigit())
    if not steps:
        raise CheckpointError(f"no checkpoint under {directory}")
    return read_meta(directory, steps[-1])


def load_policy(run_dir: Path) -> tuple[policy.IMogicParams, dict[str, Any]]:
    """The deployable policy of a run's newest checkpoint, validated, and its meta item.

    Works on a machine without accelerators and without the run's device layout: only the
    JSON item is read.
    """
    meta = find_latest_meta(run_dir)
    params = params_from_json(meta["deploy_policy"], dim=meta["D"], num_components=meta["K"])
    return params, meta

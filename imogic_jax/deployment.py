"""What a checkpoint deploys: the deterministic policy as JSON, and `load_policy`.

Every training checkpoint holds, beside the arrays of the search state, a JSON item `meta`
with the schema version, task, K, D, the configuration and the policy to deploy as nested
lists (see `imogic_jax.training.checkpoint`). Reading it needs no accelerator, no orbax and no
training code, so that a robot's computer can load a policy with NumPy alone.

A loaded policy is checked against the stability conditions (`policy.is_stable`); one that
fails is refused, so no code path runs unstable parameters from a file.
"""

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from imogic_jax import policy

SCHEMA_VERSION = 2  # 2: the search state carries its best-so-far; shared reward weight names
CHECKPOINT_DIR = "checkpoints"
META_ITEM = "meta"


class CheckpointError(ValueError):
    """A checkpoint that is missing, corrupted, or of another task or configuration."""


def params_to_json(params: policy.IMogicParams) -> dict[str, list]:
    """One parameter set as JSON-ready nested lists (float64)."""
    return {name: np.asarray(leaf, dtype=np.float64).tolist() for name, leaf in params._asdict().items()}


def params_from_json(
    values: Mapping[str, Any], *, dim: int, num_components: int, dtype=np.float32
) -> policy.IMogicParams:
    """Parses and validates stored parameters: shapes against (K, D), then eq. (6).

    Args:
        values: the stored fields (name -> nested lists).
        dim: D.
        num_components: K.
        dtype: the NumPy dtype of the returned leaves (float64 for a real-time loop).

    Returns:
        `IMogicParams` of NumPy arrays.
    """
    expected = policy.IMogicParams.shapes(num_components, dim)._asdict()
    missing = sorted(set(expected) - set(values))
    if missing:
        raise CheckpointError(f"stored policy lacks {', '.join(missing)}; it needs {', '.join(expected)}")
    leaves = {}
    for name, shape in expected.items():
        try:
            leaf = np.asarray(values[name], dtype=dtype).reshape(-1)
        except (TypeError, ValueError) as error:
            raise CheckpointError(f"stored policy field {name!r} is not an array of numbers ({error})") from error
        if leaf.size != int(np.prod(shape)):
            raise CheckpointError(f"stored policy field {name!r} has {leaf.size} values; K={num_components}, "
                                  f"D={dim} needs shape {shape}")
        leaves[name] = leaf.reshape(shape)
    params = policy.IMogicParams(**leaves)
    if not bool(policy.is_stable(params)):
        raise CheckpointError("stored policy violates the stability conditions of eq. (6) "
                              "(S0, D0 > 0; S_k, D_k >= 0; l_k > 0): refusing to load it")
    return params


def checkpoint_directory(run_dir: Path) -> Path:
    """The checkpoints/ directory of a run directory (or the directory itself if it is one)."""
    run_dir = Path(run_dir)
    return run_dir if run_dir.name == CHECKPOINT_DIR else run_dir / CHECKPOINT_DIR


def read_meta(directory: Path, iteration: int) -> dict[str, Any]:
    """The meta item of checkpoint `iteration` under a checkpoints directory, validated."""
    path = Path(directory) / str(iteration) / META_ITEM / "metadata"
    try:
        meta = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as error:
        raise CheckpointError(f"checkpoint {path.parent.parent} has no readable meta item ({error}); "
                              "it is corrupted or not an imogic_jax checkpoint") from error
    if not isinstance(meta, dict) or meta.get("schema_version") != SCHEMA_VERSION:
        version = meta.get("schema_version") if isinstance(meta, dict) else None
        raise CheckpointError(f"checkpoint {path.parent.parent} has schema version {version!r}; "
                              f"this imogic_jax reads version {SCHEMA_VERSION}")
    return meta


def find_latest_meta(run_dir: Path) -> dict[str, Any]:
    """The meta item of the newest checkpoint under a run directory (or its checkpoints/)."""
    directory = checkpoint_directory(run_dir)
    steps = sorted(int(path.name) for path in directory.glob("*") if path.name.isdigit())
    if not steps:
        raise CheckpointError(f"no checkpoint under {directory}")
    return read_meta(directory, steps[-1])


def load_policy(run_dir: Path, *, dtype=np.float32) -> tuple[policy.IMogicParams, dict[str, Any]]:
    """The deployable policy of a run's newest checkpoint, validated, and its meta item.

    Works on a machine without accelerators and without the run's device layout: only the
    JSON item is read.

    Args:
        run_dir: a run directory, or its checkpoints/ directory.
        dtype: the NumPy dtype of the returned leaves.

    Returns:
        The parameters (NumPy leaves) and the meta item (task, K, D, config, ...).

    Example:
        >>> params, meta = load_policy("outputs/block_task1/2026-12-15_10-00-00")  # doctest: +SKIP
        >>> meta["task"], params.base_stiffness.shape  # doctest: +SKIP
        ('block_task1', (2, 2))
    """
    meta = find_latest_meta(run_dir)
    try:
        stored, dim, num_components = meta["deploy_policy"], int(meta["D"]), int(meta["K"])
    except (KeyError, TypeError, ValueError) as error:
        raise CheckpointError(f"the newest checkpoint under {checkpoint_directory(run_dir)} lacks a valid "
                              f"{error} entry") from error
    if not isinstance(stored, Mapping):
        raise CheckpointError("the checkpoint's deploy_policy is not a mapping of parameter fields")
    return params_from_json(stored, dim=dim, num_components=num_components, dtype=dtype), meta

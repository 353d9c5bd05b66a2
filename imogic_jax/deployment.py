"""What a checkpoint deploys: the deterministic policy as JSON, its certificate, `load_policy`.

Every training checkpoint holds, beside the arrays of the search state, a JSON item `meta`
with the schema version, task, K, D, the configuration and the policy to deploy as nested
lists, with the distribution mean, the best elite and the last population beside it (see
`imogic_jax.training.checkpoint`), and what the hold certificate needs (`hold`: the
control period, the physics step, the task's inertia samples and goal inertia) with the
deployed policy's certificate and held radii (`certificate`). Reading it needs no accelerator,
no orbax and no training code, so that a robot's computer can load a policy with NumPy alone.

A loaded policy is checked against the stability conditions (`policy.is_stable`) and, in
float64, against the hold certificate at the rate it is to run at; one that fails either is
refused (the latter unless the caller runs it behind the passivity layer), so no code path runs
unstable parameters from a file.
"""

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from imogic_jax import hold, policy

# 2: the best-so-far in the search state, shared reward names; 3: the hold certificate; 4: the
# mean and the best elite side by side (`policies`) and the last population (`population`).
SCHEMA_VERSION = 4
READABLE_SCHEMA_VERSIONS = (3, 4)
POLICY_CHOICES = ("deploy", "mean", "best_elite")  # or an int: a member of the last population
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


def hold_record(*, control_dt: float, num_substeps: int, inertia_samples, goal_inertia, plant_damping,
                margin: float) -> dict[str, Any]:
    """What the hold certificate of a task needs, JSON-ready (float64 lists).

    Args:
        control_dt: the control period T the policy was trained at (s).
        num_substeps: physics steps per control period.
        inertia_samples: `(N, D, D)` task-space inertias over the workspace.
        goal_inertia: `(D, D)` the task-space inertia at the goal.
        plant_damping: `(D, D)` the plant's task-space damping at the goal (for the radii).
        margin: the local conditions' period over T.

    Returns:
        The `hold` item of a checkpoint's meta.
    """
    return {
        "control_dt": float(control_dt),
        "physics_step": float(control_dt) / int(num_substeps),
        "margin": float(margin),
        "inertia_samples": np.asarray(inertia_samples, np.float64).tolist(),
        "goal_inertia": np.asarray(goal_inertia, np.float64).tolist(),
        "plant_damping": np.asarray(plant_damping, np.float64).tolist(),
    }


def task_hold_record(task, *, margin: float) -> dict[str, Any]:
    """`hold_record` of a task (`imogic_jax.tasks.Task`: its timing and inertias) at `margin`."""
    timing = task.timing
    return hold_record(control_dt=timing.control_dt, num_substeps=timing.num_substeps,
                       inertia_samples=task.inertia_samples(), goal_inertia=task.goal_inertia(),
                       plant_damping=task.plant_damping(), margin=margin)


def certify(params: policy.IMogicParams, record: Mapping[str, Any], *, control_dt: float | None = None
            ) -> dict[str, Any]:
    """The hold certificate (float64) and the held radii of one policy, JSON-ready.

    Args:
        params: one parameter set.
        record: a `hold_record`.
        control_dt: the period T' it is to run at (default: the record's); (C3l) is checked at
            margin T', the physics step is the record's.

    Returns:
        `control_dt`, `upper_period`, `kappa`, `local_ratio`, `local_kappa` (each must be below
        1 - hold.CERTIFICATE_TOLERANCE), `stable` (eq. (6)), `certified`, `failed` (the names of the
        failed conditions), and `radii`: the spectral radii of the held loop linearised at the goal
        on the side where every component is off (S0, D0) and on (H_0, D0), at T' and 2 T', with
        the exact hold (zoh) and the simulator's substeps.
    """
    period = float(record["control_dt"] if control_dt is None else control_dt)
    step = float(record["physics_step"])
    inertia = np.asarray(record["goal_inertia"], np.float64)
    params = policy.IMogicParams(*(np.asarray(leaf, np.float64) for leaf in params))
    spec = hold.make_hold_spec(period, np.linalg.inv(np.asarray(record["inertia_samples"], np.float64)), inertia,
                               upper_period=float(record["margin"]) * period, physics_step=min(step, period))
    spec = hold.HoldSpec(*(np.asarray(leaf, np.float64) for leaf in spec))
    result = hold.certificate(params, spec)
    limit = 1.0 - hold.CERTIFICATE_TOLERANCE
    values = {"kappa": float(result.kappa), "local_ratio": float(result.local_ratio),
              "local_kappa": float(result.local_kappa)}
    failed = ([] if bool(result.stable) else ["eq. (6)"]) + [
        name for name, value in values.items() if not value <= limit]
    plant = np.asarray(record["plant_damping"], np.float64)
    radii = {}
    for label, hold_period in (("T", period), ("2T", 2.0 * period)):
        substeps = max(1, round(hold_period / step))
        for method, count in (("zoh", None), ("substeps", substeps)):
            goal = hold.goal_radii(params, inertia, hold_period, substeps=count, plant_damping=plant)
            radii[f"{label}_{method}"] = {"inactive": float(goal.inactive), "active": float(goal.active)}
    return {"control_dt": period, "upper_period": float(spec.upper_period), **values, "stable": bool(result.stable),
            "certified": bool(result.certified), "failed": failed, "radii": radii}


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
    if not isinstance(meta, dict) or meta.get("schema_version") not in READABLE_SCHEMA_VERSIONS:
        version = meta.get("schema_version") if isinstance(meta, dict) else None
        raise CheckpointError(f"checkpoint {path.parent.parent} has schema version {version!r}; "
                              f"this imogic_jax reads versions {', '.join(map(str, READABLE_SCHEMA_VERSIONS))}")
    return meta


def find_latest_meta(run_dir: Path) -> dict[str, Any]:
    """The meta item of the newest checkpoint under a run directory (or its checkpoints/)."""
    directory = checkpoint_directory(run_dir)
    steps = sorted(int(path.name) for path in directory.glob("*") if path.name.isdigit())
    if not steps:
        raise CheckpointError(f"no checkpoint under {directory}")
    return read_meta(directory, steps[-1])


def stored_policy(meta: Mapping[str, Any], which: str | int = "deploy") -> Mapping[str, Any]:
    """The JSON fields of one policy of a checkpoint's meta item.

    Args:
        meta: the meta item (`read_meta`).
        which: `deploy` (what the run chose to deploy), `mean` (the distribution mean),
            `best_elite` (the best parameter set so far), or an index into the last population.

    Raises:
        CheckpointError: naming what is missing or out of range.
    """
    if which == "deploy":
        stored = meta.get("deploy_policy")
    elif which in ("mean", "best_elite"):
        stored = (meta.get("policies") or {}).get(which)
        if stored is None:
            raise CheckpointError(f"the checkpoint (schema version {meta.get('schema_version')}) stores no "
                                  f"{which!r} policy; it has its deploy policy ({meta.get('deploy')!r}): use "
                                  "policy=deploy")
    elif isinstance(which, int) and not isinstance(which, bool) and which >= 0:
        population = meta.get("population") or []
        if which >= len(population):
            raise CheckpointError(f"policy = {which} is not allowed; the checkpoint's last population has "
                                  f"{len(population)} members (indices 0 to {len(population) - 1})")
        stored = population[which]
    else:
        raise CheckpointError(f"policy = {which!r} is not allowed; allowed: one of {POLICY_CHOICES}, or the index "
                              "(>= 0) of a member of the last population")
    if not isinstance(stored, Mapping):
        raise CheckpointError(f"the checkpoint's {which!r} policy is not a mapping of parameter fields")
    return stored


def load_policy(run_dir: Path | str, *, which: str | int = "deploy", control_dt: float | None = None,
                passivity: bool = False, dtype=np.float32) -> tuple[policy.IMogicParams, dict[str, Any]]:
    """A policy of a run's newest checkpoint, validated, and the checkpoint's meta item.

    Works on a machine without accelerators and without the run's device layout: only the
    JSON item is read. The policy must satisfy eq. (6); and its hold certificate, recomputed in
    float64 for the period it is to run at, must hold, unless `passivity` says that the caller
    runs it behind the passivity layer (`imogic_jax.passivity`).

    Args:
        run_dir: a run directory, or its checkpoints/ directory.
        which: which policy (`stored_policy`): the deploy policy by default.
        control_dt: the control period (s) it is to run at; default the one it was trained at.
        passivity: accept a policy the certificate rejects, for a loop with the passivity layer.
        dtype: the NumPy dtype of the returned leaves.

    Returns:
        The parameters (NumPy leaves) and the meta item (task, K, D, config, ...), whose
        `certificate` is the one recomputed here.

    Raises:
        CheckpointError: naming what is missing, malformed, unstable, or the failed condition.

    Example:
        >>> params, meta = load_policy("outputs/block_task1/2026-12-15_10-00-00")  # doctest: +SKIP
        >>> meta["task"], params.base_stiffness.shape, meta["certificate"]["certified"]  # doctest: +SKIP
        ('block_task1', (2, 2), True)
    """
    meta = find_latest_meta(Path(run_dir))
    try:
        dim, num_components = int(meta["D"]), int(meta["K"])
        record = meta["hold"]
    except (KeyError, TypeError, ValueError) as error:
        raise CheckpointError(f"the newest checkpoint under {checkpoint_directory(Path(run_dir))} lacks a valid "
                              f"{error} entry") from error
    params = params_from_json(stored_policy(meta, which), dim=dim, num_components=num_components, dtype=dtype)
    if control_dt is not None and not (np.isfinite(control_dt) and control_dt > 0):
        raise CheckpointError(f"control_dt = {control_dt!r} is not allowed; allowed: a finite period > 0 (s)")
    try:
        result = certify(params, record, control_dt=control_dt)
    except (KeyError, TypeError, ValueError) as error:
        raise CheckpointError(f"the checkpoint's hold item is malformed ({error})") from error
    if not result["certified"] and not passivity:
        conditions = ", ".join(f"{name} = {result[name]:.4g}" for name in result["failed"] if name in result)
        raise CheckpointError(
            f"the stored policy fails the hold certificate at a control period of {result['control_dt'] * 1e3:g} ms "
            f"({', '.join(result['failed'])}{': ' + conditions if conditions else ''}; each must stay below "
            f"{1 - hold.CERTIFICATE_TOLERANCE:g}): refusing to load it. Run it at a rate it is certified for, or "
            "behind the passivity layer (passivity=True)")
    return params, {**meta, "certificate": result, "policy": which}

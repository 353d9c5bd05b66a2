"""The files of a run directory that are not checkpoints: metrics records and provenance."""

import json
import os
import platform
from pathlib import Path
from typing import Any

import jax
import numpy as np

METRICS_FILE = "metrics.jsonl"
SUMMARY_FILE = "summary.json"


def truncate_metrics(path: Path, iterations_done: int) -> None:
    """Drops records of iterations after the restored checkpoint, and a last line cut short by a
    kill; replaces the file atomically, so a kill during this loses nothing."""
    if not path.exists():
        return
    kept = []
    for line in path.read_text().splitlines():
        try:
            record = json.loads(line)
        except json.JSONDecodeError:
            continue
        if record["iteration"] <= iterations_done:
            kept.append(line)
    partial = path.with_name(path.name + ".partial")
    partial.write_text("".join(line + "\n" for line in kept))
    os.replace(partial, path)


def read_metrics(run_dir: Path) -> dict[int, list[dict[str, Any]]]:
    """metrics.jsonl of a run, grouped by seed in iteration order."""
    by_seed: dict[int, list[dict[str, Any]]] = {}
    for line in (Path(run_dir) / METRICS_FILE).read_text().splitlines():
        if line:
            record = json.loads(line)
            by_seed.setdefault(record["seed"], []).append(record)
    return by_seed


def progress_line(task_name: str, records: list[dict[str, Any]], iterations: int) -> str:
    def mean(key):
        return float(np.mean([record[key] for record in records]))

    ln_dof = float(np.mean([np.log(record["dof"]["base_stiffness"]) for record in records]))
    seeds = f" (mean of {len(records)} seeds)" if len(records) > 1 else ""
    return (
        f"{task_name} it {records[0]['iteration']:3d}/{iterations}  success {mean('success_rate'):.2f}  "
        f"return {mean('return_mean'):9.2f} (elite {mean('return_elite'):9.2f})  "
        f"ln dof(S0) {ln_dof:5.2f}  {records[0]['wall_s']:.2f} s{seeds}"
    )


def versions() -> dict[str, str]:
    import importlib.metadata

    packages = ("imogic_jax", "jax", "jaxlib", "mujoco", "mujoco-mjx", "orbax-checkpoint", "numpy")
    found = {name: importlib.metadata.version(name) for name in packages}
    return {"python": platform.python_version(), **found}


def device_description() -> str:
    device = jax.devices()[0]
    host = platform.processor() or platform.machine()
    return f"{device.platform}: {device.device_kind} x{jax.device_count()} ({host})"

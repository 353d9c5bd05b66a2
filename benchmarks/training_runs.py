"""What the benchmarks share: the machine they ran on, a timed call, and a training run in its own process."""

import json
import os
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax

from imogic_jax.training.records import device_description, versions


def machine() -> dict:
    """The device (with the host's core count), the library versions and the date; printed too."""
    device = f"{device_description()}, {os.cpu_count()} CPU cores"
    print(f"device: {device}; versions: {versions()}", flush=True)
    return {"device": device, "versions": versions(), "date": time.strftime("%Y-%m-%d")}


def timed(function: Callable[[], Any], repeats: int) -> dict[str, float]:
    """Seconds of the first call (compiling) and the median of `repeats` more, each to completion."""
    started = time.perf_counter()
    jax.block_until_ready(function())
    first = time.perf_counter() - started
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        jax.block_until_ready(function())
        times.append(time.perf_counter() - started)
    return {"first_s": first, "median_s": statistics.median(times)}


def train_in_subprocess(overrides: list[str], run_dir: Path) -> tuple[float, list[dict]]:
    """`python -m experiments.train` with `overrides` (without video and figures) into `run_dir`.

    Returns the process wall time (s) and metrics.jsonl's records; raises RuntimeError with the
    end of its stderr when the run fails.
    """
    command = [sys.executable, "-m", "experiments.train", *overrides, "video=false", "figures=false",
               f"hydra.run.dir={run_dir}"]
    started = time.perf_counter()
    result = subprocess.run(command, capture_output=True, text=True)
    wall_s = time.perf_counter() - started
    if result.returncode:
        raise RuntimeError(f"{' '.join(command)} failed:\n{result.stderr[-3000:]}")
    return wall_s, [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]


def write_outputs(out: Path, name: str, document: dict, table: str) -> None:
    """`document` as `out/name.json` and `table` as `out/name.md`; prints the table."""
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{name}.json").write_text(json.dumps(document, indent=1))
    (out / f"{name}.md").write_text(table + "\n")
    print(table)

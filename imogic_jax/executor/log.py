"""The executor's record: a per-tick log in Apache Parquet, the report, and its figure.

The log is written in row groups of `ROWS_PER_GROUP` ticks while the loop runs, and closed at
every stop, so that a stop for any reason leaves a complete, readable file; scalar columns only
(vectors as s0, s1, ...), so pandas, polars or DuckDB read it as a table.
"""

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

ROWS_PER_GROUP = 500
LOG_FILE = "executor_log.parquet"
REPORT_FILE = "executor_report.json"
FIGURE_FILE = "executor.png"

# Bits of the `flags` column: the gate changed the wrench; torques or wrench clipped; the state
# was stale and HOLD went out; the tick that stopped the run; the measured force says contact; no
# new state since the last tick, so the last command went out again.
GATE_ACTED, TORQUE_CLIPPED, WRENCH_CLIPPED, STALE, HOLD, STOPPING, CONTACT, REPEATED = (1 << bit for bit in range(8))


class TickLog:
    """Column buffers of one run, flushed to `path` every `ROWS_PER_GROUP` ticks."""

    def __init__(self, path: Path, *, dim: int, num_joints: int):
        self.path = Path(path)
        vectors = {"s": dim, "sd": dim, "u": dim, "qpos": num_joints, "qvel": num_joints, "torque": num_joints,
                   "wrench": 6}
        self.names = ["time_s", "lateness_us", "compute_us", "state_age_us", "state_sequence", "V", "tank", "bound",
                      "flags",
                      *(f"{name}{i}" for name, size in vectors.items() for i in range(size))]
        self._vectors = vectors
        self._rows: list[list[float]] = []
        self._schema = pa.schema([(name, pa.int64() if name in ("state_sequence", "flags") else pa.float64())
                                  for name in self.names])
        self._writer = pq.ParquetWriter(self.path, self._schema)
        self.count = 0

    def append(self, *, time_s: float, lateness_us: float, compute_us: float, state_age_us: float,
               state_sequence: int, lyapunov: float, tank: float, bound: float, flags: int, **vectors) -> None:
        """One tick; `vectors` are s, sd, u, qpos, qvel, torque (sent) and wrench (measured); NaN where absent."""
        row = [time_s, lateness_us, compute_us, state_age_us, state_sequence, lyapunov, tank, bound, flags]
        for name, size in self._vectors.items():
            values = np.asarray(vectors[name], np.float64).reshape(-1)
            row.extend(values if values.size == size else np.full(size, np.nan))
        self._rows.append(row)
        self.count += 1
        if len(self._rows) >= ROWS_PER_GROUP:
            self.flush()

    def flush(self) -> None:
        """Writes the buffered ticks as a row group."""
        if not self._rows:
            return
        columns = list(zip(*self._rows, strict=True))
        arrays = [pa.array(np.asarray(column, np.int64 if field.type == pa.int64() else np.float64), field.type)
                  for column, field in zip(columns, self._schema, strict=True)]
        self._writer.write_table(pa.Table.from_arrays(arrays, schema=self._schema))
        self._rows.clear()

    def close(self) -> None:
        """Flushes and closes the file."""
        self.flush()
        self._writer.close()


def read_log(path: Path) -> dict[str, np.ndarray]:
    """The log's columns as NumPy arrays."""
    table = pq.read_table(path)
    return {name: table.column(name).to_numpy() for name in table.column_names}


def percentiles(values: np.ndarray) -> dict[str, float | None]:
    """p50, p99 and max, or None where there is no value."""
    values = np.asarray(values, np.float64)
    values = values[np.isfinite(values)]
    if not values.size:
        return {"p50": None, "p99": None, "max": None}
    return {"p50": float(np.percentile(values, 50)), "p99": float(np.percentile(values, 99)),
            "max": float(np.max(values))}


def write_report(directory: Path, report: Mapping[str, Any]) -> Path:
    """executor_report.json."""
    path = Path(directory) / REPORT_FILE
    path.write_text(json.dumps(report, indent=2))
    return path


def draw(log: Mapping[str, np.ndarray], dim: int, path: Path, *, title: str) -> Path:
    """V(t) against V_0 + Z_0 with the tank, the trajectory s(t), and the timing histograms."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 7.5), layout="constrained")
    FigureCanvasAgg(fig)
    (ax_energy, ax_path), (ax_late, ax_compute) = fig.subplots(2, 2)
    time = log["time_s"]
    ax_energy.semilogy(time, log["V"], label="V")
    ax_energy.semilogy(time, log["bound"], color="black", linestyle="--", linewidth=0.8, label="$V_0 + Z_0$")
    ax_energy.set(xlabel="time [s]", ylabel="V [J]", title="Lyapunov energy (log) and tank")
    ax_tank = ax_energy.twinx()
    ax_tank.plot(time, log["tank"], color="tab:orange", label="tank level Z")
    ax_tank.set_ylabel("Z [J]")
    lines = ax_energy.get_legend_handles_labels()[0] + ax_tank.get_legend_handles_labels()[0]
    ax_energy.legend(lines, [line.get_label() for line in lines], fontsize="small")
    for index in range(dim):
        ax_path.plot(time, log[f"s{index}"], label=f"$s_{index}$")
    ax_path.axhline(0.0, color="black", linewidth=0.8, linestyle=":")
    ax_path.set(xlabel="time [s]", ylabel="s (m, rad)", title="State relative to the goal")
    ax_path.legend(ncols=2, fontsize="small")
    for ax, key, name in ((ax_late, "lateness_us", "tick lateness"), (ax_compute, "compute_us", "compute")):
        values = log[key][np.isfinite(log[key])]
        ax.hist(values, bins=60, color="tab:blue")
        ax.set(xlabel=f"{name} [us]", ylabel="ticks", yscale="log", title=f"{name}: p99 "
               f"{np.percentile(values, 99) if values.size else float('nan'):.0f} us")
    fig.suptitle(title)
    fig.savefig(path, dpi=120)
    return Path(path)

"""How cost grows, per engine and device: one figure from the benchmarks' measured JSON files.

    python -m benchmarks.scaling \
        --throughput results/throughput/throughput.json results/gpu_h100/<date>/throughput/throughput.json \
        --sweeps results/sweep_cpu/sweep.json results/gpu_h100/<date>/sweep/sweep.json \
        --out results/scaling.png

Left: physics steps/s against the rollouts in the batch (the `throughput.json` files of
`benchmarks.throughput`). Right: seconds per ES iteration against the number of independent
paper-scale searches in one program (the `sweep.json` files of `benchmarks.sweep_scale`: the
whole training's median later iteration where it ran, else the sum of its phases). It measures
nothing itself. Each curve is labelled with where it ran and the day it was measured: the GPU's
name for the MJX and Warp engines; the host's CPU cores for the native engine and the
hand-written MuJoCo loops (on a GPU machine, the cores beside that GPU); and for the native loop
on a GPU machine the host's cores with the GPU that runs its jitted control step.
"""

import argparse
import json
import statistics
from pathlib import Path
from typing import Any

HOST_ENGINES = ("native", "mj_step", "batch")  # they run on the host's cores alone
TASK_STYLES = {"block_task1": ("s", ":"), "block_task2": ("o", "-"), "block_task3": ("D", "-."),
               "peg_in_hole": ("^", "--")}  # marker and line per task; the colour is the engine and device


def task_style(task: str) -> tuple[str, str]:
    """The task's (marker, line style); a circle and a solid line for a task not in TASK_STYLES."""
    return TASK_STYLES.get(task, ("o", "-"))


class ScalingInputError(ValueError):
    """A file that is not a benchmark's JSON of the expected kind."""


def read_document(path: Path, producer: str, required: tuple[str, ...]) -> dict[str, Any]:
    """The JSON of `path`, checked to be what `python -m benchmarks.<producer>` writes."""
    expected = f"expected the JSON that python -m benchmarks.{producer} writes"
    try:
        document = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as error:
        raise ScalingInputError(f"{path}: cannot be read as JSON ({error}); {expected}") from error
    missing = [key for key in (*required, "rows") if not isinstance(document, dict) or key not in document]
    if missing:
        raise ScalingInputError(f"{path}: has no {', '.join(missing)}; {expected}")
    return document


def where(device: str, engine: str) -> str:
    """Where `engine` ran, from the JSON's `device`: `H100 80GB HBM3`, `16 CPU cores`, or both.

    `device` is `benchmarks.training_runs.machine`'s text, e.g. `gpu: NVIDIA H100 80GB HBM3 x1
    (x86_64), 16 CPU cores` or `cpu: cpu x1 (x86_64), 2 CPU cores`. On a GPU machine a host
    engine runs on `16 CPU cores beside H100 80GB HBM3`; the native loop's physics runs on those
    cores and its control step on JAX's default device, the GPU: `16 CPU cores, control step on
    H100 80GB HBM3`.
    """
    platform, _, rest = device.partition(": ")
    cores = rest.rpartition(", ")[2]
    gpu = rest.split(" x")[0].removeprefix("NVIDIA ")
    if platform == "cpu":
        return cores
    if engine in HOST_ENGINES:
        return f"{cores} beside {gpu}"
    return f"{cores}, control step on {gpu}" if engine == "native_loop" else gpu


def curve_label(document: dict[str, Any], task: str, engine: str, settings: str = "") -> str:
    """`block_task2 warp on H100 80GB HBM3 (2026-12-15)`: the day keeps runs of different days apart."""
    day = f"({document['date']})" if document.get("date") else ""
    return " ".join(part for part in (task, engine, settings, "on", where(document["device"], engine), day) if part)


def throughput_curves(documents: list[dict[str, Any]]) -> dict[str, list[tuple[int, float]]]:
    """`label -> [(batch, physics steps/s)]`, one curve per device, task, engine, solver and layer."""
    curves: dict[str, list[tuple[int, float]]] = {}
    for document in documents:
        for row in document["rows"]:
            if row.get("skipped") or not row.get("physics_steps_per_second"):
                continue
            settings = " ".join(part for part in (row.get("solver"), row.get("passivity"))
                                if part not in (None, "task", "tank", "none"))
            label = curve_label(document, row["task"], row["engine"], settings)
            curves.setdefault(label, []).append((row["batch"], row["physics_steps_per_second"]))
    return {label: sorted(points) for label, points in curves.items()}


def iteration_seconds(row: dict[str, Any]) -> float | None:
    """A sweep row's seconds per iteration: the whole run's median later one, else its phases' sum."""
    whole = row.get("whole") or {}
    if whole.get("iteration_s"):
        return whole["iteration_s"]
    phases = row.get("phases") or {}
    return sum(phases.values()) if phases else None


def sweep_curves(documents: list[dict[str, Any]]) -> dict[str, list[tuple[int, float]]]:
    """`label -> [(number of searches, s per ES iteration)]`, one curve per device, task and engine."""
    curves: dict[str, list[tuple[int, float]]] = {}
    for document in documents:
        label = curve_label(document, document["task"], document["backend"])
        for row in document["rows"]:
            seconds = iteration_seconds(row)
            if seconds is not None:
                curves.setdefault(label, []).append((row["num_seeds"], seconds))
    return {label: sorted(points) for label, points in curves.items()}


def medians(points: list[tuple[int, float]]) -> list[tuple[int, float]]:
    """One point per x: the median of the files' measurements there (a row measured twice)."""
    return [(x, statistics.median(y for other, y in points if other == x)) for x in sorted({x for x, _ in points})]


def plot(throughput: dict[str, list[tuple[int, float]]], sweeps: dict[str, list[tuple[int, float]]],
         path: Path) -> None:
    """The two panels, log-log, into `path` (PNG); where a curve has several points at one x, their median.

    A curve's colour names its engine, device and day, the same in both panels; its marker and
    line name its task. Two legends below the panels say which is which.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    def split(label: str) -> tuple[str, str]:  # (task, engine on device (day))
        task, _, rest = label.partition(" ")
        return task, rest

    palette = plt.get_cmap("tab20")
    shades = [palette(i) for i in (*range(0, 20, 2), *range(1, 20, 2))]  # the ten dark ones first
    colours = {key: shades[index % 20] for index, key in
               enumerate(sorted({split(label)[1] for label in (*throughput, *sweeps)}))}
    figure, (rate_axis, sweep_axis) = plt.subplots(1, 2, figsize=(14, 9), layout="constrained")
    for axis, curves in ((rate_axis, throughput), (sweep_axis, sweeps)):
        for label, measured in sorted(curves.items()):
            points = medians(measured)
            task, key = split(label)
            marker, line = task_style(task)
            axis.plot([p[0] for p in points], [p[1] for p in points], marker=marker, linestyle=line,
                      color=colours[key])
        axis.grid(True, which="both", alpha=0.3)
    rate_axis.set(xscale="log", yscale="log", xlabel="rollouts in the batch", ylabel="physics steps/s",
                  title="one rollout of the whole batch")
    sweep_axis.set(xscale="log", yscale="log", xlabel="independent searches in one program (15 rollouts each)",
                   ylabel="s per ES iteration", title="paper-scale searches side by side")
    tasks = sorted({split(label)[0] for label in (*throughput, *sweeps)})
    task_handles = [Line2D([], [], color="black", marker=task_style(task)[0], linestyle=task_style(task)[1])
                    for task in tasks]
    colour_handles = [Line2D([], [], color=colour, linewidth=4) for colour in colours.values()]
    figure.legend(task_handles, tasks, loc="outside lower left", fontsize=8, title="task")
    figure.legend(colour_handles, list(colours), loc="outside lower center", ncol=2, fontsize=8,
                  title="engine, where it ran, day")
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=120)
    plt.close(figure)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--throughput", nargs="*", type=Path, default=[], help="throughput.json files")
    parser.add_argument("--sweeps", nargs="*", type=Path, default=[], help="sweep.json files")
    parser.add_argument("--out", type=Path, default=Path("results/scaling.png"))
    args = parser.parse_args(argv)
    if not args.throughput and not args.sweeps:
        parser.error("give at least one --throughput or --sweeps file")
    try:
        throughput = throughput_curves([read_document(p, "throughput", ("device",)) for p in args.throughput])
        sweeps = sweep_curves([read_document(p, "sweep_scale", ("device", "task", "backend"))
                               for p in args.sweeps])
    except ScalingInputError as error:
        parser.error(str(error))
    plot(throughput, sweeps, args.out)
    for panel, curves in (("physics steps/s", throughput), ("s per ES iteration", sweeps)):
        for label, points in curves.items():
            print(f"{panel}, {label}: " + ", ".join(f"{x} -> {y:.3g}" for x, y in points))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

"""Where each phase of a traced iteration spends its time: the operations of a `jax.profiler` trace.

    python -m benchmarks.sweep_scale --backend warp --num-seeds 1024 --no-whole --trace results/trace
    python -m benchmarks.trace_summary results/trace/1024 --top 12

Reads the newest `perfetto_trace.json.gz` under the directory (what `jax.profiler.trace(...,
create_perfetto_trace=True)` writes), finds the windows of the host annotations that
`benchmarks.sweep_scale` puts around each phase (`sweep_phase_<phase>`), and sums, per phase, the
durations of the operations that start inside it: the kernels of the devices' streams where the
trace has devices (`/device:...` processes: GPU kernels, memory copies), otherwise the innermost
operations on XLA's host threads (a CPU run, whose thunks nest their operations; there, threads
running at once can sum to more than the wall time). Prints, per phase, its wall time, the
operations' total and the `--top` operations by total time with their count, as Markdown;
`--json` writes the same data.
"""

import argparse
import collections
import gzip
import json
from pathlib import Path
from typing import Any

from benchmarks.sweep_scale import PHASE_ANNOTATION


def newest_trace(directory: Path, pattern: str = "perfetto_trace.json.gz") -> Path:
    """The newest file named like `pattern` below `directory`; FileNotFoundError naming it otherwise.

    `jax.profiler.trace(..., create_perfetto_trace=True)` writes `perfetto_trace.json.gz`, and
    without it `<host>.trace.json.gz` (pattern `*.trace.json.gz`).
    """
    traces = sorted(Path(directory).rglob(pattern), key=lambda path: path.stat().st_mtime)
    if not traces:
        raise FileNotFoundError(f"no {pattern} below {directory} (run benchmarks.sweep_scale "
                                "with --trace, or jax.profiler.trace(..., create_perfetto_trace=True))")
    return traces[-1]


def trace_events(path: Path) -> list[dict[str, Any]]:
    """The events of a trace file (a list, or a document with `traceEvents`)."""
    with gzip.open(path, "rt") as file:
        document = json.load(file)
    return document["traceEvents"] if isinstance(document, dict) else document


def phase_operations(events: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per annotated phase: its window's length (us) and the operations (name -> [count, us]) in it."""
    processes = {event["pid"]: event["args"]["name"] for event in events
                 if event.get("ph") == "M" and event.get("name") == "process_name"}
    threads = {(event["pid"], event["tid"]): event["args"]["name"] for event in events
               if event.get("ph") == "M" and event.get("name") == "thread_name"}
    lines = _operation_lines(processes, threads)
    complete = [event for event in events if event.get("ph") == "X"]
    # ("end: <op>" marks on a CPU's threads close an operation; they are not one.)
    operations = _leaves([event for event in complete if (event["pid"], event["tid"]) in lines
                          and not event["name"].startswith("end: ")])
    windows = sorted((event["ts"], event["ts"] + event["dur"], event["name"].removeprefix(PHASE_ANNOTATION))
                     for event in complete if event["name"].startswith(PHASE_ANNOTATION))
    phases: dict[str, dict[str, Any]] = {}
    for start, end, phase in windows:
        totals: collections.defaultdict[str, list[float]] = collections.defaultdict(lambda: [0, 0.0])
        for event in operations:
            if start <= event["ts"] < end:
                totals[event["name"]][0] += 1
                totals[event["name"]][1] += event["dur"]
        phases[phase] = {"wall_us": end - start, "operations": dict(totals)}
    return phases


def operations_by_line(events: list[dict[str, Any]]) -> dict[str, dict[str, list[float]]]:
    """The operations (name -> [count, us]) of a whole trace, by where they ran.

    `device`: on the devices' streams; `python`: the Python functions the host ran (the profiler's
    `$file:line name` events; they nest, so a caller's total includes its callees').
    """
    processes = {event["pid"]: event["args"]["name"] for event in events
                 if event.get("ph") == "M" and event.get("name") == "process_name"}
    threads = {(event["pid"], event["tid"]): event["args"]["name"] for event in events
               if event.get("ph") == "M" and event.get("name") == "thread_name"}
    devices = {line for line in _operation_lines(processes, threads)
               if processes.get(line[0], "").startswith("/device:")}
    totals: dict[str, collections.defaultdict[str, list[float]]] = {
        kind: collections.defaultdict(lambda: [0, 0.0]) for kind in ("device", "python")}
    for event in events:
        if event.get("ph") != "X":
            continue
        kind = ("device" if (event["pid"], event["tid"]) in devices
                else "python" if event["name"].startswith("$") else None)
        if kind is not None:
            totals[kind][event["name"]][0] += 1
            totals[kind][event["name"]][1] += event.get("dur", 0.0)
    return {kind: dict(operations) for kind, operations in totals.items()}


def _operation_lines(processes: dict[int, str], threads: dict[tuple[int, int], str]) -> set[tuple[int, int]]:
    """The (pid, tid) lines whose events are operations: a device's streams, else XLA's host threads."""
    devices = {pid for pid, name in processes.items() if name.startswith("/device:")}
    on_devices = {line for line in threads if line[0] in devices}
    streams = {line for line in on_devices if threads[line].startswith("Stream")}
    if streams or on_devices:
        return streams or on_devices
    return {line for line, name in threads.items() if name.startswith("tf_XLA")}


def _leaves(events: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The events with no other event of their line inside them (a CPU's thunks nest their operations)."""
    by_line: collections.defaultdict[tuple[int, int], list[dict[str, Any]]] = collections.defaultdict(list)
    for event in events:
        by_line[(event["pid"], event["tid"])].append(event)
    leaves = []
    for line in by_line.values():
        line.sort(key=lambda event: (event["ts"], -event["dur"]))
        for event, following in zip(line, [*line[1:], None], strict=True):
            if following is None or following["ts"] >= event["ts"] + event["dur"]:
                leaves.append(event)
    return leaves


def markdown(phases: dict[str, dict[str, Any]], top: int) -> str:
    lines = []
    for phase, data in phases.items():
        operations = sorted(data["operations"].items(), key=lambda item: -item[1][1])
        total = sum(us for _count, us in data["operations"].values())
        lines += [f"### {phase}: {data['wall_us'] / 1e3:.2f} ms of wall time, operations {total / 1e3:.2f} ms "
                  f"({len(operations)} kinds)", "", "| operation | count | total [ms] | share |", "|---|---|---|---|"]
        lines += [f"| `{name[:90]}` | {count} | {us / 1e3:.3f} | {us / max(total, 1e-9):.0%} |"
                  for name, (count, us) in operations[:top]]
        lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("directory", type=Path, help="a --trace directory of benchmarks.sweep_scale")
    parser.add_argument("--top", type=int, default=10, help="operations listed per phase")
    parser.add_argument("--json", type=Path, default=None, help="also write the per-phase data here")
    args = parser.parse_args(argv)
    if args.top < 1:
        parser.error("--top must be an integer >= 1")
    try:
        path = newest_trace(args.directory)
    except FileNotFoundError as error:
        parser.error(str(error))
    phases = phase_operations(trace_events(path))
    if not phases:
        parser.error(f"{path} has no {PHASE_ANNOTATION}* annotations: it was not written by benchmarks.sweep_scale")
    print(f"Trace: {path}\n")
    print(markdown(phases, args.top))
    if args.json is not None:
        args.json.write_text(json.dumps(phases, indent=1))


if __name__ == "__main__":
    main()

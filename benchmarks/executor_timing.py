"""The executor against the simulated robot in another process: timing, insertion, faults.

    python -m benchmarks.executor_timing --out results/executor            # everything (about 5 minutes)
    python -m benchmarks.executor_timing --out results/executor --only timing --seconds 60

- `timing`: each checkpoint (`--checkpoint TASK=PATH`; by default the test fixtures, see
  tests/fixtures/checkpoints/README.md) runs `--seconds` at 100 Hz: tick lateness, compute time
  (state conversion + policy + layer + torques), overruns, packets, success, and V against
  V_0 + Z_0 outside contact; then the same ticks replayed in-process, stage by stage;
- `faults`: each fault of the simulated robot, and each refused checkpoint, with its reaction and
  how many control periods after the fault it came;
- `robustness`: `--runs N` executions of every policy named with `--policy TASK=PATH`, and of
  every seed of `--seeds RUN_DIR` (a multi-seed training run), counting insertions.

The loop runs pinned to CPU 0 and the simulated robot to CPU 1 (`cpu`, `robot.sim.cpu`), as a
real-time deployment would. Writes `executor_benchmark.json` and the timing runs' figures
(`timing_<task>.png`) to `--out`, every run's directory under `--out/runs/`, and prints
BENCHMARKS.md's tables.
"""

import argparse
import json
import platform
import shutil
import sys
import tempfile
import time
from pathlib import Path

import jax
import mujoco
import numpy as np

from imogic_jax import passivity, policy
from imogic_jax.cli.execute import compose_config
from imogic_jax.deployment import SCHEMA_VERSION, CheckpointError
from imogic_jax.executor import log as tick_log
from imogic_jax.executor.arming import load_deployment
from imogic_jax.executor.session import deploy, make_controller
from imogic_jax.tasks.base import readings_from_mjdata
from imogic_jax.training.config import TrainConfig
from imogic_jax.training.records import versions
from imogic_jax.training.trainer import Trainer

FIXTURES = Path(__file__).resolve().parents[1] / "tests" / "fixtures" / "checkpoints"
PERIOD_NS = 10_000_000
PINNED = ("cpu=0", "robot.sim.cpu=1")


def execute(checkpoint: Path, out: Path, *overrides: str) -> tuple[dict, dict]:
    shutil.rmtree(out, ignore_errors=True)
    config = compose_config(f"checkpoint={checkpoint}", "progress_s=0", *PINNED, *overrides)
    report = deploy(config, out, log=lambda _line: None)
    return report, tick_log.read_log(out / tick_log.LOG_FILE)


def _round(values: dict) -> dict:
    return {key: None if value is None else round(value, 1) for key, value in values.items()}


def stage_breakdown(checkpoint: Path, logged: dict) -> dict:
    """Median microseconds of each stage of the controller's tick, over the run's logged states."""
    config = compose_config(f"checkpoint={checkpoint}")
    deployment = load_deployment(config)
    controller = make_controller(config, deployment)
    task, params = deployment.task, deployment.params
    states = [(np.array([logged[f"qpos{i}"][t] for i in range(task.model.nq)]),
               np.array([logged[f"qvel{i}"][t] for i in range(task.model.nv)]))
              for t in range(len(logged["time_s"])) if np.isfinite(logged["qpos0"][t])]
    data = mujoco.MjData(task.model)
    stages: dict[str, list[float]] = {name: [] for name in
                                      ("readings", "observe", "policy", "observer", "hold_model", "gate", "torques",
                                       "tick")}
    for qpos, qvel in states:
        clock = [time.perf_counter_ns()]

        def lap(name, clock=clock):
            now = time.perf_counter_ns()
            stages[name].append((now - clock[0]) / 1e3)
            clock[0] = now

        data.qpos[:], data.qvel[:] = qpos, qvel
        readings = readings_from_mjdata(task.model, data, task.site_id)
        lap("readings")
        observation = task.observe(readings)
        lap("observe")
        policy.lyapunov(params, observation.s, observation.sd, observation.inertia)
        wrench = policy.wrench(params, observation.s, observation.sd)
        lap("policy")
        tank = passivity.start(1.0, qpos, observation.s, task.model.nv)
        passivity.observe(tank, params, qpos, observation.s + 1e-4)
        lap("observer")
        model = task.hold_model(readings, observation, period=config.period)
        lap("hold_model")
        passivity.gate(params, observation.s, model, wrench, 1.0, config.period)
        lap("gate")
        task.command(readings, observation, wrench)
        lap("torques")
    for qpos, qvel in states:
        start = time.perf_counter_ns()
        controller.tick(qpos, qvel)
        stages["tick"].append((time.perf_counter_ns() - start) / 1e3)
    return {name: round(float(np.median(values)), 1) for name, values in stages.items()}


def timing(checkpoints: dict[str, Path], seconds: float, out: Path) -> list[dict]:
    rows = []
    for task, checkpoint in checkpoints.items():
        report, logged = execute(checkpoint, out / "runs" / f"timing_{task}", f"duration_s={seconds}")
        shutil.copy(out / "runs" / f"timing_{task}" / tick_log.FIGURE_FILE, out / f"timing_{task}.png")
        rows.append({"task": task, "checkpoint": str(checkpoint), "ticks": report["ticks"],
                     "overruns": report["overruns"], "lateness_us": _round(report["lateness_us"]),
                     "compute_us": _round(report["compute_us"]), "state_age_us": _round(report["state_age_us"]),
                     "packets_lost": report["packets_lost"], "success": report["success"],
                     "final_error_mm": round(1e3 * report["final_error"], 2),
                     "ticks_in_contact": report["ticks_in_contact"],
                     "ticks_above_bound_free": report["ticks_above_bound_free"],
                     "energy_increase_max_free": report["energy_increase_max_free"],
                     "gate_fraction": round(report["gate_fraction"], 4), "tank_min": report["tank_min"],
                     "realtime_notes": report["realtime_notes"],
                     "stages_median_us": stage_breakdown(checkpoint, logged)})
        print(json.dumps(rows[-1]), flush=True)
    return rows


def _event_periods(report: dict, event: str, end_ns: int) -> float:
    return round((end_ns - report["sim_robot"]["events"][event]) / PERIOD_NS, 2)


def _first_hold_ns(report: dict, logged: dict) -> int | None:
    holds = np.flatnonzero(logged["flags"] & tick_log.HOLD)
    return None if not holds.size else report["log_time_origin_ns"] + round(logged["time_s"][holds[0]] * 1e9)


def faults(checkpoint: Path, out: Path) -> list[dict]:
    rows = []

    def case(name, stated, *overrides, measure):
        report, logged = execute(checkpoint, out / "runs" / f"fault_{name}", "duration_s=2.5", *overrides)
        row = {"fault": name, "stated": stated, "stopped_by": report["stopped_by"], **measure(report, logged),
               "log_complete": len(logged["time_s"]) == report["ticks"]}
        rows.append(row)
        print(json.dumps(row), flush=True)

    case("drop 20% of states", "counted; no stop", "robot.sim.drop=0.2",
         measure=lambda r, _: {"packets_lost": r["packets_lost"], "stale_ticks": r["stale_ticks"]})
    case("30 ms stall", "HOLD within 3 periods, then torque again", "robot.sim.stall_at_s=1.0",
         "robot.sim.stall_ms=30",
         measure=lambda r, log: {"periods_to_hold": _event_periods(r, "stall_ns", _first_hold_ns(r, log)),
                                 "stale_ticks": r["stale_ticks"]})
    case("NaN burst (5 states)", "stop within 1 period", "robot.sim.nan_at_s=1.0", "robot.sim.nan_packets=5",
         measure=lambda r, _: {"periods_to_stop": _event_periods(r, "nan_ns", r["stop_ns"])})
    case("disconnect", "HOLD within 3 periods, stop at the 10-period timeout (+1)", "robot.sim.disconnect_at_s=1.0",
         measure=lambda r, log: {"periods_to_hold": _event_periods(r, "disconnect_ns", _first_hold_ns(r, log)),
                                 "periods_to_stop": _event_periods(r, "disconnect_ns", r["stop_ns"])})
    case("bad goal (workspace breach)", "stop at the first tick outside the box", "goal=[1.0,0.0]", "limits.speed=50",
         measure=lambda _r, log: {"ticks_outside_before_stop": int(np.sum(log["s0"] > 1.20 - 0.40 + 0.05)) - 1})
    case("push (-100 N, 50 ms)", "absorbed: no stop, V back below half its peak", "robot.sim.push_at_s=1.0",
         "robot.sim.push_force=-100", "robot.sim.push_ms=50",
         measure=lambda _r, log: {"V_peak_J": round(float(np.nanmax(log["V"][log["time_s"] > 0.9])), 3),
                                 "V_end_J": round(float(log["V"][np.isfinite(log["V"])][-1]), 4)})
    for name, change in (("tampered checkpoint (S0 not positive definite)", "negative"),
                         ("tampered checkpoint (damping x100)", "damping"), ("wrong-task checkpoint", "task")):
        with tempfile.TemporaryDirectory() as scratch:
            copy = Path(scratch) / "checkpoint"
            shutil.copytree(checkpoint, copy)
            path = next(copy.glob("checkpoints/*/meta/metadata"))
            meta = json.loads(path.read_text())
            overrides = []
            if change == "negative":
                meta["deploy_policy"]["base_stiffness"] = [[-1.0, 0.0], [0.0, 1.0]]
            elif change == "damping":
                damping = np.asarray(meta["deploy_policy"]["base_damping"])
                meta["deploy_policy"]["base_damping"] = (damping * 100).tolist()
            else:
                overrides = ["robot.task=peg_in_hole"]
            path.write_text(json.dumps(meta))
            target = out / "runs" / f"refused_{change}"
            shutil.rmtree(target, ignore_errors=True)
            try:
                deploy(compose_config(f"checkpoint={copy}", "progress_s=0", *overrides), target, log=lambda _l: None)
                refusal = "armed (not refused)"
            except CheckpointError as error:
                refusal = str(error)
            row = {"fault": name, "stated": "refused before anything is sent", "stopped_by": refusal,
                   "robot_started": (target / "sim_robot.json").exists()}
            rows.append(row)
            print(json.dumps(row), flush=True)
    return rows


def export_seed(run_dir: Path, seed_index: int, out: Path) -> Path:
    """One seed of a multi-seed run as a checkpoint meta item of its own (the seed's distribution mean)."""
    config = TrainConfig.from_stored({**json.loads((run_dir / "summary.json").read_text())["config"], "resume": True})
    trainer = Trainer(config, run_dir)
    try:
        state, done = trainer.restore()
        meta = trainer.meta(jax.tree.map(lambda leaf: leaf[seed_index:seed_index + 1], state))
    finally:
        trainer.checkpointer.close()
    meta["seeds"] = [config.seed + seed_index]
    path = out / "checkpoints" / str(done) / "meta"
    path.mkdir(parents=True, exist_ok=True)
    (path / "metadata").write_text(json.dumps({"schema_version": SCHEMA_VERSION, "iteration": done, **meta}))
    return out


def robustness(policies: dict[str, Path], seed_runs: list[Path], runs: int, out: Path) -> list[dict]:
    named = list(policies.items())
    scratch = Path(tempfile.mkdtemp())
    for run_dir in seed_runs:
        summary = json.loads((run_dir / "summary.json").read_text())
        for index, seed in enumerate(summary["seeds"]):
            label = f"{run_dir.parent.name} seed {seed}"
            named.append((label, export_seed(run_dir, index, scratch / f"{run_dir.parent.name}_{seed}")))
    rows = []
    for label, checkpoint in named:
        task = json.loads(next(checkpoint.glob("checkpoints/*/meta/metadata")).read_text())["task"]
        duration = 1.3 if task.startswith("block") else 2.3
        outcomes = []
        for _ in range(runs):
            report, _ = execute(checkpoint, out / "runs" / "robustness", f"duration_s={duration}")
            outcomes.append(bool(report["success"]))
        rows.append({"policy": label, "task": task, "insertions": int(sum(outcomes)), "runs": runs})
        print(json.dumps(rows[-1]), flush=True)
    shutil.rmtree(scratch, ignore_errors=True)
    return rows


def markdown(results: dict) -> str:
    lines = []
    if results.get("timing"):
        lines += ["| task | ticks | overruns | lateness p50 / p99 / max [us] | compute p50 / p99 / max [us] | "
                  "state age p50 / p99 [us] | packets lost | inserted | V above V_0 + Z_0 outside contact |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for row in results["timing"]:
            late, comp, age = row["lateness_us"], row["compute_us"], row["state_age_us"]
            lines.append(f"| {row['task']} | {row['ticks']} | {row['overruns']} | {late['p50']} / {late['p99']} / "
                         f"{late['max']} | {comp['p50']} / {comp['p99']} / {comp['max']} | {age['p50']} / "
                         f"{age['p99']} | {row['packets_lost']} | {'yes' if row['success'] else 'no'} "
                         f"({row['final_error_mm']} mm) | {row['ticks_above_bound_free']} ticks |")
        lines += ["", "| task | " + " | ".join(results["timing"][0]["stages_median_us"]) + " |",
                  "|---|" + "---|" * len(results["timing"][0]["stages_median_us"])]
        for row in results["timing"]:
            lines.append(f"| {row['task']} | " + " | ".join(str(v) for v in row["stages_median_us"].values()) + " |")
    if results.get("faults"):
        lines += ["", "| fault | stated reaction | measured | stop reason | log complete |", "|---|---|---|---|---|"]
        for row in results["faults"]:
            measured = {k: v for k, v in row.items() if k not in ("fault", "stated", "stopped_by", "log_complete")}
            lines.append(f"| {row['fault']} | {row['stated']} | {json.dumps(measured)} | {row['stopped_by']} | "
                         f"{row.get('log_complete', '-')} |")
    if results.get("robustness"):
        lines += ["", "| policy | task | insertions |", "|---|---|---|"]
        lines += [f"| {row['policy']} | {row['task']} | {row['insertions']} of {row['runs']} |"
                  for row in results["robustness"]]
    return "\n".join(lines)


def _named_paths(values: list[str]) -> dict[str, Path]:
    return {value.split("=", 1)[0]: Path(value.split("=", 1)[1]) for value in values}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("results/executor"))
    parser.add_argument("--only", choices=("timing", "faults", "robustness"), action="append")
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--checkpoint", action="append", default=[], help="TASK=PATH for the timing runs")
    parser.add_argument("--policy", action="append", default=[], help="LABEL=PATH for the robustness runs")
    parser.add_argument("--seeds", action="append", type=Path, default=[], help="a multi-seed run directory")
    parser.add_argument("--runs", type=int, default=5)
    args = parser.parse_args(argv)
    parts = args.only or ["timing", "faults", "robustness"]
    checkpoints = _named_paths(args.checkpoint) or {"block_task1": FIXTURES / "block_task1",
                                                     "peg_in_hole": FIXTURES / "peg_in_hole"}
    args.out.mkdir(parents=True, exist_ok=True)
    command = "python -m benchmarks.executor_timing " + " ".join(sys.argv[1:] if argv is None else argv)
    results: dict = {"machine": f"{platform.machine()}, {platform.processor() or 'cpu'}",
                     "versions": versions(), "command": command}
    if "timing" in parts:
        results["timing"] = timing(checkpoints, args.seconds, args.out)
    if "faults" in parts:
        results["faults"] = faults(checkpoints.get("block_task1", FIXTURES / "block_task1"), args.out)
    if "robustness" in parts:
        results["robustness"] = robustness(_named_paths(args.policy) or checkpoints, args.seeds, args.runs, args.out)
    (args.out / "executor_benchmark.json").write_text(json.dumps(results, indent=1))
    print(markdown(results))


if __name__ == "__main__":
    main()

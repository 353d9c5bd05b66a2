"""One deployment: arm, run the policy at the fixed rate, stop, and leave a complete record.

`deploy(config, out_dir)` is what `python -m imogic_jax.executor` runs. Whatever ends the run
(its duration, success with `stop_on_success`, a safety stop, Ctrl-C or SIGTERM, an error in the
loop), the robot gets STOP, the per-tick log is flushed and closed, and `executor_report.json`
and the figure are written, naming the reason.
"""

import json
import time
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager, contextmanager, nullcontext
from pathlib import Path
from typing import Any

import numpy as np

from imogic_jax.executor import log as tick_log
from imogic_jax.executor.arming import (
    ArmingError,
    Deployment,
    check_arming,
    check_state,
    load_deployment,
    workspace_box,
)
from imogic_jax.executor.config import ExecutorConfig, RobotConfig
from imogic_jax.executor.controller import Controller
from imogic_jax.executor.link import RobotLink, simulated_robot
from imogic_jax.executor.loop import Loop, LoopEnd, Segment, StopRequest
from imogic_jax.executor.timing import realtime
from imogic_jax.executor.transport import parse_address
from imogic_jax.tasks import Task


class ExecutorError(RuntimeError):
    """The loop failed with an error (not a safety stop); the robot got STOP, the record is written."""


@contextmanager
def connected(robot: RobotConfig, task: Task, report_dir: Path | None) -> Iterator[RobotLink]:
    """A link to the robot: the simulated one started for `task`, or the one at `robot.address`.

    Waits for the first state.

    Raises:
        ArmingError: no state within `robot.first_state_timeout_s`, or one of the wrong size or
            not finite.
        RuntimeError: the simulated robot did not start.
    """
    link = RobotLink(parse_address(robot.bind, "robot.bind"))
    try:
        context: AbstractContextManager[tuple[str, int]] = (
            simulated_robot(task.name, link.address, options=robot.sim, report_dir=report_dir) if robot.kind == "sim"
            else nullcontext(parse_address(robot.address, "robot.address")))
        with context as address:
            link.connect(address)
            state = link.wait_for_state(robot.first_state_timeout_s)
            if state is None:
                raise ArmingError(f"no state from the robot at {address[0]}:{address[1]} within "
                                  f"{robot.first_state_timeout_s:g} s (robot.first_state_timeout_s): refusing to arm")
            try:
                check_state(state.qpos, state.qvel, task)
            except ArmingError:
                link.stop(task.model.nv)
                raise
            yield link
    finally:
        link.close()


def make_controller(config: ExecutorConfig, deployment: Deployment) -> Controller:
    """The deployment's controller at the configured rate, layer and gravity."""
    return Controller(deployment.task, deployment.params, period=config.period, limits=deployment.limits,
                      gate=config.passivity == "tank", tank_capacity=deployment.tank_capacity,
                      gravity=config.robot.gravity, goal=config.goal)


def deploy(config: ExecutorConfig, out_dir: Path, *, log: Callable[[str], None] = print) -> dict[str, Any]:
    """Runs a checkpoint's policy on the robot; returns the report (also in executor_report.json).

    Raises:
        CheckpointError: the checkpoint is refused (nothing was sent to the robot).
        ArmingError: the robot's state or the first command forbids arming (it got STOP).
        ExecutorError: the loop failed; the robot got STOP and the report names the error.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    deployment = load_deployment(config)  # refuses before any packet goes out
    task = deployment.task
    certificate = deployment.meta["certificate"]
    log(f"executor: {task.name} policy {config.policy!r} of {config.checkpoint}, K = {deployment.meta['K']}; "
        f"certified at {config.rate_hz:g} Hz (kappa {certificate['kappa']:.3f}, local ratio "
        f"{certificate['local_ratio']:.3f}, local kappa {certificate['local_kappa']:.3f})")
    controller = make_controller(config, deployment)
    limits = deployment.limits
    workspace = workspace_box(task, limits)
    stop_request = StopRequest()  # Ctrl-C before arming raises KeyboardInterrupt; once armed it stops the loop
    failure: Exception | None = None
    with connected(config.robot, task, out_dir) as link:
        state = link.state
        assert state is not None  # connected() waited for it
        try:
            check_arming(controller, state.qpos, state.qvel, limits, workspace)
        except ArmingError:
            link.stop(task.model.nv)
            raise
        ticks_log = tick_log.TickLog(out_dir / tick_log.LOG_FILE, dim=task.dim, num_joints=task.model.nv)
        loop = Loop(link, limits, config.period, workspace, log=ticks_log, stop_request=stop_request,
                    progress=log if config.progress_s else None, progress_s=config.progress_s)
        done = None
        if config.stop_on_success:
            def done(tick):
                return bool(task.success(tick.observation))
        notes: list[str] = []
        begin_ns = time.monotonic_ns()
        try:
            with stop_request.installed(), realtime(priority=config.realtime_priority, cpu=config.cpu) as notes:
                end = loop.run(Segment(controller, config.duration_s, done))
        except Exception as error:  # noqa: BLE001 (the robot gets STOP and the report names it; raised below)
            failure = error
            stop_ns = time.monotonic_ns()
            end = LoopEnd(f"executor error: {type(error).__name__}: {error}", True, loop.last_tick,
                          (stop_ns - begin_ns) / 1e9, stop_ns)
        finally:
            link.stop(task.model.nv)
            ticks_log.close()
        time.sleep(0.05)  # the simulated robot's last states; then its report is written
    report = build_report(config, deployment, loop, end, link, notes)
    report["sim_robot"] = _read_sim_report(out_dir) if config.robot.kind == "sim" else None
    tick_log.write_report(out_dir, report)
    tick_log.draw(tick_log.read_log(out_dir / tick_log.LOG_FILE), task.dim, out_dir / tick_log.FIGURE_FILE,
                  title=f"{task.name}: {report['ticks']} ticks at {config.rate_hz:g} Hz, stopped by {end.reason}")
    log(summary_line(report))
    if failure is not None:
        raise ExecutorError(f"the loop failed after {report['ticks']} ticks ({end.reason}); the robot got STOP; "
                            f"the record is in {out_dir}") from failure
    return report


def _read_sim_report(out_dir: Path) -> dict[str, Any] | None:
    path = out_dir / "sim_robot.json"
    for _ in range(40):  # it writes the file as it exits
        if path.exists():
            try:
                return json.loads(path.read_text())
            except json.JSONDecodeError:
                pass
        time.sleep(0.05)
    return None


def build_report(config: ExecutorConfig, deployment: Deployment, loop: Loop, end: LoopEnd, link: RobotLink,
                 notes: list[str]) -> dict[str, Any]:
    """executor_report.json: timing, packets, the stop, the outcome and the energy record."""
    task = deployment.task
    logged = tick_log.read_log(loop.log.path) if loop.log is not None else {}
    counters = link.counters()
    commanded = np.isfinite(logged.get("V", np.array([])))
    lyapunov = logged["V"][commanded] if commanded.any() else np.array([])
    v0 = float(lyapunov[0]) if lyapunov.size else None
    contact = (logged["flags"][commanded] & tick_log.CONTACT) != 0 if commanded.any() else np.array([], bool)
    bound = float(logged["bound"][commanded][0]) if commanded.any() else None
    free = lyapunov[~contact]
    last = end.last
    success = bool(np.asarray(task.success(last.observation))) if last is not None else False
    final_error = float(np.asarray(task.position_error(last.observation))) if last is not None else None
    return {
        "task": task.name,
        "checkpoint": str(config.checkpoint),
        "policy": config.policy,
        "K": deployment.meta["K"],
        "certificate": deployment.meta["certificate"],
        "passivity": config.passivity,
        "gravity": config.robot.gravity,
        "robot": config.robot.kind,
        "rate_hz": config.rate_hz,
        "duration_s": end.elapsed_s,
        "ticks": loop.ticks,
        "overruns": loop.overruns,
        "skipped_ticks": loop.skipped,
        "lateness_us": tick_log.percentiles(np.asarray(loop.lateness_us)),
        "compute_us": tick_log.percentiles(np.asarray(loop.compute_us)),
        "state_age_us": tick_log.percentiles(logged.get("state_age_us", np.array([]))),
        "packets_received": counters.received,
        "packets_lost": counters.lost,
        "packets_reordered": counters.reordered,
        "packets_malformed": counters.malformed,
        "packets_foreign": counters.foreign,
        "stale_ticks": loop.stale_ticks,
        "repeated_ticks": loop.repeated_ticks,
        "clipped_ticks": loop.clips.total,
        "stopped_by": end.reason,
        "safety_stop": end.safe,
        "log_time_origin_ns": loop.start_ns,  # time.monotonic_ns of the log's time_s = 0
        "stop_ns": end.stop_ns,
        "success": success,
        "final_error": final_error,
        "V0": v0,
        "tank_bound": bound,
        "energy_increase_max": float(np.max(lyapunov) - v0) if v0 is not None else None,
        "energy_increase_max_free": float(np.max(free) - v0) if v0 is not None and free.size else None,
        "ticks_above_bound_free": int(np.sum(free > bound)) if bound is not None else 0,
        "ticks_in_contact": int(np.sum(contact)),
        "tank_min": (float(np.min(logged["tank"][commanded]) / v0) if v0 else None),
        "gate_fraction": loop.gate_ticks / max(1, int(np.sum(commanded))),
        "realtime_notes": notes,
    }


def summary_line(report: dict[str, Any]) -> str:
    """One line: ticks, timing, packets, the stop and the outcome."""
    late, compute = report["lateness_us"], report["compute_us"]

    def us(values: dict[str, Any], key: str) -> str:
        return "n/a" if values[key] is None else f"{values[key]:.0f}"

    return (f"executor done: {report['ticks']} ticks at {report['rate_hz']:g} Hz, stopped by {report['stopped_by']}; "
            f"success {report['success']}, final error {report['final_error']}; lateness p99 {us(late, 'p99')} us "
            f"(max {us(late, 'max')}), compute p99 {us(compute, 'p99')} us, {report['overruns']} overruns, "
            f"{report['packets_lost']} packets lost; energy above V0+Z0 outside contact at "
            f"{report['ticks_above_bound_free']} ticks")

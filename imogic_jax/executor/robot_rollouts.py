"""Learning on the robot (Khader et al., sec. V-C): a rollout engine that runs on a robot.

`RobotRollouts` has the call of the simulation engines, `engine(params (B, ...), initial_qpos) ->
Rollouts`, so that the training loop's `ask`/`tell` search runs unchanged with `backend=robot`.
Each parameter set of the population is executed, one after another, as a deterministic policy
through the executor's loop (`loop.Loop`, with the passivity layer and every safety check of a
deployment). Before each rollout the robot returns to the task's start by certified
spring-damper moves through the task's return waypoints, and waits there until at rest; the
rollout starts from wherever that leaves it (`initial_qpos` does not apply on a robot).

Every finished rollout goes to a journal on disk at once (`robot_rollouts/<population>/`, an
`.npz` of its per-tick record and a Parquet log of its ticks), keyed by a hash of the population;
a resumed run samples the same population again (the keys are deterministic) and takes the
finished rollouts from the journal, so a stop loses at most the rollout in progress.
"""

import hashlib
import os
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import jax
import numpy as np

from imogic_jax.deployment import certify, task_hold_record
from imogic_jax.executor import log as tick_log
from imogic_jax.executor.arming import check_arming, check_state, workspace_box
from imogic_jax.executor.config import RobotConfig
from imogic_jax.executor.controller import Controller, Tick
from imogic_jax.executor.loop import Loop, Segment, StopRequest
from imogic_jax.executor.safety import Limits
from imogic_jax.executor.session import connected
from imogic_jax.executor.timing import realtime
from imogic_jax.impedance_design import critical_damping, reaching_stiffness
from imogic_jax.initialization import HOLD_MARGIN
from imogic_jax.policy import IMogicParams
from imogic_jax.rollout.step import Layer, StepRecord
from imogic_jax.rollout.summary import Rollouts, summarize_records
from imogic_jax.tasks import Task

JOURNAL_DIR = "robot_rollouts"
RETURN_DURATION_S = 1.0  # the return move's stiffness brings a start at rest to 1 % of its distance in this time
WAYPOINT_TIMEOUT_S = 6.0  # a waypoint not reached in this time stops the session
REST_TICKS = 20  # at rest: within tolerance and slower than REST_SPEED for this many ticks in a row
REST_SPEED = 0.01  # m/s (rad/s)
WAYPOINT_TOLERANCE = 0.01  # m (rad): an intermediate waypoint is passed within this distance
START_TOLERANCE = 0.003  # m (rad): the start is reached within this distance
ROLLOUT_ATTEMPTS = 3  # a rollout off the control grid runs again, at most this many times in all


class RobotStopError(RuntimeError):
    """A safety stop or an interrupt ended a rollout on the robot; finished ones are journaled."""


def population_key(params: IMogicParams) -> str:
    """A hash of a population's parameters: the journal's directory name."""
    digest = hashlib.sha256()
    for leaf in params:
        array = np.ascontiguousarray(np.asarray(leaf))
        digest.update(str(array.shape).encode())
        digest.update(array.tobytes())
    return digest.hexdigest()[:16]


def return_policy(task: Task, period: float) -> IMogicParams:
    """The return move: a critically damped spring-damper (K = 0), certified at `period`.

    Its stiffness is the paper's reaching stiffness for `RETURN_DURATION_S` at the start's
    inertia (`impedance_design.reaching_stiffness`).

    Raises:
        ValueError: if it fails the hold certificate at `period` (it is then not run).
    """
    inertia = np.asarray(task.start_observation().inertia, np.float64)
    stiffness = reaching_stiffness(inertia, RETURN_DURATION_S)
    dim = task.dim
    params = IMogicParams(stiffness, critical_damping(inertia, stiffness), np.zeros((0, dim, dim)),
                          np.zeros((0, dim, dim)), np.zeros((0, dim)), np.zeros((0,)))
    record = task_hold_record(task, margin=HOLD_MARGIN)
    result = certify(params, record, control_dt=period)
    if not result["certified"]:
        raise ValueError(f"the return move of {task.name} fails the hold certificate at {period * 1e3:g} ms "
                         f"({', '.join(result['failed'])}); it is not run")
    return params


def _write_atomically(path: Path, arrays: dict[str, np.ndarray]) -> None:
    temporary = path.with_name(path.name + ".partial.npz")
    np.savez(temporary, allow_pickle=False, **arrays)
    os.replace(temporary, path)  # a kill leaves either the old state or the whole file


class RobotRollouts:
    """Rollouts on a robot, one after another, with return moves and a journal.

    Args:
        task: the robot's task.
        robot: which robot (`RobotConfig`; the simulated one starts in its own process).
        limits: the safety limits.
        layer: the passivity layer's settings.
        run_dir: the training run's directory (the journal goes to `run_dir/robot_rollouts`).
        log: receives a line per rollout.
    """

    def __init__(self, task: Task, *, robot: RobotConfig, limits: Limits, layer: Layer, run_dir: Path,
                 log=print):
        self.task, self.layer, self.log = task, layer, log
        self.limits = limits.for_task(task.safety_limits)
        self.robot = robot
        self.period = task.timing.control_dt
        self.limits.check_period(self.period)
        self.journal = Path(run_dir) / JOURNAL_DIR
        self.journal.mkdir(parents=True, exist_ok=True)
        self.return_params = return_policy(task, self.period)
        self.start = np.asarray(task.start_observation().s, np.float64)
        self.workspace = workspace_box(task, self.limits)
        self._stack = ExitStack()
        self.link = self._stack.enter_context(connected(robot, task, self.journal))
        self.rollouts_run = 0  # executed on the robot by this engine (not from the journal)
        self._reward_terms = jax.jit(jax.vmap(task.reward_terms))

    def close(self) -> None:
        """STOP to the robot; ends the simulated robot's process."""
        self.link.stop(self.task.model.nv)
        self._stack.close()

    def __call__(self, params: IMogicParams, initial_qpos: np.ndarray | None = None) -> Rollouts:
        """Runs (or takes from the journal) each of the B parameter sets; (B, ...) leaves."""
        del initial_qpos  # a robot starts where its return move left it
        params = jax.tree.map(np.asarray, params)
        count = int(params.sharpness.shape[0])
        directory = self.journal / population_key(params)
        directory.mkdir(exist_ok=True)
        records = []
        for index in range(count):
            path = directory / f"rollout_{index:03d}.npz"
            member = IMogicParams(*(leaf[index] for leaf in params))
            if path.exists():
                with np.load(path) as stored:
                    records.append(_unpack(stored))
                self.log(f"robot rollout {index + 1}/{count}: taken from the journal ({path.name})")
                continue
            record = self._execute(member, directory / f"rollout_{index:03d}.parquet")
            _write_atomically(path, record)
            self.rollouts_run += 1
            records.append(record)
            self.log(f"robot rollout {index + 1}/{count}: return {float(np.sum(_total_reward(record)[1:])):.2f}, "
                     f"success {bool(record['success'][-1])}, final error {float(record['position_error'][-1]):.4f}")
        stacked = {key: np.stack([record[key] for record in records]) for key in records[0]}
        return jax.device_get(summarize_records(_as_step_records(stacked), decimation=1))

    # -- on the robot ----------------------------------------------------------------------------
    def _loop(self, log: tick_log.TickLog | None, stop_request: StopRequest) -> Loop:
        return Loop(self.link, self.limits, self.period, self.workspace, log=log, stop_request=stop_request,
                    progress=None)

    def _run(self, loop: Loop, segment: Segment, ticks: list[Tick] | None = None, *,
             off_grid_ends: bool = False) -> None:
        """Runs a segment; a safety stop, or a condition not met in time, stops the session.

        With `off_grid_ends`, a segment that ended by its duration after ticks off the control
        grid returns instead (the caller runs it again).
        """
        end = loop.run(segment, ticks=ticks)
        off_grid = loop.stale_ticks + loop.repeated_ticks + loop.skipped > 0
        if end.safe or (end.reason == "duration" and segment.done is not None and not (off_grid_ends and off_grid)):
            self.link.stop(self.task.model.nv)
            why = end.reason if end.safe else f"did not finish within {segment.duration_s:g} s"
            raise RobotStopError(f"robot stopped: {why}; the finished rollouts are in {self.journal}, "
                                 "resume to continue")

    def _controller(self, params: IMogicParams, goal: np.ndarray | None = None) -> Controller:
        return Controller(self.task, params, period=self.period, limits=self.limits, gate=self.layer.gate,
                          tank_capacity=self.layer.tank_capacity, gravity=self.robot.gravity, goal=goal)

    def return_to_start(self, loop: Loop) -> None:
        """Spring-damper moves through the task's return waypoints to the start, then rest there.

        Raises:
            ArmingError: the robot's state, or the first command of the move, breaks a limit.
            RobotStopError: a safety stop, an interrupt, or a waypoint not reached in time.
        """
        self.link.poll()
        state = self.link.state
        assert state is not None  # connected() waited for the first state
        check_state(state.qpos, state.qvel, self.task)  # before the task's maps read it
        current = np.asarray(self.task.observation_at(state.qpos, state.qvel).s, np.float64)
        waypoints = [*self.task.return_waypoints(current), self.start]
        check_arming(self._controller(self.return_params, waypoints[0]), state.qpos, state.qvel, self.limits,
                     self.workspace)
        for number, waypoint in enumerate(waypoints):
            final = number == len(waypoints) - 1
            rest = [0]

            def reached(tick: Tick, waypoint=waypoint, final=final, rest=rest) -> bool:
                close = np.max(np.abs(tick.s - waypoint)) <= (START_TOLERANCE if final else WAYPOINT_TOLERANCE)
                if not final:
                    return bool(close)
                rest[0] = rest[0] + 1 if close and np.max(np.abs(tick.sd)) <= REST_SPEED else 0
                return rest[0] >= REST_TICKS

            self._run(loop, Segment(self._controller(self.return_params, waypoint), WAYPOINT_TIMEOUT_S, reached))

    def _execute(self, params: IMogicParams, log_path: Path) -> dict[str, np.ndarray]:
        """One rollout: return to the start, then T control steps; the per-tick record (T + 1, ...).

        A rollout whose ticks left the control grid (a stale state and HOLD, a tick without a
        new state, a missed deadline) does not hold the T steps training sums the return over;
        it runs again, up to `ROLLOUT_ATTEMPTS` times.

        Raises:
            ArmingError: the robot's state before a return move breaks a limit.
            RobotStopError: a safety stop, an interrupt, or no rollout on the grid in
                `ROLLOUT_ATTEMPTS` attempts.
        """
        horizon = self.task.timing.horizon
        stop_request = StopRequest()
        for attempt in range(1, ROLLOUT_ATTEMPTS + 1):
            ticks: list[Tick] = []
            with stop_request.installed(), realtime():
                self.return_to_start(self._loop(None, stop_request))
                rollout_log = tick_log.TickLog(log_path, dim=self.task.dim, num_joints=self.task.model.nv)
                loop = self._loop(rollout_log, stop_request)

                def enough(_tick: Tick, ticks: list[Tick] = ticks, loop: Loop = loop) -> bool:
                    # T + 1 states on the grid, or the first tick off it (the attempt is lost).
                    return len(ticks) >= horizon + 1 or loop.stale_ticks + loop.repeated_ticks > 0

                try:
                    self._run(loop, Segment(self._controller(params), (horizon + 5) * self.period, enough), ticks,
                              off_grid_ends=True)
                finally:
                    rollout_log.close()
            off_grid = loop.stale_ticks + loop.repeated_ticks + loop.skipped
            if off_grid == 0:
                return self._record(ticks[: horizon + 1])
            self.log(f"robot rollout off the control grid ({loop.stale_ticks} stale, {loop.repeated_ticks} without a "
                     f"new state, {loop.skipped} missed deadlines): attempt {attempt} of {ROLLOUT_ATTEMPTS}")
        self.link.stop(self.task.model.nv)
        raise RobotStopError(f"robot stopped: no rollout on the control grid in {ROLLOUT_ATTEMPTS} attempts (check "
                             f"the link and the load of this machine); the finished rollouts are in {self.journal}")

    def _record(self, ticks: list[Tick]) -> dict[str, np.ndarray]:
        """The per-tick record of a rollout, as the simulation engines' `StepRecord` (NumPy)."""
        task = self.task
        observations = jax.tree.map(lambda *leaves: np.stack(leaves), *[tick.observation for tick in ticks])
        wrenches = np.stack([tick.wrench for tick in ticks])
        policy_wrenches = np.stack([tick.policy_wrench for tick in ticks])
        count = len(ticks)
        is_final = np.arange(count) == count - 1
        # The record at t holds the reward of the step that led there, with the wrench applied then.
        previous = np.concatenate([wrenches[:1], wrenches[:-1]])
        # t = 0 has no reward (nothing led there); summarize_records leaves it out.
        terms = {name: np.array(values) for name, values in
                 jax.device_get(self._reward_terms(observations, previous, is_final)).items()}
        size = np.linalg.norm(policy_wrenches, axis=1)
        change = np.linalg.norm(wrenches - policy_wrenches, axis=1) / np.where(size > 0, size, 1.0)
        return {
            "qpos": np.stack([tick.qpos for tick in ticks]),
            "s": np.asarray(observations.s), "sd": np.asarray(observations.sd),
            "lyapunov": np.array([tick.lyapunov for tick in ticks]),
            "force": np.linalg.norm(wrenches, axis=1),
            "success": np.array([bool(np.asarray(task.success(tick.observation))) for tick in ticks]),
            "position_error": np.array([float(np.asarray(task.position_error(tick.observation))) for tick in ticks]),
            "healthy": np.ones(count, bool),
            "energy_output": np.array([tick.delta for tick in ticks]),
            "tank_level": np.array([tick.tank_level for tick in ticks]),
            "gate_acted": np.array([tick.gate_acted for tick in ticks]),
            "wrench_change": change,
            **{f"reward_{name}": values for name, values in terms.items()},
        }


def _total_reward(record: dict[str, np.ndarray]) -> np.ndarray:
    return np.sum([values for key, values in record.items() if key.startswith("reward_")], axis=0)


def _unpack(stored: Any) -> dict[str, np.ndarray]:
    return {key: np.asarray(stored[key]) for key in stored.files}


def _as_step_records(stacked: dict[str, np.ndarray]) -> StepRecord:
    terms: dict[str, Any] = {key.removeprefix("reward_"): values for key, values in stacked.items()
                             if key.startswith("reward_")}
    return StepRecord(**{key: values for key, values in stacked.items() if not key.startswith("reward_")},
                      reward_terms=terms)

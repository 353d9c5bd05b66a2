"""The fixed-rate loop: newest state in, checks, the controller's torques out, one log row.

Per tick, in this order: wait for the deadline (`timing.Ticker`); take the newest state; the
watchdog (a state older than `limits.state_timeout_s`: stop); a state of the wrong size or not
finite (stop); a state older than `limits.stale_periods` periods (HOLD); no new state since the
last tick (the last command again); the controller; the workspace and speed
limits (stop); persistent clipping (stop); a depleted tank (stop); send the torques; log. Every
stop is a `LoopEnd` with its reason; the caller sends STOP (or hands over to the next segment).
"""

import signal
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import NamedTuple

import numpy as np

from imogic_jax.executor import log as tick_log
from imogic_jax.executor import protocol, safety
from imogic_jax.executor.controller import Controller, Tick
from imogic_jax.executor.link import RobotLink
from imogic_jax.executor.safety import Limits
from imogic_jax.executor.timing import Ticker

ALIGN_WAIT_PERIODS = 1.0  # how long a segment's start waits for a state to align its ticks to
ALIGN_OFFSET_NS = 300_000  # the first deadline this long after that state arrived (more than its jitter)


class StopRequest:
    """SIGINT and SIGTERM as a flag the loop reads at every tick (the loop then stops cleanly)."""

    def __init__(self):
        self.reason: str | None = None

    def _handle(self, signum, _frame):
        self.reason = f"interrupt ({signal.Signals(signum).name})"

    @contextmanager
    def installed(self) -> Iterator["StopRequest"]:
        """Handles SIGINT and SIGTERM within the block (main thread only)."""
        previous = {number: signal.signal(number, self._handle) for number in (signal.SIGINT, signal.SIGTERM)}
        try:
            yield self
        finally:
            for number, handler in previous.items():
                signal.signal(number, handler)


class LoopEnd(NamedTuple):
    """How a segment ended."""

    reason: str  # "duration", "done" (the caller's condition), or the safety stop's reason
    safe: bool  # True when a safety check or an interrupt stopped it (the session must end)
    last: Tick | None  # the last controller tick
    elapsed_s: float
    stop_ns: int  # time.monotonic_ns when it ended


class Segment(NamedTuple):
    """What a segment runs: a controller, for at most `duration_s`, until `done(tick)`."""

    controller: Controller
    duration_s: float
    done: Callable[[Tick], bool] | None = None


class Loop:
    """Runs segments on one robot, sharing its log and counters.

    A segment that ends by its duration or its `done` condition leaves the robot on HOLD (it
    keeps its pose until the next segment's first command); one that ends by a safety stop
    leaves the STOP to the caller.

    Args:
        link: the robot.
        limits: the safety limits.
        period: the control period (s).
        workspace: (low, high) (D,) the box the task's s must stay in (already grown by the
            margin).
        log: the per-tick log (or None).
        stop_request: the flag SIGINT and SIGTERM set.
        progress: receives a progress line every `progress_s` seconds (None: none).
    """

    def __init__(self, link: RobotLink, limits: Limits, period: float, workspace: tuple[np.ndarray, np.ndarray], *,
                 log: tick_log.TickLog | None, stop_request: StopRequest, progress: Callable[[str], None] | None = None,
                 progress_s: float = 1.0):
        self.link, self.limits, self.period = link, limits, period
        self.workspace = workspace
        self.log = log
        self.stop_request = stop_request
        self.progress, self.progress_s = progress, progress_s
        self.clips = safety.ClipMonitor(limits)
        self.start_ns = time.monotonic_ns()
        self.ticks = self.stale_ticks = self.repeated_ticks = 0
        self.overruns = self.skipped = 0
        self.ticks_in_contact = 0
        self.lateness_us: list[float] = []
        self.compute_us: list[float] = []
        self.gate_ticks = 0
        self.last_tick: Tick | None = None  # the newest controller tick of any segment

    def run(self, segment: Segment, *, ticks: list[Tick] | None = None) -> LoopEnd:
        """Runs one segment; appends its controller ticks to `ticks` when given."""
        limits, link, controller = self.limits, self.link, segment.controller
        model = controller.task.model
        stale_ns = round(limits.stale_periods * self.period * 1e9)
        timeout_ns = round(limits.state_timeout_s * 1e9)
        ticker = Ticker(self.period, self._aligned_start())
        begin_ns = time.monotonic_ns()
        last: Tick | None = None
        last_sequence = None  # the state the last controller tick answered
        holding = False
        next_progress = self.progress_s
        hold = np.zeros(model.nv)

        def end(reason: str, safe: bool) -> LoopEnd:
            self.overruns += ticker.overruns
            self.skipped += ticker.skipped
            if not safe:
                link.send(protocol.Mode.HOLD, hold)
            stop_ns = time.monotonic_ns()
            return LoopEnd(reason, safe, last, (stop_ns - begin_ns) / 1e9, stop_ns)

        while True:
            lateness_ns = ticker.wait()
            now_ns = time.monotonic_ns()
            elapsed = (now_ns - begin_ns) / 1e9
            if self.stop_request.reason is not None:
                return end(self.stop_request.reason, True)
            if elapsed >= segment.duration_s:
                return end("duration", False)
            link.poll()
            age_ns = link.state_age_ns(time.monotonic_ns())
            if age_ns is None or age_ns > timeout_ns:
                age = "no state since the start" if age_ns is None else f"the newest state is {age_ns / 1e6:.1f} ms old"
                return end(f"state timeout: {age} (limits.state_timeout_s = {limits.state_timeout_s:g} s)", True)
            state = link.state
            assert state is not None  # a state arrived: its age is known
            reason = safety.wrong_size(state.qpos, state.qvel, model.nq, model.nv)
            if reason is not None:  # not logged: the log's columns have the task's sizes
                return end(reason, True)
            reason = safety.non_finite(state.qpos, state.qvel)
            if reason is not None:
                self._record(now_ns, lateness_ns, float("nan"), age_ns, state, None, controller, hold,
                             tick_log.STOPPING)
                return end(reason, True)
            if age_ns > stale_ns:
                link.send(protocol.Mode.HOLD, hold)
                if not holding:
                    controller.resume()
                holding = True
                self.stale_ticks += 1
                self._record(now_ns, lateness_ns, float("nan"), age_ns, state, None, controller, hold,
                             tick_log.STALE | tick_log.HOLD)
                continue
            holding = False
            if last is not None and state.header.sequence == last_sequence:
                # No new state this period: the robot holds the last torques; sending them again
                # keeps its watchdog fed, and the tank books the two periods at the next state.
                link.send(protocol.Mode.TORQUE, last.command)
                self.repeated_ticks += 1
                self._record(now_ns, lateness_ns, float("nan"), age_ns, state, None, controller, last.command,
                             tick_log.REPEATED)
                continue
            started = time.perf_counter_ns()
            tick = controller.tick(state.qpos, state.qvel)
            compute_ns = time.perf_counter_ns() - started
            last, last_sequence = tick, state.header.sequence
            self.last_tick = tick
            reason = (safety.non_finite_command(tick.command)
                      or safety.outside_workspace(tick.s, *self.workspace) or safety.too_fast(tick.sd, limits)
                      or self.clips.update(tick.wrench_clipped or tick.torque_clipped)
                      or safety.tank_depleted(tick.tank_level, controller.initial_lyapunov or 0.0, limits))
            if reason is not None:
                self._record(now_ns, lateness_ns, compute_ns / 1e3, age_ns, state, tick, controller, hold,
                             tick_log.STOPPING)
                return end(reason, True)
            link.send(protocol.Mode.TORQUE, tick.command)
            self._record(now_ns, lateness_ns, compute_ns / 1e3, age_ns, state, tick, controller, tick.command, 0)
            if ticks is not None:
                ticks.append(tick)
            if segment.done is not None and segment.done(tick):
                return end("done", False)
            if self.progress is not None and self.progress_s and elapsed >= next_progress:
                next_progress += self.progress_s
                self.progress(f"executor  t {elapsed:6.1f}/{segment.duration_s:g} s  |s| {np.linalg.norm(tick.s):.4f}"
                              f"  V {tick.lyapunov:.3e} J  tank {tick.tank_level:.3e} J")

    def _aligned_start(self) -> int | None:
        """The first deadline: just after the robot's next state arrives (None: now).

        A robot applies a command at its next cycle; ticking right after its state arrives leaves
        the whole cycle for the computation, so that the torques answer the state they were
        computed from, as in training, instead of a random fraction of a cycle later.
        """
        self.link.poll()
        previous = self.link.receive_time_ns
        deadline = time.monotonic_ns() + round(ALIGN_WAIT_PERIODS * self.period * 1e9)
        while time.monotonic_ns() < deadline:
            arrived = self.link.receive_time_ns if self.link.poll() else None
            if arrived is not None and arrived != previous:
                return arrived + ALIGN_OFFSET_NS
        return None

    def in_contact(self, state: protocol.State) -> bool:
        """Whether the robot's measured force says it touches something."""
        return state.wrench is not None and float(np.linalg.norm(state.wrench[:3])) > self.limits.contact_force

    def _record(self, now_ns: int, lateness_ns: int, compute_us: float, age_ns: int, state: protocol.State,
                tick: Tick | None, controller: Controller, sent: np.ndarray, flags: int) -> None:
        """One log row; `sent` the torques that went out (zeros for HOLD and for the STOP a stop sends)."""
        self.ticks += 1
        self.lateness_us.append(lateness_ns / 1e3)
        self.compute_us.append(compute_us)
        contact = self.in_contact(state)
        self.ticks_in_contact += int(contact)
        if tick is not None:
            flags |= ((tick_log.GATE_ACTED if tick.gate_acted else 0) | (tick_log.CONTACT if contact else 0)
                      | (tick_log.TORQUE_CLIPPED if tick.torque_clipped else 0)
                      | (tick_log.WRENCH_CLIPPED if tick.wrench_clipped else 0))
            self.gate_ticks += int(tick.gate_acted)
        if self.log is None:
            return
        nan = float("nan")
        self.log.append(
            time_s=(now_ns - self.start_ns) / 1e9, lateness_us=lateness_ns / 1e3, compute_us=compute_us,
            state_age_us=age_ns / 1e3, state_sequence=state.header.sequence,
            lyapunov=tick.lyapunov if tick is not None else nan, tank=tick.tank_level if tick is not None else nan,
            bound=controller.tank_bound if controller.tank_bound is not None else nan, flags=flags,
            s=tick.s if tick is not None else (), sd=tick.sd if tick is not None else (),
            u=tick.wrench if tick is not None else (), qpos=state.qpos, qvel=state.qvel,
            torque=sent,
            wrench=state.wrench if state.wrench is not None else ())

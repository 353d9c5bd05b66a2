"""The simulated robot: a task's MJCF in native MuJoCo, paced to real time, on the robot protocol.

    python -m imogic_jax.executor.sim_robot task=block_task1 executor=127.0.0.1:47001

It steps the physics training uses (the task's model, its 2 ms step) at the wall clock's pace,
publishes its state after every physics step (500 Hz, like a torque-controlled arm's 1 kHz
stream) with the contact wrench on the tool as its measured wrench, and applies the newest
command: TORQUE holds the torques until the next command, HOLD keeps the pose (a stiff
joint-space spring-damper, as a robot's position loop or brakes), STOP holds and ends the
session. Without a command for `command_timeout_s` it holds by itself; without one for
`idle_timeout_s` it ends. With `gravcomp=false` it leaves gravity to the executor.

Faults, for tests and rehearsals (all off by default; times in s from the first command):
`drop` (probability of dropping a state packet), `latency_ms` and `jitter_ms` (added one-way
delay), `nan_at_s` with `nan_packets` (a burst of NaN states), `stall_at_s` with `stall_ms` (the
process freezes: neither steps nor sends), `disconnect_at_s` (it stops sending and exits),
`push_at_s` with `push_force` (N, along +x of the world) and `push_ms` (an external force on the
tool). Its report lists when each fault began (`events`, time.monotonic_ns on the host's clock).

It prints `sim_robot: ready on HOST:PORT` once bound, and writes `sim_robot.json` (its counters
and final state) to `report_dir` when given.
"""

import dataclasses
import heapq
import json
import os
import random
import sys
import time
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from imogic_jax.executor import protocol
from imogic_jax.executor.timing import Ticker, realtime
from imogic_jax.executor.transport import Endpoint, parse_address
from imogic_jax.validation import is_int, is_number, require

HOLD_STIFFNESS, HOLD_DAMPING = 400.0, 40.0  # per joint, N m/rad and N m s/rad (N/m, N s/m for slides)


@dataclasses.dataclass(frozen=True)
class SimConfig:
    """The simulated robot's settings (key=value on the command line)."""

    task: str = "block_task1"
    executor: str = "127.0.0.1:47001"  # where states go (and the only sender it accepts)
    port: int = 0  # its own UDP port on 127.0.0.1 (0: any free one)
    idle_timeout_s: float = 30.0  # it ends by itself after this long without a command
    command_timeout_s: float = 0.05  # without a command for this long it holds by itself
    start: str = "nominal"  # nominal: the task's start; or comma-separated qpos
    contacts: bool = True
    gravcomp: bool = True  # it compensates gravity itself (the MJCF's gravcomp); false: the executor must
    report_dir: str = ""
    cpu: int = -1  # pin the process to this CPU (-1: any)
    seed: int = 0
    drop: float = 0.0
    latency_ms: float = 0.0
    jitter_ms: float = 0.0
    nan_at_s: float = -1.0
    nan_packets: int = 0
    stall_at_s: float = -1.0
    stall_ms: float = 0.0
    disconnect_at_s: float = -1.0
    push_at_s: float = -1.0
    push_force: float = 0.0
    push_ms: float = 0.0

    def __post_init__(self):
        """Checks every setting's type and the fault settings; ValueError naming the key."""
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if field.type in (bool, "bool"):
                require(isinstance(value, bool), field.name, value, "true or false")
            elif field.type in (int, "int"):
                require(is_int(value), field.name, value, "an integer")
            elif field.type in (float, "float"):
                require(isinstance(value, int | float) and is_number(value), field.name, value, "a finite number")
            else:
                require(isinstance(value, str), field.name, value, "a string")
        require(0.0 <= self.drop < 1.0, "drop", self.drop, "a probability in [0, 1)")
        for name in ("latency_ms", "jitter_ms", "stall_ms", "push_ms", "idle_timeout_s", "command_timeout_s"):
            value = getattr(self, name)
            require(is_number(value) and value >= 0, name, value, "a finite number >= 0")


def parse(argv: list[str]) -> SimConfig:
    """`SimConfig` from key=value arguments."""
    fields = {field.name: field for field in dataclasses.fields(SimConfig)}
    values: dict[str, Any] = {}
    for argument in argv:
        key, equals, text = argument.partition("=")
        require(bool(equals) and key in fields, "argument", argument, f"key=value with a key among {sorted(fields)}")
        kind = fields[key].type
        if kind in (bool, "bool"):
            require(text.lower() in ("true", "false", "1", "0"), key, text, "true or false")
            values[key] = text.lower() in ("true", "1")
        elif kind in (int, "int", float, "float"):
            convert = int if kind in (int, "int") else float
            try:
                values[key] = convert(text)
            except ValueError:
                raise ValueError(f"{key} = {text!r} is not allowed; allowed: a number ({convert.__name__})") from None
        else:
            values[key] = text
    return SimConfig(**values)


class _Outbox:
    """States waiting out their added latency, sent in order of their due time."""

    def __init__(self, endpoint: Endpoint):
        self.endpoint = endpoint
        self.queue: list[tuple[int, int, bytes]] = []
        self.count = 0

    def put(self, due_ns: int, datagram: bytes) -> None:
        self.count += 1
        heapq.heappush(self.queue, (due_ns, self.count, datagram))

    def send_due(self, now_ns: int) -> None:
        while self.queue and self.queue[0][0] <= now_ns:
            self.endpoint.send(heapq.heappop(self.queue)[2])


def contact_wrench(model: mujoco.MjModel, data: mujoco.MjData, body: int, site: int) -> np.ndarray:
    """The contact force and moment (6,) on `body` from everything it touches, in world axes.

    The moment is about the site `site` (the task's control point): what a force-torque sensor
    there would read, less the tool's weight.
    """
    total = np.zeros(6)
    force = np.zeros(6)
    for index in range(data.ncon):
        contact = data.contact[index]
        bodies = model.geom_bodyid[contact.geom1], model.geom_bodyid[contact.geom2]
        if body not in bodies:
            continue
        mujoco.mj_contactForce(model, data, index, force)
        # mj_contactForce gives the force of geom1 on geom2 in the contact frame (rows: its axes).
        world = contact.frame.reshape(3, 3).T @ force[:3]
        on_body = world if bodies[1] == body else -world
        total[:3] += on_body
        total[3:] += np.cross(contact.pos - data.site_xpos[site], on_body)
    return total


def run(config: SimConfig) -> dict:
    """Runs the robot until STOP, the duration, or a disconnect; returns its counters."""
    from imogic_jax.tasks import make_task

    task = make_task(config.task, contacts=config.contacts)
    model = task.model
    if not config.gravcomp:
        model.body_gravcomp[:] = 0.0
    data = mujoco.MjData(model)
    data.qpos[:] = (task.initial_qpos() if config.start == "nominal"
                    else np.array([float(value) for value in config.start.split(",")]))
    mujoco.mj_forward(model, data)
    endpoint = Endpoint(("127.0.0.1", config.port), expect=protocol.Kind.COMMAND,
                        peer=parse_address(config.executor, "executor"))
    print(f"sim_robot: ready on {endpoint.address[0]}:{endpoint.address[1]}", flush=True)
    outbox, rng = _Outbox(endpoint), random.Random(config.seed)
    step = model.opt.timestep
    ticker = Ticker(step)
    torque, mode, hold_pose = np.zeros(model.nu), protocol.Mode.HOLD, data.qpos.copy()
    last_command_ns = None
    tool = task.body_id
    counters = {"steps": 0, "states_sent": 0, "states_dropped": 0, "commands": 0, "holds": 0, "stalls": 0}
    events: dict[str, int] = {}  # time.monotonic_ns of each fault's start (the host's clock, as the executor's)
    stopped_by, nan_left, stalled = "idle", config.nan_packets, False
    parent = os.getppid()
    with realtime(cpu=None if config.cpu < 0 else config.cpu):
        start_ns = time.monotonic_ns()
        while True:
            ticker.wait()
            now_ns = time.monotonic_ns()
            # Fault times count from the first command: the session's start, not the process's.
            first_ns = events.get("first_command_ns")
            elapsed = -1.0 if first_ns is None else (now_ns - first_ns) / 1e9
            idle_since = start_ns if last_command_ns is None else last_command_ns
            if now_ns - idle_since > config.idle_timeout_s * 1e9:
                stopped_by = "idle"
                break
            if counters["steps"] % 250 == 0 and os.getppid() != parent:
                stopped_by = "its parent process ended"
                break
            if 0 <= config.disconnect_at_s <= elapsed:
                stopped_by = "disconnect"
                events["disconnect_ns"] = now_ns
                break
            if 0 <= config.stall_at_s <= elapsed and not stalled:
                stalled = True
                counters["stalls"] += 1
                events["stall_ns"] = now_ns
                time.sleep(config.stall_ms / 1e3)
                ticker = Ticker(step)  # resume pacing from now, as a frozen process would
                ticker.wait()
            received = endpoint.drain()
            if received is not None:
                command = received.message
                assert isinstance(command, protocol.Command)  # the endpoint passes COMMAND only
                counters["commands"] += 1
                last_command_ns = received.receive_time_ns
                events.setdefault("first_command_ns", last_command_ns)
                if command.mode == protocol.Mode.TORQUE and command.torque.size == model.nu:
                    mode, torque = protocol.Mode.TORQUE, command.torque
                elif command.mode == protocol.Mode.STOP:
                    stopped_by = "stop command"
                    break
                elif mode != protocol.Mode.HOLD:
                    mode, hold_pose = protocol.Mode.HOLD, data.qpos.copy()
            if mode == protocol.Mode.TORQUE and (last_command_ns is None or
                                                  now_ns - last_command_ns > config.command_timeout_s * 1e9):
                mode, hold_pose = protocol.Mode.HOLD, data.qpos.copy()  # the robot's own watchdog
                counters["holds"] += 1
            data.ctrl[:] = torque if mode == protocol.Mode.TORQUE else (
                -HOLD_STIFFNESS * (data.qpos - hold_pose) - HOLD_DAMPING * data.qvel)
            pushing = 0 <= config.push_at_s <= elapsed < config.push_at_s + config.push_ms / 1e3
            if pushing:
                events.setdefault("push_ns", now_ns)
            data.xfrc_applied[tool, :3] = (config.push_force, 0.0, 0.0) if pushing else (0.0, 0.0, 0.0)
            mujoco.mj_step(model, data)
            counters["steps"] += 1
            qpos, qvel = data.qpos, data.qvel
            if nan_left and 0 <= config.nan_at_s <= elapsed:
                qpos, qvel = np.full(model.nq, np.nan), np.full(model.nv, np.nan)
                nan_left -= 1
                events.setdefault("nan_ns", now_ns)
            datagram = protocol.encode_state(endpoint.next_sequence(), time.monotonic_ns(), time.monotonic_ns(),
                                             qpos, qvel, contact_wrench(model, data, tool, task.site_id))
            if rng.random() < config.drop:
                counters["states_dropped"] += 1
            else:
                delay_ms = config.latency_ms + (rng.uniform(-config.jitter_ms, config.jitter_ms) if config.jitter_ms
                                                else 0.0)
                outbox.put(now_ns + round(max(0.0, delay_ms) * 1e6), datagram)
                counters["states_sent"] += 1
            outbox.send_due(time.monotonic_ns())
    report = {"stopped_by": stopped_by, **counters, **endpoint.counters()._asdict(), "events": events,
              "final_qpos": data.qpos.tolist(), "final_qvel": data.qvel.tolist(),
              "overruns": ticker.overruns}
    endpoint.close()
    if config.report_dir:
        Path(config.report_dir, "sim_robot.json").write_text(json.dumps(report, indent=1))
    return report


def main(argv: list[str] | None = None) -> int:
    """Parses key=value arguments and runs; 2 with one line on stderr for a bad argument."""
    try:
        config = parse(sys.argv[1:] if argv is None else argv)
    except ValueError as error:
        print(f"sim_robot: error: {error}", file=sys.stderr)
        return 2
    run(config)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

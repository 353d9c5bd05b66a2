"""The executor's side of the robot protocol, and the simulated robot as a child process.

`RobotLink` keeps the newest state a robot sent and sends it commands; `simulated_robot` starts
`python -m imogic_jax.executor.sim_robot` for a task, waits until it is bound, and stops it at
the end (it ends by itself on a STOP command).
"""

import selectors
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

import numpy as np

from imogic_jax.executor import protocol
from imogic_jax.executor.transport import Counters, Endpoint, Received, parse_address

READY_PREFIX = "sim_robot: ready on "
STOP_REPEATS = 3  # a STOP goes out this many times: one lost datagram must not leave the robot running


class RobotLink:
    """The newest state of one robot, and commands to it.

    Args:
        bind: the executor's (host, port); loopback by default in the configuration.
        robot: the robot's (host, port), the only sender whose states are accepted; may be set
            later with `connect` (a simulated robot's port is known once it runs).
    """

    def __init__(self, bind: tuple[str, int], robot: tuple[str, int] | None = None):
        self.endpoint = Endpoint(bind, expect=protocol.Kind.STATE, peer=robot)
        self.state: protocol.State | None = None
        self.receive_time_ns: int | None = None

    @property
    def address(self) -> tuple[str, int]:
        """The executor's bound (host, port)."""
        return self.endpoint.address

    def connect(self, robot: tuple[str, int]) -> None:
        """Accepts states from `robot` and sends commands there."""
        self.endpoint.connect(robot)

    def poll(self) -> bool:
        """Takes the newest waiting state; whether there was one."""
        return self._take(self.endpoint.drain())

    def _take(self, received: Received | None) -> bool:
        if received is None:
            return False
        assert isinstance(received.message, protocol.State)  # the endpoint passes STATE only
        self.state, self.receive_time_ns = received.message, received.receive_time_ns
        return True

    def wait_for_state(self, timeout_s: float) -> protocol.State | None:
        """Blocks until a state arrives or `timeout_s` passes; the newest state, or None."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self._take(self.endpoint.wait(min(0.05, max(1e-3, deadline - time.monotonic())))):
                break
        return self.state

    def state_age_ns(self, now_ns: int) -> int | None:
        """How long ago the newest state arrived; None before the first."""
        return None if self.receive_time_ns is None else now_ns - self.receive_time_ns

    def send(self, mode: protocol.Mode, torque: np.ndarray) -> None:
        """One command, answering the newest state."""
        sequence = self.state.header.sequence if self.state is not None else 0
        self.endpoint.send(protocol.encode_command(self.endpoint.next_sequence(), time.monotonic_ns(), mode,
                                                   sequence, torque))

    def stop(self, num_joints: int) -> None:
        """STOP, repeated: the robot brakes and ends the session."""
        for _ in range(STOP_REPEATS):
            self.send(protocol.Mode.STOP, np.zeros(num_joints))

    def counters(self) -> Counters:
        """What the link received and dropped."""
        return self.endpoint.counters()

    def close(self) -> None:
        """Closes the socket."""
        self.endpoint.close()


def _option(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, list | tuple):
        return ",".join(str(item) for item in value)
    return str(value)


@contextmanager
def simulated_robot(task: str, executor: tuple[str, int], *, options: Mapping[str, Any] | None = None,
                    report_dir: Path | None = None, ready_timeout_s: float = 60.0) -> Iterator[tuple[str, int]]:
    """Runs the simulated robot of `task` in its own process, sending states to `executor`.

    Yields the robot's (host, port) once it is bound; at the end waits briefly for it to finish
    (a STOP ends it), then terminates it.

    Raises:
        RuntimeError: the process ended or printed nothing usable within `ready_timeout_s`,
            with its error output.
    """
    arguments = [f"task={task}", f"executor={executor[0]}:{executor[1]}"]
    arguments += [f"{key}={_option(value)}" for key, value in (options or {}).items()]
    if report_dir is not None:
        arguments.append(f"report_dir={report_dir}")
    # The child's error output goes to a file (a pipe nobody reads could fill and block it).
    log_path = None if report_dir is None else Path(report_dir) / "sim_robot.log"
    errors = tempfile.TemporaryFile("w+") if log_path is None else log_path.open("w+")  # noqa: SIM115 (closed below)
    try:
        process = subprocess.Popen([sys.executable, "-m", "imogic_jax.executor.sim_robot", *arguments],
                                   stdout=subprocess.PIPE, stderr=errors, text=True)
    except OSError:
        errors.close()
        raise
    try:
        address = _wait_until_ready(process, ready_timeout_s, errors)
        yield address
    finally:
        try:
            process.wait(timeout=2.0)
        except subprocess.TimeoutExpired:
            process.terminate()
            try:
                process.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
        if process.stdout is not None:
            process.stdout.close()
        errors.close()


def _wait_until_ready(process: subprocess.Popen, timeout_s: float, errors: IO[str]) -> tuple[str, int]:
    assert process.stdout is not None
    selector = selectors.DefaultSelector()
    selector.register(process.stdout, selectors.EVENT_READ)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if selector.select(timeout=0.1):
            line = process.stdout.readline()
            if line.startswith(READY_PREFIX):
                selector.close()
                return parse_address(line[len(READY_PREFIX):].strip(), "simulated robot address")
            if line == "" and process.poll() is not None:
                break
        elif process.poll() is not None:
            break
    selector.close()
    process.kill()
    process.wait()
    errors.seek(0)
    output = errors.read().strip()[-2000:]
    raise RuntimeError(f"the simulated robot did not start within {timeout_s:g} s (exit code {process.returncode}): "
                       f"{output or 'no error output'}")

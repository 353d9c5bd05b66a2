"""The robot protocol: the UDP messages between the executor and a robot (docs/robot_protocol.md).

Little-endian. Every datagram starts with a 24-byte header,

    magic "IMJX" (4 bytes) | version u16 | kind u16 | sequence u32 | send_time_ns u64 | payload_bytes u32

followed by its payload:

- STATE (robot -> executor): flags u32 (bit 0: a measured wrench follows) | nq u16 | nv u16 |
  robot_time_ns u64 | qpos f64[nq] | qvel f64[nv] | wrench f64[6] (only with bit 0);
- COMMAND (executor -> robot): mode u8 (0 HOLD: keep the current position, 1 TORQUE: apply the
  torques, 2 STOP: brake and stop) | 3 pad bytes | state_sequence u32 (the state it answers) |
  n u16 | 2 pad bytes | torque f64[n] (N m, or N for prismatic joints; gravity not included).

Sequence numbers count up by one per message of a kind and sender; the receiver detects loss
(gaps) and drops messages older than the newest it has (reordering). `decode` raises
`ProtocolError` for anything malformed, which receivers count and drop: a bad packet never
crashes the executor. A well-formed state may carry non-finite values (a failing sensor): the
executor's safety checks stop on them; a command's torques must be finite.
"""

import enum
import struct
from typing import NamedTuple

import numpy as np

MAGIC = b"IMJX"
VERSION = 1
HEADER = struct.Struct("<4sHHIQI")
STATE_FIXED = struct.Struct("<IHHQ")
COMMAND_FIXED = struct.Struct("<B3xIH2x")
WRENCH_FLAG = 1
MAX_JOINTS = 64


class Kind(enum.IntEnum):
    """What a datagram carries."""

    STATE = 1
    COMMAND = 2


class Mode(enum.IntEnum):
    """What a command asks of the robot."""

    HOLD = 0  # hold the current position (the robot's own position loop or brakes)
    TORQUE = 1  # apply the torques
    STOP = 2  # brake and stop: the session is over


class ProtocolError(ValueError):
    """A datagram that is not a valid message: the receiver drops and counts it."""


class Header(NamedTuple):
    """The common header of every message."""

    kind: Kind
    sequence: int
    send_time_ns: int


class State(NamedTuple):
    """A robot's measured state."""

    header: Header
    robot_time_ns: int
    qpos: np.ndarray  # (nq,)
    qvel: np.ndarray  # (nv,)
    wrench: np.ndarray | None  # (6,) measured at the tool, if the robot has a sensor


class Command(NamedTuple):
    """The executor's command."""

    header: Header
    mode: Mode
    state_sequence: int
    torque: np.ndarray  # (n,)


def _header(kind: Kind, sequence: int, send_time_ns: int, payload: bytes) -> bytes:
    return HEADER.pack(MAGIC, VERSION, int(kind), sequence & 0xFFFFFFFF, send_time_ns, len(payload)) + payload


def encode_state(sequence: int, send_time_ns: int, robot_time_ns: int, qpos, qvel, wrench=None) -> bytes:
    """A STATE datagram."""
    qpos, qvel = np.asarray(qpos, "<f8"), np.asarray(qvel, "<f8")
    flags = 0 if wrench is None else WRENCH_FLAG
    payload = STATE_FIXED.pack(flags, qpos.size, qvel.size, robot_time_ns) + qpos.tobytes() + qvel.tobytes()
    if wrench is not None:
        payload += np.asarray(wrench, "<f8").reshape(6).tobytes()
    return _header(Kind.STATE, sequence, send_time_ns, payload)


def encode_command(sequence: int, send_time_ns: int, mode: Mode, state_sequence: int, torque) -> bytes:
    """A COMMAND datagram."""
    torque = np.asarray(torque, "<f8").reshape(-1)
    payload = COMMAND_FIXED.pack(int(mode), state_sequence & 0xFFFFFFFF, torque.size) + torque.tobytes()
    return _header(Kind.COMMAND, sequence, send_time_ns, payload)


def _floats(data: bytes, offset: int, count: int, name: str) -> np.ndarray:
    end = offset + 8 * count
    if end > len(data):
        raise ProtocolError(f"truncated: {name} needs {8 * count} bytes at {offset}, the datagram has {len(data)}")
    return np.frombuffer(data, "<f8", count, offset).astype(np.float64)


def decode(data: bytes) -> State | Command:
    """The message in a datagram; ProtocolError naming what is wrong."""
    if len(data) < HEADER.size:
        raise ProtocolError(f"truncated: {len(data)} bytes, shorter than the {HEADER.size}-byte header")
    magic, version, kind, sequence, send_time_ns, payload_bytes = HEADER.unpack_from(data)
    if magic != MAGIC:
        raise ProtocolError(f"bad magic {magic!r}; imogic_jax messages start with {MAGIC!r}")
    if version != VERSION:
        raise ProtocolError(f"protocol version {version}; this executor speaks version {VERSION}")
    if len(data) != HEADER.size + payload_bytes:
        raise ProtocolError(f"the header announces {payload_bytes} payload bytes, the datagram has "
                            f"{len(data) - HEADER.size}")
    try:
        header = Header(Kind(kind), sequence, send_time_ns)
    except ValueError:
        raise ProtocolError(f"unknown message kind {kind}; kinds are {[k.value for k in Kind]}") from None
    offset = HEADER.size
    if header.kind == Kind.STATE:
        if len(data) < offset + STATE_FIXED.size:
            raise ProtocolError("truncated state")
        flags, nq, nv, robot_time_ns = STATE_FIXED.unpack_from(data, offset)
        if nq > MAX_JOINTS or nv > MAX_JOINTS:
            raise ProtocolError(f"{nq} positions and {nv} velocities; at most {MAX_JOINTS}")
        offset += STATE_FIXED.size
        qpos = _floats(data, offset, nq, "qpos")
        qvel = _floats(data, offset + 8 * nq, nv, "qvel")
        wrench = _floats(data, offset + 8 * (nq + nv), 6, "wrench") if flags & WRENCH_FLAG else None
        expected = offset + 8 * (nq + nv + (6 if wrench is not None else 0))
        if expected != len(data):
            raise ProtocolError(f"a state of {nq} positions and {nv} velocities takes {expected} bytes, "
                                f"the datagram has {len(data)}")
        return State(header, robot_time_ns, qpos, qvel, wrench)
    if len(data) < offset + COMMAND_FIXED.size:
        raise ProtocolError("truncated command")
    mode, state_sequence, count = COMMAND_FIXED.unpack_from(data, offset)
    try:
        mode = Mode(mode)
    except ValueError:
        raise ProtocolError(f"unknown command mode {mode}; modes are {[m.value for m in Mode]}") from None
    offset += COMMAND_FIXED.size
    if count > MAX_JOINTS or offset + 8 * count != len(data):
        raise ProtocolError(f"a command of {count} torques does not fit the datagram's {len(data)} bytes")
    torque = _floats(data, offset, count, "torque")
    if not np.all(np.isfinite(torque)):
        raise ProtocolError("the command's torques are not finite")
    return Command(header, mode, state_sequence, torque)


class SequenceTracker:
    """Loss and reordering of one stream.

    `accept(sequence)` is False for a message not newer than the newest accepted; `lost` counts
    the sequence numbers skipped, `reordered` the messages refused.
    """

    def __init__(self):
        self.newest: int | None = None
        self.lost = 0
        self.reordered = 0

    def accept(self, sequence: int) -> bool:
        """Whether a message with this sequence number is the newest so far (and counts gaps)."""
        if self.newest is not None:
            ahead = (sequence - self.newest) & 0xFFFFFFFF  # wraps at 2^32
            if ahead == 0 or ahead > 0x7FFFFFFF:
                self.reordered += 1
                return False
            self.lost += ahead - 1
        self.newest = sequence
        return True


"""A UDP endpoint for the robot protocol: one socket, one peer, counted drops.

The executor binds to loopback by default and accepts datagrams only from the configured robot
address; everything else (another sender, a malformed or truncated datagram, a wrong protocol
version, a message older than the newest) is dropped and counted, never raised.
"""

import contextlib
import socket
import struct
import sys
import time
from typing import NamedTuple

from imogic_jax.executor import protocol
from imogic_jax.validation import require


def parse_address(text: str, what: str) -> tuple[str, int]:
    """(host, port) from 'HOST:PORT'; ValueError naming `what` otherwise."""
    host, _, port = str(text).rpartition(":")
    require(bool(host) and port.isdigit() and int(port) < 65536, what, text, "HOST:PORT, e.g. 127.0.0.1:47001")
    return host, int(port)

# Linux's receive timestamps (socket(7)); Python's socket module does not name the option.
SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35 if sys.platform.startswith("linux") else None)
_TIMESPEC = struct.Struct("@qq")  # struct timespec: seconds, nanoseconds (64-bit Linux)
MAX_RECEIVE_ERRORS = 8  # socket errors one drain skips before it gives up until the next
_STAMP_SPACE = socket.CMSG_SPACE(_TIMESPEC.size) if hasattr(socket, "CMSG_SPACE") else 0


class Received(NamedTuple):
    """The newest message of a drain, and when it arrived (time.monotonic_ns).

    The arrival is the kernel's receive timestamp where the system gives one (Linux:
    SO_TIMESTAMPNS), so that a datagram read late is not counted as fresh; else the time it
    was read.
    """

    message: protocol.State | protocol.Command
    receive_time_ns: int


class Counters(NamedTuple):
    """What an endpoint dropped so far."""

    received: int
    malformed: int
    foreign: int  # from an address other than the peer
    reordered: int
    lost: int  # sequence numbers never seen


class Endpoint:
    """A non-blocking UDP socket bound to `local`, talking to `peer` ((host, port) each).

    Until a peer is set (`connect`), everything received counts as foreign and sends go nowhere.
    """

    def __init__(self, local: tuple[str, int], *, expect: protocol.Kind, peer: tuple[str, int] | None = None):
        self.peer: tuple[str, int] | None = None
        if peer is not None:
            self.connect(peer)
        self.expect = expect
        self._socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:  # no SO_REUSEADDR: a second executor on the same port must fail here, not share the states
            self._socket.bind(local)
        except OSError:
            self._socket.close()
            raise
        self._socket.setblocking(False)
        self._kernel_stamps = SO_TIMESTAMPNS is not None and _STAMP_SPACE > 0
        if SO_TIMESTAMPNS is not None and self._kernel_stamps:
            try:
                self._socket.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
            except OSError:
                self._kernel_stamps = False
        self._sequence = 0
        self._tracker = protocol.SequenceTracker()
        self._received = self._malformed = self._foreign = 0

    def connect(self, peer: tuple[str, int]) -> None:
        """Talks to `peer` (host, port) from now on; datagrams from anyone else are dropped."""
        self.peer = (socket.gethostbyname(peer[0]), int(peer[1]))

    @property
    def address(self) -> tuple[str, int]:
        """The bound (host, port)."""
        return self._socket.getsockname()

    def next_sequence(self) -> int:
        """The sequence number of the next message sent."""
        self._sequence += 1
        return self._sequence

    def send(self, datagram: bytes) -> None:
        """Sends to the peer; a full buffer or an unreachable peer drops the datagram (UDP)."""
        if self.peer is None:
            return
        with contextlib.suppress(OSError):
            self._socket.sendto(datagram, self.peer)

    def drain(self) -> Received | None:
        """Reads every waiting datagram; returns the newest valid message from the peer, if any."""
        newest = None
        errors = 0
        while True:
            try:
                data, now, sender = self._receive()
            except (BlockingIOError, InterruptedError):
                return newest
            except OSError:  # e.g. ICMP port unreachable, reported once on a later call
                errors += 1
                if errors > MAX_RECEIVE_ERRORS:  # a persistent error (a closed socket): nothing more to read
                    return newest
                continue
            if (sender[0], sender[1]) != self.peer:
                self._foreign += 1
                continue
            try:
                message = protocol.decode(data)
            except protocol.ProtocolError:
                self._malformed += 1
                continue
            if message.header.kind != self.expect:
                self._malformed += 1
                continue
            if not self._tracker.accept(message.header.sequence):
                continue
            self._received += 1
            newest = Received(message, now)

    def _receive(self) -> tuple[bytes, int, tuple[str, int]]:
        """One datagram, its arrival (time.monotonic_ns) and its sender."""
        if not self._kernel_stamps:
            data, sender = self._socket.recvfrom(65536)
            return data, time.monotonic_ns(), sender
        data, ancillary, _, sender = self._socket.recvmsg(65536, _STAMP_SPACE)
        for level, kind, payload in ancillary:
            if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS and len(payload) >= _TIMESPEC.size:
                seconds, nanoseconds = _TIMESPEC.unpack_from(payload)
                # The stamp is on CLOCK_REALTIME; the executor's clock is the monotonic one.
                offset = time.clock_gettime_ns(time.CLOCK_REALTIME) - time.monotonic_ns()
                return data, seconds * 1_000_000_000 + nanoseconds - offset, sender
        return data, time.monotonic_ns(), sender

    def wait(self, timeout_s: float) -> Received | None:
        """Blocks up to `timeout_s` for a datagram, then drains."""
        self._socket.settimeout(timeout_s)
        try:
            data, sender = self._socket.recvfrom(65536, socket.MSG_PEEK)
        except (TimeoutError, OSError):
            data = None
        finally:
            self._socket.setblocking(False)
        return self.drain() if data is not None else None

    def counters(self) -> Counters:
        """What this endpoint received and dropped."""
        return Counters(self._received, self._malformed, self._foreign, self._tracker.reordered, self._tracker.lost)

    def close(self) -> None:
        """Closes the socket."""
        self._socket.close()

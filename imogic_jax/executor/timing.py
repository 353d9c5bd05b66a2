"""Fixed-rate ticks with absolute deadlines, and what a real-time loop asks of the process.

`Ticker.wait()` sleeps to just before the next deadline (start + k T), then spins to it, so that
no error accumulates: a late tick does not delay the next one. A tick later than a whole period
is an overrun; its missed deadlines are skipped and counted, and the lateness it reports is the
true one, from the deadline it missed first.
"""

import gc
import logging
import os
import time
from collections.abc import Iterator
from contextlib import contextmanager, suppress

logger = logging.getLogger(__name__)

SPIN_S = 3e-4  # the last 0.3 ms before a deadline are spun, not slept: sleep() wakes up late


class Ticker:
    """Deadlines every `period_s` seconds from `start_ns` (time.monotonic_ns), or from the first `wait()`."""

    def __init__(self, period_s: float, start_ns: int | None = None):
        self.period_ns = round(period_s * 1e9)
        self.start_ns = start_ns
        self.index = -1  # the tick the last wait() returned for
        self.overruns = 0
        self.skipped = 0

    def deadline_ns(self) -> int:
        """The current tick's deadline (time.monotonic_ns)."""
        assert self.start_ns is not None
        return self.start_ns + self.index * self.period_ns

    def wait(self) -> int:
        """Waits for the next deadline; returns the lateness (ns) of this tick's start.

        After an overrun, the next deadline is the first one still ahead; the lateness returned
        is from the deadline the tick was due at.
        """
        self.index += 1
        if self.start_ns is None:
            self.start_ns = time.monotonic_ns()
            return 0
        deadline = self.deadline_ns()
        remaining = (deadline - time.monotonic_ns()) / 1e9 - SPIN_S
        if remaining > 0:
            time.sleep(remaining)
        while (now := time.monotonic_ns()) < deadline:
            pass
        lateness = now - deadline
        if lateness >= self.period_ns:  # missed whole periods: skip them
            missed = lateness // self.period_ns
            self.overruns += 1
            self.skipped += missed
            self.index += missed
        return lateness


@contextmanager
def realtime(*, priority: int | None = None, cpu: int | None = None) -> Iterator[list[str]]:
    """Garbage collection frozen for the block; optionally real-time priority and CPU pinning.

    `priority` asks for SCHED_FIFO, `cpu` pins the process; where the system does not permit
    either, a warning is logged and listed in the yielded notes.
    """
    notes: list[str] = []
    previous_affinity = None
    if cpu is not None:
        try:
            previous_affinity = os.sched_getaffinity(0)
            os.sched_setaffinity(0, {cpu})
        except (AttributeError, OSError) as error:
            previous_affinity = None
            notes.append(f"could not pin to CPU {cpu}: {error}")
    previous_policy = None
    if priority is not None:
        try:
            previous_policy = (os.sched_getscheduler(0), os.sched_getparam(0))
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        except (AttributeError, OSError) as error:
            previous_policy = None
            notes.append(f"could not set real-time priority {priority} (SCHED_FIFO): {error}; running with the "
                         "default scheduler (give the process CAP_SYS_NICE or run it with rtprio limits)")
    for note in notes:
        logger.warning(note)
    collecting = gc.isenabled()
    gc.collect()
    gc.freeze()
    gc.disable()
    try:
        yield notes
    finally:
        gc.unfreeze()
        if collecting:
            gc.enable()
        if previous_policy is not None:
            with suppress(OSError):
                os.sched_setscheduler(0, previous_policy[0], previous_policy[1])
        if previous_affinity is not None:
            with suppress(OSError):
                os.sched_setaffinity(0, previous_affinity)

"""A run's file writes on one background thread, in order, while the next iteration computes.

At 1024 searches an iteration's metrics lines and end-effector paths (37 MB of block Task 2's
`exploration.npz`) took 0.07-0.35 s of host time between iterations on a 2-core CPU, while the
accelerator waited. `BackgroundWriter` runs them on one thread, in the order they were
submitted, so that they overlap the next iteration's sampling and rollouts; `wait()` returns
once every write submitted so far is done, and raises the first one's error. The trainer waits
before each checkpoint, so that a checkpoint never holds an iteration whose records are not on
disk, and before it returns.
"""

import threading
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any

# Writes that may be pending at once: each holds an iteration's arrays (the paths: tens of MB
# at 1024 searches), so a slow disk holds the loop back rather than filling the memory.
MAX_PENDING = 2


class BackgroundWriter:
    """Runs submitted writes one after another on a single thread (a context manager)."""

    def __init__(self, *, max_pending: int = MAX_PENDING):
        if max_pending < 1:
            raise ValueError(f"max_pending = {max_pending!r} is not allowed; allowed: an integer >= 1")
        self._max_pending = max_pending
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="imogic-jax-writer")
        self._pending: list[Future] = []
        self._failed = threading.Event()  # set by the thread: the writes queued after a failure are skipped

    def submit(self, write: Callable[..., Any], *args: Any) -> None:
        """Queues `write(*args)` after the writes submitted before it.

        Waits first for the oldest pending write when `max_pending` are queued; raises the error
        of a write that failed (the later ones then do not run).
        """
        self._collect(keep=self._max_pending - 1)
        self._pending.append(self._pool.submit(self._run, write, args))

    def _run(self, write: Callable[..., Any], args: tuple[Any, ...]) -> None:
        if self._failed.is_set():  # (an earlier write failed: this one would write out of order)
            return
        try:
            write(*args)
        except BaseException:
            self._failed.set()
            raise

    def wait(self) -> None:
        """Returns once every submitted write is done; raises the first failed write's error."""
        self._collect(keep=0)

    def _collect(self, keep: int) -> None:
        while len(self._pending) > keep:
            future = self._pending.pop(0)
            try:
                future.result()
            except BaseException:
                for later in self._pending:  # skipped by the thread; waited for, so none is left running
                    later.exception()
                self._pending.clear()
                self._failed.clear()
                raise

    def __enter__(self) -> "BackgroundWriter":
        return self

    def __exit__(self, exc_type, exc, traceback) -> None:
        try:
            if exc_type is None:
                self.wait()
            else:  # finish what was queued, but let the error in flight be the one raised
                for future in self._pending:
                    future.exception()
                self._pending.clear()
                self._failed.clear()
        finally:
            self._pool.shutdown(wait=True)

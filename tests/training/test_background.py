"""The background writer: writes run in submission order, and errors reach the trainer."""

import threading
import time

import pytest

from imogic_jax.training.background import BackgroundWriter


def test_writes_run_in_order_off_the_calling_thread_and_wait_returns_when_all_are_done():
    written, threads = [], set()

    def write(value):
        time.sleep(0.01 * (5 - value))  # the early ones are the slow ones
        written.append(value)
        threads.add(threading.get_ident())

    with BackgroundWriter(max_pending=5) as writer:
        for value in range(5):
            writer.submit(write, value)
        writer.wait()
        assert written == [0, 1, 2, 3, 4]
    assert threading.get_ident() not in threads and len(threads) == 1


def test_a_full_queue_makes_submit_wait_for_the_oldest_write():
    release, started = threading.Event(), []

    def blocked(value):
        started.append(value)
        release.wait(5)

    writer = BackgroundWriter(max_pending=1)
    writer.submit(blocked, 0)
    timer = threading.Timer(0.2, release.set)
    timer.start()
    tick = time.perf_counter()
    writer.submit(blocked, 1)  # returns only once write 0 is done
    assert time.perf_counter() - tick >= 0.15
    writer.wait()
    assert started == [0, 1]


def test_a_failed_write_is_raised_and_the_writes_queued_after_it_do_not_run():
    written = []

    def fail():
        time.sleep(0.05)
        raise OSError("disk full")

    writer = BackgroundWriter(max_pending=3)
    writer.submit(fail)
    writer.submit(written.append, 1)
    with pytest.raises(OSError, match="disk full"):
        writer.wait()
    assert written == []
    writer.wait()  # the failure was reported once; the writer is usable again
    writer.submit(written.append, 2)
    writer.wait()
    assert written == [2]


def test_leaving_on_an_error_keeps_that_error_and_finishes_the_queued_writes():
    written = []
    with pytest.raises(KeyError), BackgroundWriter() as writer:
        writer.submit(lambda: (time.sleep(0.05), written.append(1)))
        raise KeyError("the iteration's own error")
    assert written == [1]


def test_a_queue_of_no_writes_is_refused_naming_the_bound():
    with pytest.raises(ValueError, match="max_pending = 0"):
        BackgroundWriter(max_pending=0)

"""The local loop's writer thread (elsd_core.runs.pipeline._WriterThread)."""

import threading
import time

import pytest

from elsd_core.runs.pipeline import _WriterThread


def test_calls_run_in_order_on_one_other_thread():
    seen, names = [], set()
    queue = _WriterThread(pending=2)

    def call(i):
        time.sleep(0.001 * (i % 3))
        seen.append(i)
        names.add(threading.current_thread().name)

    for i in range(20):
        queue.submit(call, i)
    queue.close()
    assert seen == list(range(20))
    assert len(names) == 1 and threading.current_thread().name not in names


def test_an_error_is_raised_in_the_caller_and_later_calls_are_cancelled():
    seen = []
    gate = threading.Event()
    queue = _WriterThread(pending=3)

    def fail():
        gate.wait(5)
        raise OSError("disk full")

    queue.submit(fail)
    queue.submit(seen.append, 1)
    gate.set()
    with pytest.raises(OSError, match="disk full"):
        queue.submit(seen.append, 2)
        queue.submit(seen.append, 3)
        queue.close()
    queue.close(raise_errors=False)
    assert 3 not in seen


def test_close_finishes_what_was_queued():
    seen = []
    queue = _WriterThread(pending=4)
    for i in range(4):
        queue.submit(lambda i=i: (time.sleep(0.01), seen.append(i)))
    queue.close(raise_errors=False)
    assert seen == [0, 1, 2, 3]

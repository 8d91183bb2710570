"""core.workers: the switch interval of a render and chunks consumed in order."""
import sys
import threading
import time

import pytest

from core import workers


def test_switch_interval_is_lowered_inside_the_block_and_restored_after():
    old = sys.getswitchinterval()
    try:
        sys.setswitchinterval(0.004)
        with workers.switch_interval(0.001):
            assert sys.getswitchinterval() == pytest.approx(0.001)
            with workers.switch_interval(0.003):  # a smaller current value is kept
                assert sys.getswitchinterval() == pytest.approx(0.001)
        assert sys.getswitchinterval() == pytest.approx(0.004)
        with pytest.raises(RuntimeError), workers.switch_interval():
            assert sys.getswitchinterval() == pytest.approx(min(0.004, workers.SWITCH_INTERVAL))
            raise RuntimeError("restored on errors too")
        assert sys.getswitchinterval() == pytest.approx(0.004)
    finally:
        sys.setswitchinterval(old)


def test_results_come_in_job_order_with_a_job_queued_behind_each_running_one():
    running, most = [], [0]
    lock = threading.Lock()

    def job(i):
        with lock:
            running.append(i)
            most[0] = max(most[0], len(running))
        time.sleep(0.02 * (5 - i % 5))        # later jobs finish first
        with lock:
            running.remove(i)
        return i * i

    out = list(workers.in_order(((i, lambda i=i: job(i)) for i in range(10)), 2))
    assert out == [(i, i * i) for i in range(10)]
    assert most[0] == 2                       # two workers, never more at once


def test_stop_drops_the_queued_jobs_and_errors_reach_the_caller():
    started = []

    def job(i):
        started.append(i)
        time.sleep(0.05)
        return i

    seen = []
    stop = lambda: len(seen) >= 1             # noqa: E731
    for key, value in workers.in_order(((i, lambda i=i: job(i)) for i in range(20)), 2, stop):
        seen.append(key)
    assert seen[0] == 0 and len(seen) < 20 and seen == sorted(seen)
    assert len(started) <= 4                  # at most the running and queued ones when stopped

    def bad():
        raise ValueError("boom")

    with pytest.raises(ValueError, match="boom"):
        list(workers.in_order([(0, bad)], 2))

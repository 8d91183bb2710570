"""Chunks of a render traced on worker threads and consumed in order.

The renderers cut their work into chunks (radiance samples, covariance paths) whose results are
summed in chunk order on the calling thread, so an image never depends on the thread count or
on the scheduling. Workers hand the GIL to each other around every NumPy and embree call.
"""
from __future__ import annotations

import sys
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager

SWITCH_INTERVAL = 0.0002  # seconds: Python's thread switch interval while a render's workers run


@contextmanager
def switch_interval(seconds: float | None = None):
    """Run the block with Python's thread switch interval (``sys.setswitchinterval``) at most
    ``seconds`` (default SWITCH_INTERVAL), restored on exit. A worker coming back from a GIL-free
    NumPy or embree call waits for the other to drop the GIL, at worst a whole interval (5 ms by
    default): a shorter one bounds that wait. Process-wide while active: a larger current value
    is lowered, a smaller one kept."""
    old = sys.getswitchinterval()
    sys.setswitchinterval(min(old, SWITCH_INTERVAL if seconds is None else float(seconds)))
    try:
        yield
    finally:
        sys.setswitchinterval(old)


def in_order(jobs, workers: int, stop=None, name: str = "covblur"):
    """Run ``jobs`` (an iterable of (key, fn) with fn a callable of no arguments) on ``workers``
    threads and yield (key, fn()) in job order. One job is queued behind each running one, so a
    worker that finishes starts the next at once instead of waiting for the caller to consume
    the results before it. ``stop()`` is asked before each job is queued: once it returns True,
    no job is queued any more and those queued but not started are dropped (not yielded); the
    running ones are. Runs under ``switch_interval``."""
    workers = max(1, int(workers))
    it = iter(jobs)
    pending = deque()
    stopped = False
    with switch_interval(), ThreadPoolExecutor(workers, thread_name_prefix=name) as pool:
        while True:
            while not stopped and len(pending) < 2 * workers:
                if stop is not None and stop():
                    stopped = True
                    for _, queued in pending:
                        queued.cancel()
                    break
                job = next(it, None)
                if job is None:
                    break
                pending.append((job[0], pool.submit(job[1])))
            if not pending:
                return
            key, future = pending.popleft()
            if not future.cancelled():
                yield key, future.result()

import pathlib
import platform
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]

# In a fresh interpreter: free one mmapped 3 MiB block (glibc's thresholds: mmap 3 MiB, trim 6 MiB),
# optionally settle the thresholds, then allocate, touch and free ten 2 MiB arrays twice; the
# minor page faults of the second round are those of memory the heap gave back to the kernel.
PROBE = r"""
import resource, sys
import numpy as np
sys.path.insert(0, sys.argv[1])
from core import heap
np.ones(3 << 20, np.uint8)
if sys.argv[2] == "settle":
    heap.settle_thresholds()
def round_():
    arrays = [np.ones(2 << 20, np.uint8) for _ in range(10)]
    del arrays
round_()
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
round_()
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


# In a fresh interpreter, with the thresholds settled: allocate, touch and free ten 20 MiB arrays
# (200 MiB, beyond the settled trim threshold) twice, inside ``kept_freed`` or not (small pages: one
# fault a 4 KiB page); the faults of the second round, the resident memory then and after a free
# once the body has exited.
KEPT_PROBE = r"""
import contextlib, resource, sys
import numpy as np
sys.path.insert(0, sys.argv[1])
from core import heap
heap.settle_thresholds()
def round_():
    arrays = [np.ones(20 << 20, np.uint8) for _ in range(10)]
    del arrays
def rss():
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * resource.getpagesize()
with heap.small_pages(), heap.kept_freed() if sys.argv[2] == "kept" else contextlib.nullcontext():
    round_()
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    round_()
    faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before
    inside = rss()
np.ones(1 << 20, np.uint8)
print(faults, inside, rss())
"""


def _faults(mode):
    out = subprocess.run([sys.executable, "-c", PROBE, str(ROOT), mode], capture_output=True, text=True,
                         check=True)
    return int(out.stdout.split()[-1])


@pytest.mark.skipif(platform.system() != "Linux" or platform.libc_ver()[0] != "glibc",
                    reason="the thresholds are glibc's")
def test_settled_thresholds_keep_freed_temporaries_for_reuse():
    # without: the heap trims the 20 MiB it got back and faults ~5000 pages in again
    plain, settled = _faults("plain"), _faults("settle")
    assert plain > 2000
    assert settled < 0.05 * plain


@pytest.mark.skipif(platform.system() != "Linux", reason="transparent huge pages are Linux's")
def test_small_pages_disable_huge_pages_inside_and_restore_the_setting():
    from core import heap
    prctl = heap._prctl()
    state = lambda: prctl(heap._PR_GET_THP_DISABLE, 0, 0, 0, 0)  # noqa: E731
    assert state() == 0
    with heap.small_pages():
        assert state() == 1
        with heap.small_pages():     # nested: still disabled, and so after the inner one
            assert state() == 1
        assert state() == 1
    assert state() == 0
    prctl(heap._PR_SET_THP_DISABLE, 1, 0, 0, 0)    # a host that disabled them keeps them disabled
    try:
        with heap.small_pages():
            assert state() == 1
        assert state() == 1
    finally:
        prctl(heap._PR_SET_THP_DISABLE, 0, 0, 0, 0)
    with pytest.raises(RuntimeError):  # restored when the body raises
        with heap.small_pages():
            raise RuntimeError
    assert state() == 0


@pytest.mark.skipif(platform.system() != "Linux" or platform.libc_ver()[0] != "glibc",
                    reason="the thresholds are glibc's")
def test_kept_freed_reuses_a_renders_freed_memory_and_gives_it_back_after():
    def probe(mode):
        out = subprocess.run([sys.executable, "-c", KEPT_PROBE, str(ROOT), mode], capture_output=True,
                             text=True, check=True)
        return [int(v) for v in out.stdout.split()[-3:]]
    plain, _, _ = probe("plain")
    kept, inside, after = probe("kept")
    assert plain > 20000                   # the settled heap trims and faults ~50k pages in again
    assert kept < 0.02 * plain
    assert inside > 150 << 20              # kept during the body ...
    assert after < inside - (100 << 20)    # ... and given back at the next free after it


@pytest.mark.parametrize("system", ["win32", "darwin"])
def test_kept_freed_leaves_other_c_libraries_alone(monkeypatch, system):
    # the extension ships for Windows and macOS too: no glibc there, the body just runs
    from core import heap
    heap._glibc.cache_clear()
    monkeypatch.setattr(sys, "platform", system)
    try:
        assert heap._glibc() is None
        with heap.kept_freed():
            ran = True
        assert ran
    finally:
        heap._glibc.cache_clear()

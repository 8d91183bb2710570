"""The C heap's thresholds, raised once for a render's temporaries, freed memory kept during a
render, and small pages for its array stages.

glibc's malloc serves blocks above its mmap threshold (initially 128 KiB) by mmap, and gives
the free memory at the top of its heaps beyond a trim threshold back to the kernel. It raises
both only when an mmapped block is freed: the mmap threshold to that block's size (at most
32 MiB on 64-bit systems), the trim threshold to twice that (mallopt(3), "dynamic mmap
threshold"). A render allocates and frees NumPy temporaries of a few MiB chunk after chunk;
below those thresholds, each new one page-faults fresh pages from the kernel. Freeing one block
just under the maximum raises both thresholds at once, as any program that frees such a block
does: the process then keeps up to 64 MiB of freed memory for reuse. With other C libraries this
is one allocation and its free.

Measured (320x180 adaptive renders at 64 spp, the second render of a fresh process, 6 processes
each way): the reconstruction's minor faults 5-7 thousand -> under a thousand, its share of the
render 4.2-5.7% -> 3.6-4.7% on the snooker (helicopter 3.1-4.8% -> 3.4-4.6%, within the noise);
a whole render's faults (median) 32 -> 20 thousand and 16 -> 8 thousand.

``small_pages``: Linux backs large anonymous mappings with transparent huge pages (2 MiB), and
NumPy asks for them (madvise) on every array of 4 MiB or more; where the kernel then has to
compact memory to find a free huge page, the page fault stalls. The adaptive renderer's
covariance, density and reconstruction stages allocate hundreds of MiB of short-lived arrays at
640x360, and spent more kernel time than user time on them: helicopter at 640x360, 64 spp, one
render each way, twice: reconstruction 2.10 / 2.17 s wall (1.51 / 1.63 s of it in the kernel)
with huge pages, 1.12 / 1.23 s (0.23 / 0.21 s) with them disabled for the process (prctl
PR_SET_THP_DISABLE), the density stage 1.14 / 1.30 -> 0.43 / 0.53 s.

``kept_freed``: even with the thresholds raised, freed memory beyond the trim threshold (64 MiB)
at the top of the heap goes back to the kernel, and whole-image arrays of a large render (29.5
MiB a float64 channel at 2560x1440) are freed and allocated again stage after stage; on this
machine each page faulted back in cost 3-12 us of kernel time. For the duration of a render the
trim threshold is KEEP_BYTES (glibc: mallopt, with the mmap threshold pinned at its maximum,
which fixing either of them would otherwise reset), then restored to what the settled thresholds
give: 2560x1440, the image and passes after a cancel, 2.26 -> 1.26 s.
"""
from __future__ import annotations

import contextlib
import ctypes
import functools
import sys

import numpy as np

SETTLE_BYTES = 31 << 20   # just under glibc's DEFAULT_MMAP_THRESHOLD_MAX (32 MiB on 64-bit)


def settle_thresholds() -> None:
    """Allocate and free one SETTLE_BYTES block (its pages are never touched)."""
    np.empty(SETTLE_BYTES, np.uint8)


KEEP_BYTES = 1 << 30             # kept_freed: freed heap memory kept for reuse during a render
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3     # <malloc.h>
_MMAP_MAX = 32 << 20             # DEFAULT_MMAP_THRESHOLD_MAX on 64-bit: the settled mmap threshold
_TRIM_SETTLED = 2 * _MMAP_MAX    # the trim threshold glibc derives from it


@contextlib.contextmanager
def kept_freed():
    """Run the body (a render) with the thresholds settled and, with glibc, up to KEEP_BYTES of
    freed heap memory kept for reuse; afterwards the settled trim threshold is restored (the next
    free above it gives the memory back to the kernel)."""
    settle_thresholds()
    libc = _glibc()
    if libc is None or not (libc.mallopt(_M_MMAP_THRESHOLD, _MMAP_MAX) and
                            libc.mallopt(_M_TRIM_THRESHOLD, KEEP_BYTES)):
        yield
        return
    try:
        yield
    finally:      # (the next free above it gives the top of the heap back, as before the render)
        libc.mallopt(_M_TRIM_THRESHOLD, _TRIM_SETTLED)


@functools.cache
def _glibc():
    """The C library if it is glibc (its mallopt), else None (looked up once; Linux only, as
    ``_prctl``: elsewhere ctypes.CDLL(None) is not the C library, or raises)."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        lib = ctypes.CDLL(None)
        lib.mallopt.argtypes, lib.mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
        lib.gnu_get_libc_version           # (glibc's own symbol: musl has mallopt as a stub)
    except (OSError, AttributeError):
        return None
    return lib


_PR_SET_THP_DISABLE, _PR_GET_THP_DISABLE = 41, 42   # <linux/prctl.h>


@contextlib.contextmanager
def small_pages():
    """Run the body with transparent huge pages disabled for the process (Linux; elsewhere, or
    where prctl refuses, nothing changes), the previous setting restored afterwards."""
    prctl = _prctl()
    before = -1 if prctl is None else prctl(_PR_GET_THP_DISABLE, 0, 0, 0, 0)
    if before not in (0, 1) or prctl(_PR_SET_THP_DISABLE, 1, 0, 0, 0) != 0:
        yield
        return
    try:
        yield
    finally:
        prctl(_PR_SET_THP_DISABLE, before, 0, 0, 0)


@functools.cache
def _prctl():
    """libc's prctl on Linux, else None (looked up once)."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        fn = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None
    fn.restype = ctypes.c_int
    fn.argtypes = [ctypes.c_int] + [ctypes.c_ulong] * 4
    return fn

"""The C heap's thresholds, raised once for a render's temporaries.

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
"""
from __future__ import annotations

import numpy as np

SETTLE_BYTES = 31 << 20   # just under glibc's DEFAULT_MMAP_THRESHOLD_MAX (32 MiB on 64-bit)


def settle_thresholds() -> None:
    """Allocate and free one SETTLE_BYTES block (its pages are never touched)."""
    np.empty(SETTLE_BYTES, np.uint8)

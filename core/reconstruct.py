"""Image-space reconstruction of the adaptive renderer (paper sections 6.3-6.4).

Every pixel p has a 2D Gaussian filter with covariance F_p (pixels^2, image axes x right, y down).
Its footprint is the ellipse d^T F_p^-1 d <= FOOTPRINT_SIGMAS^2 around the pixel centre. The max
filter on determinants visits, for each integer offset d in a window, all pixels whose footprint
reaches that far (pixels sorted by footprint radius, so each offset touches only a prefix): a
Python loop over offsets, never over pixels or samples. The gather enumerates the integer offsets
inside every footprint ellipse at once, row by row (``_ellipse_rows``); its pixel pairs are
mutual, so it visits half the offsets and keeps each pair both ways (``_level0_pairs``; a pair
and its mirror share their guide differences, ``_mirrored_weights``). The pairs found are
summed with one bincount per column, or per run of a pixel's blocks by one reduceat
(``_pair_sums``), a chunk of pixels at a time, each filter image in parts that the workers
share (``_gather_levels``). The gather works on per-pixel sums only (a pixel's samples are
weighted at its centre; wide footprints gather blocks of pixels), so its cost does not grow with
the sample count.

``reconstruct`` is the renderer's image: the eq. 24 filter and narrower versions of it, each
pixel keeping the one of least estimated error (variance from the samples, squared bias from the
differences between adjacent widths) or, where a narrower one wins, a mix weighted by those
errors, the Albedo pass demodulated out of what is filtered, and
two cross-bilateral edge stops: the Normal pass (silhouettes, creases) and the log of a 3 x 3
low-pass of the demodulated radiance itself, with a tolerance widened by the low-pass's own noise
(shadow edges and highlights, which neither the covariance nor the passes see; equal-spp relMSE
ratio adaptive/uniform, 160x90, 32 spp, seeds 1-3: helicopter 0.669 -> 0.554, snooker
0.395 -> 0.367, defocus-and-motion test scene 0.587 -> 0.590). Measurements behind each step:
docs/math.md section 3.

Cost (fifth session; ``reconstruct`` alone on the captured inputs of 64-spp seed-1 renders,
interleaved with a copy of the previous module, best of 15-21 on the shared 2-core machine;
images within 8e-17 of their max): snooker 320x180 323 -> 243 ms CPU on one thread (-25%),
258 -> 206 ms wall on two workers (-20%); helicopter 320x180 298 -> 213 ms (-29%), 217 -> 193 ms
(-11%); 160x90 snooker 57 -> 51 ms (-10%), wall 66 -> 59 ms; helicopter 39 -> 33 ms, wall 43 ->
37 ms. Instructions per snooker reconstruct (callgrind) 2392 M -> 2068 M: most of the time saved
was the kernel's. Where it went: (1) the level-0 pairs found, weighted and summed LEVEL0_CHUNK
own pixels at a time, the block pairs BLOCK_CHUNK pixels at a time, into bincounts over the
chunk's span of targets: temporaries of a few hundred kB instead of tens of MB, which the C
allocator gave back to the kernel and page-faulted in again (18.5 k -> 12.6 k minor faults per
reconstruct; the old module with malloc's trim and mmap thresholds raised through the
environment: 318 -> 277 ms); (2) the hot gathers by np.take in its "clip" mode (``_at``):
fancy indexing was 27% of the instructions, and take without the raising bounds test is 2-3 x
faster per element and runs without the GIL; (3) each filter image in parts (setup, level-0
chunks, block levels, moments) queued on the workers instead of one task per level (snooker's
three were 76 / 65 / 48 ms: two threads finished at 113 ms instead of ~95), the parts' sums
added in a fixed order (bit-identical to one thread); (4) the interpolated pixels from
corner-major rows of sources and weights (4 row gathers instead of 8 bincounts; the same
sums); (5) smaller: level-0 candidates by repeating each row's values, inverse filters as
rows, clamp_filter skipping the finite mask of finite input, fewer passes in the level choice
and the box means, channel means by column sums (``_channel_mean``). In the renderer
(bench/bench_adaptive.py --scale 1.0 --spp 64 --paths 16 --ref-spp 4096 --repeat 2, noisy: the
before run was on a busier machine): reconstruction stage snooker 0.34 s (4.0% of 8.45 s) ->
0.23 s (4.1% of 5.66 s), helicopter 0.30 s (4.9%) -> 0.23 s (3.8%). Tried and dropped: chunks of
1024-4096 pixels (more Python per pair; at 2048 the two-worker wall +6 to +25%); the 9 columns
of a pair taken as one row-major gather (its strided multiplies: 1.5 x slower); take(out=) into
reused buffers (no gain); clamping the narrower filters and making the two level choices on the
workers too (160x90 wall +3 to +10%, 320x180 within noise); np.repeat replaced by a
cumulative-sum owner index (+3% instructions); np.add.at instead of bincount (3 x slower). Left:
the bincounts of the level-0 sums (~9% of the instructions, holding the GIL), the gathers
(~24%), the block pairs.
"""
from __future__ import annotations

import threading
from concurrent.futures import ThreadPoolExecutor, TimeoutError
from dataclasses import dataclass, field

import numpy as np

from .density import clamp_rows

MIN_FILTER_STD = 0.4      # px: the narrowest filter (about a box pixel filter's std of 0.29)
FOOTPRINT_SIGMAS = 2.0    # footprint ellipse and gather cut-off, in filter standard deviations
NARROW_SCALES = (0.55, 0.3)       # std ratios of the narrower levels of ``reconstruct``
BIAS_SMOOTH = 1           # px: half-width of the box averaging the squared-bias estimates
BIAS_SIGNIFICANCE = 2.0   # a squared-bias increment counts beyond this many of its noise std
BIAS_RELATIVE_EPS = 0.1  # bias increments averaged relative to (3 x 3 mean of the box level)^2 + this
LEVEL_WEIGHT_POWER = 1.25 # levels blend with weights (least error / own error)^this ...
LEVEL_WEIGHT_CUT = 0.05   # ... those under this left out
ALBEDO_FLOOR = 0.05       # demodulation: darker albedo (misses, black surfaces) counts as this
ALBEDO_NOISE_SHARE = 0.07  # share of the demodulated relative variance taken as the Albedo pass's
NORMAL_STD = 0.2          # edge-stopping: std of the Gaussian weight on the Normal pass difference
RADIANCE_GUIDE_STD = 0.07  # edge-stopping on the log of the 3 x 3 low-pass of what is filtered ...
RADIANCE_GUIDE_NOISE = 3.0  # ... widened by this many times the low-pass's relative variance
RADIANCE_GUIDE_EPS = 0.02   # ... log(value + this): dark pixels' relative noise stays bounded


def clamp_filter(cov: np.ndarray, window) -> np.ndarray:
    """Filter covariances (..., 2, 2) px^2 with eigenvalues clamped to [MIN_FILTER_STD^2, window^2]
    (``window``: a std cap in px, scalar (the filter_window setting) or per filter (...,));
    non-finite input -> the narrowest filter. Returns float64 (..., 2, 2)."""
    c = np.asarray(cov, np.float64)
    cap = np.broadcast_to(np.asarray(window, np.float64), c.shape[:-2]).ravel()
    a, b, d = _clamped_rows(_filter_rows(c), cap)
    return np.stack([a, b, b, d], -1).reshape(c.shape)


def _filter_rows(cov: np.ndarray) -> np.ndarray:
    """(3, P) float64: the rows (a, b, d) of filters [[a, b], [b, d]] (..., 2, 2) px^2 flattened
    to P, b the mean of the two off-diagonal entries: the form the gather and the max filter read
    (contiguous rows instead of strided entries)."""
    c = np.asarray(cov, np.float64).reshape(-1, 2, 2)
    return np.stack([c[:, 0, 0], 0.5 * (c[:, 0, 1] + c[:, 1, 0]), c[:, 1, 1]])


def _clamped_rows(f: np.ndarray, window) -> np.ndarray:
    """``clamp_filter`` of the filter rows ``f`` (3, P) (``window`` a scalar or (P,)), as rows."""
    if not np.isfinite(f).all():
        f = np.where(np.isfinite(f).all(axis=0), f, 0.0)
    hi = np.maximum(np.asarray(window, np.float64), MIN_FILTER_STD) ** 2
    return np.stack(clamp_rows(*f, MIN_FILTER_STD ** 2, hi))


def filter_params(cov: np.ndarray) -> np.ndarray:
    """(..., 3) float32: major std (px), minor std (px), angle of the major axis (rad, from +x
    towards +y = down, in (-pi/2, pi/2]; 0 for an isotropic filter) of filter covariances
    (..., 2, 2), in closed form (eigenvalues m +- sqrt(((a - d) / 2)^2 + b^2), m = (a + d) / 2;
    angle atan2(2 b, a - d) / 2): 1280x720, 0.34 s with np.linalg.eigh. SETUP_CHUNK filters at
    a time, into the float32 output (2560x1440: 0.64 -> 0.14 s, the kernel's page faults for
    whole-image temporaries most of it)."""
    c = np.asarray(cov, np.float64).reshape(-1, 2, 2)
    out = np.empty((c.shape[0], 3), np.float32)
    for s in range(0, c.shape[0], SETUP_CHUNK):
        a, b, d = _filter_rows(c[s:s + SETUP_CHUNK])
        m, r = 0.5 * (a + d), np.hypot(0.5 * (a - d), b)
        o = out[s:s + SETUP_CHUNK]
        o[:, 0] = np.sqrt(np.maximum(m + r, 0.0))
        o[:, 1] = np.sqrt(np.maximum(m - r, 0.0))
        o[:, 2] = 0.5 * np.arctan2(2.0 * b, a - d)
    return out.reshape(np.shape(cov)[:-2] + (3,))


def footprint_radius(cov: np.ndarray) -> np.ndarray:
    """(...,) px: radius of the circle enclosing each footprint ellipse of filters (..., 2, 2)."""
    return _radius(_filter_rows(cov)).reshape(np.shape(cov)[:-2])


def _radius(f: np.ndarray) -> np.ndarray:
    """(P,) px: ``footprint_radius`` of the filter rows f (3, P)."""
    a, b, d = f
    top = 0.5 * (a + d) + np.sqrt(0.25 * (a - d) ** 2 + b * b)    # larger eigenvalue, closed form
    return FOOTPRINT_SIGMAS * np.sqrt(np.maximum(top, 0.0))


def _inverse2(f: np.ndarray) -> np.ndarray:
    """Inverse of positive definite filters given as rows f (3, P) (``_filter_rows``), as rows
    (3, P) too."""
    a, b, d = f
    return np.stack([d, -b, a]) / (a * d - b * b)


def _disk_offsets(rmax: int):
    """Integer offsets (n, 2) int64 (dx, dy) with |d| <= rmax, sorted by norm (stable; (0, 0)
    first), and their norms (n,) float64."""
    r = np.arange(-rmax, rmax + 1)
    dx, dy = (a.ravel() for a in np.meshgrid(r, r))
    norm = np.hypot(dx, dy)
    keep = norm <= rmax + 1e-9
    by_norm = np.argsort(norm[keep], kind="stable")
    return np.stack([dx[keep][by_norm], dy[keep][by_norm]], -1), norm[keep][by_norm]


def max_filter(key: np.ndarray, cov: np.ndarray, cancel=None) -> np.ndarray:
    """Section 6.4's max filter. key: (H, W) float64 ordering of the pixels' covariances (the
    density their determinant gives in the active subspace); cov: (H, W, 2, 2) filters (px^2,
    already clamped). Returns (H*W,) int64: for each pixel p, the flat index of the pixel with the
    largest key among those the gather mixes into p (ties keep p): q inside p's footprint and p
    inside q's, pixel by pixel for footprints up to LEVEL0_RADIUS, over the blocks ``gather`` uses
    for wider ones. Restricting it to what the gather mixes keeps a sharp feature's frequencies
    from spreading over every wide filter around it (the paper's Fig. 20 caveat). ``cancel`` (() ->
    bool): asked between offsets; once True, Cancelled is raised."""
    h, w = key.shape
    k = np.where(np.isfinite(key), key, np.inf).ravel()
    f = _filter_rows(cov)
    radius = _radius(f)
    level = _levels(f)
    best = k.copy()
    src = np.arange(h * w)
    inv = _inverse2(f)
    stop = _Stop(cancel)
    _max_pixels(k, radius, inv, np.flatnonzero(level == 0), w, h, best, src, stop)
    for lv in range(1, int(level.max(initial=0)) + 1):
        p = np.flatnonzero(level == lv)
        if p.size:
            _max_blocks(k, radius, inv, p, 2 ** lv, w, h, best, src, stop)
    return src


def _max_pixels(k, radius, inv, p, w, h, best, src, stop):
    """Max filter for pixels ``p`` with footprints up to LEVEL0_RADIUS, pixel by pixel (see
    ``max_filter``): offsets d by norm (``_disk_offsets``' order: the first of equal keys wins),
    each visiting the pixels whose radius reaches |d|; the footprint tests run only for the pairs
    whose key beats p's best so far. The image is padded by the widest radius with keys of -inf,
    so a table lookup replaces bounds tests. ``stop``: a _Stop, checked at each offset."""
    rad = radius[p]
    by_radius = np.argsort(-rad, kind="stable")
    p = p[by_radius]
    neg = -rad[by_radius]
    rmax = int(np.ceil(-neg[0])) if neg.size else 0
    pw = w + 2 * rmax
    pad = lambda a, fill: np.pad(a.reshape(h, w), rmax, constant_values=fill).ravel()
    kpad, unpad = pad(k, -np.inf), pad(np.arange(w * h), -1)
    i0, i1, i2 = inv
    base = (p // w + rmax) * pw + p % w + rmax
    top = best[p]
    arg = p.copy()
    s2 = FOOTPRINT_SIGMAS ** 2
    offsets, norms = _disk_offsets(rmax)
    ks = np.searchsorted(neg, -norms, side="right")      # pixels with radius >= |d|
    for (dx, dy), kk in zip(offsets, ks):
        stop.check()
        if kk == 0:
            continue
        qp = base[:kk] + (dy * pw + dx)
        kq = kpad[qp]
        c = np.flatnonzero(kq > top[:kk])
        if c.size == 0:
            continue
        pc, q = p[c], unpad[qp[c]]
        quad_p = i0[pc] * (dx * dx) + i1[pc] * (2 * dx * dy) + i2[pc] * (dy * dy)
        quad_q = i0[q] * dx * dx + 2.0 * i1[q] * dx * dy + i2[q] * dy * dy
        keep = (quad_p <= s2) & (quad_q <= s2)
        c, q = c[keep], q[keep]
        top[c] = kq[c]
        arg[c] = q
    best[p] = top
    src[p] = arg


def _levels(f):
    """Pyramid level (P,) int of each footprint of the filter rows ``f`` (3, P): 0 (pixel by pixel)
    up to an effective radius of LEVEL0_RADIUS px, then blocks of 2^k. The effective radius is
    the geometric mean of the footprint's semi-axes (the short one counted at least 1 /
    BLOCK_ANISOTROPY of the long one), so an elongated footprint keeps blocks small enough to
    resolve its short axis: blocks sized by the long axis alone flattened a motion-blurred floor's
    vertical gradient (test scene equal-spp ratio 0.692 -> 0.592, snooker 0.444 -> 0.425,
    helicopter 0.663 -> 0.657; 1.5 x the block cost on snooker)."""
    return _level_of(_effective_radius(f))


def _level_of(r):
    """``_levels`` (P,) of the effective footprint radii r (P,) px."""
    return np.searchsorted(LEVEL0_RADIUS * 2.0 ** np.arange(63), r)   # level k: r in (R 2^(k-1), R 2^k]


def _effective_radius(f):
    """(P,) px: ``_levels``' effective footprint radius of the filter rows ``f`` (3, P)."""
    a, b, d = f
    mid, rad = 0.5 * (a + d), np.hypot(0.5 * (a - d), b)
    big, small = mid + rad, np.maximum(mid - rad, (mid + rad) / BLOCK_ANISOTROPY ** 2)
    return FOOTPRINT_SIGMAS * np.sqrt(np.sqrt(np.maximum(big, 0.0) * np.maximum(small, 0.0)))


def _blocks(radius, counts, b, w, h):
    """Block bookkeeping shared by the gather and the max filter at block size b: (block of each
    pixel (P,), block grid (bw, bh), member (P,) bool (footprint radius >= b), count-weighted
    member centre (cx, cy) (B,), reach (B,) narrowest member footprint radius)."""
    bw, bh = -(-w // b), -(-h // b)
    px_, py_ = np.arange(w * h) % w, np.arange(w * h) // w
    block_of_pixel = (py_ // b) * bw + px_ // b
    nb = bw * bh
    member = radius >= b  # narrower pixels stay out of the blocks (section 6.4)
    wc = counts * member
    bcount = np.bincount(block_of_pixel, wc, nb).astype(np.float64)
    cx = np.bincount(block_of_pixel, wc * (px_ + 0.5), nb) / np.maximum(bcount, 1e-300)
    cy = np.bincount(block_of_pixel, wc * (py_ + 0.5), nb) / np.maximum(bcount, 1e-300)
    reach = np.full(nb, np.inf)
    np.minimum.at(reach, block_of_pixel[member], radius[member])
    return block_of_pixel, (bw, bh), member, bcount, cx, cy, reach


def _block_pairs(p, b, w, bw, bh, cx, cy, bcount, reach, inv):
    """The blocks around pixels ``p`` (M,) whose (count-weighted) centre lies in p's footprint and
    whose narrowest member reaches p (the centre within its radius + b / sqrt(2)), all at once:
    (sel (T,) index into p, q (T,) block, quad (T,) d^T F_p^-1 d of the block centre). Candidates: per row of blocks
    (its centres' y band [b by + 0.5, b (by + 1) - 0.5], within its pixels' centres), the
    columns whose centres' x band meets p's footprint ellipse over that y band (its extreme x
    within the band: at the band's point nearest the ellipse's leftmost or rightmost point),
    widened by 1e-9 relative; the tests are those of ``_max_blocks``."""
    s2 = FOOTPRINT_SIGMAS ** 2
    ia, ib, ic = (_at(r, p) for r in inv)
    det = np.maximum(ia * ic - ib * ib, 1e-300)
    tol = 1.0 + 1e-9
    cpx, cpy = p % w + 0.5, p // w + 0.5
    ey = np.sqrt(s2 * ia / det) * tol
    # a block's centre lies within its pixels' centres: y in [b by + 0.5, b (by + 1) - 0.5]
    y0 = np.maximum(np.ceil((cpy - ey + 0.5) / b - 1.0), 0).astype(np.int64)
    y1 = np.minimum(np.floor((cpy + ey - 0.5) / b), bh - 1).astype(np.int64)
    row, by = _expand(y1 - y0 + 1, y0)
    er, cyr = _at(ey, row), _at(cpy, row)
    lo = np.maximum(by * b + 0.5 - cyr, -er)
    hi = np.minimum((by + 1) * b - 0.5 - cyr, er)
    ar, br, dr = _at(ia, row), _at(ib, row), _at(det, row)
    ystar = -2.0 * br / np.sqrt(_at(ic, row) * dr)             # y of the ellipse's rightmost point
    yr, yl = np.clip(ystar, lo, hi), np.clip(-ystar, lo, hi)
    xr = (-br * yr + np.sqrt(np.maximum(s2 * ar - yr * yr * dr, 0.0))) / ar
    xl = (-br * yl - np.sqrt(np.maximum(s2 * ar - yl * yl * dr, 0.0))) / ar
    pad = 1e-9 * (np.abs(xr) + np.abs(xl)) + 1e-9
    cxr = _at(cpx, row)
    x0 = np.maximum(np.ceil((cxr + xl - pad + 0.5) / b - 1.0), 0).astype(np.int64)
    x1 = np.minimum(np.floor((cxr + xr + pad - 0.5) / b), bw - 1).astype(np.int64)
    col, q = _expand(x1 - x0 + 1, by * bw + x0)
    row = _at(row, col)
    ex, ey_ = _at(cx, q) - _at(cpx, row), _at(cy, q) - _at(cpy, row)
    ib2 = 2.0 * ib
    quad = _at(ia, row) * ex * ex + _at(ib2, row) * ex * ey_ + _at(ic, row) * ey_ * ey_
    reach2 = np.where(bcount > 0, (reach + b / np.sqrt(2.0)) ** 2, -1.0)   # -1: empty, never kept
    keep = np.flatnonzero((quad <= s2) & (_at(reach2, q) >= ex * ex + ey_ * ey_))
    return _at(row, keep), _at(q, keep), _at(quad, keep)


def _max_blocks(k, radius, inv, p, b, w, h, best, src, stop):
    """Max filter for pixels ``p`` with wide footprints over b x b blocks (see ``max_filter``): of
    the blocks whose (member-weighted) centre lies in p's footprint and whose narrowest member
    reaches p (the centre within its radius + b / sqrt(2)), the largest block key, the lowest
    block index among equal keys, kept where it exceeds p's ``best``; src is that block's first
    pixel of largest key. An offset of (ox, oy) blocks puts a block's centre at least
    b (|o| - 1) + 1 px away per axis, so each offset visits only the pixels (sorted by radius)
    whose footprint reaches that far. The blocks are ranked by (key descending, index
    ascending), so the offsets may be visited in any order: nearest first, each testing the
    geometry only for the pixels whose block there outranks the best found so far (few, once the
    near blocks have been seen; 2 x faster than testing every pair). The block grid is padded
    by the offset span with blocks that outrank no one, so no bounds test is needed. ``stop``: a
    _Stop, checked at each offset."""
    block_of_pixel, (bw, bh), member, bcount, cx, cy, reach = _blocks(radius, np.ones(w * h), b, w, h)
    nb = bw * bh
    km = np.where(member, k, -np.inf)
    bkey = np.full(nb, -np.inf)
    np.maximum.at(bkey, block_of_pixel, km)
    top_px = np.flatnonzero(member & (km == bkey[block_of_pixel]))
    first = np.full(nb, w * h)                           # each member block's first pixel of its key
    np.minimum.at(first, block_of_pixel[top_px], top_px)
    by_rank = np.argsort(-bkey, kind="stable")          # blocks by key, lower index first among equals
    rank = np.empty(nb, np.int64)
    rank[by_rank] = np.arange(nb)
    rad = radius[p]
    by_radius = np.argsort(-rad, kind="stable")
    p = p[by_radius]
    neg = -rad[by_radius]
    own = np.searchsorted(-bkey[by_rank], -best[p], side="left")   # blocks outranking p: rank < own
    top = own.copy()
    span = int(np.ceil(rad.max(initial=0.0) / b)) + 1
    pw = bw + 2 * span
    pad = lambda a, fill: np.pad(a.reshape(bh, bw), span, constant_values=fill).ravel()
    prank = pad(rank, nb)                                # padding: outranks no one
    pcx, pcy = pad(cx, 0.0), pad(cy, 0.0)
    reach2 = pad(np.where(bcount > 0, (reach + b / np.sqrt(2.0)) ** 2, -1.0), -1.0)   # -1: empty, never kept
    base = ((p // w) // b + span) * pw + (p % w) // b + span
    cpx, cpy = p % w + 0.5, p // w + 0.5
    ia, ib, id_ = inv[0][p], 2.0 * inv[1][p], inv[2][p]
    s2 = FOOTPRINT_SIGMAS ** 2
    o = np.arange(-span, span + 1)
    oy_, ox_ = (a.ravel() for a in np.meshgrid(o, o, indexing="ij"))
    gap = lambda v: np.maximum(np.abs(v) - 1, 0) * b + (v != 0)
    near = np.hypot(gap(ox_), gap(oy_))
    ks = np.searchsorted(neg, -near, side="right")       # pixels with radius >= near
    for i in np.argsort(near, kind="stable"):
        stop.check()
        kk = int(ks[i])
        if kk == 0:
            continue
        q = base[:kk] + int(oy_[i] * pw + ox_[i])
        r = prank[q]
        c = np.flatnonzero(r < top[:kk])
        if c.size == 0:
            continue
        qc = q[c]
        ex, ey = pcx[qc] - cpx[c], pcy[qc] - cpy[c]
        quad = ia[c] * ex * ex + ib[c] * ex * ey + id_[c] * ey * ey
        keep = c[(quad <= s2) & (reach2[qc] >= ex * ex + ey * ey)]
        top[keep] = r[keep]
    won = np.flatnonzero(top < own)
    q = by_rank[top[won]]
    best[p[won]] = bkey[q]
    src[p[won]] = first[q]


def _stable_order(key: np.ndarray, n: int) -> np.ndarray:
    """The permutation of np.argsort(key, kind="stable") for integer keys (N,) in [0, n): numpy's
    radix sort on 16-bit digits (one pass below 2^16 keys, else low digit then high digit), about
    10 x faster than the comparison sort on shuffled int64 keys. Returns (N,) int64."""
    if n <= 1 << 16:
        return np.argsort(key.astype(np.uint16), kind="stable")
    low = np.argsort((key & 0xFFFF).astype(np.uint16), kind="stable")
    return low[np.argsort((key[low] >> 16).astype(np.uint16), kind="stable")]


@dataclass
class SampleGrid:
    """Radiance samples stored by image position (CSR by pixel). px: (N, 2) image coordinates
    (y down) and value: (N, C), float32 or float64 as given (float32 halves the memory of large
    renders; the gather computes in float64), in pixel order; start: (P + 1,) int64 row offsets
    into the pixel-sorted samples; width, height: image size. Built by ``from_samples`` from
    samples in any order, the grid sorts them only when px or value is first read: the gather
    needs per-pixel sums only, which ``bincount`` takes in any order (``from_moments``: those
    sums alone, no samples)."""

    _px: np.ndarray
    _value: np.ndarray
    start: np.ndarray
    width: int
    height: int
    _sums: np.ndarray | None = field(default=None, repr=False)
    _squares: np.ndarray | None = field(default=None, repr=False)
    _pixel: np.ndarray | None = field(default=None, repr=False)   # set while _px, _value are unsorted

    @classmethod
    def from_samples(cls, px: np.ndarray, value: np.ndarray, pixel: np.ndarray, width: int,
                     height: int) -> "SampleGrid":
        """The grid of samples (px (N,2), value (N,C), pixel (N,) flat y*W+x), sorted stably
        (samples of one pixel keep their order). Samples already in pixel order are kept as
        given, without a copy; others are ordered by ``_stable_order`` when px or value is read."""
        pixel = np.asarray(pixel)
        counts = np.bincount(pixel, minlength=width * height)
        start = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        px, value = np.asarray(px), np.asarray(value)
        unsorted = pixel if np.any(pixel[1:] < pixel[:-1]) else None
        return cls(px, value, start, int(width), int(height), _pixel=unsorted)

    @classmethod
    def from_moments(cls, counts: np.ndarray, sums: np.ndarray, square_sums: np.ndarray, width: int,
                     height: int) -> "SampleGrid":
        """A grid of per-pixel moments only, all the reconstruction reads: counts (P,) samples per
        pixel, sums and square_sums (P, C) of their values and squared values (what a renderer
        accumulates as it samples, so it need not keep the samples). Reading px or value raises."""
        counts = np.asarray(counts, np.int64).ravel()
        shape = (int(width) * int(height), np.shape(sums)[-1] if np.ndim(sums) == 2 else -1)
        if counts.shape != shape[:1] or np.shape(sums) != shape or np.shape(square_sums) != shape:
            raise ValueError(f"counts must be ({shape[0]},) and sums, square_sums ({shape[0]}, C), got "
                             f"{counts.shape}, {np.shape(sums)}, {np.shape(square_sums)}")
        start = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        return cls(None, None, start, int(width), int(height), _sums=np.asarray(sums, np.float64),
                   _squares=np.asarray(square_sums, np.float64))

    @property
    def px(self) -> np.ndarray:
        """(N, 2) sample image coordinates in pixel order."""
        self._sort()
        return self._px

    @property
    def value(self) -> np.ndarray:
        """(N, C) sample values in pixel order."""
        self._sort()
        return self._value

    def _sort(self):
        if self._px is None:
            raise ValueError("this SampleGrid holds per-pixel moments only (from_moments), no samples")
        if self._pixel is not None:
            order = _stable_order(self._pixel, self.start.size - 1)
            self._px, self._value, self._pixel = self._px[order], self._value[order], None

    @property
    def counts(self) -> np.ndarray:
        """(P,) samples per pixel."""
        return np.diff(self.start)

    def sums(self) -> np.ndarray:
        """(P, C) float64 per-pixel sums of the sample values (computed once, then cached)."""
        if self._sums is None:
            self._sums, self._squares = self._segment_sums()
        return self._sums

    def square_sums(self) -> np.ndarray:
        """(P, C) float64 per-pixel sums of the squared sample values (cached with ``sums``)."""
        self.sums()
        return self._squares

    def _segment_sums(self):
        n = self.counts
        x = np.asarray(self._value)
        out = np.zeros((n.size, x.shape[1]))
        sq = np.zeros((n.size, x.shape[1]))
        xt = x.T.astype(np.float64)          # channel rows, float64
        if self._pixel is not None:          # any order: bincount adds each pixel's samples in
            for c, row in enumerate(xt):     # their order, as the sorted reduceat would
                out[:, c] = np.bincount(self._pixel, row, n.size)
                sq[:, c] = np.bincount(self._pixel, row * row, n.size)
            return out, sq
        nz = np.flatnonzero(n > 0)           # consecutive non-empty rows of the CSR are contiguous
        if nz.size:
            out[nz] = np.add.reduceat(xt, self.start[nz], axis=1).T
            np.square(xt, out=xt)
            sq[nz] = np.add.reduceat(xt, self.start[nz], axis=1).T
        return out, sq

    def sample_variance(self, scale: np.ndarray | None = None) -> np.ndarray:
        """(P,) float64 unbiased per-sample variance of each pixel's values (divided by the
        per-pixel ``scale`` (P, C) if given), averaged over the channels; pixels with fewer than 2
        samples take the mean over their 3 x 3 neighbours that have 2 or more (0 if none)."""
        n = self.counts.astype(np.float64)
        var = np.maximum(self.square_sums() - np.square(self.sums()) / np.maximum(n, 1.0)[:, None], 0.0)
        if scale is not None:
            var = var / np.square(scale)
        var = _channel_mean(var) / np.maximum(n - 1.0, 1.0)
        ok = n >= 2
        if not ok.all():
            shape = (self.height, self.width)
            num = _box_mean(np.where(ok, var, 0.0).reshape(shape), 1, "constant").ravel()
            den = _box_mean(ok.astype(np.float64).reshape(shape), 1, "constant").ravel()
            var = np.where(ok, var, num / np.maximum(den, 1e-12))
        return var

    def rows(self, a: int, b: int) -> "SampleGrid":
        """The moments-only grid (``from_moments``) of image rows a .. b - 1."""
        c = slice(a * self.width, b * self.width)
        return SampleGrid.from_moments(self.counts[c], self.sums()[c], self.square_sums()[c], self.width, b - a)

    def box(self) -> np.ndarray:
        """(H, W, C) plain per-pixel means (zero where a pixel has no sample)."""
        n = np.maximum(self.counts, 1)[:, None]
        return (self.sums() / n).reshape(self.height, self.width, -1)


def gather(grid: SampleGrid, cov: np.ndarray) -> np.ndarray:
    """Gaussian gather (eq. 24 filters): pixel p = sum_s w_p(s) value_s / sum_s w_p(s), with
    w_p(s) = exp(-0.5 (x_s - c_p)^T F_p^-1 (x_s - c_p)), c_p the pixel centre, over the samples
    lying in p's footprint and coming from pixels whose own footprint reaches p (section 6.4).

    Approximations that bound the cost to about pixels x 50, whatever the sample count:
    - footprint radius <= LEVEL0_RADIUS px: every pixel's samples are weighted at the pixel's
      centre (its stratified samples stand for its box-filtered value; the filter becomes F_p
      convolved with the pixel box, and the narrowest filter is the box filter);
    - wider filters gather from 2^k x 2^k blocks (k chosen so the footprint spans at most
      LEVEL0_RADIUS blocks), each weighted at its samples' mean pixel centre; only pixels whose
      footprint radius is at least the block size join a block, and a block counts when its
      narrowest member's footprint reaches p (isotropic test); an image with under
      BLOCK_MIN_SHARE of such footprints gathers them pixel by pixel instead;
    - from block level SUBSAMPLE_LEVEL (1) on, only pixels with even x and y are gathered; the others
      interpolate those of their 2 x 2 cell's corners (``_interpolated``).
    cov: (H, W, 2, 2) clamped filters in px^2. Returns (H, W, C) float64; a pixel whose weights
    vanish falls back to its own samples' mean (zero if it has none)."""
    return gather_moments(grid, cov)[0]


def gather_moments(grid: SampleGrid, cov: np.ndarray, sample_var: np.ndarray | None = None):
    """``gather`` and the variance of its result: (mean (H, W, C) float64, variance (H, W)
    float64), the variance sum_q w_q^2 n_q v_q / (sum_q w_q n_q)^2 over the gathered pixels q
    (n_q samples of per-sample variance v_q = ``sample_var`` (P,), zero if None)."""
    counts = grid.counts
    vs = counts * (np.zeros(counts.size) if sample_var is None else np.asarray(sample_var, np.float64).ravel())
    data = np.concatenate([grid.sums(), counts[:, None].astype(np.float64)], axis=1)
    mean, var = _gather_levels(data, vs[:, None], grid.width, grid.height, [_filter_rows(cov)])[0]
    return mean.reshape(grid.height, grid.width, -1), var.reshape(grid.height, grid.width)


def _gather_levels(data, vs, w, h, filters, guide=None, workers: int = 1, fine_subsampled: int = 0,
                   stop=None, progress=None, blocks=None):
    """The gather of ``gather_moments`` for each filter image of ``filters`` (list of filter rows
    (3, P), ``_filter_rows``) on per-pixel columns ``data`` (P, K) (sums of K - 1 quantities over
    each pixel's samples, then the sample count) and variance sums ``vs`` (P, J) (n_q v_q of J
    quantities): a list of (means (P, K - 1), variances (P, J)); a pixel whose weights vanish
    keeps its own mean.
    ``guide`` (values g (P, G), inverse tolerances t: G entries, each a float or (P,)): every
    weight of a pair (p, q) is multiplied by exp(-sum_k t_pk (g_pk - g_qk)^2 / 2), g_q a block's
    count-weighted mean guide at the block levels (cross-bilateral). Each level is gathered in
    parts: its setup (``_level_setup``), its level-0 pairs by chunks of LEVEL0_CHUNK own pixels
    (``_level0_sums``), its block levels (``_block_sums``), then its moments from the parts'
    sums added in that order as they arrive (``_OrderedSums``), then its moments
    (``_level_moments``). ``workers`` > 1: the parts run on that many threads (the first two
    images' setups at once, each image's parts queued once its setup is done, then the setup two
    images on, then its moments, so a part waits only for what is already running; about 10 parts
    of similar cost instead of 3 levels of unequal cost; at most two setups ahead, each dropped
    once its moments are taken: 1280x720, traced peak 1.31 -> 0.82 GB with the buffers below, one
    setup ahead 0.75 GB but 6% slower at 640x360); the sums are added in the same order, so the
    results do not depend on the thread count. The first ``fine_subsampled`` filter images also
    subsample their level-0 footprints wider than SUBSAMPLE_RADIUS (``_subsampled``). ``stop``
    (a _Stop or None): its cancel is asked on the calling thread only, between parts and every
    CANCEL_POLL seconds while it waits; once True, Cancelled is raised at once (on one worker:
    after the running part), the parts not started are dropped and the running ones finish in
    the background. ``progress`` (fraction in [0, 1]), on the calling thread: after each filter
    image. ``blocks`` (one bool per filter image, or None: decided on this image): whether its
    wide footprints gather blocks (``_level_setup``)."""
    if guide is not None:                   # guide rows (G, P) from here on
        guide = (np.ascontiguousarray(np.asarray(guide[0], np.float64).T), guide[1])
    stop = stop if stop is not None else _Stop(None)
    pool = ThreadPoolExecutor(int(workers), thread_name_prefix="covblur-gather") if workers > 1 else None
    if pool is None:
        def submit(fn, *a):
            stop.check()
            return fn(*a)
        get = wait = (lambda x: x)
    else:
        submit = (lambda fn, *a: pool.submit(stop.guard, fn, *a))
        get, wait = (lambda x: x.result()), stop.wait   # (in the workers; on the calling thread)
    k, j = data.shape[1], vs.shape[1]

    blocks = [None] * len(filters) if blocks is None else blocks

    def setup(n):
        st = _level_setup(w, h, filters[n], guide, n < fine_subsampled, blocks[n])
        return st, _OrderedSums(data, vs, st.own)

    try:
        ahead = [submit(setup, n) for n in range(min(2, len(filters)))]
        cols = [data.T, vs.T] if guide is None else [data.T, vs.T, guide[0] * data[:, -1]]
        cols = np.concatenate(cols, 0)          # (K + J (+ G), P): what the blocks sum
        # each image's level-0 chunks and block levels, queued once its setup is done (the chunks
        # of all level-0 pixels: those that interpolate are not own, the last chunks may be empty)
        chunk = lambda st, a: _level0_sums(st, w, h, a, cols, k, j, guide)
        block = lambda st, kk: _block_sums(st, w, h, kk, cols, k, j, guide)

        def moments(parts, task):
            for t in parts:
                get(t)
            return _level_moments(data, vs, *get(task))
        done = []
        for n in range(len(filters)):
            task = ahead.pop(0)
            st, acc = wait(task)
            zero = int(np.count_nonzero(st.level == 0))
            jobs = [(chunk, a) for a in range(0, zero, LEVEL0_CHUNK)] + \
                   [(block, kk) for kk in range(1, int(st.level.max(initial=0)) + 1)]
            parts = [submit(lambda i, fn, x, st=st, acc=acc: acc.add(i, fn(st, x)), i, fn, x)
                     for i, (fn, x) in enumerate(jobs)]
            if n + 2 < len(filters):
                ahead.append(submit(setup, n + 2))
            done.append(submit(moments, parts, task))
            del st, acc, task, parts   # (the moments task holds the last references: dropped once run)
        out = []
        for n, d in enumerate(done):
            out.append(wait(d))
            if progress is not None:
                progress((n + 1) / len(done))
        return out
    finally:
        if pool is not None:
            stop.shutdown(pool)


class Cancelled(Exception):
    """A reconstruction stopped by its ``cancel`` callback."""


class _Stop:
    """A cancel callback ``cancel`` (() -> bool or None) asked on the calling thread (check,
    wait); the workers of the gather and of the level choice see only the flag it sets (seen,
    guard)."""

    def __init__(self, cancel):
        self.cancel = cancel
        self.stopped = threading.Event()

    def check(self) -> None:
        """Raise Cancelled once ``cancel()`` is True (or was)."""
        if not self.stopped.is_set() and self.cancel is not None and self.cancel():
            self.stopped.set()
        if self.stopped.is_set():
            raise Cancelled

    def wait(self, future):
        """``future.result()``, checking every CANCEL_POLL seconds until it is done."""
        while True:
            self.check()
            try:
                return future.result(timeout=CANCEL_POLL)
            except TimeoutError:
                pass

    def seen(self) -> None:
        """On a worker: raise Cancelled if the calling thread has seen a cancel."""
        if self.stopped.is_set():
            raise Cancelled

    def guard(self, fn, *args):
        """``fn(*args)`` on a worker, unless the reconstruction was cancelled (then Cancelled)."""
        self.seen()
        return fn(*args)

    def shutdown(self, pool) -> None:
        """Shut the workers' ``pool`` down: waiting for its tasks, or once cancelled dropping those
        not started and leaving the running ones (a part, a band) to finish on their own."""
        gone = self.stopped.is_set()
        pool.shutdown(wait=not gone, cancel_futures=gone)


CANCEL_POLL = 0.05  # s: how often a waiting calling thread asks its cancel callback


class _OrderedSums:
    """One filter image's gather sums: the own pixels' own samples with weight 1 (their
    neighbours are weighted at their centres), then each part's ``_pair_sums`` added in the
    parts' order as they arrive from the workers (kept until their turn), so that the sums do
    not depend on the scheduling and each part's memory is reused by the next. buf (P, K + J):
    the data columns (P, K) (the weights' sum last), then the variance sums (P, J)."""

    def __init__(self, data, vs, own):
        k = data.shape[1]
        self.buf = np.empty((data.shape[0], k + vs.shape[1]))
        ownf = own.astype(np.float64)[:, None]
        np.multiply(data, ownf, out=self.buf[:, :k])
        np.multiply(vs, ownf, out=self.buf[:, k:])
        self._k = k
        self._next = 0
        self._waiting = {}
        self._lock = threading.Lock()

    def add(self, index, sums):
        """Add part ``index``'s list of ``_pair_sums`` once parts 0 .. index - 1 are in."""
        with self._lock:
            self._waiting[index] = sums
            while self._next in self._waiting:
                for part in self._waiting.pop(self._next):
                    _add_sums(self.buf[:, :self._k], self.buf[:, self._k:], part)
                self._next += 1


@dataclass
class _LevelSetup:
    """What the parts of one filter image's gather share (``_level_setup``)."""
    inv: np.ndarray          # (3, P) inverse filter rows
    radius: np.ndarray       # (P,) footprint radii, px
    level: np.ndarray        # (P,) pyramid level
    own: np.ndarray          # (P,) bool: level 0 and gathered (the level-0 pairs' targets)
    mine: np.ndarray         # (M,) the own pixels
    dist: np.ndarray | None  # ``_distance_to`` the non-own pixels (None: all own)
    interp: tuple | None     # ``_interpolated`` of the subsampled pixels
    gathered: np.ndarray     # (P,) bool: not interpolated


def _level_setup(w, h, f, guide, fine: bool, blocks=None) -> _LevelSetup:
    """The ``_LevelSetup`` of the filter rows f (3, P) with the gather's ``guide`` (rows (G, P), t)
    or None: its pyramid levels (all 0 unless ``blocks``; None: if fewer than BLOCK_MIN_SHARE of
    the footprints are wide, cheaper pixel by pixel than in blocks), its ``_subsampled`` pixels
    (``fine``: the wide level-0 ones too) and their interpolation. The level-0 pixels that
    interpolate are not own: no pair targets them."""
    reach, inv, radius = _footprints(f)
    level = _level_of(reach)
    if not (_uses_blocks(np.count_nonzero(level), level.size) if blocks is None else blocks):
        level[:] = 0
    interp = _interpolated(_subsampled(reach, level, fine), w, h, guide)
    gathered = np.ones(level.size, bool) if interp is None else ~interp[0]
    own = (level == 0) & gathered
    mine = np.flatnonzero(own)
    dist = None if own.all() or mine.size == 0 else _distance_to(~own, w, h, int(np.ceil(radius[mine].max())))
    return _LevelSetup(inv, radius, level, own, mine, dist, interp, gathered)


def _uses_blocks(wide: int, pixels: int) -> bool:
    """Whether a filter image with ``wide`` of its ``pixels`` footprints at a block level gathers
    them over blocks (BLOCK_MIN_SHARE)."""
    return wide >= BLOCK_MIN_SHARE * pixels


def _footprints(f):
    """(``_effective_radius`` (P,), ``_inverse2`` (3, P), ``_radius`` (P,)) of the filter rows f
    (3, P), SETUP_CHUNK pixels at a time (the same numbers; temporaries of under 1 MB)."""
    reach, inv, radius = np.empty(f.shape[1]), np.empty(f.shape), np.empty(f.shape[1])
    for a in range(0, f.shape[1], SETUP_CHUNK):
        c = slice(a, a + SETUP_CHUNK)
        reach[c], inv[:, c], radius[c] = _effective_radius(f[:, c]), _inverse2(f[:, c]), _radius(f[:, c])
    return reach, inv, radius


def _subsampled(reach, level, fine: bool) -> np.ndarray:
    """(P,) bool: the pixels of effective footprint radii ``reach`` (P,) px (``_effective_radius``)
    at pyramid ``level`` (P,) gathered at even x and y only (``_interpolated``): the block levels
    from SUBSAMPLE_LEVEL on and, if ``fine``, the level-0 footprints wider than SUBSAMPLE_RADIUS."""
    blk = level >= SUBSAMPLE_LEVEL
    return blk | ((level == 0) & (reach > SUBSAMPLE_RADIUS)) if fine else blk


def _level0_sums(st: _LevelSetup, w, h, start, cols, k, j, guide):
    """The level-0 pairs of the own pixels st.mine[start:start + LEVEL0_CHUNK] and their weighted
    sums: [``_pair_sums``] (chunks: temporaries stay in the cache; snooker 320x180: -12% for
    ``reconstruct``, the same sums but for the order of additions)."""
    p, q, e, mirror = _level0_pairs(st.inv, st.radius, st.own, w, h, st.mine[start:start + LEVEL0_CHUNK], st.dist)
    return [_pair_sums(p, q, e, cols, k, j, None, None, _mirrored_weights(p, q, e, mirror, guide))] if p.size else []


def _level_moments(data, vs, st: _LevelSetup, sums: _OrderedSums):
    """One filter image's (means (P, K - 1), variances (P, J)) of ``_gather_levels`` from its
    setup ``st`` and its ``sums`` (every part added): a pixel whose weights vanish keeps its own
    mean, the interpolated pixels take their corners'. The means and variances are views of the
    sums' buffer, divided in place, and the interpolation runs INTERP_CHUNK pixels at a time:
    at 1280x720 whole-image temporaries, fresh pages from the kernel each time, were most of
    the reconstruction's time (docs/math.md, tenth session)."""
    counts = data[:, -1]
    k = data.shape[1] - 1
    buf = sums.buf
    vacc = buf[:, k + 1:]
    wsum = buf[:, k]                       # (read before the interpolation writes whole rows)
    ws = np.maximum(wsum, 1e-300)[:, None]
    buf[:, :k] /= ws
    vacc /= ws
    vacc /= ws
    weak = (wsum < 1e-12) & st.gathered    # the interpolated pixels are set below
    if np.any(weak):
        n = np.maximum(counts[weak], 1)[:, None]
        buf[weak, :k] = data[weak, :-1] / n
        vacc[weak] = vs[weak] / (n * n)
    if st.interp is not None:   # sources are gathered pixels, targets not: no overlap
        _, tgt, src, u = st.interp
        for a in range(0, tgt.size, INTERP_CHUNK):
            c = slice(a, a + INTERP_CHUNK)
            uc = u[:, c]
            x = np.take(buf, src[0, c], axis=0, mode="clip") * uc[0][:, None]
            for corner in range(1, 4):
                x += np.take(buf, src[corner, c], axis=0, mode="clip") * uc[corner][:, None]
            x /= np.maximum(uc[0] + uc[1] + uc[2] + uc[3], 1e-300)[:, None]
            buf[tgt[c]] = x
    return buf[:, :k], vacc


BLOCK_MIN_SHARE = 0.01  # the block levels serve only images with at least this share of wide footprints
SUBSAMPLE_LEVEL = 1     # pixels at block levels from this one on are gathered at even x and y only ...
SUBSAMPLE_RADIUS = 2.5  # px: ... and, in reconstruct's widest filters, the level-0 ones of effective
                        # footprint radius above this (captured helicopter / snooker inputs at
                        # 320x180, seeds 1-6: level-0 pairs -40%, reconstruct -9% / -13% and -2% / -10%
                        # on one / two workers; equal-spp ratio 0.2540 -> 0.2528, 0.1655 -> 0.1654;
                        # also in the narrow levels: 0.2524 / 0.1659, and a flat region next to an
                        # edge no longer kept the widest level alone)
INTERP_MIN = 0.5        # the block levels' odd pixels interpolate the even-even ones unless the guide
                        # leaves less than this of the weight (``_interpolated``)
INTERP_CHUNK = 8192     # _level_moments: interpolated pixels per step (temporaries of under 1 MB)
SETUP_CHUNK = 1 << 15   # _footprints, _interp_pairs: pixels per step (temporaries of under 1 MB)


def _interpolated(blk, w, h, guide):
    """Which of the pixels ``blk`` (P,) bool (wide filters: ``_subsampled``) take their level from
    the gathered pixels around them instead of a gather of their own: every pixel with even x and
    y is gathered; the others interpolate bilinearly the gathered ``blk`` pixels of their 2 x 2
    cell's corners, each weight times the guide's exp(-sum_k t_pk (g_pk - g_qk)^2 / 2)
    (``guide``: rows g (G, P) and t as in ``_gather_levels``, or None), unless less than
    INTERP_MIN of the weight is left (then gathered). Returns None (no such pixel) or (skip (P,)
    bool, the skipped pixels (T,) in order, their corners' sources (4, T) and weights (4, T) as
    ``_interp_pairs``)."""
    if not blk.any():
        return None
    tgt, src, u = _interp_pairs(blk, w, h, guide)
    if tgt.size == 0:
        return None
    ok = np.flatnonzero(u[0] + u[1] + u[2] + u[3] >= INTERP_MIN)
    skip = np.zeros(w * h, bool)
    skip[tgt[ok]] = True
    return skip, tgt[ok], src[:, ok], u[:, ok]


def _interp_pairs(blk, w, h, guide):
    """``_interpolated``'s bilinear weights before its INTERP_MIN test: (target (T,) the ``blk``
    pixels other than the even-even ones, in order; source (4, T), weight (4, T)): the corners
    (ax, ay) = (0, 0), (0, 1), (1, 0), (1, 1) of each target's 2 x 2 cell, a missing corner
    (outside the image, not a ``blk`` pixel, or of bilinear weight 0) with weight 0 and the
    target as its source, SETUP_CHUNK targets at a time (``_interp_corners``). Corner-major rows
    summed in order are the sums of a bincount over the corners' pairs, bit for bit."""
    anchor = np.zeros((h, w), bool)
    anchor[::2, ::2] = blk.reshape(h, w)[::2, ::2]
    anchor = anchor.ravel()
    p = np.flatnonzero(blk & ~anchor)
    src = np.repeat(p[None], 4, axis=0)
    uu = np.zeros((4, p.size))
    for a in range(0, p.size, SETUP_CHUNK):
        c = slice(a, a + SETUP_CHUNK)
        _interp_corners(p[c], anchor, w, h, guide, src[:, c], uu[:, c])
    return p, src, uu


def _interp_corners(p, anchor, w, h, guide, src, uu):
    """The corners' sources and weights of ``_interp_pairs``' targets ``p`` (T,) into ``src`` and
    ``uu`` (4, T) (the target and 0 already there for a missing corner); ``anchor`` (P,) bool:
    the even-even ``blk`` pixels."""
    px, py = p % w, p // w
    for corner, (ax, ay) in enumerate(((0, 0), (0, 1), (1, 0), (1, 1))):
        bx = np.where(px % 2 == 0, 1.0 - ax, 0.5)
        by = np.where(py % 2 == 0, 1.0 - ay, 0.5)
        qx, qy = px - px % 2 + 2 * ax, py - py % 2 + 2 * ay
        inside = (qx < w) & (qy < h) & (bx * by > 0)
        i = np.flatnonzero(inside)
        q = _at(qy, i) * w + _at(qx, i)
        ok = np.flatnonzero(_at(anchor, q))
        i, q = _at(i, ok), _at(q, ok)
        u = _at(bx, i) * _at(by, i)
        if guide is not None:
            g, t = guide
            e = np.zeros(i.size)
            pi = _at(p, i)
            for gc, tc in zip(g, t):
                d = _at(gc, pi) - _at(gc, q)
                e += (_at(tc, pi) if np.ndim(tc) else tc) * d * d
            u = u * np.exp(-0.5 * e)
        src[corner, i] = q
        uu[corner, i] = u


def _level0_pairs(inv, radius, own, w, h, mine=None, dist=None):
    """The level-0 pairs (p, q, d^T F_p^-1 d) (N,) of the gather: own[p] (P,) bool, q = p + d in
    the image, d != 0, q in p's footprint and p in q's (``inv`` (3, P) inverse filter rows,
    ``radius`` (P,) footprint radii). The test is symmetric (the quadratic forms of d and -d are
    the same numbers), so the own pixels visit only the offsets with dy > 0 or (dy = 0, dx > 0),
    each pair found giving (p, q) and, when q is own too, (q, p); the own pixels within their
    footprint radius of a pixel gathered over blocks (Chebyshev distance, ``_distance_to``) also
    visit the other half, for the pairs whose q is such a pixel. Candidates are the integer
    offsets inside each visited pixel's ellipse, row by row (``_ellipse_rows``), enumerated for
    all pixels at once. Also returns mirror = (n, r): pairs n .. n + R - 1 are the pairs r (R,)
    int64 reversed, (q[r], p[r]) (``_mirrored_weights``); the pairs 0 .. n - 1 come in
    non-decreasing p. ``mine``: the own pixels to search from (default all; the gather passes
    chunks), ``dist``: ``_distance_to`` the non-own pixels (computed if None)."""
    s2 = FOOTPRINT_SIGMAS ** 2
    mine = np.flatnonzero(own) if mine is None else mine
    if mine.size == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0), (0, np.zeros(0, np.int64))
    i0, i1, i2 = inv
    quad = lambda i, xx, xy, yy: _at(i0, i) * xx + _at(i1, i) * xy + _at(i2, i) * yy
    p, q, dx, dy = _row_offsets(mine, w, *_ellipse_rows(inv[:, mine], mine % w, mine // w, w, h, True))
    xx, xy, yy = dx * dx, 2.0 * dx * dy, dy * dy                   # exact
    quad_p, quad_q = quad(p, xx, xy, yy), quad(q, xx, xy, yy)     # of d and of -d
    ok = np.flatnonzero((quad_q <= s2) & (quad_p <= s2))           # p in q's footprint and q in p's
    p, q, quad_p, quad_q = (_at(a, ok) for a in (p, q, quad_p, quad_q))
    back = np.flatnonzero(_at(own, q))
    ps, qs, es = [p, _at(q, back)], [q, _at(p, back)], [quad_p, _at(quad_q, back)]
    mirror = (p.size, back)
    if not own.all():
        if dist is None:
            dist = _distance_to(~own, w, h, int(np.ceil(radius[np.flatnonzero(own)].max())))
        near = mine[_at(dist, mine) <= _at(radius, mine)]
        # the other half plane: the offsets -d of the half plane, image bounds mirrored
        p, q, dx, dy = _row_offsets(near, w, *_ellipse_rows(inv[:, near], w - 1 - near % w, h - 1 - near // w, w,
                                                           h, True), -1)
        ok = np.flatnonzero(~_at(own, q))
        p, q, dx, dy = (_at(a, ok) for a in (p, q, dx, dy))
        xx, xy, yy = dx * dx, 2.0 * dx * dy, dy * dy
        quad_p = quad(p, xx, xy, yy)
        ok = (quad_p <= s2) & (quad(q, xx, xy, yy) <= s2)
        ok = np.flatnonzero(ok)
        ps.append(_at(p, ok))
        qs.append(_at(q, ok))
        es.append(_at(quad_p, ok))
    return np.concatenate(ps), np.concatenate(qs), np.concatenate(es), mirror


def _mirrored_weights(p, q, e, mirror, guide):
    """``_pair_weights`` (N,) of ``_level0_pairs``' pairs with their ``mirror`` (n, r) and the
    gather's ``guide`` (rows (G, P), t) or None: a pair and its reverse have the same squared guide
    differences (g_p - g_q)^2 (the same numbers), gathered once for both."""
    if guide is None:
        return _pair_weights(p, q, e, None, None)
    n, r = mirror
    m = n + r.size
    x = e * -0.5
    gt, t = guide
    pf, qf, pb, po, qo = p[:n], q[:n], p[n:m], p[m:], q[m:]
    scale = lambda tp, i: _at(tp, i) * -0.5 if np.ndim(tp) else tp * -0.5
    for cols, tp in _guide_groups(t):
        d = _squared_differences(gt, gt, cols, pf, qf)
        db = _at(d, r)
        d *= scale(tp, pf)
        x[:n] += d
        db *= scale(tp, pb)
        x[n:m] += db
        if m < p.size:
            d = _squared_differences(gt, gt, cols, po, qo)
            d *= scale(tp, po)
            x[m:] += d
    return np.exp(x, out=x)


def _guide_groups(t):
    """The guide's columns grouped by tolerance: [(column indices, t_k)], runs of columns with the
    same scalar t_k together (the Normal pass's three), each per-pixel t_k (P,) alone."""
    groups = []
    for k, tk in enumerate(t):
        if groups and not np.ndim(tk) and not np.ndim(groups[-1][1]) and groups[-1][1] == tk:
            groups[-1][0].append(k)
        else:
            groups.append(([k], tk))
    return groups


def _squared_differences(gp, gq, cols, p, q):
    """sum over k in ``cols`` of (gp[k, p] - gq[k, q])^2 (N,), guide columns gp (G, P), gq (G, Q)."""
    out = None
    for k in cols:
        d = _at(gp[k], p)
        d -= _at(gq[k], q)
        d *= d
        if out is None:
            out = d
        else:
            out += d
    return out


def _at(a: np.ndarray, i: np.ndarray) -> np.ndarray:
    """a[i] of a 1D array for integer indices i known to lie in range: np.take in its "clip"
    mode, which skips the bounds test that raises (2-3 x faster than fancy indexing; the same
    values)."""
    return a.take(i, mode="clip")


def _distance_to(mask: np.ndarray, w: int, h: int, cap: int) -> np.ndarray:
    """(P,) int64 Chebyshev distance of every pixel to the nearest pixel of ``mask`` (P,) bool,
    cap + 1 beyond cap (growing the set by its 3 x 3 neighbours cap times)."""
    cur = mask.reshape(h, w).copy()
    dist = np.where(cur, 0, cap + 1)
    for k in range(1, cap + 1):
        if cur.all():
            break
        grow = cur.copy()
        grow[1:] |= cur[:-1]
        grow[:-1] |= cur[1:]
        row = grow.copy()
        grow[:, 1:] |= row[:, :-1]
        grow[:, :-1] |= row[:, 1:]
        dist[grow & ~cur] = k
        cur = grow
    return dist.ravel()


def _expand(n: np.ndarray, start: np.ndarray):
    """For counts n (M,) int and starts (M,) int: (owner (T,), value (T,)) int64, item i
    repeated max(n_i, 0) times with values start_i .. start_i + n_i - 1: the vectorised form of
    ``for i: for j in range(start_i, start_i + n_i)``."""
    n = np.maximum(n, 0)
    owner = np.repeat(np.arange(n.size), n)
    first = np.cumsum(n) - n
    return owner, np.arange(owner.size) + _at(start - first, owner)


def _ellipse_rows(inv, px, py, w, h, half):
    """The rows of integer offsets d = (dx, dy) inside the footprints d^T F^-1 d <=
    FOOTPRINT_SIGMAS^2 of M pixels (``inv`` (3, M) inverse rows, at (px, py) (M,) int), with
    p + d in the W x H image; ``half``: only dy > 0 or (dy = 0,
    dx > 0), else all (d = 0 included). Each row's dx interval is solved from the quadratic,
    widened by 1e-9 relative so that round-off never loses a boundary offset (callers test the
    quadratic form). Returns (pixel (R,) index into the M, dy (R,), x0 (R,), x1 (R,)) int64."""
    s2 = FOOTPRINT_SIGMAS ** 2
    a, b, c = inv
    det = np.maximum(a * c - b * b, 1e-300)
    tol = 1.0 + 1e-9
    ext = np.sqrt(s2 * a / det) * tol                              # y half-extent: 2 sqrt(F_yy)
    y1 = np.minimum(np.floor(ext), h - 1 - py).astype(np.int64)
    y0 = np.zeros_like(y1) if half else np.maximum(-np.floor(ext), -py).astype(np.int64)
    row, dy = _expand(y1 - y0 + 1, y0)
    ar, pxr = _at(a, row), _at(px, row)
    hw = np.sqrt(np.maximum(s2 * ar - dy * dy * _at(det, row), 0.0)) / ar * tol + 1e-9
    xc = -_at(b, row) * dy / ar
    x0 = np.maximum(np.ceil(xc - hw), -pxr)
    if half:
        x0 = np.where(dy == 0, np.maximum(x0, 1.0), x0)
    x1 = np.minimum(np.floor(xc + hw), w - 1 - pxr)
    return row, dy, x0.astype(np.int64), x1.astype(np.int64)


def _row_offsets(pix, w, row, dy, x0, x1, sign=1):
    """The offsets of ``_ellipse_rows``' rows of the pixels ``pix`` (M,) flat in a W-wide image:
    (pixel (T,), pixel + sign (dx + W dy) (T,) int64, dx (T,), dy (T,) float64), each row's
    values repeated (no gathers)."""
    n = np.maximum(x1 - x0 + 1, 0)
    first = np.cumsum(n) - n
    p = _at(pix, row)
    dx = np.arange(first[-1] + n[-1] if n.size else 0) + np.repeat(x0 - first, n)
    q = np.repeat(p + sign * w * dy, n) + sign * dx
    return np.repeat(p, n), q, dx.astype(np.float64), np.repeat(dy.astype(np.float64), n)


LEVEL0_RADIUS = 4.0   # px (blocks at coarser levels): widest footprint gathered pixel by pixel
BLOCK_ANISOTROPY = 4.0   # _levels: footprints more elongated than this count as this elongated


def _block_sums(st: _LevelSetup, w, h, kk, cols, k, j, guide=None):
    """The Gaussian-weighted sums of the b x b blocks of samples (b = 2^kk) in the footprints of
    the gathered pixels at pyramid level kk (see ``gather``), each block weighted at its member pixels' centres
    averaged by sample count (and by the guide, see ``_gather_levels``): [``_pair_sums``], by
    chunks of BLOCK_CHUNK pixels. cols (K + J (+ G), P): the columns of data (P, K) and vs
    (P, J) as there (then the guide values times the counts)."""
    p = np.flatnonzero((st.level == kk) & st.gathered)
    if p.size == 0:
        return []
    b = 2 ** kk
    block_of_pixel, (bw, bh), member, bcount, cx, cy, reach = _blocks(st.radius, cols[k - 1], b, w, h)
    nb = bw * bh
    idx = np.flatnonzero(member)            # the others would add zeros
    bop = _at(block_of_pixel, idx)
    sums = np.stack([np.bincount(bop, _at(col, idx), nb) for col in cols[:k + j]])
    bg = None
    if guide is not None:
        bg = np.stack([np.bincount(bop, _at(col, idx), nb) for col in cols[k + j:]]) / np.maximum(sums[k - 1], 1e-300)
    out = []
    for start in range(0, p.size, BLOCK_CHUNK):        # chunks: temporaries stay in the cache
        pc = p[start:start + BLOCK_CHUNK]
        sel, q, e = _block_pairs(pc, b, w, bw, bh, cx, cy, bcount, reach, st.inv)
        if sel.size:
            out.append(_pair_sums(_at(pc, sel), q, e, sums, k, j, guide, bg))
    return out


def _pair_sums(p, q, e, src, k, j, guide_p, guide_q, wq=None):
    """The sums acc[p] += w data[q], vacc[p] += w^2 vs[q] over pairs (p (N,), q (N,)) for
    ``_add_sums``: ``src`` (K + J (+ more), Q) the rows of the sources' data (``k`` rows) then
    variance sums (``j`` rows), w = exp(-e / 2) (times the
    guide weight exp(-sum_k t_pk (g_pk - h_qk)^2 / 2) for guide_p = (rows g (G, P), t as in
    ``_gather_levels``) and guide_q = rows h (G, Q)), or the given weights ``wq`` (N,). Pairs
    sorted by p in runs of REDUCE_RUN or more on average (the block levels') are summed per run
    by one np.add.reduceat over the gathered (K + J, N) columns: ("rows", targets (T,), sums
    (K + J, T)); others column by column, by gathers and bincounts over the targets' span:
    ("span", lo, [K + J sums (hi - lo,)])."""
    if wq is None:
        wq = _pair_weights(p, q, e, guide_p, guide_q)
    if p.size and not np.any(p[1:] < p[:-1]):
        starts = np.flatnonzero(np.r_[True, p[1:] != p[:-1]])
        if p.size >= REDUCE_RUN * starts.size:
            cols = np.take(src[:k + j], q, axis=1, mode="clip")
            cols[:k] *= wq
            cols[k:] *= wq * wq
            return "rows", _at(p, starts), np.add.reduceat(cols, starts, axis=1)
    lo, hi = (int(p.min()), int(p.max()) + 1) if p.size else (0, 0)
    t = p - lo
    sums = [np.bincount(t, wq * _at(src[i], q), hi - lo) for i in range(k)]
    ww = wq * wq
    return "span", lo, sums + [np.bincount(t, ww * _at(src[i], q), hi - lo) for i in range(k, k + j)]


def _add_sums(acc, vacc, sums):
    """Add ``_pair_sums``' ``sums`` to the accumulators acc (P, K), vacc (P, J)."""
    k = acc.shape[1]
    if sums[0] == "rows":
        _, tgt, x = sums
        acc[tgt] += x[:k].T
        vacc[tgt] += x[k:].T
        return
    _, lo, cols = sums
    if not cols or cols[0].size == 0:
        return
    hi = lo + cols[0].size
    for i, col in enumerate(cols):
        if i < k:
            acc[lo:hi, i] += col
        else:
            vacc[lo:hi, i - k] += col


LEVEL0_CHUNK = 8192   # _level0_sums: own pixels whose level-0 pairs are found and summed at once
BLOCK_CHUNK = 2048    # _block_sums: pixels whose block pairs are found and summed at once
REDUCE_RUN = 12   # _pair_sums: pairs per target pixel from which a sorted run is summed by reduceat


def _pair_weights(p, q, e, guide_p, guide_q):
    """The weights w (N,) of ``_pair_sums``' pairs."""
    x = e * -0.5
    if guide_p is not None:
        gp, t = guide_p
        gq = guide_q
        for cols, tp in _guide_groups(t):
            d = _squared_differences(gp, gq, cols, p, q)
            d *= _at(tp, p) * -0.5 if np.ndim(tp) else tp * -0.5
            x += d
    return np.exp(x, out=x)


def reconstruct(grid: SampleGrid, cov: np.ndarray, window=8.0,
                albedo: np.ndarray | None = None, normal: np.ndarray | None = None,
                albedo_var: np.ndarray | None = None, radiance_guide: bool = True,
                workers: int = 1, cancel=None, progress=None, first=None,
                albedo_first: np.ndarray | None = None) -> np.ndarray:
    """The adaptive renderer's image (H, W, C) float64 from its samples ``grid`` and filters ``cov``
    (H, W, 2, 2) px^2 (``window``: the filter_window std cap, px). The variances come from the
    samples (with ``albedo``, from the demodulated samples). ``workers``: threads the filter
    levels are gathered on (the image does not depend on it). ``cancel`` (() -> bool, asked on
    the calling thread): once True, Cancelled is raised (at once on two workers while the
    gathers run, otherwise after the running part or band of the level choice). ``progress``
    (fraction in [0, 1], on the calling thread): after each filter image's gather, up to
    GATHER_SHARE. Images of more than BAND_PIXELS pixels are reconstructed band by band of rows
    (``_banded``: the same numbers to round-off, in the memory of a band). ``first`` (counts (P,),
    sums (P, C)): each pixel's first stratified set of samples (a subset of ``grid``'s, the
    renderer's first round), which scales the (demodulated) variances of the levels (step 2) to
    the noise the samples measure (``stratified_noise``); None: the samples' variance / n.
    ``albedo_first`` (P, C): the Albedo pass's sums over that first set, which scales
    ``albedo_var`` likewise (``albedo_stratification``).

    1. Albedo demodulation (``albedo`` (H, W, C), the Albedo pass: each pixel's mean reflectance
       over its own samples): every sample is divided by its pixel's albedo m_p (floored at
       ALBEDO_FLOOR), the demodulated radiance E is reconstructed (steps 2-3), and so is the
       albedo itself (the same gathers on m_p n_p), each choosing its own level; the image is
       their product. A sharp texture edge then no longer lies in what is filtered for E, and
       the within-pixel texture variation, which m_p shares sample for sample, leaves E's noise;
       where the texture is blurred (defocus, motion) and the pass noisy, the albedo's own level
       choice filters it. That choice needs the albedo's per-sample variance within each pixel,
       ``albedo_var`` (H, W, C), scaled by ``albedo_stratification`` given ``first`` and
       ``albedo_first``; without it, it is taken as ALBEDO_NOISE_SHARE of the demodulated
       radiance's relative variance, times m_p^2 (too low where the albedo's variation
       dominates the samples' variance).
    2. Levels: gathers with ``cov`` and with NARROW_SCALES times as wide filters (std), each with
       the variance of its mean (``gather_moments``, from the pixels' sample variances; the widest
       one interpolates between even pixels from SUBSAMPLE_RADIUS on, as ``gather`` does at its
       block levels), and the pixels' own means (the box filter) as the narrowest level (its
       variance from ``_pooled``). With ``normal`` (H, W, 3), the Normal pass (mean shading
       normal of the pixel's samples, 0 for misses), every weight is also multiplied by
       exp(-|n_p - n_q|^2 / (2 NORMAL_STD^2)), a cross-bilateral edge stop at
       silhouettes and creases that the eq. 24 filter cannot see (blurred by defocus and motion
       as the radiance is, like the Albedo pass). With ``radiance_guide`` (default), the log of
       the 3 x 3 low-pass of the filtered values is a further guide (``_guides``): it stops the
       filter at shadow edges and highlights, within a tolerance that grows with the low-pass's
       own noise.
    3. Per pixel the level of least estimated squared error V_i + b_i^2. The squared bias
       grows level by level: b_i^2 = sum over k >= i of the increments (L_k - L_k+1)^2 less their
       expected noise e_k = V_k+1 - V_k, each averaged over a (2 BIAS_SMOOTH + 1)^2 box (bias is
       spatially coherent, the noise of one pixel's difference is not), less BIAS_SIGNIFICANCE
       times the std of that average without bias (sqrt(2) e_k / (2 BIAS_SMOOTH + 1), as for
       independent Gaussian differences) and floored at zero; the averages are taken relative
       to l^2 + BIAS_RELATIVE_EPS, l the 3 x 3 mean of the narrowest level, so that a bright
       neighbour's bias counts at its relative size for a dark pixel (helicopter 0.476 ->
       0.465, the other scenes unchanged to 0.0003); the narrowest level counts its
       variance only. Without the significance margin 6% of a flat region's pixels leave the
       wide level on noise alone (blotches). Adjacent levels differ by little noise, so the
       increments are estimated far better than a wide level's difference from the noisy
       narrowest one. Each level's estimated error is then averaged over the
       (2 LEVEL_ERROR_SMOOTH + 1)^2 box, relative to l^2 + BIAS_RELATIVE_EPS as the increments
       (equal-spp ratio with the reference pair, 320x180, 64 spp, seeds 1-3: helicopter 0.235 ->
       0.230, snooker 0.131 both; 160x90, 32 spp, seeds 1-6: 0.377 -> 0.370, 0.195 -> 0.196;
       the test scene 0.488 -> 0.477; in absolute terms the same on the sample scenes, but a
       dark pixel beside a bright biased one took its noisy box level; the variances alone
       averaged: helicopter 0.232). Where the widest level has the least estimated error it is
       kept alone; elsewhere the estimates are uncertain between neighbouring widths, and the levels are
       mixed with weights (min_j err_j / err_i)^LEVEL_WEIGHT_POWER, those under LEVEL_WEIGHT_CUT
       left out (equal-spp ratio, seeds 1-6: helicopter 0.484 -> 0.476, snooker 0.313 -> 0.308,
       test scene 0.527 -> 0.517; narrower levels at (0.6, 0.4) instead of (0.55, 0.3) then:
       0.459 / 0.306 / 0.516). See docs/math.md for the measurements behind each step."""
    parts = _banded(grid, cov, window, albedo, normal, albedo_var, radiance_guide, workers, cancel, progress, first,
                    albedo_first)
    return parts[0] * parts[1] if albedo is not None else parts[0]


def reconstruct_parts(grid: SampleGrid, cov: np.ndarray, window, albedo: np.ndarray,
                      normal: np.ndarray | None = None, albedo_var: np.ndarray | None = None,
                      radiance_guide: bool = True, workers: int = 1, cancel=None,
                      progress=None, first=None, albedo_first=None) -> tuple[np.ndarray, np.ndarray]:
    """The two factors of ``reconstruct``'s image with ``albedo`` (same arguments): the
    reconstructed demodulated radiance E and albedo A, each (H, W, C) float64, each from its own
    level choice; the image is E * A. (bench/bench_error_parts.py swaps either for an exact one
    to tell their errors apart.)"""
    E, A = _banded(grid, cov, window, albedo, normal, albedo_var, radiance_guide, workers, cancel, progress,
                   first, albedo_first)
    return E, A


def _banded(grid, cov, window, albedo, normal, albedo_var, radiance_guide, workers, cancel, progress,
            first, albedo_first) -> list:
    """``reconstruct``'s parts (``_image_parts``, same arguments) as [(H, W, C)] float64, band by
    band of rows when the image is larger than BAND_PIXELS (``_band_plan``): each band is
    reconstructed as an image of its own rows and halo rows on either side, which hold all that
    its pixels read (footprints, blocks, interpolation corners, guides and the level choice's
    boxes), with the whole image's choice of block levels, so that the bands' rows are the whole
    image's numbers but for the order of additions; the reconstruction's memory is then that of a
    band. A cancel is asked between bands too; progress runs over the bands."""
    w, h = grid.width, grid.height
    cov = np.asarray(cov).reshape(h, w, 2, 2)
    blocks, rows, halo = _band_plan(cov, window, w, h)
    stop = _Stop(cancel)
    if rows >= h:
        return _image_parts(grid, cov, window, albedo, normal, albedo_var, radiance_guide, workers, stop,
                            _share(progress), blocks, first, albedo_first)
    take = (lambda x, a, b: None if x is None else np.asarray(x).reshape(h, w, -1)[a:b])
    rows_of = (lambda x, a, b: None if x is None else tuple(np.asarray(y)[a * w:b * w] for y in x))
    n = -(-h // rows)
    out = None
    for i, y0 in enumerate(range(0, h, rows)):
        stop.check()
        y1 = min(h, y0 + rows)
        a, b = max(0, y0 - halo), min(h, y1 + halo)
        tick = None if progress is None else (lambda f, i=i: progress((i + GATHER_SHARE * f) / n))
        band = _image_parts(grid.rows(a, b), cov[a:b], window, take(albedo, a, b), take(normal, a, b),
                            take(albedo_var, a, b), radiance_guide, workers, stop, tick, blocks,
                            rows_of(first, a, b), take(albedo_first, a, b))
        if out is None:
            out = [np.empty((h, w, x.shape[-1])) for x in band]
        for o, x in zip(out, band):
            o[y0:y1] = x[y0 - a:y1 - a]
        del band
        if progress is not None:
            progress((i + 1) / n)
    return out


BAND_PIXELS = 1 << 20   # reconstruct: images of more pixels are reconstructed in bands of about this many


def _band_plan(cov, window, w, h):
    """(whether each of ``_inputs``' filter images of ``cov`` (H, W, 2, 2) gathers over blocks,
    as on the whole image (``_uses_blocks``), rows per band (>= h: one band), halo rows): bands
    of about BAND_PIXELS pixels, their first rows and the halo multiples of the largest block
    size in use (and of 2: the subsampled pixels' grid), so that each band's blocks and
    subsampled pixels are the whole image's; the halo is the widest footprint radius, plus the
    block size, plus 8 rows (interpolation corners, guides, the level choice's boxes).
    SETUP_CHUNK filters at a time. An image of one band: (None, h, 0), the image's own choice
    (the same; 10 ms of a 0.25 s reconstruction at 320x180 saved)."""
    if w * h <= BAND_PIXELS:
        return None, h, 0
    flat = cov.reshape(-1, 2, 2)
    wide = [0] * (1 + len(NARROW_SCALES))
    reach = 0.0
    for a in range(0, flat.shape[0], SETUP_CHUNK):
        for i, fs in enumerate(_level_filters(_filter_rows(flat[a:a + SETUP_CHUNK]), window)):
            wide[i] += int(np.count_nonzero(_level_of(_effective_radius(fs))))
            reach = max(reach, float(np.max(_radius(fs), initial=0.0)))   # (>= the effective radius)
    blocks = [_uses_blocks(k, flat.shape[0]) for k in wide]
    if not np.isfinite(reach):
        return blocks, h, 0
    step = max(2, 2 ** int(_level_of(np.array([reach]))[0])) if any(blocks) else 2
    up = (lambda x: -(-int(x) // step) * step)
    halo = up(np.ceil(reach) + step + 8)
    return blocks, up(max(BAND_PIXELS // w, 2 * halo)), halo


def _image_parts(grid, cov, window, albedo, normal, albedo_var, radiance_guide, workers, stop, progress,
                 blocks, first, albedo_first) -> list:
    """``reconstruct`` of one image (its steps) as a list of (H, W, C) float64: [image] without
    ``albedo``, [E, A] with it; ``stop`` a _Stop, ``progress`` the gathers' (or None), ``blocks``
    the filter images' block choice (``_gather_levels``)."""
    w, h, counts, n1, sums, filters, nguide = _inputs(grid, cov, window, normal)
    if albedo is None:
        var = grid.sample_variance()
        guide = _guides(nguide, sums, counts, counts * var, w, h, radiance_guide)
        if first is not None:            # (after the guide's tolerance)
            var = var * stratified_noise(counts, sums, first, var, None, w, h)
        levels = _gather_levels(np.concatenate([sums, n1], 1), (counts * var)[:, None], w, h, filters, guide,
                                workers, fine_subsampled=1, stop=stop, progress=progress, blocks=blocks)
        levels.append(_box_level(sums, counts, _pooled(var, counts, w, h)[:, None]))
        return [_least_error([a for a, _ in levels], [b[:, 0] for _, b in levels], w, h,
                             stop.check).reshape(h, w, -1)]
    npx = w * h
    m = np.maximum(np.asarray(albedo, np.float64).reshape(npx, -1), ALBEDO_FLOOR)
    if m.shape[1] != sums.shape[1]:
        raise ValueError(f"albedo has {m.shape[1]} channels, the samples {sums.shape[1]}")
    m = np.where(np.isfinite(m), m, 1.0)
    nc = m.shape[1]
    vd = grid.sample_variance(m)         # the gather sees only per-pixel sums: dividing them
    own = _channel_mean(sums / m / np.maximum(n1, 1.0))            # divides every sample
    if albedo_var is None:
        va = ALBEDO_NOISE_SHARE * _channel_mean(m * m) * vd / np.maximum(own * own, ALBEDO_FLOOR ** 2)
    else:
        va = np.mean(np.asarray(albedo_var, np.float64).reshape(npx, -1), axis=1)
        va = np.where(np.isfinite(va), np.maximum(va, 0.0), 0.0)
        if first is not None and albedo_first is not None:
            raw, af = (np.asarray(x, np.float64).reshape(npx, -1) for x in (albedo, albedo_first))
            raw, af = (np.where(np.isfinite(x), x, 0.0) for x in (raw, af))
            va = va * albedo_stratification(counts, raw * n1, (first[0], af), va, w, h)
    data = np.concatenate([sums / m, m * n1, n1], 1)
    guide = _guides(nguide, data[:, :nc], counts, counts * vd, w, h, radiance_guide)
    if first is not None:                # (after the guide's tolerance and the albedo's share)
        vd = vd * stratified_noise(counts, sums, first, vd, m, w, h)
    levels = _gather_levels(data, np.stack([counts * vd, counts * va], 1), w, h, filters, guide,
                            workers, fine_subsampled=1, stop=stop, progress=progress, blocks=blocks)
    pooled = np.stack([_pooled(vd, counts, w, h), _pooled(va, counts, w, h)], 1)
    levels.append(_box_level(data[:, :-1], counts, pooled))
    choices = [([a[:, cols] for a, _ in levels], [b[:, j] for _, b in levels], w, h)
               for j, cols in enumerate((slice(0, nc), slice(nc, None)))]
    if workers > 1:   # the two level choices at once (box means and ufuncs: helicopter 28 -> 18 ms)
        pool = ThreadPoolExecutor(2, thread_name_prefix="covblur-levels")
        try:
            E, A = [stop.wait(f) for f in [pool.submit(_least_error, *c, stop.seen) for c in choices]]
        finally:
            stop.shutdown(pool)
    else:
        E, A = (_least_error(*c, stop.check) for c in choices)
    return [E.reshape(h, w, -1), A.reshape(h, w, -1)]


def stratified_noise(counts, sums, first, var, scale, w, h, radius=None, unknown=1.0) -> np.ndarray:
    """(P,) factor in [0, 1] on the per-sample variances ``var`` (P,) (``SampleGrid.sample_variance``
    of the values divided by ``scale`` (P, C), or None) that gives the noise of the pixels' means
    as their samples measure it, from two independent stratified sets in each pixel: ``first`` =
    (counts (P,), sums (P, C)) of the first one (a subset of the ``counts``, ``sums`` (P, C)), the
    rest the second. var / n treats the samples as independent; a stratified mean is better (a
    pixel's smooth or edged integrand: n^-1.5 against n^-1), and the difference of the two sets'
    means measures how much: with n1 + n2 = n samples, (m1 - m2)^2 n1 n2 / n^2 estimates the
    mean's variance (exactly for either scaling as n^-1, within 4% for n^-1.5 at 38 + 26). The
    factor is the ratio of these estimates to var / n, each summed over the (2 ``radius`` + 1)^2
    box (default STRATIFIED_NOISE_RADIUS) of pixels with samples in both sets (``unknown`` where
    none), clipped to [0, 1]. ``reconstruct`` scales the variances of its gathers and box level by it, not
    those its edge-stopping tolerance and the Albedo pass's noise share are taken from (their
    constants were set on var / n). Equal-spp ratio against uniform (64 spp, 4096-spp references,
    seeds 1-3; 160x90: bench_quality.py's default, 32 spp, seeds 1-6), without -> with:
    snooker 320x180 0.1567 -> 0.1511, 640x360 (seeds 1-2) 0.1151 -> 0.1085, 160x90 0.229 -> 0.226;
    helicopter 0.2525 -> 0.2477, 0.1662 -> 0.1633, 0.412 -> 0.404; the defocus-and-motion test
    scene (48x32, 16 spp) 0.572 -> 0.573. All the variances scaled: 0.1477, 0.225, 0.2523, 0.426
    and 0.627 (the guide's tolerance tighter where the samples agree); radii 1 / 4 / 6 alike."""
    f_counts, f_sums = first
    n1 = np.asarray(f_counts, np.float64).ravel()
    n = np.asarray(counts, np.float64)
    n2 = n - n1
    both = (n1 >= 1) & (n2 >= 1)
    d = np.asarray(f_sums, np.float64) / np.maximum(n1, 1.0)[:, None] - \
        (sums - f_sums) / np.maximum(n2, 1.0)[:, None]
    if scale is not None:
        d /= scale
    two = np.where(both, _channel_mean(d * d) * n1 * n2 / np.maximum(n * n, 1.0), 0.0)
    iid = np.where(both, var / np.maximum(n, 1.0), 0.0)
    r = STRATIFIED_NOISE_RADIUS if radius is None else radius
    box = (lambda a: _box_mean(a.reshape(h, w), r, "constant").ravel())
    den = box(iid)                       # (0 where no pixel of the box has both sets)
    ratio = np.clip(box(two) / np.maximum(den, 1e-300), 0.0, 1.0)
    return np.where(den > 0, ratio, unknown)


STRATIFIED_NOISE_RADIUS = 2   # px: half-width of the box ``stratified_noise`` pools over


def albedo_stratification(counts, sums, first, var, w, h) -> np.ndarray:
    """(P,) factor on the Albedo pass's per-sample variances ``var`` (P,) for the albedo's level
    choice, from its ``sums`` (P, C) over all samples and ``first`` = (counts (P,), sums (P, C))
    over the first set: f = ``stratified_noise`` pooled over ALBEDO_NOISE_RADIUS, mapped to
    ALBEDO_STRATIFIED + (1 - ALBEDO_STRATIFIED) clip((f - ALBEDO_IID_FROM) / (1 - ALBEDO_IID_FROM),
    0, 1). Where the two sets disagree about as much as independent samples would (f near 1: an
    albedo varying below the strata, a fine noise texture), the whole per-sample variance; where
    they agree far better (edges, which stratified means resolve at n^-1.5), ALBEDO_STRATIFIED of
    it; so too where no pixel of the box has both sets (most pixels of a 64-spp render get no
    samples in the variance round: 63% on the helicopter). The measured f itself (pooled, median
    0.23 on the helicopter, 0.18 on the snooker, 0.62 on the test scene) lets the albedo's level
    choice filter the sample scenes' defocused checker walls wider than their blur, a bias its
    increments miss. Equal-spp ratios adaptive / uniform with the reference pair, helicopter /
    snooker at 320x180, 64 spp, seeds 1-3 (the test scene of bench_quality.py at 48x32, 16 spp,
    seeds 1-6): ALBEDO_NOISE_SHARE instead, 0.240 / 0.140 (0.551); the per-sample variance
    (captured inputs), 0.346 / 0.144; f, 0.264 / 0.133; 0.1 of it everywhere, 0.226 / 0.131
    (0.575; a fine noise texture keeps its noise: 0.49 of its box error against 0.03); this
    mapping, 0.235 / 0.131 (0.488), from 0.3 / 0.5 / 0.7: 0.237 / 0.232 / 0.229 on the
    helicopter (captured), 0.480 / 0.511 / - on the test scene (docs/math.md section 3,
    fourteenth session)."""
    f = stratified_noise(counts, sums, first, var, None, w, h, ALBEDO_NOISE_RADIUS, unknown=0.0)
    ramp = np.clip((f - ALBEDO_IID_FROM) / (1.0 - ALBEDO_IID_FROM), 0.0, 1.0)
    return ALBEDO_STRATIFIED + (1.0 - ALBEDO_STRATIFIED) * ramp


ALBEDO_NOISE_RADIUS = 4   # px: half-width of the box ``albedo_stratification`` pools over
ALBEDO_STRATIFIED = 0.1   # share of the albedo's per-sample variance / n taken as its mean's noise ...
ALBEDO_IID_FROM = 0.4     # ... rising to all of it as the two sets' factor goes from this to 1


def _share(progress):
    """``progress`` (fraction -> None) scaled to the gathers' share of a reconstruction, or None."""
    return None if progress is None else (lambda f: progress(GATHER_SHARE * f))


GATHER_SHARE = 0.9  # of reconstruct's progress: the gathers (the level choice after them: the rest)


def _inputs(grid, cov, window, normal):
    """What both reconstructions start from: (w, h, counts (P,), counts (P, 1) float64, the
    pixels' sums (P, C), the filters of the levels as rows (``NARROW_SCALES``), the Normal pass
    as a (P, 3) guide or None)."""
    w, h = grid.width, grid.height
    counts = grid.counts
    filters = _level_filters(_filter_rows(cov), window)
    nguide = None
    if normal is not None:
        nguide = np.asarray(normal, np.float64).reshape(w * h, -1)
        if nguide.shape[1] != 3:
            raise ValueError(f"normal must be (H, W, 3), got {np.shape(normal)}")
        nguide = np.where(np.isfinite(nguide), nguide, 0.0)
    return w, h, counts, counts[:, None].astype(np.float64), grid.sums(), filters, nguide


def _level_filters(f, window) -> list:
    """The filter images of ``reconstruct``'s gathered levels, as rows (3, P): the filter rows
    ``f`` and NARROW_SCALES times as wide (std), clamped (``window``)."""
    return [f] + [_clamped_rows(f * s ** 2, window) for s in NARROW_SCALES]


def _guides(normal, sums, counts, vsum, w, h, radiance=True):
    """The gather's edge-stopping guide (values (P, G), inverse tolerances) of
    ``reconstruct``: the Normal pass ``normal`` (P, 3) or None (tolerance NORMAL_STD), and the log
    of the 3 x 3 low-pass of what is filtered, from its per-pixel ``sums`` (P, C) (channel mean),
    ``counts`` (P,) and variance sums ``vsum`` (P,) (n_q v_q): g = log(l + RADIANCE_GUIDE_EPS),
    l = sum_q s_q / sum_q n_q over the 3 x 3 pixels, with tolerance^2 RADIANCE_GUIDE_STD^2 +
    RADIANCE_GUIDE_NOISE var(l) / (l + eps)^2, var(l) = sum_q n_q v_q / (sum_q n_q)^2, so that a
    difference within the low-pass's own noise does not stop the filter (``radiance`` False:
    the Normal pass only; None without either)."""
    if not radiance:
        return None if normal is None else (normal, [1.0 / NORMAL_STD ** 2] * 3)
    n = counts.astype(np.float64).reshape(h, w)
    k = 9.0                                     # _box_mean divides by the box's pixel count
    tot = _box_mean(n, 1, "constant") * k
    low = _box_mean(_channel_mean(sums).reshape(h, w), 1, "constant") * k / np.maximum(tot, 1e-12)
    var = _box_mean(np.asarray(vsum, np.float64).reshape(h, w), 1, "constant") * k / np.maximum(tot, 1e-12) ** 2
    low = np.where(np.isfinite(low), np.maximum(low, 0.0), 0.0).ravel()
    var = np.where(np.isfinite(var), np.maximum(var, 0.0), 0.0).ravel()   # box sums: round-off < 0
    g = np.log(low + RADIANCE_GUIDE_EPS)
    t = 1.0 / (RADIANCE_GUIDE_STD ** 2 + RADIANCE_GUIDE_NOISE * var / (low + RADIANCE_GUIDE_EPS) ** 2)
    if normal is None:
        return g[:, None], [t]
    values = np.empty((g.size, normal.shape[1] + 1), order="F")   # (the gather reads its rows)
    values[:, :-1], values[:, -1] = normal, g
    return values, [1.0 / NORMAL_STD ** 2] * 3 + [t]


def _pooled(var, counts, w, h):
    """max(v_p, mean of v over the 3 x 3 pixels with 2 or more samples) (P,): the box level's
    per-sample variance, so that a pixel whose few samples happen to agree (v_p ~ 0) does not
    look noiseless."""
    ok = counts >= 2
    shape = (h, w)
    num = _box_mean(np.where(ok, var, 0.0).reshape(shape), 1, "constant").ravel()
    den = _box_mean(ok.astype(np.float64).reshape(shape), 1, "constant").ravel()
    return np.maximum(var, num / np.maximum(den, 1e-12))


def _box_level(sums, counts, var):
    """The pixels' own means (P, K) and their variances (P, J) from sums (P, K), counts (P,) and
    per-sample variances var (P, J): the narrowest level of ``reconstruct``."""
    n = np.maximum(counts, 1).astype(np.float64)[:, None]
    return sums / n, var / n


def _least_error(L, V, w: int, h: int, checkpoint=None) -> np.ndarray:
    """The levels L (n + 1 arrays (P, C), widest first, views allowed) with variances V (n + 1
    arrays (P,)) combined per pixel by their estimated squared errors e_i (``reconstruct``, step
    3): the widest level alone where it has the least, else the mix weighted by
    (min e / e_i)^LEVEL_WEIGHT_POWER, weights under LEVEL_WEIGHT_CUT left out. Returns (P, C).
    Computed in bands of about LEVEL_BAND_PIXELS pixels with the rows around each that its box
    means read (the same numbers as on the whole image): whole-image temporaries were fresh
    pages from the kernel each time (docs/math.md, tenth session). ``checkpoint()`` (or None)
    before each band: a cancel's (``_Stop``), which raises Cancelled."""
    rows = max(1, LEVEL_BAND_PIXELS // max(w, 1))
    halo = 1 + BIAS_SMOOTH + LEVEL_ERROR_SMOOTH   # rows read around a band: the 3 x 3 low-pass of L[n],
    #                                               then the bias box, then the error box
    out = np.empty((h * w, L[0].shape[1]))
    for y0 in range(0, h, rows):
        if checkpoint is not None:
            checkpoint()
        y1 = min(h, y0 + rows)
        a, b = max(0, y0 - halo), min(h, y1 + halo)
        band = _least_error_rows([np.ascontiguousarray(x[a * w:b * w]) for x in L], [v[a * w:b * w] for v in V],
                                 w, b - a)
        out[y0 * w:y1 * w] = band[(y0 - a) * w:(y1 - a) * w]
    return out


LEVEL_BAND_PIXELS = 1 << 16   # _least_error: pixels per band
LEVEL_ERROR_SMOOTH = 1        # px: half-width of the box averaging each level's estimated error
VARIANCE_MAX = 1e300          # _least_error_rows: the variance of a level whose estimate is not finite


def _least_error_rows(L, V, w: int, h: int) -> np.ndarray:
    """``_least_error`` of an image of h rows (the box means padded by its edge rows). Non-finite
    variances count as VARIANCE_MAX (the error box would spread them to the neighbours)."""
    V = [np.fmin(v, VARIANCE_MAX) for v in V]
    n = len(L) - 1
    sd = np.sqrt(2.0) / (2 * BIAS_SMOOTH + 1)            # std of a box mean of noise^2 / noise
    lum = _box_mean(_channel_mean(L[n]).reshape(h, w), 1)     # local level of the narrowest level
    rel = 1.0 / (lum * lum + BIAS_RELATIVE_EPS)          # the box means in relative terms
    err = np.empty((n + 1, h * w))
    err[n] = V[n]
    bias2 = np.zeros((h, w))                             # level i: increments i .. n-1
    for i in range(n - 1, -1, -1):
        noise = np.maximum(V[i + 1] - V[i], 0.0).reshape(h, w)   # E (L_i - L_i+1)^2 without bias
        diff = L[i] - L[i + 1]
        inc = (np.einsum("...c,...c->...", diff, diff) / diff.shape[-1]).reshape(h, w) - noise
        inc = _box_mean(inc * rel, BIAS_SMOOTH) - BIAS_SIGNIFICANCE * sd * _box_mean(noise * rel, BIAS_SMOOTH)
        bias2 += np.maximum(inc, 0.0) / rel
        np.add(V[i], bias2.ravel(), out=err[i])
    np.maximum(err, 1e-300, out=err)
    for e in err:                                        # (in relative terms, as the bias)
        e[...] = (_box_mean((e.reshape(h, w) * rel), LEVEL_ERROR_SMOOTH) / rel).ravel()
    least = err.min(axis=0)
    ratio = least / err                                  # 1 for the least, (0, 1) for the others
    # x^1.25 as x x^(1/4) (within 2 ulp, 5 x faster than the power)
    wt = ratio * np.sqrt(np.sqrt(ratio)) if LEVEL_WEIGHT_POWER == 1.25 else ratio ** LEVEL_WEIGHT_POWER
    wt[wt < LEVEL_WEIGHT_CUT] = 0.0
    widest = (err[0] == least) | np.isnan(err[0])       # np.argmin(err, axis=0) == 0
    wt[1:, widest] = 0.0                                 # ties keep the widest
    mix = wt[0][:, None] * L[0]
    for i in range(1, n + 1):
        mix += wt[i][:, None] * L[i]
    return mix / wt.sum(axis=0)[:, None]


def _channel_mean(a: np.ndarray) -> np.ndarray:
    """np.mean(a, axis=-1) of (..., C) ``a``, bit for bit: for C < 8 numpy adds the channels in
    order, as here, column by column (6 x faster on (H, W, 3) than its reduction)."""
    c = a.shape[-1]
    if c >= 8 or c == 0:
        return np.mean(a, axis=-1)
    out = a[..., 0].copy() if c == 1 else a[..., 0] + a[..., 1]
    for i in range(2, c):
        out += a[..., i]
    out /= c
    return out


def _box_mean(a: np.ndarray, r: int, mode: str = "edge") -> np.ndarray:
    """Mean of (..., H, W) ``a`` over (2r + 1)^2 boxes of its last two axes, padded with np.pad
    ``mode`` ("edge": replicated, "constant": zeros); separable sums of shifted slices."""
    if r <= 0:
        return a
    k = 2 * r + 1
    h, w = a.shape[-2:]
    p = np.zeros(a.shape[:-2] + (h + 2 * r, w + 2 * r), a.dtype)   # np.pad's values, 10 x faster
    p[..., r:r + h, r:r + w] = a
    if mode == "edge":
        p[..., :r, r:r + w] = a[..., :1, :]
        p[..., r + h:, r:r + w] = a[..., -1:, :]
        p[..., :, :r] = p[..., :, r:r + 1]
        p[..., :, r + w:] = p[..., :, r + w - 1:r + w]
    elif mode != "constant":
        raise ValueError(f"mode must be 'edge' or 'constant', got {mode!r}")
    rows = p[..., 0:h, :] + p[..., 1:1 + h, :]
    for i in range(2, k):
        rows += p[..., i:i + h, :]
    out = rows[..., 0:w] + rows[..., 1:1 + w]
    for i in range(2, k):
        out += rows[..., i:i + w]
    out /= k * k
    return out

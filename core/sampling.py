"""Stratified camera samples over pixel x lens x shutter time, with a per-pixel sample count.

Each pixel with n samples gets a correlated multi-jittered pattern (Chiu, Shirley and Wang 1994;
Kensler 2013) over the pixel area and another over the lens square: an m x k grid of cells
(m * k = n, m the largest divisor of n not above sqrt(n)) with one sample per cell, whose
projections on each axis also fall one per 1/n stratum. Shutter time is Latin-hypercube
stratified in n strata and mapped through the shutter curve's inverse CDF. The three patterns
are paired by per-pixel pseudo-random permutations (Kensler's hashed permutation, no sorting).
Dimensions a scene does not integrate over are fixed at 0.5.

The shading dimensions are stratified per pixel the same way (as Cycles does for every dimension):
each light sample's point on the light (a multi-jittered 2D set over the pixel's n * k light
samples, k per camera sample) and light selection (Latin hypercube over the n * k), and the BSDF
sample's direction (2D multi-jittered over n) and lobe choice (Latin hypercube over n), each
paired with the other dimensions by its own per-pixel permutation.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Samples:
    """N camera samples. px (N, 2) float64 image coordinates (x right, y down, pixel (i, j)
    covers [i, i+1) x [j, j+1)); lens (N, 2) float64 in [0, 1)^2; time (N,) float64 shutter
    time in [0, 1] (curve applied); pixel (N,) int64 flat pixel index y * width + x.
    light (N, k, 3) float64 in [0, 1): per light sample, the point on the light (columns 0, 1)
    and the light selection (column 2); bsdf (N, 3) float64 in [0, 1): the BSDF direction
    (columns 0, 1) and lobe choice (column 2) (``uniform.trace``'s ``u_light``, ``u_bsdf``)."""

    px: np.ndarray
    lens: np.ndarray
    time: np.ndarray
    pixel: np.ndarray
    light: np.ndarray | None = None
    bsdf: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.pixel.shape[0])


def stratified_samples(counts, pixel_index, width: int, rng: np.random.Generator, dims=None,
                       curve=None, light_samples: int = 1, shading: bool = True) -> Samples:
    """``counts[i]`` stratified samples for each listed pixel ``pixel_index[i]`` (flat y*W+x).

    counts, pixel_index: (P,) ints (counts >= 0); dims: (5,) bool mask over (x, y, u, v, t)
    (``Scene.active_dims()``, default all active): inactive lens/time dims get 0.5 and inactive
    pixel dims the pixel centre. curve: (K,) shutter curve weights (``Scene.shutter_curve``) or
    None for a box shutter; light_samples: k >= 1 light samples per camera sample (the light
    dims are stratified over the pixel's n * k); shading False: no light and BSDF dims (None;
    for callers that draw their own). Samples are grouped by pixel in the order listed; the same
    generator state gives the same samples."""
    counts = np.asarray(counts, np.int64).reshape(-1)
    pixel_index = np.asarray(pixel_index, np.int64).reshape(-1)
    if counts.shape != pixel_index.shape:
        raise ValueError(f"counts {counts.shape} and pixel_index {pixel_index.shape} differ in shape")
    if counts.size and counts.min() < 0:
        raise ValueError("sample counts must be non-negative")
    if counts.size and counts.max() >= 2 ** 31:
        raise ValueError("at most 2^31 - 1 samples per pixel")
    dims = np.ones(5, bool) if dims is None else np.asarray(dims, bool)
    seeds = rng.integers(0, 2 ** 32, (counts.size, 3), dtype=np.uint32)  # per pixel
    if counts.size and counts.min() == counts.max():  # one count for every pixel: scalars
        n = np.uint32(counts[0])
        m = _grid_columns(counts[:1]).astype(np.uint32)[0]
        spread = _Spread(None, int(n))
        s = np.tile(np.arange(int(n), dtype=np.uint32), counts.size)  # sample index in its pixel
    else:
        spread = _Spread(counts, 0)
        start = np.cumsum(counts) - counts
        s = (np.arange(int(counts.sum()), dtype=np.int64) - spread(start)).astype(np.uint32)
        n = spread(counts.astype(np.uint32))     # samples in this sample's pixel
        m = spread(_grid_columns(counts).astype(np.uint32))
    n_total = s.size
    pixel = spread(pixel_index)

    px = np.full((n_total, 2), 0.5)
    if dims[0] or dims[1]:
        px = _masked(_multi_jitter(s, n, m, seeds[:, 0], rng, spread), dims[:2])
    px[:, 0] += spread(pixel_index % width)
    px[:, 1] += spread(pixel_index // width)

    lens = np.full((n_total, 2), 0.5)
    if dims[2] or dims[3]:
        s_lens = _permute(s, n, seeds[:, 1], spread)
        lens = _masked(_multi_jitter(s_lens, n, m, seeds[:, 1] * np.uint32(0x68E31DA4), rng, spread), dims[2:4])

    time = np.full(n_total, 0.5)
    if dims[4]:
        u = (_permute(s, n, seeds[:, 2], spread) + rng.random(n_total)) / np.maximum(n, 1)
        time = u if curve is None else shutter_time(u, curve)
    light = bsdf = None
    if shading:
        light, bsdf = _shading_dims(s, counts, n, m, max(1, int(light_samples)), rng, spread)
    return Samples(px=px, lens=lens, time=time, pixel=pixel, light=light, bsdf=bsdf)


def _shading_dims(s, counts, n, m, k, rng, spread):
    """Per-pixel stratified light (N, k, 3) and BSDF (N, 3) random numbers for samples ``s`` of
    ``n`` (grid columns ``m``) of the pixels with ``counts`` samples (``spread``: their _Spread);
    see the module docstring."""
    n_total = s.size
    seeds = rng.integers(0, 2 ** 32, (counts.size, 4), dtype=np.uint32)  # per pixel
    bsdf = np.empty((n_total, 3))
    _multi_jitter(_permute(s, n, seeds[:, 0], spread), n, m, seeds[:, 0] * np.uint32(0x2C1B3C6D), rng, spread,
                  out=bsdf)
    bsdf[:, 2] = _latin(_permute(s, n, seeds[:, 1], spread), n, rng)
    if k == 1:
        sk, nk, mk, spread_k = s, n, m, spread
    else:  # light sample j of camera sample s is sample j * n + s of the pixel's n * k
        sk = (s[:, None] + np.arange(k, dtype=np.uint32) * np.asarray(n, np.uint32)[..., None]).reshape(-1)
        nk = np.asarray(n, np.uint32) * np.uint32(k)
        if nk.ndim:
            nk = np.repeat(nk, k)
            spread_k = _Spread(counts * k, 0)
            mk = spread_k(_grid_columns(counts * k).astype(np.uint32))
        else:
            mk = _grid_columns(counts[:1] * k).astype(np.uint32)[0]
            spread_k = _Spread(None, int(nk))
    light = np.empty((n_total * k, 3))
    sd = seeds
    _multi_jitter(_permute(sk, nk, sd[:, 2], spread_k), nk, mk, sd[:, 2] * np.uint32(0x297A2D39), rng, spread_k,
                  out=light)
    light[:, 2] = _latin(_permute(sk, nk, sd[:, 3], spread_k), nk, rng)
    return light.reshape(n_total, k, 3), bsdf


def _latin(stratum, n, rng) -> np.ndarray:
    """(N,) in [0, 1): one jittered value in stratum ``stratum`` of ``n`` (uint32 arrays)."""
    return np.minimum((stratum + rng.random(stratum.size)) / np.maximum(n, 1), np.nextafter(1.0, 0.0))


def shutter_time(u, curve) -> np.ndarray:
    """Map uniform ``u`` (N,) in [0, 1] to shutter time (N,) in [0, 1] distributed as the
    piecewise-linear weight ``curve`` (K,) >= 0 sampled at K uniform points over [0, 1]
    (exact inverse CDF of that piecewise-linear density)."""
    u = np.clip(np.asarray(u, np.float64), 0.0, 1.0)
    w = np.asarray(curve, np.float64).reshape(-1)
    if w.size < 2 or not np.all(np.isfinite(w)) or w.min() < 0 or w.sum() <= 0:
        raise ValueError("shutter curve needs at least 2 finite non-negative weights with a positive sum")
    if w.min() == w.max():  # a box: the identity
        return u
    h = 1.0 / (w.size - 1)
    area = 0.5 * h * (w[:-1] + w[1:])
    cdf = np.concatenate([[0.0], np.cumsum(area)])
    a = u * cdf[-1]
    seg = np.clip(np.searchsorted(cdf[1:], a, side="right"), 0, w.size - 2)
    # a zero-area segment can only be picked at the very end (a == total): step back to the last
    # segment with area so the result lies where the density is positive
    last = np.flatnonzero(area > 0)[-1]
    seg = np.minimum(seg, last)
    r = np.clip(a - cdf[seg], 0.0, area[seg])
    w0, w1 = w[seg], w[seg + 1]
    # solve w0 x + (w1 - w0) x^2 / (2 h) = r for x in [0, h], in the cancellation-free form
    disc = np.sqrt(np.maximum(w0 * w0 + 2.0 * (w1 - w0) * r / h, 0.0))
    denom = w0 + disc
    x = np.divide(2.0 * r, denom, out=np.zeros_like(r), where=denom > 0)
    return np.clip((seg + np.clip(x / h, 0.0, 1.0)) * h, 0.0, 1.0)


def _masked(x, active) -> np.ndarray:
    """(N, 2) ``x`` with the inactive columns (``active`` (2,) bool) set to 0.5."""
    return x if active.all() else np.where(active, x, 0.5)


def _grid_columns(counts: np.ndarray) -> np.ndarray:
    """(P,) columns m of the multi-jitter grid: the largest divisor of n with m * m <= n."""
    m = np.ones_like(counts)
    top = int(np.sqrt(counts.max())) if counts.size else 0
    for d in range(2, top + 1):  # loop over candidate divisors, not over pixels
        m = np.where((counts % d == 0) & (d * d <= counts), d, m)
    return m


def _multi_jitter(s, n, m, seed, rng, spread, out=None) -> np.ndarray:
    """(N, 2) in [0, 1)^2 (columns 0, 1 of ``out`` (N, >= 2) if given, returned): sample ``s`` (uint32) of ``n`` in an m x k multi-jittered pattern
    (k = n / m), shuffled per pixel ``seed`` (P,) (``spread``: the pixels' _Spread to samples)
    as Kensler's correlated multi-jittered sampling (Pixar technical memo 13-01): one sample per
    grid cell and per 1/n stratum of each axis."""
    k = n // np.maximum(m, 1)
    if np.ndim(m) == 0 and m & (m - 1) == 0:  # one power-of-two column count: masks and shifts
        i, j = s & (m - 1), s >> np.uint32(int(m).bit_length() - 1)
    else:
        i, j = s % m, s // m
    sx = _permute(i, m, seed * np.uint32(0xA511E9B3), spread, np.float64)
    sy = _permute(j, k, seed * np.uint32(0x63D83595), spread, np.float64)
    r = rng.random((s.size, 2))
    out = np.empty((s.size, 2)) if out is None else out
    top = np.nextafter(1.0, 0.0)
    fk, fm = np.asarray(k, np.float64), np.asarray(m, np.float64)  # (integers: exact in float64)
    for c, (a, b, da, db) in enumerate(((i, sy, fk, fm), (j, sx, fm, fk))):  # (i + (sy + r) / k) / m, ...
        x = b  # (float64: the same sums as the mixed-type ones, without their slow casts)
        x += r[:, c]
        x /= da
        x += a.astype(np.float64)
        x /= db
        np.minimum(x, top, out=out[:, c])
    return out


class _Spread:
    """Per-pixel values (P,) to per-sample values (N,): ``counts[i]`` (P,) consecutive samples for
    pixel i, or with counts None ``n`` for each pixel (np.repeat: several times faster than a
    gather by a per-sample pixel index; for n copies of a small unsigned type filling 2, 4 or 8
    bytes, one multiply in the wide type whose bytes are the copies: another 7x faster)."""

    def __init__(self, counts, n):
        self.reps = n if counts is None else counts

    def __call__(self, a) -> np.ndarray:
        n = self.reps
        if isinstance(n, int) and a.dtype.kind == "u" and a.dtype.itemsize * n in (2, 4, 8):
            bits = 8 * a.dtype.itemsize
            wide = np.dtype(f"u{a.dtype.itemsize * n}")
            ones = wide.type(sum(1 << (bits * j) for j in range(n)))  # n copies side by side
            return (a.astype(wide) * ones).view(a.dtype)
        return np.repeat(a, n)


def _permute(i, length, p, spread=None, dtype=np.uint32) -> np.ndarray:
    """(N,) uint32 (or ``dtype``, e.g. float64: the same values): element ``i`` of a pseudo-random
    permutation of [0, length) chosen by ``p`` (all uint32 arrays; ``p`` per pixel (P,) and spread
    to the elements by ``spread`` if given), by Kensler's hash with cycle walking; no sorting."""
    i = np.asarray(i, np.uint32)
    length = np.asarray(length, np.uint32)  # (N,) or one length for every element
    p = np.asarray(p, np.uint32)
    if spread is not None and length.ndim:  # per-element lengths: per-element keys
        p, spread = spread(p), None
    w = np.maximum(length, 1) - np.uint32(1)
    for shift in (1, 2, 4, 8, 16):
        w = w | (w >> np.uint32(shift))
    # the hash's result below w depends only on the low bits of every intermediate value (products,
    # xors and right shifts of masked values), so it runs in the narrowest unsigned type holding w
    top = int(w.max()) if w.size else 0
    if length.ndim == 0 and top.bit_length() <= _TABLE_BITS:  # one short length: table lookups
        return _permute_table(i, length, p, spread, top.bit_length(), dtype)
    dt = np.uint8 if top < 1 << 8 else np.uint16 if top < 1 << 16 else np.uint32
    keys = _round_keys(p, dt)  # derived per pixel in the narrow type, then spread to the elements
    if spread is not None:
        keys = tuple(spread(k) for k in keys)
    wd = w.astype(dt)
    x = _permute_round(i.astype(dt), wd, keys)
    if length.ndim == 0 and int(length) == top + 1:  # a power of two: no cycle walking, shift by a mask
        x += keys[0]
        x &= wd
        return x.astype(dtype)
    rows = (lambda a, b: a) if length.ndim == 0 else (lambda a, b: a[b])
    bad = np.flatnonzero(x >= length)
    while bad.size:  # cycle walking: a few vectorised rounds on the few out-of-range values
        xb = _permute_round(x[bad], rows(wd, bad), tuple(k[bad] for k in keys))
        x[bad] = xb
        bad = bad[xb >= rows(length, bad)]
    ln = np.maximum(length, 1)
    x = x.astype(np.uint32)
    x += p % ln if spread is None else spread(p % ln)
    return np.where(x >= ln, x - ln, x).astype(dtype, copy=False)


_TABLE_BITS = 3  # lengths up to 2^3 permute by table lookup (tables of 2^(6 b - 1) entries)
_TABLES = {}  # bits -> (round table, power-of-two result table), built on first use


def _hash_tables(b: int):
    """Tables of ``_permute_round`` under the mask 2^b - 1 for every class of keys: the round's
    result below the mask depends only on the low b bits of ``i`` and of the five key words (the
    last one odd: b - 1 free bits), so entry (c << b) | i, c = ``_key_class``, holds it. Returns
    (round (2^(6b-1),) uint32, the power-of-two result (round + key 0) & mask (same shape) as
    uint32 and as float64)."""
    got = _TABLES.get(b)
    if got is None:
        mask = (1 << b) - 1
        c = np.arange(1 << (5 * b - 1), dtype=np.uint32)
        k4 = np.uint32(1) | ((c & np.uint32((1 << (b - 1)) - 1)) << np.uint32(1))  # (the odd word)
        rest = c >> np.uint32(b - 1)
        words = [(rest >> np.uint32(b * s)) & np.uint32(mask) for s in (3, 2, 1, 0)] + [k4]
        keys = tuple(np.repeat(k, 1 << b).astype(np.uint8) for k in words)
        i = np.tile(np.arange(1 << b, dtype=np.uint8), c.size)
        r = _permute_round(i, np.uint8(mask), keys).astype(np.uint32)
        final = (r + keys[0]) & np.uint32(mask)
        got = _TABLES[b] = (r, final, final.astype(np.float64))
    return got


def _key_class(p, b: int) -> np.ndarray:
    """(P,) uint32 table offset (c << b) of keys ``p`` (uint32) for ``_hash_tables(b)``: the low b
    bits of the key words of ``_round_keys`` (p, p >> 16, p >> 8, p >> 23, then bits 1.. of the odd
    1 | p >> 27) side by side."""
    u, mask = np.uint32, np.uint32((1 << b) - 1)
    c = p & mask
    for shift in (16, 8, 23):  # the other three words, in _hash_tables' order
        c <<= u(b)
        c |= (p >> u(shift)) & mask
    c <<= u(b - 1)
    c |= ((p >> u(27)) & mask) >> u(1)
    c <<= u(b)
    return c


def _permute_table(i, length, p, spread, b: int, dtype=np.uint32) -> np.ndarray:
    """``_permute`` for one ``length`` (scalar uint32) of at most 2^b, b <= _TABLE_BITS: the hash
    rounds as lookups in ``_hash_tables(b)`` (the same values, a few calls instead of dozens)."""
    if b == 0:  # length 1
        return np.zeros(i.shape, dtype)
    rounds, final, final_f = _hash_tables(b)
    base = _key_class(p, b)
    if 6 * b - 1 <= 16:  # offsets fit uint16: a cheaper spread
        base = base.astype(np.uint16)
    if spread is not None:
        base = spread(base)
    idx = i.astype(base.dtype)
    idx += base
    if int(length) == 1 << b:  # a power of two: no cycle walking
        return np.take(final_f if dtype == np.float64 else final, idx).astype(dtype, copy=False)
    x = np.take(rounds, idx)
    bad = np.flatnonzero(x >= length)
    while bad.size:  # cycle walking: a few vectorised rounds on the few out-of-range values
        xb = np.take(rounds, base[bad] + x[bad])
        x[bad] = xb
        bad = bad[xb >= length]
    ln = np.maximum(length, 1)
    x += p % ln if spread is None else spread(p % ln)
    return np.where(x >= ln, x - ln, x).astype(dtype, copy=False)


def _round_keys(p, dt):
    """The per-element words of ``_permute_round`` derived from ``p`` (uint32), in dtype ``dt``."""
    u = np.uint32
    return tuple(k.astype(dt) for k in (p, p >> u(16), p >> u(8), p >> u(23), u(1) | (p >> u(27))))


def _permute_round(i, w, keys):
    """One round of Kensler's permutation hash of ``i`` under mask ``w`` and ``_round_keys``,
    in place on ``i``'s dtype (arithmetic modulo its width, exact below the mask)."""
    u = i.dtype.type
    p, p16, p8, p23, p27 = keys
    t = np.empty_like(i)

    def mix(k):  # i ^= (i & w) >> k
        np.bitwise_and(i, w, out=t)
        np.right_shift(t, u(k), out=t)
        np.bitwise_xor(i, t, out=i)

    top = np.iinfo(u).max  # (once: np.iinfo is a Python-level constructor)

    def mul(c):
        np.multiply(i, u(c & top), out=i)

    i = np.bitwise_xor(i, p)
    mul(0xE170893D)
    i ^= p16
    mix(4)
    i ^= p8
    mul(0x0929EB3F)
    i ^= p23
    mix(1)
    i *= p27
    mul(0x6935FA69)
    mix(11)
    mul(0x74DCB303)
    mix(2)
    mul(0x9E501CC3)
    mix(2)
    mul(0xC860A3DF)
    i &= w
    np.right_shift(i, u(5), out=t)
    i ^= t
    return i

"""Stratified camera samples over pixel x lens x shutter time, with a per-pixel sample count.

Each pixel with n samples gets a correlated multi-jittered pattern (Chiu, Shirley and Wang 1994;
Kensler 2013) over the pixel area and another over the lens square: an m x k grid of cells
(``grid_shape``: m * k = n, m the largest divisor of n not above sqrt(n); for a prime n >= 11,
whose divisor grid is a 1 x n strip, a squarer grid of m k > n cells of which the n samples take
n, chosen at random per pixel so that every cell is as likely to be left empty) with at most one
sample per cell, whose projections on each axis also fall at most one per 1/(m k) stratum.
Shutter time is Latin-hypercube stratified in n strata and mapped through the shutter curve's
inverse CDF. The three patterns are paired by per-pixel pseudo-random permutations (Kensler's
hashed permutation, no sorting). Dimensions a scene does not integrate over are fixed at 0.5.

The shading dimensions are stratified per pixel the same way (as Cycles does for every dimension):
each light sample's point on the light (a multi-jittered 2D set over the pixel's n * k light
samples, k per camera sample) and light selection (Latin hypercube over the n * k), and the BSDF
sample's direction (2D multi-jittered over n) and lobe choice (Latin hypercube over n), each
paired with the other dimensions by its own per-pixel permutation.
"""
from __future__ import annotations

import math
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
    generator state gives the same samples. One count for every pixel (up to EQUAL_PATH_MAX or a
    power of two) and other counts take two paths (the same patterns and permutations, drawn in a
    different order): each pixel's samples depend on the whole call, not only on its own count."""
    counts = np.asarray(counts, np.int64).reshape(-1)
    pixel_index = np.asarray(pixel_index, np.int64).reshape(-1)
    if counts.shape != pixel_index.shape:
        raise ValueError(f"counts {counts.shape} and pixel_index {pixel_index.shape} differ in shape")
    if counts.size and counts.min() < 0:
        raise ValueError("sample counts must be non-negative")
    if counts.size and counts.max() >= 2 ** 31:
        raise ValueError("at most 2^31 - 1 samples per pixel")
    dims = np.ones(5, bool) if dims is None else np.asarray(dims, bool)
    k = max(1, int(light_samples))
    n = int(counts[0]) if counts.size and counts.min() == counts.max() else 0
    if n and (n <= EQUAL_PATH_MAX or n & (n - 1) == 0):
        return _equal_samples(counts, pixel_index, width, rng, dims, curve, k, shading)
    return _mixed_samples(counts, pixel_index, width, rng, dims, curve, k, shading)


EQUAL_PATH_MAX = 4  # one count n for every pixel takes _equal_samples up to this or at a power of two;
#                     other counts the batched permutations of _mixed_samples (the same construction,
#                     other random streams), whose cycle walking is joint for the whole call where
#                     _equal_samples' walks each permutation in its own loop of small NumPy calls.
#                     One thread, 65536-sample chunks, ns a sample equal / mixed: 68 spp 296 / 236,
#                     96 274 / 163, 100 302 / 148, 200 328 / 140, 9 345 / 189, 48 257 / 128; powers of
#                     two 64 131 / 105, 128 159 / 132 (kept: the covariance pass's 16 paths and
#                     uniform renders at powers of two keep their samples), 2 186 / 860


def _equal_samples(counts, pixel_index, width, rng, dims, curve, k, shading) -> Samples:
    """``stratified_samples`` for one count n for every pixel (at most EQUAL_PATH_MAX or a power of
    two: a full grid of n cells): scalar lengths and masks (table
    lookups for short permutations, masks for power-of-two ones, the ``_Spread`` multiply), the
    permutations of the sample indices built per pixel (``_permute_tiled``), the (N, 2) and
    (N, 3) outputs stored column by column (``geometry.rows_like``'s layout: contiguous columns)."""
    seeds = rng.integers(0, 2 ** 32, (counts.size, 3), dtype=np.uint32)  # per pixel
    n = np.uint32(counts[0])
    m = np.uint32(grid_shape(counts[:1])[0][0])   # (a full m x n / m grid at these counts)
    spread = _Spread(int(n))
    s = np.arange(int(n), dtype=np.uint32)  # sample index in its pixel, the same for every pixel
    n_total = s.size * counts.size
    pixel = spread(pixel_index)

    px = np.empty((n_total, 2), order="F")
    if dims[0] or dims[1]:
        _multi_jitter(s, n, m, seeds[:, 0], rng, spread, out=px, tiled=True)
        px[:, ~dims[:2]] = 0.5
    else:
        px[...] = 0.5
    for c, offset in enumerate((pixel_index % width, pixel_index // width)):  # (contiguous columns: views)
        col = px[:, c].reshape(counts.size, s.size)
        col += offset.astype(np.float64)[:, None]

    lens = np.full((n_total, 2), 0.5, order="F")
    if dims[2] or dims[3]:
        s_lens = _permute_tiled(s, n, seeds[:, 1], spread)
        _multi_jitter(s_lens, n, m, seeds[:, 1] * np.uint32(0x68E31DA4), rng, spread, out=lens)
        lens[:, ~dims[2:4]] = 0.5

    time = np.full(n_total, 0.5)
    if dims[4]:
        u = _permute_tiled(s, n, seeds[:, 2], spread, np.float64)
        u += rng.random(n_total)
        u /= np.maximum(n, 1)
        time = u if curve is None else shutter_time(u, curve)
    light = bsdf = None
    if shading:
        light, bsdf = _shading_dims(s, counts, n, m, k, rng, spread)
    return Samples(px=px, lens=lens, time=time, pixel=pixel, light=light, bsdf=bsdf)


def _shading_dims(s, counts, n, m, k, rng, spread):
    """Per-pixel stratified light (N, k, 3) and BSDF (N, 3) random numbers for the samples ``s``
    (n,) of each pixel (a full grid of ``m`` columns) of the pixels with ``counts`` samples
    (``spread``: their _Spread), one count n for every pixel; see the module docstring."""
    n_total = s.size * counts.size
    seeds = rng.integers(0, 2 ** 32, (counts.size, 4), dtype=np.uint32)  # per pixel
    bsdf = np.empty((n_total, 3), order="F")
    _multi_jitter(_permute_tiled(s, n, seeds[:, 0], spread), n, m, seeds[:, 0] * np.uint32(0x2C1B3C6D), rng,
                  spread, out=bsdf)
    bsdf[:, 2] = _latin(_permute_tiled(s, n, seeds[:, 1], spread, np.float64), n, rng)
    if k == 1:
        sk, nk, mk, ck, spread_k = s, n, m, n, spread
    else:  # light sample j of camera sample s is sample j * n + s of the pixel's n * k
        sk = (s[:, None] + np.arange(k, dtype=np.uint32) * n).reshape(-1)
        nk = n * np.uint32(k)
        mk, kk = (np.uint32(v[0]) for v in grid_shape(counts[:1] * k))
        ck = mk * kk
        spread_k = _Spread(int(nk))
    light = np.empty((n_total * k, 3), order="F" if k == 1 else "C")  # (k = 1: (N, 1, 3) is a view)
    sd = seeds
    _multi_jitter(_permute_tiled(sk, ck, sd[:, 2], spread_k), ck, mk, sd[:, 2] * np.uint32(0x297A2D39), rng,
                  spread_k, out=light)
    light[:, 2] = _latin(_permute_tiled(sk, nk, sd[:, 3], spread_k, np.float64), nk, rng)
    return light.reshape(n_total, k, 3), bsdf


def _mixed_samples(counts, pixel_index, width, rng, dims, curve, k, shading) -> Samples:
    """``stratified_samples`` for counts that differ between pixels: the same sets and keys as
    ``_equal_samples`` (the same permutation for a length and key), every permutation of the call built in one
    ``_permutation_batch`` (pixels blocked by the power of two above their length: uniform work
    per element, however many distinct counts), each multi-jittered set's strata in its pixels'
    natural cell order (``_Grid.strata``), taken through a permutation to pair it with the
    others (``_Grid.pair``). All keys drawn first (the shading ones also without shading: the
    camera dims stay the same), then the uniform numbers set by set, each used at once."""
    u = np.uint32
    seeds = rng.integers(0, 2 ** 32, (counts.size, 3), dtype=np.uint32)  # per pixel
    sh = rng.integers(0, 2 ** 32, (counts.size, 4), dtype=np.uint32)
    g = _Grid(counts)
    n_total = g.size
    asked = {}  # (grid, "n" | "c" | "m" | "k") -> keys (P,) of the permutations to build, in one batch

    def ask(grid, domain, key):  # a permutation per pixel of its samples, cells, grid columns or rows
        asked.setdefault((grid, domain), []).append(key)
        return grid, domain, len(asked[grid, domain]) - 1

    def mj(grid, key):  # the column and row shuffles of a multi-jittered set, as _multi_jitter's
        return ask(grid, "m", key * u(0xA511E9B3)), ask(grid, "k", key * u(0x63D83595))

    px_sets = None
    if dims[0] or dims[1]:  # (the choice of n of c cells, where a grid is not full)
        px_sets = mj(g, seeds[:, 0]) if g.full else (ask(g, "c", seeds[:, 0] * u(_CELLS_KEY)),) + mj(g, seeds[:, 0])
    lens_sets = (ask(g, "c", seeds[:, 1]),) + mj(g, seeds[:, 1] * u(0x68E31DA4)) if dims[2] or dims[3] else None
    time_set = ask(g, "n", seeds[:, 2]) if dims[4] else None
    if shading:
        bsdf_sets = (ask(g, "c", sh[:, 0]),) + mj(g, sh[:, 0] * u(0x2C1B3C6D))
        bsdf_lobe = ask(g, "n", sh[:, 1])
        gl = g if k == 1 else _Grid(counts * k)  # the pixels' n * k light samples
        light_sets = (ask(gl, "c", sh[:, 2]),) + mj(gl, sh[:, 2] * u(0x297A2D39))
        light_pick = ask(gl, "n", sh[:, 3])
    built = _permutation_batch([(getattr(grid, domain), np.stack(keys)) for (grid, domain), keys in asked.items()])
    built = dict(zip(asked, built))

    def perm(h):  # the (slots,) permutations asked as h
        return built[h[0], h[1]][h[2]]

    def jittered(grid, sets, out):  # the multi-jittered set sets[-2:], its samples' cells through sets[0]
        a, b = grid.strata(perm(sets[-2]), perm(sets[-1]))
        if len(sets) == 3:
            at = grid.pair(perm(sets[0]))
            a, b = np.take(a, at), np.take(b, at)
        return grid.points(a, b, rng, out)

    px = np.empty((n_total, 2), order="F")  # (columns contiguous, as _equal_samples')
    if px_sets is None:
        px[...] = 0.5
    else:
        px = _masked(jittered(g, px_sets, px), dims[:2])
    for c, offset in enumerate((pixel_index % width, pixel_index // width)):
        px[:, c] += np.repeat(offset.astype(np.float64), counts)
    if lens_sets is None:
        lens = np.full((n_total, 2), 0.5, order="F")
    else:
        lens = _masked(jittered(g, lens_sets, np.empty((n_total, 2), order="F")), dims[2:4])
    if time_set is None:
        time = np.full(n_total, 0.5)
    else:
        time = g.latin(perm(time_set), rng, np.empty(n_total))
        time = time if curve is None else shutter_time(time, curve)
    light = bsdf = None
    if shading:
        bsdf = np.empty((n_total, 3), order="F")
        jittered(g, bsdf_sets, bsdf)
        g.latin(perm(bsdf_lobe), rng, bsdf[:, 2])
        # rows (pixel, q): light sample q % k of camera sample q // k (k = 1: (N, 1, 3) is a view)
        light = np.empty((gl.size, 3), order="F" if k == 1 else "C")
        jittered(gl, light_sets, light)
        gl.latin(perm(light_pick), rng, light[:, 2])
        light = light.reshape(n_total, k, 3)
    return Samples(px=px, lens=lens, time=time, pixel=np.repeat(pixel_index, counts), light=light, bsdf=bsdf)


class _Layout:
    """Where ``_permutation_batch`` keeps pixel p's permutation of [0, lengths[p]) (lengths (P,)
    int64 >= 0): element x at slot base[p] + x * stride[p] (int64 (P,)) of a (size,) row, the
    pixels grouped by the power of two D >= their length (groups: (D, pixels (G,) in order,
    first slot), each a D x G block, element x of the group's pixel g at block slot x * G + g)."""

    def __init__(self, lengths):
        self.lengths = lengths
        d = np.maximum(lengths, 1) - 1
        for shift in (1, 2, 4, 8, 16):
            d |= d >> shift
        d = np.where(lengths > 0, d + 1, 0)
        self.code = np.where(lengths > 0, np.log2(np.maximum(d, 1)) + 1, 0).astype(np.uint8)  # 1 + log2 D
        order = np.argsort(self.code, kind="stable")  # (a radix sort)
        d_sorted = d[order]
        first = np.flatnonzero(np.concatenate([[True], d_sorted[1:] != d_sorted[:-1]])) if d.size else order
        count = np.diff(np.append(first, d.size))
        size = d_sorted[first]
        slot = np.cumsum(size * count) - size * count
        group = np.repeat(np.arange(first.size), count)
        self.base, self.stride = np.empty(d.size, np.int64), np.empty(d.size, np.int64)
        self.base[order] = slot[group] + np.arange(d.size) - first[group]
        self.stride[order] = count[group]
        self.groups = [(int(s), order[f:f + c], int(o)) for s, f, c, o in zip(size, first, count, slot) if s]
        self.size = int((size * count).sum())


def _permutation_batch(tasks) -> list:
    """For each (layout, keys (T, P) uint32) of ``tasks``: (T, layout.size) uint8/16/32 (the
    narrowest for the longest of all), row t holding each pixel p's permutation of [0, lengths[p])
    chosen by keys[t, p], element x at the layout's slot (the other slots: undefined), the same
    as ``_permute`` gives. Per block of pixels with one power of two D >= their length, all
    columns (task, table, pixel) at once, the mask scalar and the keys per column, in the
    narrowest type holding D - 1 (elements x-major, or column by column for a block of fewer
    columns than D: numpy's inner loops run along the longer side): the hash of every x < D (D <=
    2^_TABLE_BITS: the walked permutations' table instead), in a block of _ROUNDS_FROM elements or
    more up to _BLOCK_ROUNDS more rounds on the in-range elements' out-of-range values (most come
    back in range), cycle walking on the few left (jointly for all blocks, by lookups of the hash of
    the out-of-range values, kept in place), the rotation by the key modulo the length."""
    blocks = {}  # D -> [(task, pixels, first slot)], the columns in (task, table, pixel) order
    for t, (layout, _) in enumerate(tasks):
        for size, members, slot in layout.groups:
            blocks.setdefault(size, []).append((t, members, slot))
    sizes = sorted(blocks)
    top = sizes[-1] - 1 if sizes else 0
    dt = np.uint8 if top < 1 << 8 else np.uint16 if top < 1 << 16 else np.uint32
    out = [np.empty((keys.shape[0], layout.size), dt) for layout, keys in tasks]
    if not sizes:
        return out
    # every column's length and key, in block order (by D, then task, table, pixel)
    column_size = np.concatenate([np.tile(layout.code, keys.shape[0]) for layout, keys in tasks])
    order = np.argsort(column_size, kind="stable")  # (a radix sort of uint8 codes 1 + log2 D)
    lengths = np.concatenate([np.tile(layout.lengths, keys.shape[0]) for layout, keys in tasks])[order]
    keys = np.concatenate([keys.reshape(-1) for _, keys in tasks])[order]
    codes = [size.bit_length() for size in sizes]
    ends = np.searchsorted(column_size[order], codes, side="right")
    starts = np.searchsorted(column_size[order], codes, side="left")
    hashed = np.empty(int(((ends - starts) * np.array(sizes)).sum()), dt)  # every block, D x columns
    done, walk, at = [], [], 0  # per block: (values, its columns, pixel-major); the slots left to walk
    for size, c0, c1 in zip(sizes, starts.tolist(), ends.tolist()):
        cols, cut = c1 - c0, slice(c0, c1)
        long = size > cols and size > 1 << _TABLE_BITS  # few long columns: each column's elements contiguous
        values = hashed[at:at + size * cols].reshape((cols, size) if long else (size, cols))
        if size == 1:  # length 1
            values[...] = 0
        elif size <= 1 << _TABLE_BITS:  # the walked permutations' table
            values[...] = _walked(size, keys[cut], lengths[cut])
        else:
            bt = np.uint8 if size <= 1 << 8 else np.uint16 if size <= 1 << 16 else np.uint32  # (narrow: exact)
            x, w, kw, lb = np.arange(size, dtype=bt), bt(size - 1), _round_keys(keys[cut], bt), \
                (lengths[cut] - 1).astype(bt)
            x, kw, lb = (x, tuple(k[:, None] for k in kw), lb[:, None]) if long else (x[:, None], kw, lb)
            h = _permute_round(x, w, kw)  # (element x, column c: the hash of x under c's key)
            if int(lb.min()) < size - 1:
                bad = (x <= lb) & (h > lb)  # in-range elements hashed out of range (the others keep their hash)
                rounds = (_BLOCK_ROUNDS if bt is np.uint8 else 1) if size * cols >= _ROUNDS_FROM else 0
                for _ in range(rounds):  # (a wider hash costs more per element: fewer rounds)
                    h = _select(bad, _permute_round(h, w, kw), h)
                    bad &= h > lb
                left = np.flatnonzero(bad)
                column = left // size if long else left % cols
                start, stride = (column * size, 1) if long else (column, cols)
                walk.append((left + at, start + at, np.full(left.size, stride), np.take(lb, column).astype(dt)))
            values[...] = h
        done.append((values, cut, long))
        at += size * cols
    if walk:  # the hash of value y of column c: at slot start + y * stride of its block
        slot, start, stride, lb = (np.concatenate(a) for a in zip(*walk))
        y = np.take(hashed, slot)
        while slot.size:
            y = np.take(hashed, y.astype(np.int64) * stride + start)
            hashed[slot] = y  # (fancy assignment: several times faster than np.put)
            more = np.flatnonzero(y > lb)
            slot, start, stride, lb, y = slot[more], start[more], stride[more], lb[more], y[more]
    for (values, cut, long), size in zip(done, sizes):
        if size > 1:  # (value + key mod length) mod length
            n = lengths[cut]
            rot = (keys[cut] % n.astype(np.uint32)).astype(dt)
            n = n.astype(dt)
            n, rot = (n[:, None], rot[:, None]) if long else (n, rot)
            if 2 * size <= np.iinfo(dt).max + 1:  # no wrap-around below 2 size: the less of v and v - n (wrapped)
                values += rot
                np.minimum(values, values - n, out=values)
            else:  # in dt's wrap-around: less the length past the cut
                past = values > (n - dt(1)) - rot
                values += rot
                values -= past * n  # (not subtract's where=: slow when broadcasting)
        col = 0
        for t, members, slot in blocks[size]:  # columns (table, pixel) to each task's rows
            n_tab, g = tasks[t][1].shape[0], members.size
            part = values[col:col + n_tab * g].reshape(n_tab, g, size).transpose(0, 2, 1) if long else \
                values[:, col:col + n_tab * g].reshape(size, n_tab, g).transpose(1, 0, 2)
            out[t][:, slot:slot + size * g].reshape(n_tab, size, g)[...] = part
            col += n_tab * g
    return out


_BLOCK_ROUNDS = 2  # rounds of the hash over a whole uint8 block (16/32-bit: 1) on its values hashed out of range,
_ROUNDS_FROM = 1 << 14  # before the walks, in blocks of this many elements or more (the others: walks only)


def _walked(size: int, keys, lengths) -> np.ndarray:
    """(size, C) uint8: row x, column c: element x < lengths[c] of the permutation of
    [0, lengths[c]) by ``_permute_round`` under the mask size - 1 (size <= 2^_TABLE_BITS, a
    power of two >= 2 above lengths / 2) with cycle walking, before the rotation (rows x >=
    lengths[c]: 0), for keys (C,) uint32, by one lookup in ``_walk_table``."""
    b = size.bit_length() - 1
    at = _key_class(keys, b) << np.uint32(b)  # (class << 2b)
    at += (lengths.astype(np.uint32) - np.uint32(1)) << np.uint32(b)
    return np.take(_walk_table(b), at + np.arange(size, dtype=np.uint32)[:, None])


def _walk_table(b: int) -> np.ndarray:
    """(2^(7b-1),) uint8: entry (c << 2b) | (n - 1) << b | x, for every key class c of
    ``_hash_tables(b)``, length n <= 2^b and x < n, the cycle-walked hash of x (the rounds of
    class c repeated until the value is below n); 0 for x >= n. Built on first use."""
    got = _WALKS.get(b)
    if got is None:
        d = 1 << b
        rounds = _hash_tables(b)[0].reshape(-1, d)
        got = np.zeros((rounds.shape[0], d, d), np.uint8)
        for n in range(1, d + 1):
            y = rounds[:, :n]
            while np.any(y >= n):
                y = np.where(y >= n, np.take_along_axis(rounds, np.minimum(y, d - 1).astype(np.int64), 1), y)
            got[:, n - 1, :n] = y
        got = _WALKS[b] = got.reshape(-1)
    return got


_WALKS = {}  # bits -> _walk_table(bits)


def _ramp_slots(x, lengths, layout) -> np.ndarray:
    """(sum lengths,) int64: the ``layout`` slots of the elements x (sum lengths,) int64
    (overwritten and returned) of each p in turn (lengths[p] of them, each x < lengths[p])."""
    x *= np.repeat(layout.stride, lengths)
    x += np.repeat(layout.base, lengths)
    return x


def _select(mask, a, b) -> np.ndarray:
    """``a`` where ``mask`` else ``b`` (same-shape unsigned arrays), by bit operations (np.where is
    several times slower on small unsigned types)."""
    pick = np.negative(mask.view(np.uint8).astype(a.dtype, copy=False))  # all ones where mask
    a ^= b
    a &= pick
    a ^= b
    return a


class _Grid:
    """Per-sample index arrays of the pixels' multi-jitter grids: ``counts`` (P,) int64 samples per
    pixel, grouped by pixel in order, each pixel's m_p x k_p grid of c_p = m_p k_p >= n_p cells
    (``grid_shape``), cell t in column i = t mod m_p, row j = t div m_p. size N samples, cells C;
    n, c, m, k: the ``_Layout`` of the pixels' permutations of their samples, cells, grid columns
    and grid rows (c is n where every grid is full); full: every pixel has c_p = n_p."""

    def __init__(self, counts):
        m, k = grid_shape(counts)
        m = np.where(counts > 0, m, 0)
        cells = m * k
        self.full = bool(np.array_equal(cells, counts))
        self.n, self.m, self.k = _Layout(counts), _Layout(m), _Layout(k)
        self.c = self.n if self.full else _Layout(cells)
        self.size = int(counts.sum())
        self.cells = size = int(cells.sum())
        top = int(cells.max()) - 1 if cells.size else 0
        st = np.uint8 if top < 1 << 8 else np.uint16 if top < 1 << 16 else np.uint32  # strata
        start = np.cumsum(counts) - counts
        first = np.repeat(start, counts)  # (N,) first sample of each sample's pixel
        self._inv = np.repeat(1.0 / np.maximum(counts, 1), counts)  # (N,) 1 / n_p
        s = np.arange(self.size)
        s -= first  # (N,) sample index in its pixel
        self._slot = _ramp_slots(s.copy(), counts, self.n)  # (N,) sample s's slot
        if self.full:
            self._cell_first, self._cell_slot, self._cell_inv = first, self._slot, self._inv
        else:
            cstart = np.cumsum(cells) - cells
            self._cell_first = np.repeat(cstart, counts)  # (N,) first cell of each sample's pixel
            self._cell_slot = _ramp_slots(s, counts, self.c)  # (N,) sample s's slot in the c layout
            self._cell_inv = np.repeat(1.0 / np.maximum(cells, 1), counts)  # (N,) 1 / c_p
            s = np.arange(size)
            s -= np.repeat(cstart, cells)  # (C,) cell index in its pixel
        self._cols = np.repeat(m, k)  # (R,) columns of each grid row, rows in (pixel, j) order
        j = np.arange(self._cols.size)
        j -= np.repeat(np.cumsum(k) - k, k)  # (R,) row j in its pixel
        self._jm = np.repeat((j * self._cols).astype(st), self._cols)  # (C,) j m_p: its first y stratum
        self._row_slot = _ramp_slots(j, k, self.k)  # (R,) row j's slot
        i = s.astype(st)
        i -= self._jm  # (C,) column i of each cell
        self._col_slot = _ramp_slots(i.astype(np.int64), cells, self.m)  # (C,) its column's slot
        i *= np.repeat(k.astype(st), cells)
        self._ik = i  # (C,) i k_p: its first x stratum

    def strata(self, columns, rows):
        """(a, b) (C,) unsigned: each pixel's correlated multi-jittered set (``_multi_jitter``) over
        its cells in natural order as x strata a = i k + rows[j] and y strata b = j m + columns[i]
        (each in [0, c), one per cell and per 1/c stratum of each axis); columns, rows:
        permutations at the ``m``, ``k`` layouts' slots."""
        return (self._ik + np.repeat(np.take(rows, self._row_slot), self._cols),
                self._jm + np.take(columns, self._col_slot))

    def points(self, a, b, rng, out) -> np.ndarray:
        """``out`` (N, >= 2) float64 (columns 0, 1 filled in [0, 1)^2, returned): ((a, b) + r) / c
        for the samples' strata a, b (N,) < c and uniforms r (2, N) in [0, 1) drawn from ``rng``
        (row by row: rng.random((2, N))'s numbers)."""
        for col, s in enumerate((a, b)):
            self._jitter(s, rng, out[:, col], self._cell_inv)
        return out

    def pair(self, perm) -> np.ndarray:
        """(N,) int64: the cell that sample s of pixel p takes, perm_p(s) of the pixel's c_p cells
        (``perm`` at the ``c`` layout's slots): on a full grid a pairing of the samples with the
        cells, else also the choice of the n_p cells."""
        return self._cell_first + np.take(perm, self._cell_slot)

    def latin(self, perm, rng, out) -> np.ndarray:
        """``out`` (N,) float64 (filled and returned) in [0, 1): (perm_p(s) + r) / n_p per sample
        (``perm`` at the ``n`` layout's slots; r (N,) uniforms in [0, 1) drawn from ``rng``): one
        value per 1/n_p stratum of each pixel."""
        return self._jitter(np.take(perm, self._slot), rng, out, self._inv)

    @staticmethod
    def _jitter(s, rng, out, inv) -> np.ndarray:
        """``out`` (N,) float64 (filled and returned): (s + r) * inv, below 1, for strata s (N,),
        r (N,) uniforms in [0, 1) from ``rng`` (drawn into ``out`` if contiguous)."""
        r = out if out.flags.c_contiguous else np.empty(out.shape)
        rng.random(out=r)
        np.add(r, s, out=r)
        r *= inv
        np.minimum(r, np.nextafter(1.0, 0.0), out=out)
        return out


def _latin(stratum, n, rng) -> np.ndarray:
    """(N,) in [0, 1): one jittered value in stratum ``stratum`` (N,) of ``n`` (a uint32 scalar),
    computed in place in the uniform numbers' array."""
    r = rng.random(stratum.size)
    r += stratum  # (= stratum + r exactly)
    r /= np.maximum(n, 1)
    return np.minimum(r, np.nextafter(1.0, 0.0), out=r)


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


def grid_shape(counts: np.ndarray) -> tuple:
    """The multi-jitter grids of counts n (P,) ints >= 0: (columns m, rows k) (P,) int64 with m k >=
    n. m is the largest divisor of n with m * m <= n, except for a prime n >= STRIP_MIN, whose
    divisor grid is a 1 x n strip (a Latin hypercube): there the m from floor(sqrt n) down to
    ceil(sqrt(n / 4)) with the fewest empty cells m ceil(n / m) - n (ties: the larger m), k = ceil(n
    / m), and the n samples take n of the m k cells at random per pixel. n = 0: (1, 0).
    Measured on 2000-3000 pixels (``tests/core/test_sampling.py``'s integrands): a full divisor
    grid, however elongated (2 x 13, 2 x 101), beats a squarer one with empty cells on smooth
    integrands, each empty cell costing an O(1/n) error; a strip of 11 or more loses to the
    padded grid on edges as well (31: 1.65e-3 -> 8.7e-4, 71: 7.1e-4 -> 2.2e-4 mean squared error
    of a half-plane's area), below 11 it still wins on edges (7: 8.6e-3 against 9.8e-3 on 2 x 4)."""
    counts = np.asarray(counts, np.int64)
    top = int(counts.max()) if counts.size else 0
    if top <= 4 * counts.size + 4096:  # a table over 0..top: one slice per divisor
        m = np.ones(top + 1, np.int64)
        for d in range(2, math.isqrt(top) + 1):  # (the largest divisor last)
            m[d * d::d] = d
        m = m[counts]
    else:
        m = np.ones_like(counts)
        for d in range(2, math.isqrt(top) + 1):  # loop over candidate divisors, not over pixels
            m = np.where((counts % d == 0) & (d * d <= counts), d, m)
    strips = (m == 1) & (counts >= STRIP_MIN)
    if np.any(strips):
        n, at = np.unique(counts[strips], return_inverse=True)
        root = _isqrt(n)
        q = -(-n // 4)
        lo = _isqrt(q)
        lo += lo * lo < q                                       # ceil(sqrt(n / 4))
        best = root.copy()
        empty = root * -(-n // root) - n
        for t in range(1, int((root - lo).max()) + 1):          # loop over the candidates' offsets
            cand = root - t
            e = cand * -(-n // np.maximum(cand, 1)) - n
            better = (cand >= lo) & (e < empty)
            best = np.where(better, cand, best)
            empty = np.where(better, e, empty)
        m[strips] = best[at]
    return m, -(-counts // m)


def _isqrt(n: np.ndarray) -> np.ndarray:
    """floor(sqrt(n)) (N,) int64 of n (N,) int64 >= 0, exact below 2^52."""
    r = np.sqrt(n.astype(np.float64)).astype(np.int64)
    r -= r * r > n
    r += (r + 1) * (r + 1) <= n
    return r


STRIP_MIN = 11  # grid_shape: primes from this on are sampled on a squarer grid with empty cells


_CELLS_KEY = 0x5BD1E995  # times the pixel set's key: its permutation choosing n of c cells


def _multi_jitter(s, n, m, seed, rng, spread, out=None, tiled=False) -> np.ndarray:
    """(N, 2) in [0, 1)^2 (columns 0, 1 of ``out`` (N, >= 2) if given, returned): sample ``s`` (uint32)
    of ``n`` in an m x k multi-jittered pattern (k = n / m; n, m uint32 scalars: one count for every
    pixel), shuffled per pixel ``seed`` (P,) (``spread``: the pixels' _Spread to samples)
    as Kensler's correlated multi-jittered sampling (Pixar technical memo 13-01): one sample per
    grid cell and per 1/n stratum of each axis. ``tiled``: ``s`` (n,) is every pixel's sample
    indices (N = P n; the per-sample arrays built per pixel, the same values)."""
    k = n // np.maximum(m, 1)
    if m & (m - 1) == 0:  # a power-of-two column count: masks and shifts
        i, j = s & (m - 1), s >> np.uint32(int(m).bit_length() - 1)
    else:
        i, j = s % m, s // m
    if tiled:
        sx = _permute_tiled(i, m, seed * np.uint32(0xA511E9B3), spread, np.float64)
        sy = _permute_tiled(j, k, seed * np.uint32(0x63D83595), spread, np.float64)
    else:
        sx = _permute(i, m, seed * np.uint32(0xA511E9B3), spread, np.float64)
        sy = _permute(j, k, seed * np.uint32(0x63D83595), spread, np.float64)
    size = sx.size
    r = rng.random((size, 2))
    out = np.empty((size, 2), order="F") if out is None else out
    top = np.nextafter(1.0, 0.0)
    fk, fm = np.asarray(k, np.float64), np.asarray(m, np.float64)  # (integers: exact in float64)
    for c, (a, b, da, db) in enumerate(((i, sy, fk, fm), (j, sx, fm, fk))):  # (i + (sy + r) / k) / m, ...
        x = b  # (float64: the same sums as the mixed-type ones, without their slow casts)
        x += r[:, c]
        x /= da
        if tiled:  # the same a for every pixel: a broadcast add on a view
            xv = x.reshape(-1, a.size)
            xv += a.astype(np.float64)
        else:
            x += a.astype(np.float64)
        x /= db
        np.minimum(x, top, out=out[:, c])
    return out


class _Spread:
    """Per-pixel values (P,) to per-sample values (P n,): n consecutive copies of each (np.repeat;
    for a small unsigned type filling 2, 4 or 8 bytes n times, one multiply in the wide type whose
    bytes are the copies: about 7x faster)."""

    def __init__(self, n: int):
        self.n = n

    def __call__(self, a) -> np.ndarray:
        n = self.n
        if a.dtype.kind == "u" and a.dtype.itemsize * n in (2, 4, 8):
            bits = 8 * a.dtype.itemsize
            wide = np.dtype(f"u{a.dtype.itemsize * n}")
            ones = wide.type(sum(1 << (bits * j) for j in range(n)))  # n copies side by side
            return (a.astype(wide) * ones).view(a.dtype)
        return np.repeat(a, n)


def _permute(i, length, p, spread=None, dtype=np.uint32) -> np.ndarray:
    """(N,) uint32 (or ``dtype``, e.g. float64: the same values): element ``i`` (uint32) of a
    pseudo-random permutation of [0, length) (one length for every element) chosen by ``p``
    (uint32; per pixel (P,) and spread to the elements by ``spread`` if given, else per element),
    by Kensler's hash with cycle walking; no sorting."""
    i = np.asarray(i, np.uint32)
    length = np.asarray(length, np.uint32)
    if length.ndim:
        raise ValueError("_permute takes one length; _permutations builds permutations of several")
    p = np.asarray(p, np.uint32)
    w = np.maximum(length, 1) - np.uint32(1)
    for shift in (1, 2, 4, 8, 16):
        w = w | (w >> np.uint32(shift))
    # the hash's result below w depends only on the low bits of every intermediate value (products,
    # xors and right shifts of masked values), so it runs in the narrowest unsigned type holding w
    top = int(w)
    if top.bit_length() <= _TABLE_BITS:  # a short length: table lookups
        return _permute_table(i, length, p, spread, top.bit_length(), dtype)
    dt = np.uint8 if top < 1 << 8 else np.uint16 if top < 1 << 16 else np.uint32
    keys = _round_keys(p, dt)  # derived per pixel in the narrow type, then spread to the elements
    if spread is not None:
        keys = tuple(spread(k) for k in keys)
    wd = w.astype(dt)
    x = _permute_round(i.astype(dt), wd, keys)
    if int(length) == top + 1:  # a power of two: no cycle walking, shift by a mask
        x += keys[0]
        x &= wd
        return x.astype(dtype)
    bad = np.flatnonzero(x >= length)
    while bad.size:  # cycle walking: a few vectorised rounds on the few out-of-range values
        xb = _permute_round(x[bad], wd, tuple(k[bad] for k in keys))
        x[bad] = xb
        bad = bad[xb >= length]
    ln = np.maximum(length, 1)
    x = x.astype(np.uint32)
    x += p % ln if spread is None else spread(p % ln)
    return np.where(x >= ln, x - ln, x).astype(dtype, copy=False)


def _permute_tiled(pattern, length, p, spread, dtype=np.uint32) -> np.ndarray:
    """(P q,) uint32 (or ``dtype``): element ``pattern[j]`` (q,) uint32 of pixel p's permutation of
    [0, length) (``length`` a uint32 scalar, keys ``p`` (P,) uint32), pixel by pixel: the same as
    ``_permute(np.tile(pattern, P), length, p, spread)`` (``spread``: the _Spread of q). A short
    power-of-two length takes each pixel's whole permutation from the table at once."""
    b = int(np.maximum(length, 1) - np.uint32(1)).bit_length()
    if b > _TABLE_BITS or int(length) != 1 << b:
        return _permute(np.tile(pattern, p.size), length, p, spread, dtype)
    if b == 0:  # length 1
        return np.zeros(pattern.size * p.size, dtype)
    _, final, final_f = _hash_tables(b)
    table = (final_f if dtype == np.float64 else final).reshape(-1, 1 << b)  # (classes, 2^b)
    rows = np.take(table, _key_class(p, b) >> np.uint32(b), axis=0)  # (P, 2^b): each pixel's permutation
    if pattern.size != 1 << b or np.any(pattern != np.arange(1 << b)):
        rows = np.take(rows, pattern, axis=1)
    return rows.reshape(-1).astype(dtype, copy=False)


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
    """One round of Kensler's permutation hash of ``i`` under mask ``w`` (a scalar) and
    ``_round_keys`` (broadcasting with ``i``), as a new array of i's dtype (arithmetic modulo its
    width, exact below the mask). The shifts and masks run on the array's bytes as uint64 lanes
    (numpy's small-type shifts are several times slower), masked to stay within each element;
    the shifts that leave nothing below the mask are skipped."""
    p, p16, p8, p23, p27 = keys
    dt = np.result_type(i, p)
    u, bits = dt.type, 8 * dt.itemsize
    shape = np.broadcast_shapes(np.shape(i), np.shape(p))
    size = math.prod(shape)
    buf = np.empty(-(-size * dt.itemsize // 8) * 8 // dt.itemsize, dt)  # (whole uint64 words)
    x = buf[:size].reshape(shape)
    wide, t = buf.view(np.uint64), np.empty(buf.nbytes // 8, np.uint64)
    ones = sum(1 << (bits * j) for j in range(64 // bits))  # one in every lane
    below = int(w)
    top = (1 << bits) - 1

    def mix(k):  # x ^= (x & w) >> k, as x ^= (x >> k) & (w >> k) lane by lane
        if below >> k:
            np.right_shift(wide, np.uint64(k), out=t)
            np.bitwise_and(t, np.uint64((below >> k) * ones), out=t)
            np.bitwise_xor(wide, t, out=wide)

    def mul(c):
        np.multiply(x, u(c & top), out=x)

    small = np.size(p27) < size  # keys per column (broadcast): fold the constants into them

    np.bitwise_xor(i, p, out=x)
    mul(0xE170893D)
    if small and not below >> 4:  # (nothing between the two xors)
        x ^= p16 ^ p8
    else:
        x ^= p16
        mix(4)
        x ^= p8
    mul(0x0929EB3F)
    x ^= p23
    mix(1)
    if small:  # x * p27 * c1 (* c2 with nothing between) as one multiply
        k27 = p27 * u(0x6935FA69 & top)
        if not below >> 11:
            k27 *= u(0x74DCB303 & top)
        x *= k27
    else:
        x *= p27
        mul(0x6935FA69)
    mix(11)
    if not (small and not below >> 11):
        mul(0x74DCB303)
    mix(2)
    mul(0x9E501CC3)
    mix(2)
    mul(0xC860A3DF)
    np.bitwise_and(wide, np.uint64(below * ones), out=wide)  # x &= w
    mix(5)  # (x <= w now: the same as x ^= x >> 5)
    return x

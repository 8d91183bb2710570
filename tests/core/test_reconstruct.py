import numpy as np
import pytest

from core.reconstruct import (ALBEDO_STRATIFIED, FOOTPRINT_SIGMAS, LEVEL_WEIGHT_CUT, LEVEL_WEIGHT_POWER, MIN_FILTER_STD, NORMAL_STD, SETUP_CHUNK,
                              SampleGrid, _block_pairs, _blocks,
                              _filter_rows, _gather_levels, _interpolated, _inverse2, _least_error, _level0_pairs, _levels,
                              _stable_order, albedo_stratification, clamp_filter, filter_params, footprint_radius, gather, gather_moments,
                              max_filter, reconstruct, reconstruct_parts)


def _random_filters(rng, h, w, smax=3.0):
    ang = rng.uniform(0, np.pi, (h, w))
    s1 = rng.uniform(MIN_FILTER_STD, smax, (h, w))
    s2 = rng.uniform(MIN_FILTER_STD, smax, (h, w))
    c, s = np.cos(ang), np.sin(ang)
    rot = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)
    diag = np.zeros((h, w, 2, 2))
    diag[..., 0, 0], diag[..., 1, 1] = s1 ** 2, s2 ** 2
    return rot @ diag @ np.swapaxes(rot, -1, -2)


def _random_grid(rng, h, w, max_count=5, channels=3):
    counts = rng.integers(0, max_count + 1, h * w)
    pixel = np.repeat(np.arange(h * w), counts)
    px = np.stack([pixel % w + rng.random(pixel.size), pixel // w + rng.random(pixel.size)], -1)
    value = rng.random((pixel.size, channels))
    perm = rng.permutation(pixel.size)
    return SampleGrid.from_samples(px[perm], value[perm], pixel[perm], w, h), px, value, pixel


def test_sample_grid_sorts_stably_and_keeps_sorted_input():
    rng = np.random.default_rng(11)
    h, w = 7, 9
    pixel = np.repeat(np.arange(h * w), rng.integers(0, 4, h * w))
    px = np.stack([pixel % w + rng.random(pixel.size), pixel // w + rng.random(pixel.size)], -1)
    value = np.arange(pixel.size, dtype=np.float64)[:, None] * np.ones(3)   # the sample's rank
    perm = rng.permutation(pixel.size)
    shuffled = SampleGrid.from_samples(px[perm], value[perm], pixel[perm], w, h)
    reference = SampleGrid.from_samples(px, value, pixel, w, h)
    # the sums come from the unsorted samples (the sort waits until px or value is read)
    np.testing.assert_allclose(shuffled.sums(), reference.sums(), rtol=1e-14)
    np.testing.assert_allclose(shuffled.square_sums(), reference.square_sums(), rtol=1e-14)
    np.testing.assert_allclose(shuffled.sample_variance(), reference.sample_variance(), rtol=1e-12)
    moments = SampleGrid.from_moments(reference.counts, reference.sums(), reference.square_sums(), w, h)
    np.testing.assert_array_equal(moments.start, reference.start)
    np.testing.assert_array_equal(moments.box(), reference.box())
    np.testing.assert_array_equal(moments.sample_variance(), reference.sample_variance())
    with pytest.raises(ValueError, match="moments only"):
        moments.px
    with pytest.raises(ValueError, match="must be"):
        SampleGrid.from_moments(reference.counts, np.zeros((3, 3)), np.zeros((3, 3)), w, h)
    order = np.argsort(pixel[perm], kind="stable")
    np.testing.assert_array_equal(shuffled.value, value[perm][order])        # stable within a pixel
    np.testing.assert_array_equal(shuffled.px, px[perm][order])
    in_order = SampleGrid.from_samples(px, value, pixel, w, h)
    np.testing.assert_array_equal(in_order.value, value)
    np.testing.assert_array_equal(in_order.start, shuffled.start)
    np.testing.assert_array_equal(np.diff(in_order.start), np.bincount(pixel, minlength=h * w))
    for n in (50, 1 << 16, (1 << 16) + 1, 5_000_000):                       # one and two radix passes
        key = rng.integers(0, n, 20000)
        np.testing.assert_array_equal(_stable_order(key, n), np.argsort(key, kind="stable"))


def test_level0_pairs_match_brute_force_with_block_level_neighbours():
    # the half-plane search emits each mutual pair both ways; block-level pixels (wide filters)
    # take part only as the q of a pixel-level p
    # (few wide pixels: half-plane search; more: the full plane)
    rng = np.random.default_rng(12)
    h, w = 10, 13
    for share in (0.03, 0.15, 0.6):
        cov = _random_filters(rng, h, w, smax=2.4).reshape(-1, 2, 2)
        wide = rng.random(h * w) < share
        cov[wide] *= 9.0
        own = _levels(_filter_rows(cov)) == 0
        assert 10 < own.sum() < h * w
        inv, radius = _inverse2(_filter_rows(cov)), footprint_radius(cov)
        p, q, e, (n, r) = _level0_pairs(inv, radius, own, w, h)
        got = {(a, b): x for a, b, x in zip(p.tolist(), q.tolist(), e.tolist())}
        assert len(got) == p.size
        assert np.all(np.diff(p[:n]) >= 0) and r.size > 0       # sorted half plane, then its mirror
        np.testing.assert_array_equal(p[n:n + r.size], q[r])
        np.testing.assert_array_equal(q[n:n + r.size], p[r])
        want = {}
        for a in np.flatnonzero(own):
            for b in range(h * w):
                d = np.array([b % w - a % w, b // w - a // w], float)
                if b != a and np.hypot(*d) <= radius[a] and _inside(cov[a], d) and _inside(cov[b], d):
                    want[(a, b)] = d @ np.linalg.solve(cov[a], d)
        assert got.keys() == want.keys() and any(not own[b] for _, b in want)
        np.testing.assert_allclose([got[k] for k in want], list(want.values()), rtol=1e-12)


def test_level0_pairs_of_pixel_chunks_are_the_whole_image_pairs(monkeypatch):
    # the gather searches and sums the level-0 pairs a chunk of own pixels at a time: the chunks'
    # pairs are the whole image's, and the image does not depend on the chunk sizes
    import core.reconstruct as rec
    rng = np.random.default_rng(21)
    h, w = 14, 17
    cov = _random_filters(rng, h, w, smax=2.4).reshape(-1, 2, 2)
    cov[rng.random(h * w) < 0.3] *= 9.0
    own = _levels(_filter_rows(cov)) == 0
    inv, radius = _inverse2(_filter_rows(cov)), footprint_radius(cov)
    p, q, e, _ = _level0_pairs(inv, radius, own, w, h)
    mine = np.flatnonzero(own)
    parts = [_level0_pairs(inv, radius, own, w, h, mine[i:i + 7]) for i in range(0, mine.size, 7)]
    got = {(a, b): x for part in parts for a, b, x in zip(*(t.tolist() for t in part[:3]))}
    assert sum(part[0].size for part in parts) == len(got) == p.size
    assert got == {(a, b): x for a, b, x in zip(p.tolist(), q.tolist(), e.tolist())}
    grid = _random_grid(rng, h, w)[0]
    data = np.concatenate([grid.sums(), grid.counts[:, None].astype(np.float64)], 1)
    vs = rng.random((h * w, 2)) * grid.counts[:, None]
    guide = (rng.normal(size=(h * w, 2)), [2.0, rng.uniform(0.5, 4.0, h * w)])
    covs = [_filter_rows(cov), 0.3 * _filter_rows(cov)]
    whole = _gather_levels(data, vs, w, h, covs, guide)
    monkeypatch.setattr(rec, "LEVEL0_CHUNK", 5)
    monkeypatch.setattr(rec, "BLOCK_CHUNK", 3)
    chunked = _gather_levels(data, vs, w, h, covs, guide)
    for (m0, v0), (m1, v1) in zip(whole, chunked):
        np.testing.assert_allclose(m1, m0, rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(v1, v0, rtol=1e-13, atol=1e-15)
    # the parts (setups, chunks, block levels, moments) on three threads: the same sums, bit for bit
    for (m0, v0), (m1, v1) in zip(chunked, _gather_levels(data, vs, w, h, covs, guide, workers=3)):
        np.testing.assert_array_equal(m1, m0)
        np.testing.assert_array_equal(v1, v0)


def _inside(cov, d):
    return d @ np.linalg.solve(cov, d) <= FOOTPRINT_SIGMAS ** 2 + 1e-12


def test_gather_matches_brute_force_with_mutual_footprints():
    rng = np.random.default_rng(3)
    h, w = 9, 12
    grid, px, value, pixel = _random_grid(rng, h, w)
    cov = _random_filters(rng, h, w, smax=1.9)  # footprints within LEVEL0_RADIUS
    got = gather(grid, cov)
    want = np.zeros((h, w, 3))
    for y in range(h):
        for x in range(w):
            num, den = np.zeros(3), 0.0
            for s in range(pixel.size):
                qx, qy = pixel[s] % w, pixel[s] // w
                d = np.array([qx - x, qy - y], float)
                if (qx, qy) != (x, y) and not (_inside(cov[y, x], d) and _inside(cov[qy, qx], d)):
                    continue
                e = d                      # samples weighted at their pixel's centre
                wt = np.exp(-0.5 * e @ np.linalg.solve(cov[y, x], e))
                num += wt * value[s]
                den += wt
            want[y, x] = num / den if den > 1e-12 else 0.0
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12)


def test_guided_gather_matches_brute_force_weights():
    # every pair's weight exp(-e_p / 2 - sum_k t_pk (g_pk - g_qk)^2 / 2): three guide columns of
    # one scalar tolerance (summed before scaling), one per-pixel tolerance (the mirrored pairs
    # take their target's); footprints within LEVEL0_RADIUS
    rng = np.random.default_rng(8)
    h, w = 9, 11
    n = h * w
    cov = _random_filters(rng, h, w, smax=1.9).reshape(-1, 2, 2)
    counts = rng.integers(0, 6, n).astype(np.float64)
    data = np.concatenate([rng.random((n, 2)) * counts[:, None], counts[:, None]], 1)
    vs = rng.random((n, 2)) * counts[:, None]
    g = rng.normal(size=(n, 4))
    t = [3.0, 3.0, 3.0, rng.uniform(0.5, 4.0, n)]
    (mean, var), = _gather_levels(data, vs, w, h, [_filter_rows(cov)], (g, t))
    for a in range(n):
        num, vnum, den = data[a, :-1].copy(), vs[a].copy(), data[a, -1]
        for b in range(n):
            d = np.array([b % w - a % w, b // w - a // w], float)
            if b == a or not (_inside(cov[a], d) and _inside(cov[b], d)):
                continue
            e = d @ np.linalg.solve(cov[a], d) + sum(np.broadcast_to(tk, n)[a] * (g[a, k] - g[b, k]) ** 2
                                                     for k, tk in enumerate(t))
            wt = np.exp(-0.5 * e)
            num, vnum, den = num + wt * data[b, :-1], vnum + wt * wt * vs[b], den + wt * data[b, -1]
        if den > 1e-12:
            np.testing.assert_allclose(mean[a], num / den, rtol=1e-10)
            np.testing.assert_allclose(var[a], vnum / den ** 2, rtol=1e-10)


def test_narrow_filters_give_the_box_mean_and_wide_filters_smooth():
    rng = np.random.default_rng(4)
    grid, px, value, pixel = _random_grid(rng, 16, 20, max_count=4)
    narrow = clamp_filter(np.zeros((16, 20, 2, 2)), 8.0)
    centred = SampleGrid.from_samples(np.floor(px) + 0.5, value, pixel, 20, 16)
    np.testing.assert_allclose(gather(centred, narrow), centred.box(), atol=1e-12)
    wide = clamp_filter(np.broadcast_to(np.eye(2) * 9.0, (16, 20, 2, 2)), 8.0)
    smooth = gather(grid, wide)
    has = grid.counts.reshape(16, 20) > 0
    assert smooth.std() < 0.5 * grid.box()[has].std()


def test_filter_clamps_and_parameters():
    c = clamp_filter(np.array([[[np.nan, 0], [0, 1]], [[1e6, 0], [0, 1e-9]]]), 5.0)
    np.testing.assert_allclose(c[0], np.eye(2) * MIN_FILTER_STD ** 2)
    np.testing.assert_allclose(np.linalg.eigvalsh(c[1]), [MIN_FILTER_STD ** 2, 25.0])
    a = np.pi / 6
    r = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    p = filter_params(r @ np.diag([16.0, 1.0]) @ r.T)
    np.testing.assert_allclose(p, [4.0, 1.0, a], rtol=1e-6)
    # the closed form against np.linalg.eigh: the same stds and major axes (angles modulo pi),
    # angles in (-pi/2, pi/2], 0 for an isotropic filter; over several of its chunks of filters
    rng = np.random.default_rng(4)
    n = 3 * SETUP_CHUNK + 100
    x, y = rng.uniform(0.2, 9, n), rng.uniform(0.2, 9, n)
    off = rng.uniform(-0.99, 0.99, n) * np.sqrt(x * y)
    F = np.stack([x, off, off, y], -1).reshape(2, n // 2, 2, 2)
    p = filter_params(F)
    w, v = np.linalg.eigh(F)
    assert p.shape == (2, n // 2, 3) and p.dtype == np.float32
    np.testing.assert_allclose(p[..., :2], np.sqrt(w[..., ::-1]), rtol=1e-6)
    turn = np.angle(np.exp(2j * (p[..., 2] - np.arctan2(v[..., 1, 1], v[..., 0, 1])))) / 2
    assert np.abs(turn).max() < 1e-6 and np.all(np.abs(p[..., 2]) <= np.pi / 2)
    np.testing.assert_array_equal(filter_params(np.eye(2) * 2.0), np.array([np.sqrt(2.0), np.sqrt(2.0), 0.0], np.float32))


def test_max_filter_takes_the_largest_key_in_each_mutual_footprint():
    rng = np.random.default_rng(5)
    h, w = 10, 11
    cov = _random_filters(rng, h, w, smax=2.0)
    key = rng.random((h, w))
    src = max_filter(key, cov)
    for y in range(h):
        for x in range(w):
            best, arg = key[y, x], y * w + x
            for qy in range(h):
                for qx in range(w):
                    d = np.array([qx - x, qy - y], float)
                    if _inside(cov[y, x], d) and _inside(cov[qy, qx], d) and key[qy, qx] > best:
                        best, arg = key[qy, qx], qy * w + qx
            assert src[y * w + x] == arg


def test_wide_filters_gather_blocks_close_to_the_exact_gaussian():
    rng = np.random.default_rng(6)
    h, w = 40, 48
    counts = rng.integers(1, 5, h * w)
    pixel = np.repeat(np.arange(h * w), counts)
    px = np.stack([pixel % w + rng.random(pixel.size), pixel // w + rng.random(pixel.size)], -1)
    value = (np.sin(px[:, :1] / 6.0) + px[:, 1:] / h) + 0.1 * rng.standard_normal((pixel.size, 1))
    grid = SampleGrid.from_samples(px, value, pixel, w, h)
    cov = np.broadcast_to(np.diag([36.0, 9.0]), (h, w, 2, 2))
    got = gather(grid, cov)[..., 0]
    ys, xs = np.mgrid[0:h, 0:w] + 0.5
    e = px[None, None, :, :] - np.stack([xs, ys], -1)[:, :, None, :]
    quad = e[..., 0] ** 2 / 36.0 + e[..., 1] ** 2 / 9.0
    wt = np.exp(-0.5 * quad) * (quad <= FOOTPRINT_SIGMAS ** 2)
    want = (wt * value[:, 0]).sum(-1) / wt.sum(-1)
    inner = (slice(8, -8), slice(14, -14))
    assert np.abs(got - want)[inner].max() < 0.05
    # a narrow-filter bright pixel does not leak into the wide filters around it
    value2 = np.where(pixel[:, None] == 20 * w + 24, 100.0, 0.0)
    cov2 = np.array(cov)
    cov2[20, 24] = np.eye(2) * MIN_FILTER_STD ** 2
    spot = gather(SampleGrid.from_samples(px, value2, pixel, w, h), cov2)[..., 0]
    assert spot[20, 24] == pytest.approx(100.0) and spot.sum() == pytest.approx(100.0)


def _block_neighbours(p, rad, b, w, bw, bh, cx, cy, bcount, reach, inv):
    """Reference offset-by-offset block search (the max filter's before its ranked pruning).
    Yield (sel, q, quad) for pixels ``p`` (footprint radii ``rad``) and the blocks q around them
    whose (count-weighted) centre lies in p's footprint and whose narrowest member reaches p. An
    offset of (ox, oy) blocks puts a block's centre at least b (|o| - 1) + 1 px away per axis, so
    each offset visits only the pixels (sorted by radius) whose footprint reaches that far. The
    block grid is padded by the offset span with empty blocks, so no bounds test is needed."""
    order = np.argsort(-rad, kind="stable")
    p = p[order]
    neg = -rad[order]
    span = int(np.ceil(rad.max(initial=0.0) / b)) + 1
    pw = bw + 2 * span
    pad = lambda a, fill: np.pad(a.reshape(bh, bw), span, constant_values=fill).ravel()
    ok = bcount > 0
    pcx, pcy = pad(cx, 0.0), pad(cy, 0.0)
    reach2 = pad(np.where(ok, (reach + b / np.sqrt(2.0)) ** 2, -1.0), -1.0)   # -1: empty, never kept
    unpad = pad(np.arange(bw * bh), -1)
    base = ((p // w) // b + span) * pw + (p % w) // b + span
    cpx, cpy = p % w + 0.5, p // w + 0.5
    ia, ib, id_ = inv[0][p], 2.0 * inv[1][p], inv[2][p]   # inverse rows (3, P)
    s2 = FOOTPRINT_SIGMAS ** 2
    o = np.arange(-span, span + 1)
    oy_, ox_ = (a.ravel() for a in np.meshgrid(o, o, indexing="ij"))      # row by row, as yielded
    gap = lambda v: np.maximum(np.abs(v) - 1, 0) * b + (v != 0)
    ks = np.searchsorted(neg, -np.hypot(gap(ox_), gap(oy_)), side="right")  # pixels with radius >= near
    for i in np.flatnonzero(ks):
        ox, oy, k = int(ox_[i]), int(oy_[i]), int(ks[i])
        q = base[:k] + (oy * pw + ox)
        ex, ey = pcx[q] - cpx[:k], pcy[q] - cpy[:k]
        quad = ia[:k] * ex * ex + ib[:k] * ex * ey + id_[:k] * ey * ey
        keep = np.flatnonzero((quad <= s2) & (reach2[q] >= ex * ex + ey * ey))
        if keep.size:
            yield order[keep], unpad[q[keep]], quad[keep]


def test_block_pairs_find_the_blocks_of_the_per_offset_search():
    # the gather's all-at-once block search (ellipse rows over block bands) against the max
    # filter's offset-by-offset one, on elongated, tilted wide footprints and uneven counts
    rng = np.random.default_rng(13)
    h, w = 30, 37
    cov = _random_filters(rng, h, w, smax=9.0).reshape(-1, 2, 2)
    counts = rng.integers(0, 4, h * w).astype(np.float64)
    inv, radius, level = _inverse2(_filter_rows(cov)), footprint_radius(cov), _levels(_filter_rows(cov))
    for lv in (1, 2):
        b, p = 2 ** lv, np.flatnonzero(level == lv)
        assert p.size > 20
        _, (bw, bh), _, bcount, cx, cy, reach = _blocks(radius, counts, b, w, h)
        sel, q, e = _block_pairs(p, b, w, bw, bh, cx, cy, bcount, reach, inv)
        got = {(int(p[s]), int(t)): x for s, t, x in zip(sel, q, e)}
        want = {(int(p[s]), int(t)): x for ss, qq, ee in _block_neighbours(p, radius[p], b, w, bw, bh, cx, cy, bcount, reach, inv)
                for s, t, x in zip(ss, qq, ee)}
        assert len(got) == sel.size and got.keys() == want.keys() and len(want) > 10 * p.size
        np.testing.assert_allclose([got[k] for k in want], list(want.values()), rtol=1e-12)


def test_max_filter_of_block_levels_matches_the_offset_by_offset_search():
    # block-level pixels: the largest key of the reference search's blocks, the first block in
    # row-major offset order among equal keys (keys quantised so ties abound), kept only where
    # it exceeds the pixel's own key; level-0 pixels are the brute-force test's
    rng = np.random.default_rng(21)
    h, w = 34, 41
    cov = _random_filters(rng, h, w, smax=9.0)
    key = np.round(rng.random((h, w)) * 6.0)
    key[3, 4] = np.nan                                   # a non-finite key counts as the largest
    src = max_filter(key, cov)
    c = cov.reshape(-1, 2, 2)
    k = np.where(np.isfinite(key), key, np.inf).ravel()
    inv, radius, level = _inverse2(_filter_rows(c)), footprint_radius(c), _levels(_filter_rows(c))
    checked = 0
    for lv in range(1, level.max() + 1):
        b, p = 2 ** lv, np.flatnonzero(level == lv)
        block_of_pixel, (bw, bh), member, bcount, cx, cy, reach = _blocks(radius, np.ones(h * w), b, w, h)
        km = np.where(member, k, -np.inf)
        best, want = k[p].copy(), p.copy()
        for sel, q, _ in _block_neighbours(p, radius[p], b, w, bw, bh, cx, cy, bcount, reach, inv):
            for s, t in zip(sel, q):
                top = km[block_of_pixel == t].max()
                if top > best[s]:
                    best[s] = top
                    want[s] = np.flatnonzero((block_of_pixel == t) & (km == top))[0]
        np.testing.assert_array_equal(src[p], want)
        checked += np.count_nonzero(want != p)
    assert checked > 50 and np.count_nonzero(level > 0) > 200


def test_max_filter_of_wide_footprints_picks_reachable_higher_keys():
    rng = np.random.default_rng(8)
    h, w = 40, 48
    cov = np.broadcast_to(np.eye(2) * 36.0, (h, w, 2, 2)).copy()     # 6 px std: block level
    key = rng.random((h, w))
    key[20, 24] = 10.0                                                 # one wide-filter spike
    cov[5, 5] = np.eye(2) * MIN_FILTER_STD ** 2                       # a narrow pixel
    key[5, 5] = 100.0
    src = max_filter(key, cov)
    ys, xs = np.divmod(src, w)
    gy, gx = np.mgrid[0:h, 0:w]
    assert np.all(key.ravel()[src] >= key.ravel())                     # never lowers a key
    near = (np.hypot(gx - 24, gy - 20) < 8).ravel()
    assert np.all(src[near] == 20 * w + 24)                            # the spike spreads nearby
    assert np.all(np.hypot(xs - gx.ravel(), ys - gy.ravel()) <= FOOTPRINT_SIGMAS * 6 + 8)
    assert not np.any(src[np.arange(h * w) != 5 * w + 5] == 5 * w + 5)  # the narrow one reaches no one


def test_gather_moments_variance_matches_brute_force():
    rng = np.random.default_rng(11)
    h, w = 8, 10
    grid, px, value, pixel = _random_grid(rng, h, w)
    cov = _random_filters(rng, h, w, smax=1.9)          # footprints within LEVEL0_RADIUS
    v = rng.uniform(0.1, 2.0, h * w)                     # per-sample variance of each pixel
    mean, var = gather_moments(grid, cov, v)
    np.testing.assert_allclose(mean, gather(grid, cov), rtol=1e-12)
    n = grid.counts
    want = np.zeros((h, w))
    for y in range(h):
        for x in range(w):
            num, den = 0.0, 0.0
            for qy in range(h):
                for qx in range(w):
                    d = np.array([qx - x, qy - y], float)
                    if (qx, qy) != (x, y) and not (_inside(cov[y, x], d) and _inside(cov[qy, qx], d)):
                        continue
                    wt = np.exp(-0.5 * d @ np.linalg.solve(cov[y, x], d))
                    q = qy * w + qx
                    num += wt * wt * n[q] * v[q]
                    den += wt * n[q]
            want[y, x] = num / den ** 2 if den > 1e-12 else 0.0
    np.testing.assert_allclose(var, want, rtol=1e-9, atol=1e-15)


def test_sample_variance_per_pixel_and_neighbour_fallback():
    rng = np.random.default_rng(12)
    h, w = 6, 7
    grid, px, value, pixel = _random_grid(rng, h, w, max_count=6)
    got = grid.sample_variance()
    n = grid.counts
    for p in np.flatnonzero(n >= 2):
        np.testing.assert_allclose(got[p], np.var(value[pixel == p], axis=0, ddof=1).mean(), rtol=1e-9)
    few = np.flatnonzero(n < 2)
    assert few.size > 0
    for p in few:                                         # mean of its 3 x 3 neighbours with >= 2
        y, x = divmod(p, w)
        nb = [qy * w + qx for qy in range(max(y - 1, 0), min(y + 2, h)) for qx in range(max(x - 1, 0), min(x + 2, w))]
        nb = [q for q in nb if n[q] >= 2]
        if nb:
            assert got[p] == pytest.approx(np.mean(got[nb]), rel=1e-9)


def _edge_samples(rng, w, h, spp, noise):
    pix = np.repeat(np.arange(w * h), spp)
    px = np.stack([pix % w, pix // w], -1) + rng.random((pix.size, 2))
    return pix, px


def test_reconstruct_keeps_edges_and_smooths_flat_regions():
    """A sharp edge under 3 px filters: the per-pixel level choice removes most of the wide
    filter's smear near the edge, and far from it stays close to the wide filter's error, far
    below the box filter's."""
    rng = np.random.default_rng(0)
    w, h, spp = 32, 24, 16
    pix, px = _edge_samples(rng, w, h, spp, 0.3)
    truth = np.where(px[:, :1] < 16, 0.1, 1.0) * np.ones((1, 3))
    grid = SampleGrid.from_samples(px, truth * (1 + 0.3 * rng.standard_normal((pix.size, 1))), pix, w, h)
    F = np.broadcast_to(np.eye(2) * 9.0, (h, w, 2, 2))
    out = reconstruct(grid, F, 8.0)
    wide = gather(grid, F)
    exact = np.where(np.arange(w) + 0.5 < 16, 0.1, 1.0)[None, :, None] * np.ones((h, w, 3))
    edge = (slice(4, 20), slice(13, 19))
    flat = (slice(4, 20), slice(22, 30))
    err = lambda a, r: np.abs(a[r] - exact[r]).mean()
    assert err(out, edge) < 0.5 * err(wide, edge)
    assert err(out, flat) < 1.5 * err(wide, flat)
    assert err(out, flat) < 0.4 * err(grid.box(), flat)


def test_albedo_demodulation_removes_texture_from_the_filter():
    """Radiance = checker albedo (4 px squares, sub-pixel edges) x smooth irradiance, with noise;
    wide filters everywhere. With the Albedo pass (each pixel's mean albedo over its own samples)
    the reconstruction keeps the texture; without it the filter smears it."""
    rng = np.random.default_rng(1)
    w, h, spp = 32, 24, 16
    pix, px = _edge_samples(rng, w, h, spp, 0.0)
    alb = np.where((np.floor((px[:, 0] + 0.5) / 4) + np.floor(px[:, 1] / 4)) % 2 == 0, 0.2, 0.9)
    irr = 1.0 + 0.5 * np.sin(px[:, 0] / 9.0)
    value = (alb * irr * (1 + 0.2 * rng.standard_normal(pix.size)))[:, None] * np.ones(3)
    grid = SampleGrid.from_samples(px, value, pix, w, h)
    n = np.bincount(pix, minlength=w * h)
    albedo = (np.bincount(pix, alb, w * h) / n)[:, None] * np.ones(3)
    truth = SampleGrid.from_samples(px, (alb * irr)[:, None] * np.ones(3), pix, w, h).box()
    F = np.broadcast_to(np.eye(2) * 4.0, (h, w, 2, 2))
    plain = reconstruct(grid, F, 8.0)
    demod = reconstruct(grid, F, 8.0, albedo=albedo.reshape(h, w, 3))
    err = lambda a: np.mean((a - truth) ** 2)
    assert err(demod) < 0.3 * err(plain)
    assert err(demod) < 0.3 * err(grid.box())
    # its two factors: the demodulated radiance (smooth: the irradiance) and the albedo (the checker)
    E, A = reconstruct_parts(grid, F, 8.0, albedo.reshape(h, w, 3))
    assert np.array_equal(E * A, demod)
    irr_px = SampleGrid.from_samples(px, irr[:, None] * np.ones(3), pix, w, h).box()
    assert np.mean((E - irr_px) ** 2) < 0.3 * np.mean((grid.box() / albedo.reshape(h, w, 3) - irr_px) ** 2)
    assert np.abs(A - albedo.reshape(h, w, 3)).max() < 0.1
    with pytest.raises(ValueError, match="channels"):
        reconstruct(grid, F, 8.0, albedo=np.ones((h, w, 2)))


def _noisy_step(seed, w, h, spp=8):
    """Samples of a step 0.1 -> 1.0 at x = 16 with 30% noise, wide 4 px filters: (the generator
    after drawing them, pixel (N,), positions (N, 2), right-side mask (N,), SampleGrid, filters
    (h, w, 2, 2), the noise-free box image)."""
    rng = np.random.default_rng(seed)
    pix, px = _edge_samples(rng, w, h, spp, 0.0)
    right = px[:, 0] >= 16.0
    value = (np.where(right, 1.0, 0.1) * (1 + 0.3 * rng.standard_normal(pix.size)))[:, None] * np.ones(3)
    grid = SampleGrid.from_samples(px, value, pix, w, h)
    F = np.broadcast_to(np.eye(2) * 16.0, (h, w, 2, 2))
    truth = SampleGrid.from_samples(px, np.where(right, 1.0, 0.1)[:, None] * np.ones(3), pix, w, h).box()
    return rng, pix, px, right, grid, F, truth


def test_normal_guide_stops_the_filter_at_a_silhouette():
    """Two surfaces of one albedo meeting along x = 16 (a silhouette: a bright one facing the
    camera, a dark one seen edge-on), wide 4 px filters, noisy samples. The Normal pass guide keeps
    each side's samples on its side: near the edge the result is much closer to the truth, and
    with equal normals everywhere the guide changes nothing."""
    w, h = 32, 24
    _, pix, _, right, grid, F, truth = _noisy_step(2, w, h)
    n = np.bincount(pix, minlength=w * h)
    normal = np.stack([np.bincount(pix, right * 1.0, w * h), np.zeros(w * h),
                       np.bincount(pix, ~right * 1.0, w * h)], -1) / n[:, None]
    plain = reconstruct(grid, F, 8.0, radiance_guide=False)
    guided = reconstruct(grid, F, 8.0, normal=normal.reshape(h, w, 3), radiance_guide=False)
    near = (slice(2, 22), slice(12, 20))
    err = lambda a: np.sqrt(np.mean((a[near] - truth[near]) ** 2))
    assert err(guided) < 0.5 * err(plain)
    same = reconstruct(grid, F, 8.0, normal=np.ones((h, w, 3)), radiance_guide=False)
    np.testing.assert_allclose(same, plain, rtol=1e-12)
    with pytest.raises(ValueError, match="normal"):
        reconstruct(grid, F, 8.0, normal=np.ones((h, w, 2)))


def test_radiance_guide_stops_the_filter_at_a_shadow_edge_and_not_on_noise():
    """One surface (one normal, one albedo) lit 1.0 for x >= 16 and 0.1 left of it (a shadow
    edge), wide 4 px filters, noisy samples: the low-pass radiance guide keeps each side's
    samples on its side (much closer to the truth near the edge). On a flat, noisy image it
    changes little: the tolerance grows with the low-pass's own noise."""
    w, h = 32, 24
    rng, pix, px, right, grid, F, truth = _noisy_step(5, w, h)
    normal = np.broadcast_to([0.0, 0.0, 1.0], (h, w, 3))
    near = (slice(2, 22), slice(12, 20))
    rms = lambda a, t: float(np.sqrt(np.mean((a - t) ** 2)))
    plain = reconstruct(grid, F, 8.0, normal=normal, radiance_guide=False)
    guided = reconstruct(grid, F, 8.0, normal=normal)
    assert rms(guided[near], truth[near]) < 0.5 * rms(plain[near], truth[near])
    flat = SampleGrid.from_samples(px, (0.5 * (1 + 0.5 * rng.standard_normal(pix.size)))[:, None] * np.ones(3), pix, w, h)
    inner = (slice(4, 20), slice(4, 28))
    e_plain = rms(reconstruct(flat, F, 8.0, normal=normal, radiance_guide=False)[inner], 0.5)
    e_guided = rms(reconstruct(flat, F, 8.0, normal=normal)[inner], 0.5)
    assert e_guided < 1.3 * e_plain
    assert e_guided < 0.3 * rms(flat.box()[inner], 0.5)


def test_albedo_of_a_blurred_texture_is_filtered_too():
    """A texture blurred far below the pixel (each sample sees either albedo, 0.2 or 0.9, at
    random: a defocused checker), 4 samples per pixel, wide filters: the Albedo pass is noisy, and
    given the albedo's per-sample variance the reconstruction filters it like the radiance
    instead of putting its noise back."""
    rng = np.random.default_rng(4)
    w, h, spp = 32, 24, 4
    pix, px = _edge_samples(rng, w, h, spp, 0.0)
    alb = np.where(rng.random(pix.size) < 0.5, 0.2, 0.9)
    value = (alb * (1 + 0.1 * rng.standard_normal(pix.size)))[:, None] * np.ones(3)
    grid = SampleGrid.from_samples(px, value, pix, w, h)
    albedo = (np.bincount(pix, alb, w * h) / spp)[:, None] * np.ones(3)
    var = (np.bincount(pix, alb * alb, w * h) - spp * albedo[:, 0] ** 2) / (spp - 1)
    F = np.broadcast_to(np.eye(2) * 4.0, (h, w, 2, 2))
    out = reconstruct(grid, F, 8.0, albedo=albedo.reshape(h, w, 3),
                      albedo_var=(var[:, None] * np.ones(3)).reshape(h, w, 3))
    err = lambda a: np.mean((a - 0.55) ** 2)
    assert err(out) < 0.2 * err(grid.box())
    assert err(out) < 2.0 * err(reconstruct(grid, F, 8.0))


def test_albedo_stratification_keeps_independent_noise_and_discounts_resolved_edges():
    """Two sets of 24 samples in each pixel. Albedo drawn independently per sample (0.2 or 0.9:
    a texture finer than the strata): the sets' means differ as independent samples' would, and
    the factor keeps most of the per-sample variance. An edge at a random place in each pixel,
    the samples stratified across it: the means agree far better than var / n says, and the
    factor is ALBEDO_STRATIFIED."""
    rng = np.random.default_rng(3)
    w, h, n1, n2 = 24, 16, 24, 24
    p = w * h

    def factor(albedo_of):
        a1, a2 = albedo_of(n1), albedo_of(n2)
        var = np.concatenate([a1, a2], 1).var(1, ddof=1)
        sums = (a1.sum(1) + a2.sum(1))[:, None] * np.ones(3)
        first = (np.full(p, n1), a1.sum(1)[:, None] * np.ones(3))
        return albedo_stratification(np.full(p, n1 + n2), sums, first, var, w, h)

    iid = factor(lambda n: np.where(rng.random((p, n)) < 0.5, 0.2, 0.9))
    edge = rng.random(p)[:, None]
    resolved = factor(lambda n: np.where((np.arange(n) + rng.random((p, n))) / n < edge, 0.9, 0.2))
    assert iid.mean() > 0.8 and np.median(iid) > 0.95
    assert np.all((iid >= ALBEDO_STRATIFIED) & (iid <= 1.0))
    np.testing.assert_allclose(resolved, ALBEDO_STRATIFIED, rtol=1e-12)


def test_non_finite_albedo_inputs_leave_the_image_finite():
    """NaN and inf in the Albedo pass, its per-sample variance and its first-round sums (a broken
    texture): the reconstruction with the albedo's stratification stays finite everywhere."""
    rng = np.random.default_rng(4)
    w, h, spp = 16, 12, 8
    pix, px = _edge_samples(rng, w, h, spp, 0.0)
    grid = SampleGrid.from_samples(px, rng.random((pix.size, 3)), pix, w, h)
    albedo = rng.random((h, w, 3))
    albedo[2, 3] = np.nan
    var = 0.1 * rng.random((h, w, 3))
    var[4, 5, 1], var[5, 5] = np.nan, np.inf
    first_albedo = albedo.reshape(-1, 3) * 4
    first_albedo[7], first_albedo[8, 0] = np.nan, np.inf
    out = reconstruct(grid, np.broadcast_to(np.eye(2) * 2.0, (h, w, 2, 2)), 8.0, albedo=albedo, albedo_var=var,
                      first=(np.full(w * h, 4), 0.5 * grid.sums()), albedo_first=first_albedo)
    assert np.isfinite(out).all()


def test_elongated_wide_filters_keep_their_short_axis():
    """An 8 x 1 px filter (motion blur along x) over a vertical gradient: the block levels must
    resolve the 1 px axis (blocks sized by the long axis alone gave steps of about a row)."""
    rng = np.random.default_rng(7)
    h, w = 40, 64
    counts = rng.integers(1, 5, h * w)
    pixel = np.repeat(np.arange(h * w), counts)
    px = np.stack([pixel % w + rng.random(pixel.size), pixel // w + rng.random(pixel.size)], -1)
    grid = SampleGrid.from_samples(px, px[:, 1:2].copy(), pixel, w, h)      # value = image y
    got = gather(grid, np.broadcast_to(np.diag([64.0, 1.0]), (h, w, 2, 2)))[..., 0]
    err = np.abs(got - (np.arange(h) + 0.5)[:, None])[8:-8, 18:-18]
    assert err.mean() < 0.2 and err.max() < 0.5


def test_radiance_guide_survives_a_huge_firefly():
    """A firefly among tiny variances: the guide's box sums lose the small variances to round-off
    (negative without the clamp, which could flip the tolerance's sign and overflow the weights).
    The tolerance stays at least RADIANCE_GUIDE_STD, and a reconstruction with a 3e15 sample stays
    finite and, far from it, close to 1."""
    from core.reconstruct import RADIANCE_GUIDE_STD, _guides
    rng = np.random.default_rng(0)
    w, h = 64, 48
    vsum = rng.random(w * h) * 1e-6
    vsum[:4 * w] = 0.0
    vsum[5 * w + 5] = 1e15 * np.pi
    _, (t,) = _guides(None, np.zeros((w * h, 3)), np.full(w * h, 8), vsum, w, h)
    assert np.all(t > 0) and t.max() <= 1.0 / RADIANCE_GUIDE_STD ** 2
    spp = 4
    pix = np.repeat(np.arange(w * h), spp)
    px = np.stack([pix % w, pix // w], -1) + rng.random((pix.size, 2))
    value = (1.0 + 1e-3 * rng.standard_normal(pix.size))[:, None] * np.ones(3)
    value[(5 * w + 5) * spp] = 1e15 * np.pi
    grid = SampleGrid.from_samples(px, value, pix, w, h)
    F = np.broadcast_to(np.eye(2) * 36.0, (h, w, 2, 2))
    out = reconstruct(grid, F, 8.0, normal=np.broadcast_to([0.0, 0.0, 1.0], (h, w, 3)))
    assert np.all(np.isfinite(out))
    assert np.abs(out[20:, 20:] - 1.0).max() < 0.01


def test_level_choice_keeps_a_winning_wide_level_and_mixes_narrower_winners():
    # three levels (widest first) agreeing to 0.1 (no bias beyond the noise margin at the wide
    # level, 0.01 of squared bias at the two wider ones); per pixel variances decide (rows within
    # two of the change of variances see both in their 3 x 3 bias and error boxes: not checked)
    h, w = 8, 7
    L = np.ones((3, h * w, 1))
    L[2] += 0.1
    V = np.empty((3, h, w))
    V[:, :4] = np.array([0.05, 1.0, 2.0])[:, None, None]     # the wide level wins: kept alone
    V[:, 4:] = np.array([1.0, 8.0, 0.5])[:, None, None]      # the box wins: mixed with the wide level
    out = _least_error(L, V.reshape(3, -1), w, h)[:, 0].reshape(h, w)
    np.testing.assert_array_equal(out[:3], 1.0)
    err = np.array([1.0 + 0.01, 8.0 + 0.01, 0.5])
    wt = (err.min() / err) ** LEVEL_WEIGHT_POWER
    assert wt[1] < LEVEL_WEIGHT_CUT < wt[0] < 1.0        # one level mixed in, one left out
    wt[1] = 0.0
    np.testing.assert_allclose(out[6:], (wt @ np.array([1.0, 1.0, 1.1])) / wt.sum(), rtol=1e-12)
    assert 1.0 < out[7, 0] < 1.1


def test_level_choice_stays_finite_around_a_pixel_with_non_finite_variances():
    # a pixel whose level variances are all inf or NaN (an overflowed sum): the error box must not
    # carry them into its neighbours' choice (it would give NaN weights there), nor into its own
    h, w = 6, 7
    L = 1.0 + 0.01 * np.random.default_rng(1).random((3, h * w, 1))
    V = np.full((3, h * w), 1e-3)
    V[:, 3 * w + 3] = np.inf
    V[1, 2 * w + 5] = np.nan
    out = _least_error(L, V, w, h)
    assert np.all(np.isfinite(out)) and np.all((out >= 1.0) & (out <= 1.01))


def test_wide_filters_interpolated_between_gathered_pixels_stop_at_a_guide_edge():
    # std 8 px filters (block level 2): odd pixels take the gathered even-even pixels around them,
    # and the normal guide keeps those on the pixel's side of a silhouette between x = 15 and 16
    rng = np.random.default_rng(14)
    h, w = 24, 36
    counts = rng.integers(1, 4, h * w)
    x = np.arange(h * w) % w
    truth = np.where(x >= 16, 1.0, 0.2)
    data = np.stack([truth * counts, counts], -1).astype(np.float64)
    c = np.broadcast_to(np.eye(2) * 64.0, (h * w, 2, 2))
    assert (_levels(_filter_rows(c)) == 2).all()
    normal = np.zeros((h * w, 3))
    normal[:, 2] = x < 16
    normal[:, 0] = x >= 16
    guide = (normal, [1.0 / NORMAL_STD ** 2] * 3)
    skip = _interpolated(np.ones(h * w, bool), w, h, (normal.T, guide[1]))[0]   # guide rows (G, P)
    odd = (x % 2 == 1) | ((np.arange(h * w) // w) % 2 == 1)
    assert not skip[~odd].any() and skip[odd].mean() > 0.9
    (mean, _), = _gather_levels(data, np.zeros((h * w, 1)), w, h, [_filter_rows(c)], guide)
    np.testing.assert_allclose(mean[:, 0], truth, atol=1e-6)
    (blurred, _), = _gather_levels(data, np.zeros((h * w, 1)), w, h, [_filter_rows(c)])
    assert np.abs(blurred[:, 0] - truth).max() > 0.1                  # without the guide: blurred


def test_wide_level0_footprints_of_the_widest_filters_interpolate_between_even_pixels():
    """fine_subsampled=1 (reconstruct's widest filters): level-0 footprints of effective radius
    above SUBSAMPLE_RADIUS are gathered at even x and y only, the other pixels interpolating them
    bilinearly; smaller footprints and the even pixels keep the exact gather."""
    from core.reconstruct import SUBSAMPLE_RADIUS, _effective_radius
    rng = np.random.default_rng(15)
    h, w = 20, 24
    counts = rng.integers(1, 5, h * w)
    y, x = np.divmod(np.arange(h * w), w)
    data = np.stack([np.sin(x / 5.0) * counts + 0.05 * rng.standard_normal(h * w), counts], -1)
    c = np.where((x < 12)[:, None, None], np.eye(2) * 1.7 ** 2, np.eye(2) * 0.9 ** 2)  # r_eff 3.4 and 1.8
    wide = _effective_radius(_filter_rows(c)) > SUBSAMPLE_RADIUS
    assert (_levels(_filter_rows(c)) == 0).all() and wide.any() and not wide.all()
    vs = np.zeros((h * w, 1))
    (exact, _), = _gather_levels(data, vs, w, h, [_filter_rows(c)])
    (fine, _), = _gather_levels(data, vs, w, h, [_filter_rows(c)], fine_subsampled=1)
    kept = ~wide | ((x % 2 == 0) & (y % 2 == 0))
    np.testing.assert_allclose(fine[kept], exact[kept], rtol=1e-12)
    inner = wide & ~kept & (x < 10) & (y < h - 2)        # all four corners gathered, wide
    g = exact[:, 0].reshape(h, w)
    x0, y0 = x[inner] - x[inner] % 2, y[inner] - y[inner] % 2
    fx, fy = (x[inner] % 2) / 2.0, (y[inner] % 2) / 2.0
    bilinear = ((1 - fx) * (1 - fy) * g[y0, x0] + fx * (1 - fy) * g[y0, x0 + 2] + (1 - fx) * fy * g[y0 + 2, x0]
                + fx * fy * g[y0 + 2, x0 + 2])
    np.testing.assert_allclose(fine[inner, 0], bilinear, rtol=1e-12)
    assert np.abs(fine[inner, 0] - exact[inner, 0]).max() < 0.05     # a smooth field (amplitude 1): close


def test_bias_of_a_bright_neighbour_weighs_by_its_relative_size():
    # levels widest first; a dark unbiased region (columns 0-3) next to a bright region whose
    # levels disagree (bias): the dark pixels beside it still take low-variance levels (its
    # bias counted relative to the bright level, not in absolute terms), not their noisy box
    # (0.099, which would pull them below 0.1)
    h, w = 6, 8
    L = np.empty((3, h, w, 1))
    V = np.empty((3, h, w))
    L[:, :, :4, 0] = np.array([0.1, 0.101, 0.099])[:, None, None]
    L[:, :, 4:, 0] = np.array([10.0, 10.5, 11.0])[:, None, None]
    V[:, :, :4] = np.array([1e-6, 1e-5, 1e-2])[:, None, None]
    V[:, :, 4:] = np.array([1e-4, 1e-3, 1e-2])[:, None, None]
    out = _least_error(L.reshape(3, -1, 1), V.reshape(3, -1), w, h).reshape(h, w)
    np.testing.assert_array_equal(out[:, :2], 0.1)                 # away from it: the wide level
    beside = out[:, 2:4]                                           # the wide and the middle level
    assert np.all((beside > 0.1) & (beside <= 0.101 * (1 + 1e-12)))
    assert np.all(out[:, 3] > 0.1005)                              # right beside it: mostly the middle
    assert np.all(out[:, 4:] > 10.5)                               # the biased side: narrower


def test_levels_gathered_on_threads_give_the_same_image():
    rng = np.random.default_rng(8)
    grid, *_ = _random_grid(rng, 12, 16, max_count=6)
    F = np.broadcast_to(np.diag([9.0, 2.0]), (12, 16, 2, 2)).copy()
    albedo = rng.uniform(0.2, 0.9, (12, 16, 3))
    one = reconstruct(grid, F, 8.0, albedo=albedo)
    two = reconstruct(grid, F, 8.0, albedo=albedo, workers=2)
    np.testing.assert_array_equal(one, two)


def test_pieces_and_bands_give_the_same_image_bit_for_bit(monkeypatch):
    """The reconstruction's pieces (setup and interpolation chunks, level-choice bands) only bound
    its temporaries: tiny ones give the image of the default ones, on one worker and on two with
    many parts arriving out of order (small level-0 chunks, which change the order of additions)."""
    import core.reconstruct as R
    monkeypatch.setattr(R, "LEVEL0_CHUNK", 16)
    rng = np.random.default_rng(21)
    h, w = 30, 26
    grid, *_ = _random_grid(rng, h, w, max_count=6)
    F = _random_filters(rng, h, w, smax=6.0)            # level 0 to block level 2, interpolated pixels
    assert _levels(_filter_rows(F)).max() >= 2
    albedo = rng.uniform(0.2, 0.9, (h, w, 3))
    normal = rng.normal(size=(h, w, 3))
    whole = reconstruct(grid, F, 8.0, albedo=albedo, normal=normal)
    for name, value in (("SETUP_CHUNK", 7), ("INTERP_CHUNK", 5), ("LEVEL_BAND_PIXELS", 40)):
        monkeypatch.setattr(R, name, value)
    for workers in (1, 2):
        np.testing.assert_array_equal(reconstruct(grid, F, 8.0, albedo=albedo, normal=normal, workers=workers), whole)


def test_a_large_image_in_bands_gives_the_whole_images_numbers(monkeypatch):
    """Above BAND_PIXELS the image is reconstructed band by band with halo rows: the same numbers
    as in one piece (to round-off: the level-0 chunks start elsewhere, so additions come in
    another order), also where a band alone would not have chosen blocks (wide filters in the top
    rows, a few below), on one worker and on two; progress rises to 1 over the bands, and a
    cancel is asked between them."""
    import core.reconstruct as R
    rng = np.random.default_rng(23)
    h, w = 150, 24
    grid, *_ = _random_grid(rng, h, w, max_count=6)
    F = _random_filters(rng, h, w, smax=1.0)
    F[:60] = _random_filters(rng, 60, w, smax=8.0)      # block levels up to 2 (4 x 4 blocks)
    F[130:140:5, 5:20:6] = np.diag([40.0, 30.0])         # a few wide ones among the narrow
    albedo = rng.uniform(0.2, 0.9, (h, w, 3))
    normal = rng.normal(size=(h, w, 3))
    whole = reconstruct(grid, F, 8.0, albedo=albedo, normal=normal)
    plain = reconstruct(grid, F, 8.0)
    monkeypatch.setattr(R, "BAND_PIXELS", 20 * w)
    blocks, rows, halo = R._band_plan(F, 8.0, w, h)
    assert blocks[0] and rows < h and halo % 4 == 0 and rows % 4 == 0
    low = _filter_rows(F[(h - 1) // rows * rows - halo:])     # the last band's filters, halo rows too
    assert 0 < np.count_nonzero(_levels(low)) and not R._uses_blocks(np.count_nonzero(_levels(low)), low.shape[1])
    calls = []
    spy = R._image_parts
    monkeypatch.setattr(R, "_image_parts", lambda *a: calls.append(a[0].height) or spy(*a))
    for workers in (1, 2):
        seen = []
        banded = reconstruct(grid, F, 8.0, albedo=albedo, normal=normal, workers=workers, progress=seen.append)
        np.testing.assert_allclose(banded, whole, rtol=1e-12, atol=1e-15)
        assert seen == sorted(seen) and seen[-1] == 1.0
    np.testing.assert_allclose(reconstruct(grid, F, 8.0), plain, rtol=1e-12, atol=1e-15)
    assert len(calls) == 3 * -(-h // rows) and max(calls) < h
    first = (grid.counts // 2, grid.sums() * 0.4)
    with monkeypatch.context() as m:
        m.setattr(R, "BAND_PIXELS", h * w)
        one = reconstruct(grid, F, 8.0, albedo=albedo, normal=normal, first=first)
    np.testing.assert_allclose(reconstruct(grid, F, 8.0, albedo=albedo, normal=normal, first=first), one,
                               rtol=1e-12, atol=1e-15)
    calls.clear()
    seen = []
    with pytest.raises(R.Cancelled):      # a cancel once the first band is in: no further band
        reconstruct(grid, F, 8.0, albedo=albedo, cancel=lambda: 1.0 / 3 in seen, progress=seen.append)
    assert len(calls) == 1


def _split_sets(rng, n_px, n, stratified):
    """Counts, sums and per-sample variances of n_px pixels, each with two sets of n samples of
    an edge at a random place across the pixel (value 1 left of it): jittered (``stratified``)
    or independent uniform positions; and the first set's (counts, sums)."""
    edge = rng.uniform(0.2, 0.8, n_px)
    def one_set():
        x = (np.arange(n) + rng.random((n_px, n))) / n if stratified else rng.random((n_px, n))
        return (x < edge[:, None]).astype(np.float64)
    a, b = one_set(), one_set()
    both = np.concatenate([a, b], 1)
    counts = np.full(n_px, 2 * n)
    sums = np.repeat(both.sum(1)[:, None], 3, 1)
    sq = np.repeat((both * both).sum(1)[:, None], 3, 1)
    var = SampleGrid.from_moments(counts, sums, sq, n_px, 1).sample_variance()
    return counts, sums, var, (np.full(n_px, n), np.repeat(a.sum(1)[:, None], 3, 1))


def test_stratified_noise_sees_what_stratification_gains():
    """The factor on the variances is about 1 for independent samples and far below it for
    stratified ones of an edge (the mean's error falls as n^-1.5): the difference of the two sets'
    means measures the noise of a pixel's mean as it is."""
    from core.reconstruct import stratified_noise
    rng = np.random.default_rng(31)
    w, h, n = 30, 20, 16
    for stratified, lo, hi in ((False, 0.7, 1.0), (True, 0.0, 0.35)):
        counts, sums, var, first = _split_sets(rng, w * h, n, stratified)
        k = stratified_noise(counts, sums, first, var, None, w, h)
        assert lo <= np.median(k) <= hi, (stratified, np.median(k))
    only_first = (counts, sums)                         # no second set anywhere: no measure, 1
    np.testing.assert_array_equal(stratified_noise(counts, sums, only_first, var, None, w, h), 1.0)


def test_two_sets_that_agree_keep_the_pixels_own_means():
    """Two sets of samples with the same mean in every pixel measure no noise in the pixels'
    means: the reconstruction keeps each pixel's own mean (the box level), and so does the
    demodulated radiance E with the Albedo pass; without ``first`` the same samples' variance has
    it filter."""
    rng = np.random.default_rng(32)
    h, w = 16, 18
    grid, *_ = _random_grid(rng, h, w, max_count=6)
    counts, sums = grid.counts, grid.sums()
    twice = SampleGrid.from_moments(2 * counts, 2 * sums, 2 * grid.square_sums(), w, h)
    F = _random_filters(rng, h, w, smax=4.0)
    albedo = rng.uniform(0.2, 0.9, (h, w, 3))
    seen = (counts > 0).reshape(h, w)
    box = twice.box()
    out = reconstruct(twice, F, 8.0, first=(counts, sums))
    np.testing.assert_allclose(out[seen], box[seen], rtol=1e-9)
    assert np.abs(reconstruct(twice, F, 8.0) - box).max() > 0.05
    E, _ = reconstruct_parts(twice, F, 8.0, albedo, first=(counts, sums))
    np.testing.assert_allclose(E[seen], (box / albedo)[seen], rtol=1e-9)
    assert np.abs(reconstruct_parts(twice, F, 8.0, albedo)[0] - box / albedo).max() > 0.05


def test_ordered_sums_add_parts_in_their_order_whatever_their_arrival():
    from core.reconstruct import _OrderedSums
    rng = np.random.default_rng(22)
    p = 50
    data, vs = rng.random((p, 3)), rng.random((p, 1))
    own = rng.random(p) < 0.7
    parts = [[("span", int(lo), [rng.normal(size=20) * 10.0 ** rng.integers(-8, 8) for _ in range(4)])]
             for lo in rng.integers(0, 30, 12)]
    in_order, shuffled = _OrderedSums(data, vs, own), _OrderedSums(data, vs, own)
    for i, part in enumerate(parts):
        in_order.add(i, part)
    for i in rng.permutation(len(parts)):
        shuffled.add(int(i), parts[i])
    np.testing.assert_array_equal(shuffled.buf, in_order.buf)
    expected = np.concatenate([data, vs], 1) * own[:, None]
    for part in parts:
        (_, lo, cols), = part
        for c, col in enumerate(cols):
            expected[lo:lo + col.size, c] += col
    np.testing.assert_array_equal(in_order.buf, expected)


def test_channel_mean_is_numpys_mean_bit_for_bit():
    from core.reconstruct import _channel_mean
    rng = np.random.default_rng(31)
    for shape in [(50, 1), (50, 2), (50, 3), (7, 9, 3), (40, 7), (40, 8), (40, 11)]:
        for scale in (1.0, 1e-300, 1e300):
            a = rng.normal(size=shape) * scale
            np.testing.assert_array_equal(_channel_mean(a), np.mean(a, axis=-1))
            np.testing.assert_array_equal(_channel_mean(a[..., ::2]), np.mean(a[..., ::2], axis=-1))


@pytest.mark.parametrize("workers", [1, 2])
def test_cancel_stops_the_gathers_and_an_unused_cancel_changes_nothing(monkeypatch, workers):
    """``cancel`` is asked on the calling thread only, between the gather's parts (and while it
    waits for them): once it says so, Cancelled is raised; a cancel that never fires leaves the
    image bit for bit. ``progress`` follows the filter images' gathers, on that thread too; the
    level choice after them asks the cancel as well."""
    import threading

    import core.reconstruct as R
    monkeypatch.setattr(R, "LEVEL0_CHUNK", 16)      # many parts
    rng = np.random.default_rng(23)
    h, w = 30, 26
    grid, *_ = _random_grid(rng, h, w, max_count=6)
    F = _random_filters(rng, h, w, smax=6.0)
    albedo, normal = rng.uniform(0.2, 0.9, (h, w, 3)), rng.normal(size=(h, w, 3))
    caller = threading.get_ident()
    asked = []

    def never():
        asked.append(threading.get_ident())
        return False
    told = []
    image = reconstruct(grid, F, 8.0, albedo=albedo, normal=normal, workers=workers, cancel=never,
                        progress=lambda f: told.append((threading.get_ident(), f)))
    np.testing.assert_array_equal(image, reconstruct(grid, F, 8.0, albedo=albedo, normal=normal, workers=workers))
    assert len(asked) >= 3 and set(asked) == {caller}
    # progress after each of the three filter images' gathers, on the calling thread
    np.testing.assert_allclose([f for _, f in told], np.array([1, 2, 3]) / 3 * R.GATHER_SHARE)
    assert {t for t, _ in told} == {caller}

    def second_time():
        asked.append(threading.get_ident())
        return len(asked) > 1
    asked.clear()
    with pytest.raises(R.Cancelled):
        reconstruct(grid, F, 8.0, albedo=albedo, normal=normal, workers=workers, cancel=second_time)
    assert len(asked) == 2 and set(asked) == {caller}
    # a cancel once the gathers are done: the level choice asks it too
    told.clear()
    with pytest.raises(R.Cancelled):
        reconstruct(grid, F, 8.0, albedo=albedo, normal=normal, workers=workers,
                    cancel=lambda: len(told) == 3, progress=lambda f: told.append(f))
    assert len(told) == 3

import numpy as np
import pytest

from core.sampling import grid_shape, shutter_time, stratified_samples


def _strata_ok(values, n):
    """Every one of the n strata of [0, 1) holds exactly one value."""
    return np.array_equal(np.sort(np.floor(values * n).astype(int)), np.arange(n))


def _jittered_ok(u, v, n):
    """The n points (u, v) in [0, 1)^2 are a multi-jittered set on grid_shape(n)'s m x k grid: at
    most one per cell and per 1/(m k) stratum of each axis, exactly one where m k = n."""
    (m,), (k,) = grid_shape([n])
    cells = np.floor(u * m).astype(int) * k + np.floor(v * k).astype(int)
    distinct = lambda x: np.unique(x).size == n  # noqa: E731
    if m * k == n:
        return _strata_ok(u, n) and _strata_ok(v, n) and np.array_equal(np.sort(cells), np.arange(n))
    return n < m * k < n + m and distinct(cells) and distinct(np.floor(u * m * k)) and distinct(np.floor(v * m * k))


@pytest.mark.parametrize("n", [1, 2, 3, 4, 6, 7, 9, 12, 16, 30])
def test_each_dimension_is_stratified_per_pixel(n):
    rng = np.random.default_rng(n)
    s = stratified_samples([n, n], [5, 17], 8, rng)
    assert len(s) == 2 * n
    for k, pix in enumerate((5, 17)):
        sl = slice(k * n, (k + 1) * n)
        assert np.all(s.pixel[sl] == pix)
        fx, fy = s.px[sl, 0] - pix % 8, s.px[sl, 1] - pix // 8
        assert np.all((fx >= 0) & (fx < 1) & (fy >= 0) & (fy < 1))
        assert _jittered_ok(fx, fy, n) and _jittered_ok(s.lens[sl, 0], s.lens[sl, 1], n)
        assert _strata_ok(s.time[sl], n)


def test_pixel_area_is_stratified_in_2d_cells():
    s = stratified_samples([16], [0], 4, np.random.default_rng(3))
    cells = np.floor(s.px * 4).astype(int)
    assert len({(a, b) for a, b in cells}) == 16
    lens_cells = np.floor(s.lens * 4).astype(int)
    assert len({(a, b) for a, b in lens_cells}) == 16


def test_variable_counts_grouped_in_order_and_reproducible():
    counts = np.array([3, 0, 5, 1])
    pix = np.array([10, 11, 2, 7])
    a = stratified_samples(counts, pix, 4, np.random.default_rng(9))
    b = stratified_samples(counts, pix, 4, np.random.default_rng(9))
    c = stratified_samples(counts, pix, 4, np.random.default_rng(10))
    assert a.pixel.tolist() == [10] * 3 + [2] * 5 + [7]
    np.testing.assert_array_equal(a.px, b.px)
    np.testing.assert_array_equal(a.time, b.time)
    assert not np.array_equal(a.px, c.px)
    assert np.all(np.floor(a.px[:, 0]) == a.pixel % 4) and np.all(np.floor(a.px[:, 1]) == a.pixel // 4)


def test_inactive_dims_are_fixed_not_random():
    dims = np.array([True, True, False, False, False])
    s = stratified_samples([8, 8], [0, 1], 2, np.random.default_rng(0), dims)
    assert np.all(s.lens == 0.5) and np.all(s.time == 0.5)
    only_t = stratified_samples([8], [0], 2, np.random.default_rng(0), [True, True, False, False, True])
    assert np.all(only_t.lens == 0.5) and _strata_ok(only_t.time, 8)


def test_empty_request():
    s = stratified_samples(np.zeros(0, int), np.zeros(0, int), 4, np.random.default_rng(0))
    assert len(s) == 0 and s.px.shape == (0, 2)
    with pytest.raises(ValueError):
        stratified_samples([-1], [0], 4, np.random.default_rng(0))


def test_stratified_estimate_beats_random_on_smooth_integrand():
    # integral of x*y*u*t over the unit hypercube is 1/16; stratification lowers the variance
    rng = np.random.default_rng(1)
    n, pixels = 16, 400
    s = stratified_samples(np.full(pixels, n), np.zeros(pixels, int), 1, rng)
    f = s.px[:, 0] * s.px[:, 1] * s.lens[:, 0] * s.time
    est = f.reshape(pixels, n).mean(axis=1)
    r = rng.random((pixels * n, 4))
    est_random = np.prod(r, axis=1).reshape(pixels, n).mean(axis=1)
    assert abs(est.mean() - 1 / 16) < 3 * est.std() / np.sqrt(pixels)
    assert est.var() < 0.5 * est_random.var()


def test_shutter_time_box_is_identity_and_curve_is_its_inverse_cdf():
    u = np.linspace(0, 1, 101)
    np.testing.assert_allclose(shutter_time(u, [1.0, 1.0]), u, atol=1e-12)
    np.testing.assert_allclose(shutter_time(u, [2.0, 2.0, 2.0]), u, atol=1e-12)
    # triangle curve 0 -> 1 -> 0: CDF(t) = 2 t^2 for t < 1/2
    t = shutter_time(u, [0.0, 1.0, 0.0])
    lo = u <= 0.5
    np.testing.assert_allclose(2 * t[lo] ** 2, u[lo], atol=1e-12)
    np.testing.assert_allclose(1 - 2 * (1 - t[~lo]) ** 2, u[~lo], atol=1e-12)
    # a histogram of mapped uniforms follows the (linear ramp) density
    ramp = shutter_time(np.random.default_rng(0).random(200000), [0.0, 1.0])
    hist, _ = np.histogram(ramp, bins=10, range=(0, 1), density=True)
    np.testing.assert_allclose(hist, 2 * (np.arange(10) + 0.5) / 10, rtol=0.05)


def test_shutter_time_skips_closed_parts_of_the_curve():
    t = shutter_time(np.linspace(0, 1, 1001), [0.0, 0.0, 1.0, 1.0, 0.0, 0.0])
    assert t.min() >= 0.2 - 1e-12 and t.max() <= 0.8 + 1e-12  # support of the ramps
    assert np.all(np.isfinite(t)) and np.all(np.diff(t) >= -1e-15)
    with pytest.raises(ValueError):
        shutter_time([0.5], [0.0, 0.0])


@pytest.mark.parametrize("n,k", [(1, 1), (4, 1), (7, 1), (16, 1), (3, 2), (9, 4)])
def test_light_and_bsdf_dims_are_stratified_per_pixel(n, k):
    s = stratified_samples([n, n], [5, 17], 8, np.random.default_rng(n + 10 * k), light_samples=k)
    assert s.light.shape == (2 * n, k, 3) and s.bsdf.shape == (2 * n, 3)
    for p in range(2):
        light = s.light[p * n:(p + 1) * n].reshape(-1, 3)  # the pixel's n * k light samples
        bsdf = s.bsdf[p * n:(p + 1) * n]
        assert _jittered_ok(light[:, 0], light[:, 1], n * k) and _strata_ok(light[:, 2], n * k)
        assert _jittered_ok(bsdf[:, 0], bsdf[:, 1], n) and _strata_ok(bsdf[:, 2], n)
    # the camera dims are unchanged by asking for light samples
    a = stratified_samples([n], [0], 1, np.random.default_rng(1))
    b = stratified_samples([n], [0], 1, np.random.default_rng(1), light_samples=k)
    np.testing.assert_array_equal(a.px, b.px)
    np.testing.assert_array_equal(a.time, b.time)


def test_light_and_bsdf_dims_with_variable_counts_and_decorrelated_from_the_pixel():
    counts = np.array([3, 0, 5, 12])
    s = stratified_samples(counts, np.array([1, 2, 3, 4]), 4, np.random.default_rng(2), light_samples=2)
    starts = np.concatenate([[0], np.cumsum(counts)])
    for i, n in enumerate(counts):
        sl = slice(starts[i], starts[i + 1])
        light = s.light[sl].reshape(-1, 3)
        assert _jittered_ok(light[:, 0], light[:, 1], 2 * n) and _strata_ok(s.bsdf[sl, 2], n)
    # pooled over many pixels, the shading dims are uncorrelated with the pixel position
    many = stratified_samples(np.full(500, 16), np.zeros(500, int), 1, np.random.default_rng(3))
    cols = [many.px[:, 0], many.px[:, 1], many.light[:, 0, 0], many.light[:, 0, 1], many.light[:, 0, 2],
            many.bsdf[:, 0], many.bsdf[:, 1], many.bsdf[:, 2]]
    corr = np.corrcoef(np.stack(cols))
    assert np.abs(corr - np.eye(len(cols))).max() < 0.05  # 8000 samples: noise ~ 0.011


@pytest.mark.parametrize("length", [1, 2, 3, 4, 5, 7, 8, 255, 256, 257, 65535, 65536, 65537, 100000])
def test_permutations_are_bijective_and_the_narrow_hash_equals_the_32_bit_one(length):
    from core.sampling import _Layout, _permutation_batch, _permute, _permute_round, _round_keys
    rng = np.random.default_rng(length)
    i = np.arange(length, dtype=np.uint32)
    seeds = rng.integers(0, 2 ** 32, 3, dtype=np.uint32)
    # the batch of several permutations (as the mixed-count path builds them) gives the same ones
    keys = seeds[:, None] * np.array([1, 7, 11], np.uint32)  # (3 tables, 3 pixels)
    layout = _Layout(np.array([length, 3, length]))
    batch = _permutation_batch([(layout, keys)])[0]
    for t, seed in enumerate(seeds):
        x = _permute(i, np.uint32(length), np.full(length, seed, np.uint32))
        assert x.dtype == np.uint32 and np.array_equal(np.sort(x), i)
        for p, n in enumerate((length, 3, length)):
            want = _permute(np.arange(n, dtype=np.uint32), np.uint32(n), np.full(n, keys[t, p], np.uint32))
            np.testing.assert_array_equal(batch[t, layout.base[p] + np.arange(n) * layout.stride[p]], want)
    # the hash in uint8 / uint16 keeps exactly the low bits of the uint32 hash
    w = np.uint32((1 << max(length - 1, 1).bit_length()) - 1)
    p = rng.integers(0, 2 ** 32, length, dtype=np.uint32)
    wide = _permute_round(i.copy(), w, _round_keys(p, np.uint32))
    for dt in (np.uint8, np.uint16):
        if w <= np.iinfo(dt).max:
            narrow = _permute_round(i.astype(dt), w.astype(dt), _round_keys(p, dt))
            np.testing.assert_array_equal(narrow.astype(np.uint32), wide)


def test_without_shading_dims_the_camera_dims_are_the_same_and_light_bsdf_absent():
    """shading=False skips only the light/BSDF sets: the camera dims drawn before them match."""
    counts, pix = np.array([4, 9, 1]), np.array([3, 0, 5])
    full = stratified_samples(counts, pix, 4, np.random.default_rng(4))
    bare = stratified_samples(counts, pix, 4, np.random.default_rng(4), shading=False)
    assert bare.light is None and bare.bsdf is None
    for name in ("px", "lens", "time", "pixel"):
        np.testing.assert_array_equal(getattr(bare, name), getattr(full, name))


@pytest.mark.parametrize("k", [1, 3])
def test_mixed_counts_give_every_pixel_a_stratified_set(k):
    """Counts that differ between pixels (the adaptive renderer's calls): every pixel's samples are
    multi-jittered over pixel, lens, BSDF and light squares (one per grid cell and per 1/n
    stratum of each axis) and Latin-hypercube in time, lobe and light choice."""
    counts = np.array([1, 2, 3, 7, 33, 200, 0, 16, 5, 64, 31, 300])
    pix = np.arange(counts.size) * 3 + 1
    s = stratified_samples(counts, pix, 5, np.random.default_rng(21), curve=None, light_samples=k)
    starts = np.concatenate([[0], np.cumsum(counts)])
    assert len(s) == counts.sum() and s.light.shape == (counts.sum(), k, 3)
    for p, n in enumerate(counts):
        sl = slice(starts[p], starts[p + 1])
        assert np.all(s.pixel[sl] == pix[p])
        fx, fy = s.px[sl, 0] - pix[p] % 5, s.px[sl, 1] - pix[p] // 5
        if n == 0:
            continue
        light = s.light[sl].reshape(-1, 3)
        for u, v in ((fx, fy), (s.lens[sl, 0], s.lens[sl, 1]), (s.bsdf[sl, 0], s.bsdf[sl, 1])):
            assert _jittered_ok(u, v, n)
        for vals in (s.time[sl], s.bsdf[sl, 2]):
            assert _strata_ok(vals, n)
        assert _jittered_ok(light[:, 0], light[:, 1], n * k) and _strata_ok(light[:, 2], n * k)


def test_mixed_counts_pair_the_dimensions_at_random():
    """Pooled over many pixels with differing counts, the dimensions of a sample are uncorrelated
    (the pairing permutations), and the same generator state gives the same samples."""
    counts = np.random.default_rng(5).integers(2, 40, 400)
    s = stratified_samples(counts, np.zeros(counts.size, int), 1, np.random.default_rng(6))
    again = stratified_samples(counts, np.zeros(counts.size, int), 1, np.random.default_rng(6))
    for name in ("px", "lens", "time", "light", "bsdf"):
        np.testing.assert_array_equal(getattr(s, name), getattr(again, name))
    cols = [s.px[:, 0], s.px[:, 1], s.lens[:, 0], s.lens[:, 1], s.time, s.light[:, 0, 0], s.light[:, 0, 1],
            s.light[:, 0, 2], s.bsdf[:, 0], s.bsdf[:, 1], s.bsdf[:, 2]]
    corr = np.corrcoef(np.stack(cols))
    assert np.abs(corr - np.eye(len(cols))).max() < 0.05  # 8000 samples: noise ~ 0.011


def test_mixed_counts_beyond_the_narrow_types():
    """Pixels of more than 2^16 samples beside small ones (32-bit permutations, strata)."""
    counts = np.array([70001, 3])
    s = stratified_samples(counts, np.array([0, 1]), 2, np.random.default_rng(8), shading=False)
    big = slice(0, 70001)
    assert _jittered_ok(s.px[big, 0], s.px[big, 1], 70001) and _jittered_ok(s.lens[big, 0], s.lens[big, 1], 70001)
    assert _strata_ok(s.time[big], 70001)
    assert _strata_ok(s.px[70001:, 0] - 1, 3) and _strata_ok(s.time[70001:], 3)


def test_permutation_batch_equals_permute_in_every_block_shape():
    """Blocks of many short columns (element-major, with the extra whole-block rounds), of few long
    columns (column by column), and of lengths <= 8 (the walked table) give ``_permute``'s
    permutations."""
    from core.sampling import _ROUNDS_FROM, _Layout, _permutation_batch, _permute
    rng = np.random.default_rng(12)
    lengths = np.concatenate([rng.integers(17, 33, _ROUNDS_FROM // 32 + 50),  # D = 32: many columns
                              rng.integers(1, 9, 300),  # tables
                              [100, 1000, 3000, 5000]])  # few long columns
    layout = _Layout(lengths)
    keys = rng.integers(0, 2 ** 32, (2, lengths.size), dtype=np.uint32)
    batch = _permutation_batch([(layout, keys)])[0]
    for t in range(2):
        for p in rng.choice(lengths.size, 200, replace=False).tolist() + list(range(lengths.size - 4, lengths.size)):
            n = int(lengths[p])
            want = _permute(np.arange(n, dtype=np.uint32), np.uint32(n), np.full(n, keys[t, p], np.uint32))
            np.testing.assert_array_equal(batch[t, layout.base[p] + np.arange(n) * layout.stride[p]], want)


def test_grid_shape_avoids_long_strips():
    """Divisor grids but for primes from STRIP_MIN on (1 x n strips): there the grid with the fewest
    empty cells (fewer than m) among the not too elongated ones; the table and the per-divisor
    paths agree."""
    m, k = grid_shape([0, 1, 2, 3, 4, 5, 7, 8, 11, 13, 16, 26, 27, 31, 32, 37, 64, 71, 72, 97, 127])
    assert list(zip(m.tolist(), k.tolist())) == [(1, 0), (1, 1), (1, 2), (1, 3), (2, 2), (1, 5), (1, 7), (2, 4),
                                                 (3, 4), (2, 7), (4, 4), (2, 13), (3, 9), (4, 8), (4, 8), (5, 8),
                                                 (8, 8), (8, 9), (8, 9), (7, 14), (8, 16)]
    n = np.random.default_rng(0).integers(0, 20000, 300)
    big = np.append(n, [10 ** 7, 10 ** 7 + 19])  # past the table: the loop over divisors (the second a prime)
    for counts in (n, big):
        m, k = grid_shape(counts)
        assert np.all(m * k >= counts) and np.all(m * k < counts + m)
        prime = (counts >= 11) & np.array([all(c % d for d in range(2, int(c ** 0.5) + 1)) for c in counts])
        assert np.all(m[prime] > 1) and np.all(k[prime] <= 4 * m[prime] + 1)
        assert np.all((m * k == counts)[~prime])
    np.testing.assert_array_equal(grid_shape(big)[0][:-2], grid_shape(n)[0])


@pytest.mark.parametrize("mixed", [False, True])
def test_a_grid_with_empty_cells_leaves_each_cell_empty_as_often(mixed):
    """11 samples on the 3 x 4 grid: over many pixels every cell holds a sample 11/12 of the time (the
    choice of cells is random per pixel, so the estimate stays unbiased), for one count for every
    pixel and among differing counts."""
    pixels = 4000
    counts = np.full(pixels, 11) if not mixed else np.tile([11, 16], pixels)
    s = stratified_samples(counts, np.arange(counts.size), 100, np.random.default_rng(11), shading=False)
    own = np.repeat(counts == 11, counts)
    tol = 4 * np.sqrt(11 / 12 / 12 / pixels)
    for u, v in ((s.px[own] % 1.0).T, s.lens[own].T):
        share = np.bincount(np.floor(u * 3).astype(int) * 4 + np.floor(v * 4).astype(int), minlength=12) / pixels
        assert share.size == 12 and np.all(np.abs(share - 11 / 12) < tol)


def test_a_prime_count_is_stratified_in_2d():
    """31 samples (the divisor grid would be 1 x 31 strips, a Latin hypercube) integrate a pure 2D
    interaction sin(2 pi x) sin(2 pi y) with several times less variance than a Latin hypercube."""
    pixels, n = 2000, 31
    rng = np.random.default_rng(12)
    s = stratified_samples(np.full(pixels, n), np.zeros(pixels, int), 1, rng, shading=False)
    f = lambda x, y: np.sin(2 * np.pi * x) * np.sin(2 * np.pi * y)  # noqa: E731
    est = f(s.px[:, 0], s.px[:, 1]).reshape(pixels, n).mean(1)
    x = (rng.permuted(np.tile(np.arange(n), (pixels, 1)), axis=1) + rng.random((pixels, n))) / n
    y = (np.tile(np.arange(n), (pixels, 1)) + rng.random((pixels, n))) / n
    latin = f(x, y).mean(1)
    assert abs(est.mean()) < 4 * est.std() / np.sqrt(pixels)
    assert est.var() < 0.25 * latin.var()


def test_one_count_takes_the_batched_permutations_unless_small_or_a_power_of_two():
    """One count n for every pixel: _equal_samples' samples up to EQUAL_PATH_MAX and at powers of
    two (the covariance pass's 16 paths, uniform renders at 64 spp), _mixed_samples' otherwise."""
    from core.sampling import EQUAL_PATH_MAX, _equal_samples, _mixed_samples
    dims = np.ones(5, bool)
    for n in (1, 3, EQUAL_PATH_MAX, 8, 16, 64, 5, 12, 68):
        counts, pix = np.full(9, n), np.arange(9)
        got = stratified_samples(counts, pix, 4, np.random.default_rng(n), dims, light_samples=2)
        path = _equal_samples if n <= EQUAL_PATH_MAX or n & (n - 1) == 0 else _mixed_samples
        want = path(counts, pix, 4, np.random.default_rng(n), dims, None, 2, True)
        other = (_mixed_samples if path is _equal_samples else _equal_samples)(
            counts, pix, 4, np.random.default_rng(n), dims, None, 2, True)
        for name in ("px", "lens", "time", "light", "bsdf"):
            np.testing.assert_array_equal(getattr(got, name), getattr(want, name))
        assert not np.array_equal(got.px, other.px)          # the two paths draw differently

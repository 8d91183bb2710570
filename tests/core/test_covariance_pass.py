"""The covariance pass skips the chain of paths that cannot enter a pixel's eq. 21 average."""
import numpy as np
import pytest

import core.covariance_pass as covariance_pass
from core.build import SceneBuilder, look_at, plane_mesh, translate
from core.covariance_pass import CovarianceTracer
from core.occlusion_grid import OcclusionGrid
from core.settings import RenderSettings
from core.uniform import TraceContext

K = 4


@pytest.fixture(scope="module")
def spot_lit():
    """A floor lit by a narrow spot: most of it gets no light (zero-weight paths)."""
    b = SceneBuilder(16, 12)
    v, f, _ = plane_mesh(4, 4)
    b.mesh(v, f, b.material(specular_weight=0.3, roughness=0.3))
    b.spot_light((40, 40, 40), translate(0, 0, 3), 0.3)
    b.set_camera(look_at((0, -4, 3), (0, 0, 0)))
    scene = b.build()
    ctx = TraceContext(scene, RenderSettings())
    tracer = CovarianceTracer(ctx, OcclusionGrid.build(scene, 16, np.random.default_rng(0)))
    rng = np.random.default_rng(2)
    n = 400 * K
    px = rng.random((n, 2)) * [16, 12]
    yield tracer, px, rng.random((n, 2)), rng.random(n)
    ctx.accel.close()


def _needed(weight, hit):
    pos = weight > 0
    return hit & (pos | ~np.repeat(pos.reshape(-1, K).any(axis=1), K))


def test_zero_weight_paths_of_weighted_groups_are_not_traced(spot_lit):
    tracer, px, lens, time = spot_lit
    full = tracer.paths(px, lens, time, np.random.default_rng(7))
    grouped = tracer.paths(px, lens, time, np.random.default_rng(7), K)
    need = _needed(full[1], full[-1] >= 0)
    skipped = (full[-1] >= 0) & ~need
    assert skipped.sum() > 0.2 * px.shape[0] and need.sum() > 50
    np.testing.assert_array_equal(grouped[0][..., need], full[0][..., need])
    assert np.all(grouped[0][..., skipped] == 0) and np.any(full[0][..., skipped] != 0)
    for a, b in zip(grouped[1:], full[1:]):                 # weights, flags, objects: every path
        np.testing.assert_array_equal(a, b)
    # ... so the field of the pass is the same with the skipping switched off
    f1 = tracer.trace(np.arange(16 * 12), K, np.random.default_rng(3))
    keep = covariance_pass.SKIP_KEEP_MAX
    covariance_pass.SKIP_KEEP_MAX = 0.0
    try:
        f0 = tracer.trace(np.arange(16 * 12), K, np.random.default_rng(3))
    finally:
        covariance_pass.SKIP_KEEP_MAX = keep
    np.testing.assert_array_equal(f1.S, f0.S)
    np.testing.assert_array_equal(f1.weight, f0.weight)


def test_groups_whose_weighted_paths_fail_trace_the_skipped_ones(spot_lit, monkeypatch):
    tracer, px, lens, time = spot_lit
    full = tracer.paths(px, lens, time, np.random.default_rng(7))
    hit = full[-1] >= 0
    pos = full[1] > 0
    mixed = np.flatnonzero((pos & hit).reshape(-1, K).any(1) & (~pos & hit).reshape(-1, K).any(1))
    g = mixed[0]
    rows = np.arange(g * K, (g + 1) * K)
    calls = []
    real = tracer._trace_into

    def failing(X, h, q, *args):
        real(X, h, q, *args)
        if not calls:              # the weighted paths of group g come out non-finite
            X[..., h[q][np.isin(h[q], rows[pos[rows]])]] = np.nan
        calls.append(h[q])

    monkeypatch.setattr(tracer, "_trace_into", failing)
    grouped = tracer.paths(px, lens, time, np.random.default_rng(7), K)
    assert len(calls) == 2 and set(calls[1]) == set(rows[hit[rows] & ~pos[rows]])
    again = rows[hit[rows] & ~pos[rows]]
    np.testing.assert_array_equal(grouped[0][..., again], full[0][..., again])


@pytest.fixture
def moving_box():
    """A tracer over a floor, a glossy sphere and a box moving past them (paths on moving and still
    surfaces, in and out of the moving box's shadow)."""
    from core.build import box_mesh, rotate, sphere_mesh

    b = SceneBuilder(12, 8, motion_keys=2)
    b.mesh(*plane_mesh(8, 8)[:2], b.material(), xform=translate(0, 0, -0.5))
    v, f, _ = sphere_mesh(0.5, 16, 8)
    b.mesh(v, f, b.material(specular_weight=0.3, roughness=0.2), normals=v / 0.5)
    b.mesh(*box_mesh(0.4, 0.4, 0.4)[:2], b.material(),
           xform=[translate(0.8, -0.5, 0) @ rotate((0, 0, 1), 0.2), translate(1.4, -0.5, 0) @ rotate((0, 0, 1), 0.8)])
    b.rect_light((30, 30, 30), 2, 2, translate(0, -1, 4))
    b.set_camera(look_at((0, -5, 1), (0, 0, 0)), aperture_radius=0.1, focus_distance=3.0)
    scene = b.build()
    ctx = TraceContext(scene, RenderSettings())
    yield CovarianceTracer(ctx, OcclusionGrid.build(scene, 16, np.random.default_rng(0)))
    ctx.accel.close()


def test_still_rows_split_from_the_moving_ones_give_the_same_covariances(moving_box, monkeypatch):
    """Above MOVING_SPLIT of 5 x 5 rows the still rows run the 4 x 4 chain alone instead of with
    the whole set: the same covariances, bit for bit."""
    tracer = moving_box
    rng = np.random.default_rng(5)
    n = 2000
    args = rng.random((n, 2)) * [12, 8], rng.random((n, 2)), rng.random(n)
    seen = []
    real = tracer._chain
    monkeypatch.setattr(tracer, "_chain", lambda inp, dim: (seen.append((dim, inp["t"].size)), real(inp, dim))[1])
    runs = []
    for split in (0.0, 2.0):                 # always split, never split
        monkeypatch.setattr(covariance_pass, "MOVING_SPLIT", split)
        out = tracer.paths(*args, np.random.default_rng(7))
        runs.append((list(seen), out))
        seen.clear()
    (split_calls, split_out), (whole_calls, whole_out) = runs
    assert [d for d, _ in split_calls] == [4, 5] == [d for d, _ in whole_calls]
    (_, still), (_, moving) = split_calls
    assert still > 100 and moving > 100 and whole_calls[0][1] == still + moving   # the split: no row twice
    for a, b in zip(split_out, whole_out):
        np.testing.assert_array_equal(a, b)


def test_the_image_and_lens_block_does_not_need_the_time_row(moving_box, monkeypatch):
    """The (x, y, theta, phi) block of a chain is the same without the time row and column, which
    stay 0 where no motion reaches (no moving receiver, no moving occluder on either segment); a
    moving box makes both kinds of paths."""
    tracer = moving_box
    monkeypatch.setattr(covariance_pass, "MOVING_SPLIT", 2.0)     # one 4 x 4 chain over every row
    chains = []
    real = tracer._chain
    monkeypatch.setattr(tracer, "_chain", lambda inp, dim: (chains.append(inp), real(inp, dim))[1])
    rng = np.random.default_rng(5)
    n = 2000
    X, *_ = tracer.paths(rng.random((n, 2)) * [12, 8], rng.random((n, 2)), rng.random(n), rng)
    inp = chains[0]
    X4, X5 = real(inp, 4), real(inp, 5)
    moving = np.any(inp["v"] != 0, axis=0) | np.any(inp["w"] != 0, axis=0)
    behind = np.any(inp["V1"] != 0, axis=0) | np.any(inp["V2"] != 0, axis=0)   # the box's shadow
    assert 20 < moving.sum() and behind.sum() > 20 and (moving | behind).sum() < moving.size - 20
    moving |= behind
    np.testing.assert_array_equal(X4, X5[:4, :4])
    assert np.all(X5[4, :, ~moving] == 0) and np.all(X5[:, 4, ~moving] == 0)
    assert np.all(np.abs(X5[4, 4, moving]) > 0)
    hit = np.flatnonzero(np.isfinite(X).all(axis=(0, 1)) & np.any(X != 0, axis=(0, 1)))
    assert len(chains) == 2 and hit.size > 0.5 * n            # the moving ones traced again in full
    assert np.any(X[4, 4] != 0)


def test_the_textured_fraction_counts_the_paths_on_textured_materials():
    """CovarianceField.textured: 1 where a pixel's paths all hit a material with a diffuse
    texture, 0 on an untextured one and where they miss; per tile, as the other fractions."""
    b = SceneBuilder(16, 8)
    checker = (np.indices((8, 8)).sum(0) % 2)[..., None] * np.ones(3) * 0.6 + 0.2
    v, f, uv = plane_mesh(2, 2)
    b.mesh(v, f, b.material(diffuse_tex=b.texture(checker)), uvs=uv, xform=translate(-1, 0, 0))
    b.mesh(v, f, b.material(diffuse=(0.5, 0.5, 0.5)), uvs=uv, xform=translate(1, 0, 0))
    b.point_light((10, 10, 10), (0, 0, 2))
    b.set_camera(look_at((0, 0, 7.5), (0, 0, 0), up=(0, 1, 0)), sensor_mm=(36.0, 18.0))   # 0.34 m a pixel
    scene = b.build()
    ctx = TraceContext(scene, RenderSettings())
    try:
        tracer = CovarianceTracer(ctx, OcclusionGrid.build(scene, 16, np.random.default_rng(0)))
        field = tracer.trace(np.arange(16 * 8), 4, np.random.default_rng(1), tile=2)
    finally:
        ctx.accel.close()
    t = field.textured.reshape(8, 16)
    assert np.all((t >= 0) & (t <= 1))
    assert np.all(t[2:6, 4:8] == 1.0) and np.all(t[2:6, 8:12] == 0.0)    # the two planes' middles
    assert np.all(t[:, :2] == 0.0) and np.all(t[:, 14:] == 0.0)        # misses count 0
    assert np.all((t[:2, 2:8] > 0.0) & (t[:2, 2:8] < 1.0))            # tiles on the plane's edge

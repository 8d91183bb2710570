"""The uniform direct-lighting renderer: closed-form scenes, convergence, passes, region,
cancellation, and the hard cases that must never produce NaN."""
import time

import numpy as np
import pytest

from core import uniform
from core.build import SceneBuilder, box_mesh, look_at, plane_mesh, rotate, sphere_mesh, translate
from core.sampling import stratified_samples
from core.settings import RenderSettings


def _render(scene, spp=4, **kw):
    return uniform.render_uniform(scene, RenderSettings(mode="uniform", spp=spp, **kw), None, None)


def _relmse(x, ref):
    return float(np.mean((x - ref) ** 2 / (ref ** 2 + 1e-2)))


def _top_down(b, height=4.0, lens=50.0):
    b.set_camera(look_at((0, 0, height), (0, 0, 0), up=(0, 1, 0)), lens_mm=lens)


def test_white_world_over_a_lambert_plane_is_albedo_times_world():
    b = SceneBuilder(16, 12)
    m = b.material(diffuse=(0.5, 0.25, 0.75))
    v, f, uv = plane_mesh(100, 100)
    b.mesh(v, f, m)
    b.set_world((2.0, 2.0, 2.0))
    _top_down(b)
    img = _render(b.build(), spp=64).image
    np.testing.assert_allclose(img[..., :3].mean(axis=(0, 1)), [1.0, 0.5, 1.5], rtol=0.01)
    assert np.all(img[..., 3] == 1)


def test_point_light_over_a_plane_matches_the_closed_form():
    b = SceneBuilder(24, 16)
    m = b.material(diffuse=(0.8, 0.8, 0.8))
    v, f, uv = plane_mesh(100, 100)
    b.mesh(v, f, m)
    b.point_light((10, 10, 10), (0.3, 0.2, 1.5))
    _top_down(b)
    scene = b.build()
    img = _render(scene, spp=16).image[..., 0]
    # pixel centres -> plane points (pinhole straight down from z = 4, 36 mm sensor width)
    w, h = 24, 16
    q = 36.0 / (50.0 * w)
    x = (np.arange(w) + 0.5 - w / 2) * q * 4.0
    y = (h / 2 - np.arange(h) - 0.5) * q * 4.0
    X, Y = np.meshgrid(x, y)
    d2 = (X - 0.3) ** 2 + (Y - 0.2) ** 2 + 1.5 ** 2
    want = 0.8 / np.pi * 10 * (1.5 / np.sqrt(d2)) / d2
    np.testing.assert_allclose(img, want, rtol=0.03)  # pixel footprint averaging only


def _convergence_scene():
    b = SceneBuilder(16, 12)
    m = b.material(diffuse=(0.7, 0.7, 0.7))
    g = b.material(diffuse=(0.2, 0.3, 0.6), specular=(1, 1, 1), roughness=0.4, specular_weight=0.5)
    v, f, uv = plane_mesh(10, 10)
    b.mesh(v, f, m)
    v, f, uv = sphere_mesh(0.8, 24, 12)
    b.mesh(v, f, g, xform=translate(0, 0, 0.8), normals=v)
    b.rect_light((8, 8, 8), 1.5, 1.5, translate(1, -1, 3) @ rotate((1, 0, 0), 0.3))
    b.set_camera(look_at((0, -5, 2.5), (0, 0, 0.6)))
    return b.build()


def test_error_falls_as_one_over_spp():
    scene = _convergence_scene()
    ref = _render(scene, spp=2048, seed=99).image[..., :3]
    spps = np.array([4, 16, 64])
    # mean over three fixed seeds: one seed's slope spreads over +-0.2 (a few pixels dominate)
    err = np.array([np.mean([_relmse(_render(scene, spp=int(s), seed=seed).image[..., :3], ref)
                             for seed in (1, 2, 3)]) for s in spps])
    slope = np.polyfit(np.log(spps), np.log(err), 1)[0]
    assert -1.25 < slope < -0.8, (err, slope)  # relMSE ~ 1/spp, i.e. RMSE ~ 1/sqrt(spp)


def test_same_seed_same_image_and_region_renders_only_its_window():
    scene = _convergence_scene()
    a = _render(scene, spp=2, seed=5).image
    b = _render(scene, spp=2, seed=5).image
    np.testing.assert_array_equal(a, b)
    r = _render(scene, spp=2, seed=5, region=(3, 2, 10, 7)).image
    inside = np.zeros((12, 16), bool)
    inside[2:7, 3:10] = True
    assert np.all(r[~inside] == 0) and np.all(r[inside][:, 3] == 1) and r[inside][:, :3].mean() > 0
    with pytest.raises(ValueError, match="region"):
        _render(scene, region=(20, 20, 30, 30))


def test_cancel_returns_quickly_with_the_image_so_far_and_progress_is_reported(monkeypatch):
    scene = _convergence_scene().replace(resolution=np.array([64, 48]))
    monkeypatch.setattr(uniform, "SAMPLES_PER_CHUNK", 4096)
    calls, stamps = [], []

    def cancel():
        stamps.append(time.perf_counter())
        return len(calls) >= 2

    res = uniform.render_uniform(scene, RenderSettings(mode="uniform", spp=16), lambda s, f: calls.append((s, f)), cancel)
    assert res.cancelled
    assert time.perf_counter() - stamps[-1] < 1.0
    alpha = res.image[..., 3]
    assert 0 < alpha.mean() < 1 and np.all(res.image[alpha == 0] == 0)
    assert calls[-1][0] == "render" and 0 < calls[-1][1] < 1
    full_calls = []
    full = uniform.render_uniform(scene, RenderSettings(mode="uniform", spp=1), lambda s, f: full_calls.append(f), None)
    assert not full.cancelled and full_calls[-1] == 1.0 and np.all(np.diff(full_calls) >= 0)


def test_passes_depth_normal_albedo_and_vector():
    m_keys = 3
    b = SceneBuilder(20, 20, m_keys)
    m = b.material(diffuse=(0.6, 0.4, 0.2))
    v, f, uv = plane_mesh(0.5, 0.5)
    shift = [translate(0.2 * k / (m_keys - 1), 0, 0) for k in range(m_keys)]  # moves +x over the shutter
    b.mesh(v, f, m, xform=shift)
    v, f, uv = plane_mesh(50, 50)
    b.mesh(v, f, b.material(diffuse=(0.1, 0.1, 0.1)), xform=translate(0, 0, -1))
    b.set_world((1, 1, 1))
    _top_down(b, height=3.0)
    res = _render(b.build(), spp=16)
    depth, normal, albedo, vec = (res.passes[k] for k in ("Depth", "Normal", "Albedo", "Vector"))
    assert depth.shape == (20, 20, 1) and vec.shape == (20, 20, 4)
    c = (slice(9, 11), slice(10, 12))  # pixels the small plane covers during the whole shutter
    np.testing.assert_allclose(depth[c], 3.0, rtol=1e-4)
    np.testing.assert_allclose(depth[0, 0], 4.0, rtol=1e-3)
    np.testing.assert_allclose(normal[c], np.broadcast_to([0, 0, 1], normal[c].shape), atol=1e-6)
    np.testing.assert_allclose(albedo[c], np.broadcast_to([0.6, 0.4, 0.2], albedo[c].shape), rtol=1e-5)
    px_per_m = 1.0 / (36.0 / (50.0 * 20) * 3.0)  # pixels per metre at depth 3
    half = 0.1 * px_per_m  # half the shutter's motion, in pixels, towards +x; y is up and still
    # Blender's convention (as Cycles' Vector pass): (previous - current, current - next)
    np.testing.assert_allclose(vec[c], np.broadcast_to([-half, 0, -half, 0], vec[c].shape), rtol=1e-3, atol=1e-4)
    np.testing.assert_allclose(vec[0, 0], 0, atol=1e-9)


def _assert_clean(res):
    assert np.all(np.isfinite(res.image))
    for p in res.passes.values():
        assert np.all(np.isfinite(p))
    assert res.stats["nonfinite_samples"] == 0


def test_hard_cases_never_give_nan():
    b = SceneBuilder(16, 12)
    m = b.material(diffuse=(0.7, 0.7, 0.7), specular=(1, 1, 1), roughness=0.0, specular_weight=0.3)
    v, f, uv = plane_mesh(4, 4)
    b.mesh(v, f, m, uvs=uv)
    bad = np.array([[0, 0, 1], [np.nan, 0, 1], [1, 1, np.inf], [0.5, 0.5, 1], [0.5, 0.5, 1], [0.5, 0.5, 1],
                    [0, 0, 2], [1, 0, 2], [2, 0, 2]], float)  # NaN/inf vertices, zero-area, collinear
    b.mesh(bad, [[0, 1, 2], [3, 4, 5], [6, 7, 8]], m, normals=np.tile([0.0, 0.0, 1.0], (9, 1)))
    b.rect_light((5, 5, 5), 0.0, 1.0, translate(0, 0, 3))  # zero-size lights
    b.disk_light((5, 5, 5), 0.0, translate(0, 0, 3))
    b.point_light((5, 5, 5), (0, 0, 0))  # a point light on the surface
    b.point_light((5, 5, 5), (0, 0, 1), radius=0.3)
    b.spot_light((5, 5, 5), translate(0, 0, 2), 0.5, 0.0, radius=0.0)
    b.sun_light((1, 1, 1), np.eye(4), angle=0.2)
    b.set_world((0.1, 0.1, 0.1))
    b.set_camera(look_at((0, -4, 2), (0, 0, 0)), fstop=1.0, focus_distance=4)
    _assert_clean(_render(b.build(), spp=4))
    inside = SceneBuilder(8, 8)  # camera inside a closed box, lit from inside and outside
    mi = inside.material(diffuse=(0.5, 0.5, 0.5))
    v, f, uv = box_mesh(2, 2, 2)
    inside.mesh(v, f, mi)
    inside.point_light((1, 1, 1), (0.3, 0.3, 0.3))
    inside.rect_light((1, 1, 1), 1, 1, translate(0, 0, 5))
    inside.set_camera(look_at((0, 0, 0), (1, 0.2, 0)))
    res = _render(inside.build(), spp=4)
    _assert_clean(res)
    assert res.image[..., :3].mean() > 0
    empty = _render(SceneBuilder(8, 8).build(), spp=2)
    _assert_clean(empty)
    assert np.all(empty.image[..., :3] == 0)


def test_lights_are_invisible_to_the_camera_but_seen_in_a_mirror_and_emitters_are_visible():
    b = SceneBuilder(24, 16)
    mirror = b.material(diffuse=(0, 0, 0), specular=(1, 1, 1), roughness=0.0, specular_weight=1.0)
    v, f, uv = plane_mesh(20, 20)
    b.mesh(v, f, mirror)
    b.rect_light((3, 3, 3), 30, 30, translate(0, 0, 4) @ rotate((1, 0, 0), np.pi))  # faces up: seen only from above
    b.rect_light((7, 7, 7), 30, 30, translate(0, 0, 5))  # faces down onto the mirror
    b.point_light((100, 100, 100), (0, 0, 2))  # a delta light: never in a mirror
    b.set_camera(look_at((0, -3, 1), (0, 0, 0)), lens_mm=20)
    img = _render(b.build(), spp=4).image[..., :3]
    lower = img[10:]  # rows that see the mirror: the facing light's radiance only
    np.testing.assert_allclose(lower, 7.0, rtol=1e-6)
    upper = img[:3]  # rows looking above the horizon see the sky side of the lights: black
    assert np.all(upper == 0)
    e = SceneBuilder(8, 8)
    e.mesh(*plane_mesh(50, 50)[:2], e.material(diffuse=(0, 0, 0), emission=(2, 1, 0.5)))
    _top_down(e)
    np.testing.assert_allclose(_render(e.build(), spp=1).image[..., :3], np.broadcast_to([2, 1, 0.5], (8, 8, 3)))


def test_emissive_panel_lights_like_the_equal_area_light():
    """A tilted emissive quad (two-sided) lights a floor as two back-to-back rect lights of the same
    radiance do (light-sampled emitters, MIS with BSDF hits, shadow rays that must not hit the
    emitter itself)."""
    tilt = translate(0.3, 0.5, 1.2) @ rotate((1, 0, 0), 1.2)  # emits along -Z: down, steeply tilted

    def scene(emitter):
        b = SceneBuilder(24, 16)
        v, f, uv = plane_mesh(10, 10)
        b.mesh(v, f, b.material(diffuse=(0.8, 0.8, 0.8)))
        if emitter:
            v, f, uv = plane_mesh(1.0, 0.6)
            b.mesh(v, f, b.material(diffuse=(0, 0, 0), emission=(4, 4, 4)), xform=tilt)
        else:
            b.rect_light((4, 4, 4), 1.0, 0.6, tilt)
            b.rect_light((4, 4, 4), 1.0, 0.6, tilt @ rotate((1, 0, 0), np.pi))
        b.set_camera(look_at((0, -3, 5), (0, 0.5, 0)), lens_mm=30)
        return b.build()

    area = _render(scene(False), spp=256, seed=1).image[..., :3]
    res = _render(scene(True), spp=256, seed=2)
    mesh = res.image[..., :3]
    seen = res.passes["Albedo"][..., 0] > 0.8 - 1e-6  # pixels that see only the floor (not the panel)
    assert seen.mean() > 0.8
    np.testing.assert_allclose(mesh[seen].mean(), area[seen].mean(), rtol=0.01)
    assert _relmse(mesh[seen], area[seen]) < 2e-3


def test_several_light_samples_per_sample_are_unbiased():
    """settings.light_samples > 1 changes the MIS weights (power heuristic with sample counts),
    not the expected image."""
    b = SceneBuilder(16, 12)
    g = b.material(diffuse=(0.3, 0.3, 0.3), specular=(1, 1, 1), roughness=0.2, specular_weight=0.7)
    v, f, uv = plane_mesh(10, 10)
    b.mesh(v, f, g)
    b.rect_light((8, 8, 8), 1.5, 1.5, translate(0, 1, 2) @ rotate((1, 0, 0), -0.5))
    b.point_light((20, 20, 20), (1, 0, 1.5))
    b.set_world((0.2, 0.2, 0.2))
    b.set_camera(look_at((0, -3, 1.5), (0, 1, 0)))
    scene = b.build()
    one = _render(scene, spp=1024, seed=1, light_samples=1).image[..., :3]
    four = _render(scene, spp=256, seed=2, light_samples=4).image[..., :3]
    np.testing.assert_allclose(four.mean(), one.mean(), rtol=0.01)
    assert _relmse(four, one) < 2e-3


@pytest.mark.parametrize("n_pixels,spp,k", [(57600, 4, 1), (57600, 4, 3), (1, 1, 1), (9, 1, 1), (1000, 100000, 1)])
def test_chunks_cover_every_sample_once_in_about_equal_even_parts(n_pixels, spp, k):
    pixels = np.arange(n_pixels) + 7
    chunks = uniform.chunk_pixels(pixels, spp, k)
    counts = np.zeros(n_pixels, np.int64)
    for pix, c in chunks:
        counts[pix - 7] += c
    assert np.all(counts == spp)
    budget = uniform.SAMPLES_PER_CHUNK * 2 / (1 + k)
    passes = {}
    for pix, c in chunks:
        assert pix.size * c <= budget or pix.size == 1
        passes.setdefault(c, []).append(pix.size)
    for sizes in passes.values():  # per pass: equal chunks (the last may be smaller), even count if several
        assert max(sizes) == min(sizes[:-1] or sizes) and (len(sizes) % 2 == 0 or len(sizes) == 1)


def test_more_samples_per_pixel_than_a_chunk_holds_are_split_in_passes(monkeypatch):
    scene = _convergence_scene()
    ref = _render(scene, spp=96, seed=3).image
    monkeypatch.setattr(uniform, "SAMPLES_PER_CHUNK", 40)  # 40 samples per chunk: passes of 40, 40, 16
    calls = []
    res = uniform.render_uniform(scene, RenderSettings(mode="uniform", spp=96, seed=4),
                                 lambda s, f: calls.append(f), None)
    assert res.stats["samples"] == 16 * 12 * 96 and len(calls) == 3 * 16 * 12 + 1
    np.testing.assert_allclose(res.image[..., :3].mean(), ref[..., :3].mean(), rtol=0.02)
    assert _relmse(res.image[..., :3], ref[..., :3]) < 0.01 and np.all(res.image[..., 3] == 1)


def _pixel_means(ctx, spp, seed, stratified):
    """Per-pixel (H*W, 3) means of ``spp`` samples, with the light and BSDF dims stratified
    (sampling.Samples.light / .bsdf) or drawn independently from the generator."""
    scene = ctx.scene
    w, h = (int(v) for v in scene.resolution)
    rng = np.random.default_rng(seed)
    smp = stratified_samples(np.full(w * h, spp), np.arange(w * h), w, rng, scene.active_dims())
    ul, ub = (smp.light, smp.bsdf) if stratified else (None, None)
    est = uniform.radiance(ctx, smp.px, smp.lens, smp.time, rng, ul, ub)
    return np.stack([np.bincount(smp.pixel, est[:, c], w * h) for c in range(3)], 1) / spp


def test_stratified_light_and_bsdf_dims_lower_the_variance_and_stay_unbiased():
    b = SceneBuilder(16, 12)
    m = b.material(diffuse=(0.6, 0.6, 0.6), specular=(1, 1, 1), roughness=0.5, specular_weight=0.2)
    v, f, uv = plane_mesh(10, 10)
    b.mesh(v, f, m)
    b.rect_light((6, 6, 6), 2.0, 1.0, translate(0.5, 0, 1.2) @ rotate((1, 0, 0), 0.4))
    b.set_world((0.1, 0.1, 0.1))
    _top_down(b, height=3.0)
    ctx = uniform.TraceContext(b.build(), RenderSettings(mode="uniform", threads=1))
    ref = _pixel_means(ctx, 4096, 100, stratified=False)  # independent-sampling reference
    err_s, err_r = [], []
    for seed in range(4):
        s = _pixel_means(ctx, 16, seed, stratified=True)
        r = _pixel_means(ctx, 16, seed, stratified=False)
        err_s.append(np.mean((s - ref) ** 2))
        err_r.append(np.mean((r - ref) ** 2))
    # measured ratio 0.25-0.4 per seed at 16 spp
    assert np.mean(err_s) < 0.6 * np.mean(err_r), (err_s, err_r)
    # unbiased: per pixel and for the image mean, 8 x 64 stratified spp agree with the reference
    # (measured standard errors of the two image means: ~0.15 % each)
    s = np.mean([_pixel_means(ctx, 64, 10 + seed, stratified=True) for seed in range(8)], axis=0)
    np.testing.assert_allclose(s.mean(), ref.mean(), rtol=0.01)
    # no per-pixel bias floor: at 32x the samples the error (reference noise included, measured
    # 0.04 of the 16-spp error) falls below 1/16 of it
    assert np.mean((s - ref) ** 2) < np.mean(err_s) / 16
    ctx.accel.close()


@pytest.mark.parametrize("spp", [1, 3])
def test_pass_sums_over_a_chunks_own_pixels_equal_the_span_sums(spp):
    # render_uniform hands PassSums.add the chunk's distinct pixels and spp: bins per pixel of
    # the chunk (vector samples only where there are some) must give the very same sums
    b = SceneBuilder(12, 10, 3)
    m = b.material(diffuse=(0.6, 0.4, 0.2), specular_weight=0.3, roughness=0.4)
    v, f, _ = plane_mesh(0.6, 0.6)
    b.mesh(v, f, m, xform=[translate(0.3 * k, 0, 0) @ rotate((0, 0, 1), 0.2 * k) for k in range(3)])
    v, f, _ = plane_mesh(1.6, 1.6)
    b.mesh(v, f, b.material(diffuse=(0.3, 0.3, 0.3)), xform=translate(-0.8, 0, -0.5))  # still, half the view
    b.rect_light((5, 5, 5), 1.0, 1.0, translate(0, 0, 3))
    _top_down(b, height=2.0, lens=35.0)
    scene = b.build()
    ctx = uniform.TraceContext(scene, RenderSettings(mode="uniform", spp=spp, seed=2, threads=1))
    pixels = np.random.default_rng(3).permutation(120)[:90]
    c = uniform.trace_chunk(ctx, (2, 0), np.full(pixels.size, spp), pixels)
    assert 0 < c.hit_pixel.size < c.pixel.size and 0 < c.vec_pixel.size < c.hit_pixel.size
    own, span = uniform.PassSums(120, albedo_squares=True), uniform.PassSums(120, albedo_squares=True)
    for sums in (own, span):  # twice: sums added to sums already there
        sums.add(c, pixels, spp) if sums is own else sums.add(c)
        sums.add(c, pixels, spp) if sums is own else sums.add(c)
    for name in ("count", "depth", "albedo", "albedo_sq", "normal", "vector"):
        np.testing.assert_array_equal(getattr(own, name), getattr(span, name), err_msg=name)
    assert np.count_nonzero(own.vector.any(axis=1)) > 0 and np.all(own.count[pixels] == 2 * spp)


def test_pass_sums_of_an_ascending_chunk_by_runs_equal_the_binned_sums():
    # an adaptive chunk (samples grouped by pixel in ascending order, counts up to 40) is summed
    # run by run: the sums of per-sample bins, to round-off
    b = SceneBuilder(12, 10, 3)
    m = b.material(diffuse=(0.6, 0.4, 0.2), specular_weight=0.3, roughness=0.4)
    v, f, _ = plane_mesh(0.6, 0.6)
    b.mesh(v, f, m, xform=[translate(0.3 * k, 0, 0) @ rotate((0, 0, 1), 0.2 * k) for k in range(3)])
    v, f, _ = plane_mesh(1.6, 1.6)
    b.mesh(v, f, b.material(diffuse=(0.3, 0.3, 0.3)), xform=translate(-0.8, 0, -0.5))
    b.rect_light((5, 5, 5), 1.0, 1.0, translate(0, 0, 3))
    _top_down(b, height=2.0, lens=35.0)
    scene = b.build()
    ctx = uniform.TraceContext(scene, RenderSettings(spp=8, seed=2, threads=1))
    rng = np.random.default_rng(4)
    pixels = np.sort(rng.permutation(120)[:70])
    counts = rng.integers(1, 41, pixels.size)
    c = uniform.trace_chunk(ctx, (2, 1), counts, pixels)
    assert 0 < c.hit_pixel.size < c.pixel.size and 0 < c.vec_pixel.size < c.hit_pixel.size
    runs = uniform.PassSums(120, albedo_squares=True)
    runs.add(c)
    runs.add(c)
    want = {"count": np.bincount(c.pixel, None, 120) * 2.0}
    for name, px in (("albedo", c.hit_pixel), ("normal", c.hit_pixel), ("vector", c.vec_pixel)):
        x = getattr(c, name)
        want[name] = 2 * np.stack([np.bincount(px, x[:, j], 120) for j in range(x.shape[1])], 1)
    want["albedo_sq"] = 2 * np.stack([np.bincount(c.hit_pixel, c.albedo[:, j] ** 2, 120) for j in range(3)], 1)
    depth = np.full(120, uniform.MISS_DEPTH)
    np.minimum.at(depth, c.hit_pixel, c.depth)
    want["depth"] = depth
    for name, x in want.items():
        np.testing.assert_allclose(getattr(runs, name), x, rtol=1e-12, atol=1e-12, err_msg=name)
    assert np.count_nonzero(runs.vector.any(axis=1)) > 0
    # the per-sample variance within each pixel, misses as albedo 0 (the chunk added twice)
    for p in pixels[counts >= 2]:
        a = np.zeros((2 * counts[pixels == p][0], 3))
        own = c.albedo[c.hit_pixel == p]
        a[:2 * own.shape[0]] = np.concatenate([own, own])
        np.testing.assert_allclose(runs.albedo_moments()[1][p], a.var(0, ddof=1), rtol=1e-9, atol=1e-12)


def test_finite32_scales_rows_and_keeps_values_finite():
    # over several of its pieces: NaN -> 0, magnitudes clipped to float32's range, each row
    # times its scale, and a non-finite value times 0 is 0 (a pixel that is not shown)
    rng = np.random.default_rng(2)
    rows = uniform.FINITE32_CHUNK + 77
    x = rng.normal(0, 10, (rows, 3))
    x[5, 1], x[6, 0], x[7, 2], x[8, :] = np.nan, np.inf, -1e300, np.inf
    scale = rng.uniform(0, 2, rows)
    scale[8] = 0.0
    got = uniform.finite32(x, scale)
    with np.errstate(invalid="ignore"):
        want = x * scale[:, None]
    want[8] = 0.0
    want = np.clip(np.nan_to_num(want, nan=0.0), -uniform.FLOAT32_MAX, uniform.FLOAT32_MAX).astype(np.float32)
    assert got.dtype == np.float32 and got.shape == x.shape
    np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(uniform.finite32(x.reshape(-1, 1, 3)), uniform.finite32(x, np.ones(rows)).reshape(-1, 1, 3))
    assert np.isfinite(uniform.finite32(x)).all()

"""End-to-end adaptive renders: error at equal sample budget, DESIGN.md's hard cases, stages,
cancel, budgets and the active subspace."""
import numpy as np
import pytest

import core
from core import adaptive, prediction
from core.build import SceneBuilder, box_mesh, look_at, plane_mesh, rotate, sphere_mesh, translate
from core.settings import RenderSettings
from core.uniform import MISS_DEPTH

PASSES = ("SampleDensity", "Filter", "Covariance", "Confluence", "Depth", "Vector", "Albedo", "Normal")


def _checker(n=64, cell=8):
    yy, xx = np.mgrid[0:n, 0:n]
    return (((xx // cell) + (yy // cell)) % 2)[..., None] * np.ones(3) * 0.7 + 0.15


def defocus_motion_scene(w=48, h=32):
    """A textured wall far out of focus, an in-focus glossy sphere, a box moving fast."""
    b = SceneBuilder(w, h, motion_keys=2)
    wall = b.material(diffuse=(0.8, 0.8, 0.8), diffuse_tex=b.texture(_checker()))
    v, f, uv = plane_mesh(16, 10)
    b.mesh(v, f, wall, uvs=uv * 4, xform=translate(0, 6, 2) @ rotate((1, 0, 0), np.pi / 2))
    b.mesh(*plane_mesh(16, 16)[:2], b.material(diffuse=(0.6, 0.6, 0.6)), xform=translate(0, 0, -1))
    red = b.material(diffuse=(0.8, 0.2, 0.1), specular_weight=0.2, roughness=0.3)
    v, f, uv = sphere_mesh(0.5, 32, 16)
    b.mesh(v, f, red, normals=v / 0.5, xform=translate(-0.6, -2, 0))
    blue = b.material(diffuse=(0.1, 0.3, 0.8))
    b.mesh(*box_mesh(0.5, 0.5, 0.5)[:2], blue,
           xform=[translate(0.3, -1.5, 0.2) @ rotate((0, 0, 1), 0.3), translate(1.5, -1.5, 0.2) @ rotate((0, 0, 1), 0.9)])
    b.rect_light((30, 30, 30), 2, 2, translate(0, -3, 5))
    b.set_world((0.1, 0.1, 0.12))
    b.set_camera(look_at((0, -6, 0.5), (0, 0, 0.3)), aperture_radius=0.12, focus_distance=4.0)
    return b.build()


def relmse(x, ref):
    return float(np.mean((x - ref) ** 2 / (ref ** 2 + 1e-2)))


def test_adaptive_beats_uniform_at_equal_sample_budget():
    scene = defocus_motion_scene()
    assert scene.active_dims().all()
    ref = core.render(scene, RenderSettings(mode="uniform", spp=256, seed=7)).image[..., :3]
    e_uni, e_ada = [], []
    for seed in (1, 2, 3):      # mean over seeds: one render's relMSE varies by tens of percent
        uni = core.render(scene, RenderSettings(mode="uniform", spp=16, seed=seed))
        ada = core.render(scene, RenderSettings(spp=16, covariance_paths=8, seed=seed))
        assert ada.stats["samples"] == uni.stats["samples"] == 16 * 48 * 32
        e_uni.append(relmse(uni.image[..., :3], ref))
        e_ada.append(relmse(ada.image[..., :3], ref))
    assert np.mean(e_ada) < 0.65 * np.mean(e_uni)   # measured 0.51 (seeds 1-3; 0.49 before the textured floor, 0.55 before the albedo's own variance)
    # the defocused wall and the moving box got wider filters than the in-focus sphere
    F = ada.passes["Filter"][..., 0]
    depth = ada.passes["Depth"][..., 0]
    assert F[depth > 6.5].mean() > 1.5 * F[(depth > 3.5) & (depth < 4.5)].mean()


def _hard_cases():
    cases = {}

    def base(w=24, h=16, m=1):
        return SceneBuilder(w, h, m)

    # grazing incidence, point light, mirror
    b = base()
    mirror = b.material(specular=(1, 1, 1), specular_weight=1.0, roughness=0.0)
    b.mesh(*plane_mesh(50, 50)[:2], mirror)
    b.point_light((50, 50, 50), (0, 0, 1))
    b.set_camera(look_at((0, -20, 0.01), (0, 0, 0)), aperture_radius=0.0)
    cases["grazing_mirror_point"] = b.build()
    # huge aperture, focus at infinity, spot light, zero-area and degenerate triangles
    b = base()
    m = b.material(diffuse=(0.5, 0.5, 0.5))
    b.mesh(*plane_mesh(4, 4)[:2], m)
    b.mesh(np.array([[0, 0, 1], [1, 0, 1], [2, 0, 1.0]]), np.array([[0, 1, 2], [0, 0, 0]]), m)
    b.spot_light((100, 100, 100), translate(0, 0, 3), 0.4, 0.0)
    b.set_camera(look_at((0, -4, 3), (0, 0, 0)), aperture_radius=10.0, focus_distance=1e12)
    cases["huge_aperture_infinity_spot_degenerate"] = b.build()
    # very fast motion, a still second key elsewhere (zero shutter motion), sun and moving lights
    b = base(m=2)
    m = b.material(diffuse=(0.5, 0.5, 0.5))
    b.mesh(*plane_mesh(4, 4)[:2], m)
    b.mesh(*box_mesh()[:2], m, xform=[translate(-500, 0, 0.5), translate(500, 0, 0.5)])
    b.mesh(*box_mesh(0.3, 0.3, 0.3)[:2], m, xform=[translate(1, 1, 0.3)] * 2)
    b.sun_light((3, 3, 3), rotate((1, 0, 0), 0.3), angle=0.0)
    b.rect_light((20, 20, 20), 0.5, 0.5, [translate(-1, 0, 2), translate(1, 0, 2)])   # moving light
    b.set_camera(look_at((0, -5, 3), (0, 0, 0)), aperture_radius=0.05, focus_distance=5)
    cases["fast_motion_sun"] = b.build()
    # millimetre and kilometre scenes, a texture far above the pixel rate, a textured world
    for name, s in (("millimetre", 1e-3), ("kilometre", 1e3)):
        b = base(m=2)
        noise = np.random.default_rng(0).random((256, 256, 3))
        m = b.material(diffuse=(1, 1, 1), diffuse_tex=b.texture(noise))
        v, f, uv = plane_mesh(4 * s, 4 * s)
        b.mesh(v, f, m, uvs=uv * 50)
        v, f, uv = sphere_mesh(0.5 * s, 16, 8)
        b.mesh(v, f, m, normals=v / (0.5 * s), uvs=uv, xform=[translate(0, 0, 0.6 * s), translate(0.2 * s, 0, 0.6 * s)])
        b.rect_light((20, 20, 20), s, s, translate(0, 0, 3 * s))
        b.set_world((0.2, 0.2, 0.2), texture=b.texture(np.random.default_rng(1).random((16, 32, 3))))
        b.set_camera(look_at((0, -4 * s, 2 * s), (0, 0, 0)), aperture_radius=0.02 * s, focus_distance=4 * s,
                     clip=(1e-3 * s, 1e4 * s))
        cases[name] = b.build()
    # nothing at all
    cases["empty"] = SceneBuilder(8, 6).build()
    return cases


@pytest.mark.parametrize("name", list(_hard_cases()))
def test_hard_cases_render_finite_in_every_pass(name):
    scene = _hard_cases()[name]
    r = core.render(scene, RenderSettings(spp=2, covariance_paths=4, max_samples=8, grid_resolution=16))
    assert np.all(np.isfinite(r.image)), name
    for p in PASSES:
        assert p in r.passes, p
        assert np.all(np.isfinite(r.passes[p])), (name, p)
    assert r.passes["SampleDensity"].min() >= 1 and r.passes["SampleDensity"].max() <= 8
    assert np.all(r.passes["Filter"][..., :2] > 0)


def test_stages_progress_cancel_and_region():
    scene = defocus_motion_scene(24, 16)
    seen = []
    r = core.render(scene, RenderSettings(spp=2, covariance_paths=2), progress=lambda s, f: seen.append((s, f)))
    stages = [s for s, _ in seen]
    for stage in ("setup", "covariance", "density", "sampling", "reconstruction"):
        assert stage in stages
    fr = [f for _, f in seen]
    assert fr == sorted(fr) and fr[-1] == pytest.approx(1.0) and not r.cancelled
    assert len({f for s, f in seen if s == "reconstruction"}) >= 4   # its start, the gathers, its end
    for k in ("setup", "covariance", "density", "sampling", "reconstruction"):
        assert r.stats[k] >= 0
    # cancel during sampling: partial image, flagged, quick
    calls = []

    def cancel_in_sampling():
        calls.append(1)
        return any(s == "sampling" for s, _ in seen2)

    seen2 = []
    r2 = core.render(scene, RenderSettings(spp=256, covariance_paths=2),  # 3 chunks of samples
                     progress=lambda s, f: seen2.append((s, f)), cancel=cancel_in_sampling)
    assert r2.cancelled and r2.stats["samples"] < 256 * 24 * 16
    assert np.all(np.isfinite(r2.image))
    # cancel at once: an empty, flagged result
    r3 = core.render(scene, RenderSettings(), cancel=lambda: True)
    assert r3.cancelled and r3.image.shape == (16, 24, 4) and not r3.image.any()
    # region: pixels outside stay empty
    r4 = core.render(scene, RenderSettings(spp=2, covariance_paths=2, region=(4, 2, 12, 10)))
    alpha = r4.image[..., 3]
    assert alpha[2:10, 4:12].all() and alpha.sum() == 64


def test_time_budget_and_error_target_decide_the_sample_total():
    scene = defocus_motion_scene(24, 16)
    loose = core.render(scene, RenderSettings(spp=4, covariance_paths=2, error_target=0.5))
    seen = []
    tight = core.render(scene, RenderSettings(spp=4, covariance_paths=2, error_target=0.002, max_samples=64),
                        progress=lambda s, f: seen.append(f))
    assert tight.stats["rounds"] > 1 and seen == sorted(seen)
    assert tight.stats["samples"] > 2 * loose.stats["samples"]
    assert tight.stats["estimated_relmse"] < loose.stats["estimated_relmse"]
    short = core.render(scene, RenderSettings(covariance_paths=2, time_budget=1.0, max_samples=4096))
    long = core.render(scene, RenderSettings(covariance_paths=2, time_budget=3.0, max_samples=4096))
    assert long.stats["samples"] > 1.5 * short.stats["samples"]
    assert long.stats["total"] < 3.0 * 1.5


def test_pinhole_still_scene_models_only_the_image_dims():
    b = SceneBuilder(24, 16)
    m = b.material(diffuse_tex=b.texture(_checker()))
    v, f, uv = plane_mesh(4, 4)
    b.mesh(v, f, m, uvs=uv)
    b.rect_light((10, 10, 10), 1, 1, translate(0, 0, 3))
    b.set_camera(look_at((0, -4, 3), (0, 0, 0)))
    scene = b.build()
    assert scene.active_dims().tolist() == [True, True, False, False, False]
    r = core.render(scene, RenderSettings(spp=4, covariance_paths=4))
    iu = np.triu_indices(5)
    inactive = (iu[0] >= 2) | (iu[1] >= 2)
    cov = r.passes["Covariance"]
    assert np.abs(cov[..., ~inactive]).max() > 0
    assert np.abs(cov[..., inactive]).max() <= 1e-6 * np.abs(cov[..., ~inactive]).max()


def test_covariance_pass_is_the_max_filters_pick_in_float32_pieces(monkeypatch):
    # the pass holds the upper triangles of S[source] row by row, NaN -> 0 and clipped to the
    # float32 range, however many matrices a piece gathers
    rng = np.random.default_rng(3)
    S = rng.normal(size=(40, 5, 5))
    S[3, 1, 2], S[7, 0, 0], S[9, 4, 4] = np.nan, 1e300, -np.inf
    source = rng.integers(0, 40, 57)
    iu = np.triu_indices(5)
    expected = np.nan_to_num(np.clip(S[source][:, iu[0], iu[1]], -3.0e38, 3.0e38), nan=0.0).astype(np.float32)
    for chunk in (1 << 16, 45, 15):          # pieces of 4369, 3 and 1 matrices
        monkeypatch.setattr(prediction, "FINITE32_CHUNK", chunk)
        np.testing.assert_array_equal(prediction._upper_triangles(S, source), expected)


def test_bias_check_keeps_edges_sharp_and_flat_regions_smooth():
    from core.adaptive import _SampleStore
    from core.reconstruct import reconstruct
    rng = np.random.default_rng(0)
    h, w, n = 24, 32, 16
    pixel = np.repeat(np.arange(h * w), n)
    px = np.stack([pixel % w + rng.random(pixel.size), pixel // w + rng.random(pixel.size)], -1)
    truth = np.where(px[:, :1] < 16, 0.1, 1.0) * np.ones((1, 3))        # a sharp vertical edge
    value = truth * (1 + 0.3 * rng.standard_normal((pixel.size, 1)))
    store = _SampleStore(h * w)
    store.add(value, pixel)
    F = np.broadcast_to(np.eye(2) * 9.0, (h, w, 2, 2))                 # 3 px filters everywhere
    out = reconstruct(store.grid(w, h), F, 8.0, radiance_guide=False)  # level choice alone
    from core.reconstruct import gather
    wide = gather(store.grid(w, h), F)
    ref = np.where(np.arange(w) + 0.5 < 16, 0.1, 1.0)[None, :, None] * np.ones((h, w, 3))
    edge = (slice(4, 20), slice(13, 19))
    flat = (slice(4, 20), slice(23, 31))   # beyond the footprints (6 px) and the 2-px interpolation
    assert np.abs(out[edge] - ref[edge]).mean() < 0.75 * np.abs(wide[edge] - ref[edge]).mean()
    np.testing.assert_allclose(out[flat], wide[flat])                    # flat: the wide filter stays


def test_covariance_tiles_share_one_field_per_tile_and_cost_a_quarter():
    from core.covariance_pass import CovarianceTracer
    from core.occlusion_grid import OcclusionGrid
    from core.uniform import TraceContext

    scene = defocus_motion_scene(w=15, h=9)            # odd sizes: clipped edge tiles
    settings = RenderSettings(covariance_paths=4)
    ctx = TraceContext(scene, settings)
    rng = np.random.default_rng(3)
    tracer = CovarianceTracer(ctx, OcclusionGrid.build(scene, 16, rng))
    pixels = np.arange(15 * 9)
    f1 = tracer.trace(pixels, 4, np.random.default_rng(1))
    f2 = tracer.trace(pixels, 4, np.random.default_rng(1), tile=2)
    assert f1.paths == 4 * 15 * 9 and f2.paths == 4 * 8 * 5
    assert f2.done.all() and np.all(np.isfinite(f2.S)) and f2.S.shape == (8 * 5, 5, 5)   # one per tile
    S = f2.pixel_S().reshape(9, 15, 25)
    for dy, dx in ((0, 1), (1, 0), (1, 1)):           # the four pixels of a full tile agree
        np.testing.assert_array_equal(S[0:8:2, 0:14:2], S[dy:8:2, dx:14:2])
    assert not np.array_equal(S[0, 0], S[0, 2])        # neighbouring tiles do not
    seen = []                                         # paths of the clipped edge tiles stay in the image
    orig = tracer.paths
    tracer.paths = lambda px, *a: (seen.append(px), orig(px, *a))[1]
    tracer.trace(pixels, 4, np.random.default_rng(5), tile=2)
    px = np.concatenate(seen)
    assert px[:, 0].min() >= 0 and px[:, 0].max() < 15 and px[:, 1].min() >= 0 and px[:, 1].max() < 9
    assert px[:, 0].max() > 14 and px[:, 1].max() > 8  # ... and reach into the last pixel row/column
    # the mean circle of confusion over a tile matches the per-pixel pass's tile mean
    coc1 = f1.defocus.reshape(9, 15)[:8, :14].reshape(4, 2, 7, 2).mean((1, 3))
    coc2 = f2.defocus.reshape(9, 15)[:8:2, :14:2]
    assert np.mean(np.abs(coc1 - coc2)) < 0.25 * np.mean(coc1) + 1e-9


def test_every_light_sample_of_a_radiance_sample_is_stratified(monkeypatch):
    import core.uniform as uniform

    b = SceneBuilder(12, 8)
    v, f, uv = plane_mesh(4, 4)
    b.mesh(v, f, b.material(), uvs=uv)
    b.rect_light((10, 10, 10), 1, 1, translate(0, 0, 3))
    b.set_camera(look_at((0, -4, 3), (0, 0, 0)))
    scene = b.build()
    seen = []
    real_trace = uniform._trace_shading    # what uniform.trace_chunk traces the radiance samples with

    def recording_trace(ctx, px, lens, time, rng, u_light=None, u_bsdf=None):
        seen.append(None if u_light is None else u_light.shape)
        return real_trace(ctx, px, lens, time, rng, u_light, u_bsdf)

    monkeypatch.setattr(uniform, "_trace_shading", recording_trace)
    r = core.render(scene, RenderSettings(spp=4, covariance_paths=2, light_samples=3))
    assert np.isfinite(r.image).all() and seen
    assert all(shape is not None and shape[1:] == (3, 3) for shape in seen)  # (N, k, 3), k = 3


def test_image_and_passes_do_not_depend_on_the_thread_count(monkeypatch):
    """Chunks are traced two at a time on threads but seeded per chunk and summed in chunk order."""
    import core.adaptive as adaptive
    import core.covariance_pass as covariance_pass

    monkeypatch.setattr(adaptive, "SAMPLES_PER_CHUNK", 1024)      # several chunks in both passes
    monkeypatch.setattr(covariance_pass, "PATHS_PER_CHUNK", 64)
    scene = defocus_motion_scene(24, 16)
    one, two = (core.render(scene, RenderSettings(spp=8, covariance_paths=4, seed=5, threads=t)) for t in (1, 2))
    assert one.stats["samples"] == two.stats["samples"] == 8 * 24 * 16
    np.testing.assert_array_equal(one.image, two.image)
    for p in PASSES:
        np.testing.assert_array_equal(one.passes[p], two.passes[p], err_msg=p)
    other = core.render(scene, RenderSettings(spp=8, covariance_paths=4, seed=6, threads=2))
    assert not np.array_equal(one.image, other.image)


def test_vector_pass_follows_the_uniform_renderers_convention():
    """Blender's (previous - current, current - next) over the shutter, as core.uniform: the box
    moving right (+x in the image) gives negative X and Z channels in both modes."""
    scene = defocus_motion_scene(24, 16)
    uni = core.render(scene, RenderSettings(mode="uniform", spp=16, seed=1)).passes["Vector"].reshape(-1, 4)
    ada = core.render(scene, RenderSettings(spp=16, covariance_paths=4, seed=1)).passes["Vector"].reshape(-1, 4)
    assert uni[:, 0].sum() < -10 and uni[:, 2].sum() < -10
    np.testing.assert_allclose(ada.sum(0)[[0, 2]], uni.sum(0)[[0, 2]], rtol=0.2)


@pytest.mark.parametrize("stage", ["covariance", "density", "sampling"])
def test_cancel_in_a_stage_returns_within_a_second(stage):
    """Two chunks are in flight at a time: cancel still stops the render promptly; in the density
    stage the max filter stops (the stage's time is never recorded)."""
    import time

    scene = defocus_motion_scene(48, 32)
    seen, stamps = [], []

    def cancel():
        if any(s == stage for s, _ in seen):
            stamps.append(time.perf_counter())
            return True
        return False

    r = core.render(scene, RenderSettings(spp=64, covariance_paths=64), progress=lambda s, f: seen.append((s, f)),
                    cancel=cancel)
    assert r.cancelled and stamps and time.perf_counter() - stamps[0] < 1.0
    assert ("density" in r.stats) == (stage == "sampling")
    assert r.stats.get("samples", 0) < 64 * 48 * 32
    assert np.all(np.isfinite(r.image))


def test_variance_round_spends_the_last_share_where_the_samples_vary(monkeypatch):
    """A plain budget is spent in two rounds: the first by the prediction, the last
    VARIANCE_SHARE by the samples' variance (allocate.variance_weights): none of it on the
    constant world (no variance) away from the lit sphere, all of it on budget."""
    b = SceneBuilder(32, 24)
    v, f, uv = sphere_mesh(0.6, 24, 12)
    b.mesh(v, f, b.material(diffuse=(0.7, 0.7, 0.7)), normals=v / 0.6)
    b.rect_light((20, 20, 20), 1.5, 1.5, translate(0, -1, 3))
    b.set_world((0.3, 0.3, 0.3))
    b.set_camera(look_at((0, -4, 0), (0, 0, 0)), aperture_radius=0.0)
    scene = b.build()
    monkeypatch.setattr(adaptive, "VARIANCE_SHARE", 0.4)
    rounds = []
    sample_round = adaptive._sample_round

    def spy(ctx, settings, pixels, extra, *rest):
        rounds.append(np.bincount(pixels, extra, 32 * 24).reshape(24, 32))
        return sample_round(ctx, settings, pixels, extra, *rest)

    monkeypatch.setattr(adaptive, "_sample_round", spy)
    monkeypatch.setattr(adaptive, "SAMPLES_PER_CHUNK", 2048)      # several chunks per round
    seen = []
    r = core.render(scene, RenderSettings(spp=20, covariance_paths=4, seed=3),
                    progress=lambda s, f: seen.append(f) if s == "sampling" else None)
    assert r.stats["rounds"] == len(rounds) == 2 and r.stats["samples"] == 20 * 32 * 24
    assert seen == sorted(seen) and len(set(seen)) >= 6         # one progress over both rounds
    assert rounds[0].sum() == 12 * 32 * 24 and rounds[1].sum() == 8 * 32 * 24
    assert r.passes["SampleDensity"].sum() == 20 * 32 * 24       # the prediction's allocation of them
    world = r.passes["Depth"][..., 0] >= MISS_DEPTH
    hit = np.pad(~world, 2)
    near = np.any([hit[dy:dy + 24, dx:dx + 32] for dy in range(5) for dx in range(5)], axis=0)
    assert world.sum() > 200 and np.all(rounds[1][world & ~near] == 0)
    assert rounds[1][~world].mean() > 3 * 8            # uniform would be 8; measured 32


def test_automatic_covariance_tile_grows_with_the_image_and_for_small_budgets():
    from core.settings import auto_tile

    assert [auto_tile(r) for r in ((48, 32), (160, 90), (320, 180), (180, 320), (640, 360), (1920, 1080))] == [
        2, 2, 4, 4, 8, 8]
    # at least 12 radiance samples per covariance path: 16 paths per tile
    assert [auto_tile((160, 90), 16, spp) for spp in (128, 64, 48, 32, 16, 8, 4, 1)] == [2, 2, 2, 3, 4, 5, 7, 8]
    assert [auto_tile((320, 180), 16, spp) for spp in (64, 16, 8)] == [4, 4, 5]
    assert RenderSettings(spp=64).tile_for((320, 180)) == 4
    assert RenderSettings(spp=32).tile_for((160, 90)) == 3
    assert RenderSettings(spp=32, covariance_paths=4).tile_for((160, 90)) == 2
    assert RenderSettings(spp=4, time_budget=2.0).tile_for((160, 90)) == 2    # the budget comes from the time
    assert RenderSettings(covariance_tile=1).tile_for((320, 180)) == 1
    with pytest.raises(ValueError, match="covariance_tile"):
        RenderSettings(covariance_tile=-1)
    scene = defocus_motion_scene(w=15, h=9)
    assert core.render(scene, RenderSettings(spp=2, covariance_paths=1)).stats["covariance_tile"] == 3


def test_cancel_during_the_reconstruction_returns_the_box_filtered_samples():
    """A cancel that fires inside the reconstruction's gathers (its second question after the
    stage starts: the first is asked before them) stops it promptly, with every sample kept and
    the same box-filtered image as a cancel just before it."""
    import time

    scene = defocus_motion_scene(48, 32)
    settings = RenderSettings(spp=16, covariance_paths=8, seed=3, threads=2)

    def render(fire_at):
        seen, asked, stamps = [], [], []

        def cancel():
            if any(s == "reconstruction" for s, _ in seen):
                asked.append(1)
                if len(asked) >= fire_at:
                    stamps.append(time.perf_counter())
                    return True
            return False
        r = core.render(scene, settings, progress=lambda s, f: seen.append((s, f)), cancel=cancel)
        return r, time.perf_counter() - stamps[0], len(asked)

    before, _, _ = render(1)
    during, late, asked = render(2)
    assert before.cancelled and during.cancelled and asked == 2 and late < 1.0
    assert during.stats["samples"] == before.stats["samples"] == 16 * 48 * 32
    np.testing.assert_array_equal(during.image, before.image)
    full = core.render(scene, settings)
    assert not np.array_equal(full.image, during.image) and not full.cancelled


def test_reconstruction_gets_the_albedos_variance_and_first_round_sums(monkeypatch):
    """The render hands the reconstruction the Albedo pass's per-sample variance and its sums
    over the first round (reconstruct.albedo_stratification): the first round's sums are part
    of all the samples', all of them where a pixel got no later samples, and the textured wall's
    pixels vary."""
    scene = defocus_motion_scene()
    got = {}
    original = adaptive.reconstruct

    def spy(grid, cov, window, **kw):
        got.update(kw, counts=grid.counts.copy())
        return original(grid, cov, window, **kw)

    monkeypatch.setattr(adaptive, "reconstruct", spy)
    r = core.render(scene, RenderSettings(spp=16, covariance_paths=8, seed=2))
    assert r.stats["rounds"] == 2
    n, (n1, _) = got["counts"], got["first"]
    sums = got["albedo"].reshape(-1, 3) * n[:, None]
    first = got["albedo_first"]
    assert first.shape == sums.shape and np.all(first <= sums + 1e-9)
    only = n1 == n
    assert 0 < only.sum() < n.size
    np.testing.assert_allclose(first[only], sums[only], rtol=1e-12, atol=1e-12)
    assert np.mean(first[~only].sum(1) < sums[~only].sum(1) - 1e-9) > 0.9     # (not the final sums)
    var = got["albedo_var"].reshape(-1, 3)
    wall = r.passes["Depth"][..., 0].ravel() > 6.5
    assert np.all(np.isfinite(var) & (var >= 0)) and np.median(var[wall & (n >= 4)]) > 1e-3

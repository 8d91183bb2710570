"""Paper section 7.2's unit tests (Figs. 13-16) as assertions on the Filter and SampleDensity
passes of adaptive renders of tiny scenes."""
import numpy as np

import core
from core.build import SceneBuilder, box_mesh, look_at, plane_mesh, rotate, sphere_mesh, translate
from core.settings import RenderSettings

W, H = 48, 32


def _stripes(n=64, period=4, vertical=False):
    s = ((np.arange(n) // (period // 2)) % 2).astype(float)
    img = np.ones((n, n, 3)) * (0.2 + 0.6 * s[None, :, None])
    return np.swapaxes(img, 0, 1) if vertical else img


def _moving_plane(velocity, vertical_stripes=False):
    b = SceneBuilder(W, H, motion_keys=2)
    m = b.material(diffuse=(1, 1, 1), diffuse_tex=b.texture(_stripes(vertical=vertical_stripes)))
    v, f, uv = plane_mesh(4, 4)
    b.mesh(v, f, m, uvs=uv * 4, xform=[translate(0, 0, 0), translate(*velocity)])
    b.rect_light((5, 5, 5), 2, 2, translate(0, 0, 5))
    b.set_camera(look_at((0, 0, 6), (0, 0, 0), (0, 1, 0)), focus_distance=6)
    return b.build()


def _render(scene, **kw):
    kw.setdefault("spp", 4)
    kw.setdefault("covariance_paths", 8)
    return core.render(scene, RenderSettings(**kw))


def _centre(a):
    return a[8:24, 12:36]


def test_fig14_filters_elongate_along_projected_motion():
    still = _centre(_render(_moving_plane((0, 0, 0))).passes["Filter"])
    for velocity, angle in (((0.6, 0, 0), 0.0), ((0, 0.6, 0), np.pi / 2)):   # 6.7 px per shutter
        for vertical in (False, True):
            F = _centre(_render(_moving_plane(velocity, vertical)).passes["Filter"])
            assert F[..., 0].mean() > 1.8 * still[..., 0].mean()        # longer along the motion
            assert F[..., 0].mean() > 1.8 * F[..., 1].mean()            # anisotropic
            off = np.abs(np.angle(np.exp(2j * (F[..., 2] - angle)))) / 2  # axis angle difference
            assert np.median(off) < 0.1


def _defocus_scene(aperture):
    b = SceneBuilder(W, H)
    m = b.material(diffuse=(1, 1, 1), diffuse_tex=b.texture(_stripes(period=8)))
    v, f, uv = plane_mesh(4, 4)
    b.mesh(v, f, m, uvs=uv * 6)                                   # far plane, out of focus
    v, f, uv = plane_mesh(1.2, 1.2)
    b.mesh(v, f, m, uvs=uv * 3, xform=translate(-0.9, 0, 3))      # near plane, in focus
    b.rect_light((5, 5, 5), 2, 2, translate(0, 0, 6))
    b.set_camera(look_at((0, 0, 6), (0, 0, 0), (0, 1, 0)), aperture_radius=aperture, focus_distance=3)
    return b.build()


def test_fig15_larger_aperture_gives_larger_filters_where_defocused():
    small = _render(_defocus_scene(0.03)).passes["Filter"]    # circle of confusion ~0.3 px
    large = _render(_defocus_scene(0.3)).passes["Filter"]     # ~3.3 px
    far = (slice(4, 28), slice(30, 44))      # the right part: the far plane only
    near = (slice(12, 20), slice(10, 14))    # inside the in-focus near plane
    assert large[far][..., 0].mean() > 1.5 * small[far][..., 0].mean()
    assert large[far][..., 1].mean() > 1.5 * small[far][..., 1].mean()   # isotropic blur widens both
    assert large[near][..., 0].mean() < 0.65 * large[far][..., 0].mean()  # in focus stays sharper


def _spheres_scene():
    b = SceneBuilder(W, H)
    floor = b.material(diffuse=(0.5, 0.5, 0.5))
    b.mesh(*plane_mesh(20, 20)[:2], floor, xform=translate(0, 0, -1))
    for x, radius, rough in ((-1.3, 0.7, 0.5), (1.3, 0.7, 0.12)):
        m = b.material(diffuse=(0.1, 0.1, 0.1), specular=(1, 1, 1), specular_weight=0.9, roughness=rough)
        v, f, uv = sphere_mesh(radius, 48, 24)
        b.mesh(v, f, m, normals=v / radius, xform=translate(x, 0, 0))
    b.rect_light((8, 8, 8), 1.5, 1.5, translate(0, -2, 4) @ rotate((1, 0, 0), -0.4))
    b.set_camera(look_at((0, -6, 1), (0, 0, 0)), focus_distance=6)
    return b.build()


def test_fig13_shinier_sphere_gets_smaller_filters_and_more_samples():
    r = _render(_spheres_scene(), spp=8, covariance_paths=16, max_samples=64)
    depth = r.passes["Depth"][..., 0]
    F, N = r.passes["Filter"], r.passes["SampleDensity"][..., 0]
    xs = np.arange(W)[None, :].repeat(H, 0)
    on_sphere = depth < 6.0                      # spheres are nearer than the floor behind them
    rough = on_sphere & (xs < W // 2)
    shiny = on_sphere & (xs >= W // 2)
    assert rough.sum() > 20 and shiny.sum() > 20
    assert N[shiny].mean() > 1.5 * N[rough].mean()
    assert F[..., 0][shiny].mean() < F[..., 0][rough].mean()


def _shadow_scene():
    b = SceneBuilder(W, H)
    floor = b.material(diffuse=(0.8, 0.8, 0.8))
    b.mesh(*plane_mesh(8, 8)[:2], floor)
    grey = b.material(diffuse=(0.3, 0.3, 0.3))
    for i in range(5):                        # a comb of thin bars: a complex occluder
        b.mesh(*box_mesh(0.08, 1.6, 0.08)[:2], grey, xform=translate(-0.6 + 0.3 * i, 0, 1.0))
    b.rect_light((3000, 3000, 3000), 0.1, 0.1, translate(0, 0, 4))   # small light: sharp shadows
    b.set_camera(look_at((0, 0, 7), (0, 0, 0), (0, 1, 0)), focus_distance=7)
    return b.build()


def test_fig16_shadow_of_a_comb_needs_samples_and_a_coarse_grid_oversamples(monkeypatch):
    # filter_window 3 px: on a 48 px wide image the default 8 px window lets the max filter
    # (section 6.4) spread the comb's frequencies over most of the frame (the paper's Fig. 20 caveat).
    # Without the budget floor (prediction.WEIGHT_FLOOR, tested in test_prediction.py), which
    # lifts the open floor's share in both renders: the figure is about eq. 23's density.
    monkeypatch.setattr("core.prediction.WEIGHT_FLOOR", 0.0)
    kw = dict(spp=8, max_samples=64, filter_window=3.0)
    coarse = _render(_shadow_scene(), grid_resolution=8, **kw)
    fine = _render(_shadow_scene(), grid_resolution=64, **kw)
    # camera straight above at 7 m: floor point (x, y) is pixel (24 + 9.52 x, 16 - 9.52 y); the comb
    # and its shadow lie in |x| < 0.9, |y| < 1.1, open floor at |x| > 1.7
    comb = (slice(7, 26), slice(16, 33))
    open_floor = np.zeros((H, W), bool)
    open_floor[:, :7] = open_floor[:, 41:] = True
    ratio = {}
    for name, r in (("coarse", coarse), ("fine", fine)):
        N = r.passes["SampleDensity"][..., 0]
        ratio[name] = N[open_floor].mean() / N[comb].mean()
    assert ratio["fine"] < 0.6                     # the sharp shadow gets the samples
    assert ratio["coarse"] > 1.3 * ratio["fine"]   # coarse voxels spread occlusion onto open floor
    F = fine.passes["Filter"][..., 0]
    assert F[comb].mean() < F[open_floor].mean()


def test_reconstruction_keeps_the_widest_unbiased_filter_level():
    """A sharp vertical edge under wide filters (std 4 px): next to the edge the per-pixel choice
    among narrower levels (reconstruct.NARROW_SCALES) removes the wide filter's smear; far from
    it the wide, least noisy level is (nearly everywhere) kept (the level choice alone: without the
    radiance guide, whose edge stop has its own test in test_reconstruct.py)."""
    from core import adaptive
    from core.reconstruct import gather, reconstruct

    w, h, spp = 32, 16, 16
    rng = np.random.default_rng(3)
    pix = np.repeat(np.arange(w * h), spp)
    px = np.stack([pix % w, pix // w], -1) + rng.random((pix.size, 2))
    truth = np.where(px[:, 0] < 16.0, 0.1, 1.0)
    rgb = (truth + rng.normal(0.0, 0.05, pix.size))[:, None] * np.ones(3)
    store = adaptive._SampleStore(w * h)
    store.add(rgb, pix)
    F = np.broadcast_to(np.eye(2) * 16.0, (h, w, 2, 2)).copy()
    sgrid = store.grid(w, h)
    out = reconstruct(sgrid, F, 8.0, radiance_guide=False)
    wide = gather(sgrid, F)
    exact = np.where(np.arange(w) + 0.5 < 16.0, 0.1, 1.0)[None, :, None]
    near = np.r_[12:15, 17:20]       # 1 to 3 px from the edge (a single 0.5 level leaves ~40%)
    err_out = np.abs(out - exact)[:, near].mean()
    err_wide = np.abs(wide - exact)[:, near].mean()
    assert err_out < 0.1 * err_wide
    far = np.r_[0:6, 26:32]
    assert np.mean(np.isclose(out[:, far], wide[:, far]).all(-1)) > 0.9
    err_far = np.abs(out - exact)[:, far].mean()
    assert err_far < 1.3 * np.abs(wide - exact)[:, far].mean()
    assert err_far < 0.5 * np.abs(sgrid.box() - exact)[:, far].mean()


def test_filters_narrow_as_the_budget_grows_past_the_reference():
    from core.adaptive import FILTER_REFERENCE_SPP, budget_filters
    from core.reconstruct import MIN_FILTER_STD
    F = np.array([np.diag([9.0, 1.0]), np.eye(2) * MIN_FILTER_STD ** 2])
    assert budget_filters(F, FILTER_REFERENCE_SPP, 8.0) is F                # up to it: as planned
    got = budget_filters(F, 4 * FILTER_REFERENCE_SPP, 8.0)
    np.testing.assert_allclose(got[0], F[0] * 4 ** (-1 / 3))                # std x 4^(-1/6)
    np.testing.assert_allclose(got[1], F[1])                                # the narrowest stays
    # the Filter pass shows the filters the reconstruction used
    scene = _moving_plane((0.6, 0, 0))
    lo = _centre(_render(scene, spp=FILTER_REFERENCE_SPP).passes["Filter"])[..., 0]
    hi = _centre(_render(scene, spp=4 * FILTER_REFERENCE_SPP).passes["Filter"])[..., 0]
    wide = lo > 2 * MIN_FILTER_STD
    assert wide.mean() > 0.5
    np.testing.assert_allclose(hi[wide] / lo[wide], 4 ** (-1 / 6), rtol=1e-5)


def test_sample_store_sums_runs_and_scattered_samples_alike():
    # samples grouped by ascending pixel (a sampling chunk) take the run-by-run sums, others
    # the binned ones; both give every pixel's sums of rgb and rgb^2 and its count exactly
    from core.adaptive import _SampleStore
    rng = np.random.default_rng(4)
    counts = rng.integers(0, 5, 30)
    pixel = np.repeat(np.arange(30), counts)
    rgb = rng.random((pixel.size, 3))
    runs, mixed = _SampleStore(40), _SampleStore(40)
    runs.add(rgb, pixel)
    order = rng.permutation(pixel.size)
    mixed.add(rgb[order], pixel[order])
    np.testing.assert_array_equal(runs.n[:30], counts)
    np.testing.assert_array_equal(mixed.n, runs.n)
    for store in (runs, mixed):
        np.testing.assert_allclose(store.sum[:30], np.stack([np.bincount(pixel, rgb[:, c], 30) for c in range(3)], 1))
        np.testing.assert_allclose(store.sq[:30], np.stack([np.bincount(pixel, rgb[:, c] ** 2, 30) for c in range(3)], 1))
    assert not runs.sum[30:].any() and not mixed.sum[30:].any()
    for store, order in ((runs, np.arange(pixel.size)), (mixed, rng.permutation(pixel.size))):
        # a later round's samples count in the totals, not in the first round's sums
        assert not store.first()[0].any()
        store.add(rgb[order] * 2.0, pixel[order], first=True)
        store.add(rgb[order], pixel[order])
        n1, s1 = store.first()
        np.testing.assert_array_equal(n1[:30], counts)
        np.testing.assert_allclose(s1[:30], store.sum[:30] / 2.0)      # 2 rgb of rgb + 2 rgb + rgb
        np.testing.assert_array_equal(store.n[:30], 3 * counts)

"""Light sampling: irradiance against closed forms, pdf agreement between light sampling and
BSDF-ray hits (what MIS relies on), one-sidedness, spot cones, moving lights, the world map."""
import numpy as np
import pytest

from core import lights, textures
from core.build import SceneBuilder, rotate, translate
from core.scene import LIGHT_DISK, LIGHT_RECT

N = 200000


def _table(setup, motion_keys=1):
    b = SceneBuilder(4, 4, motion_keys)
    setup(b)
    return lights.LightTable(b.build())


def _irradiance(lt, p, normal=(0, 0, 1), time=0.5, seed=0, n=N):
    """Monte Carlo irradiance at point p on a surface with ``normal`` (light sampling only)."""
    rng = np.random.default_rng(seed)
    ls = lights.sample(lt, np.tile(p, (n, 1)).astype(float), np.full(n, time), rng.random((n, 2)), rng.random(n))
    cos = np.maximum(ls.wi @ np.asarray(normal, float), 0)
    ok = ls.pdf > 0
    val = np.where(ok[:, None], ls.radiance * cos[:, None] / np.where(ok, ls.pdf, 1)[:, None], 0)
    return val.mean(0), ls


def _rect_quadrant(x, y):
    """Irradiance / L below the corner of an x-by-y rectangle at unit height (form factor * pi)."""
    return 0.5 * (x / np.hypot(1, x) * np.arctan(y / np.hypot(1, x)) + y / np.hypot(1, y) * np.arctan(x / np.hypot(1, y)))


def test_rect_light_irradiance_matches_form_factor():
    h = 2.0
    lt = _table(lambda b: b.rect_light((3, 2, 1), 1.0, 0.6, translate(0, 0, h)))
    e, _ = _irradiance(lt, (0, 0, 0))
    want = 4 * _rect_quadrant(0.5 / h, 0.3 / h) * np.array([3, 2, 1])
    np.testing.assert_allclose(e, want, rtol=0.01)


def test_disk_light_irradiance_and_one_sidedness():
    h, r = 1.5, 0.5
    lt = _table(lambda b: b.disk_light((2, 2, 2), 2 * r, translate(0, 0, h)))
    e, _ = _irradiance(lt, (0, 0, 0))
    np.testing.assert_allclose(e, 2 * np.pi * r * r / (h * h + r * r), rtol=0.01)
    above, ls = _irradiance(lt, (0, 0, 2 * h), normal=(0, 0, -1))  # behind the light: it emits along -Z
    assert np.all(above == 0) and np.all(ls.pdf == 0)


def test_point_sphere_sun_and_cone_sun_irradiance():
    lt = _table(lambda b: b.point_light((10, 10, 10), (0, 0, 2)))
    e, ls = _irradiance(lt, (0, 0, 0), n=10)
    np.testing.assert_allclose(e, 10 / 4, rtol=1e-9)
    assert ls.delta.all()
    lt = _table(lambda b: b.point_light((10, 10, 10), (0, 0, 2), radius=0.5))
    e, ls = _irradiance(lt, (0, 0, 0))  # a uniform sphere: I / d^2 on axis, exactly
    np.testing.assert_allclose(e, 10 / 4, rtol=0.01)
    assert not ls.delta.any() and np.all(ls.dist > 1.5 - 1e-9) and np.all(ls.dist < 2)
    tilt = rotate((1, 0, 0), 0.3)
    lt = _table(lambda b: b.sun_light((3, 3, 3), tilt, angle=0.0))
    e, ls = _irradiance(lt, (0, 0, 0), n=10)
    np.testing.assert_allclose(e, 3 * np.cos(0.3), rtol=1e-9)
    assert np.all(np.isinf(ls.dist))
    lt = _table(lambda b: b.sun_light((3, 3, 3), np.eye(4), angle=np.radians(20)))
    e, _ = _irradiance(lt, (0, 0, 0))
    np.testing.assert_allclose(e, 3.0, rtol=0.01)  # Cycles' normalisation: E facing the sun


def test_spot_cone_and_blend():
    half, blend = np.radians(30), 0.4
    lt = _table(lambda b: b.spot_light((8, 8, 8), translate(0, 0, 1), half, blend))  # -Z points down
    cos_h = np.cos(half)
    for ang in (0.0, 0.2, 0.45, 0.6):
        p = np.array([np.tan(ang), 0.0, 0.0])
        e, _ = _irradiance(lt, p, n=4)
        d2 = 1 + np.tan(ang) ** 2
        x = np.clip((np.cos(ang) - cos_h) / ((1 - cos_h) * blend), 0, 1)
        want = 8 / d2 * np.cos(ang) * x * x * (3 - 2 * x)
        np.testing.assert_allclose(e[0], want, rtol=1e-5, atol=1e-9)
    sharp = _table(lambda b: b.spot_light((8, 8, 8), translate(0, 0, 1), half, 0.0))
    assert _irradiance(sharp, (np.tan(0.5), 0, 0), n=4)[0][0] > 0
    assert _irradiance(sharp, (np.tan(0.53), 0, 0), n=4)[0][0] == 0


def _world_scene(b):
    img = np.full((16, 32, 3), 0.1)
    img[5:7, 14:18] = 50.0  # a bright patch just above the horizon at +X
    b.set_world((1.0, 0.5, 0.25), b.texture(img))


@pytest.mark.parametrize("setup", [
    lambda b: b.rect_light((1, 2, 3), 1.0, 0.5, translate(0.2, 0, 1.5) @ rotate((1, 0, 0), 0.4)),
    lambda b: b.disk_light((1, 2, 3), 0.8, translate(0, 0.3, 1.2)),
    lambda b: b.point_light((5, 5, 5), (0.3, 0, 1.5), radius=0.3),
    lambda b: b.spot_light((5, 5, 5), translate(0, 0, 1.5), np.radians(40), 0.5, radius=0.2),
    lambda b: b.sun_light((2, 2, 2), rotate((0, 1, 0), 0.5), angle=0.3),
    lambda b: b.set_world((0.3, 0.3, 0.3)),
    _world_scene,
    lambda b: b.spot_light((5, 5, 5), [translate(0.3 * k, 0, 1.5) @ rotate((1, 0, 0), 0.2 * k) for k in range(3)],
                           np.radians(40), 0.5, radius=0.2),
    lambda b: b.rect_light((1, 2, 3), 1.0, 0.5, [translate(0.2 * k, 0, 1.5) @ rotate((0, 1, 0), 0.3 * k) for k in range(3)]),
], ids=["rect", "disk", "sphere", "spot_sphere", "sun_cone", "world", "envmap", "moving_spot", "moving_rect"])
def test_bsdf_rays_find_the_sampled_light_with_the_same_pdf(setup):
    lt = _table(setup, motion_keys=3)
    rng = np.random.default_rng(1)
    n = 2000
    p = np.zeros((n, 3))
    time = rng.random(n)
    ls = lights.sample(lt, p, time, rng.random((n, 2)), rng.random(n))
    ok = ls.pdf > 0
    assert ok.mean() > 0.5
    tmax = np.where(np.isinf(ls.dist), np.inf, ls.dist * (1 + 1e-6) + 1e-9)
    terms = lights.hit_emission(lt, p[ok], ls.wi[ok], time[ok], tmax[ok])
    assert len(terms) == 1
    mask, rad, pdf, _ = terms[0]
    assert mask.all()
    np.testing.assert_allclose(pdf, ls.pdf[ok], rtol=1e-6)
    np.testing.assert_allclose(rad, ls.radiance[ok], rtol=1e-6)


def test_envmap_pdf_integrates_to_one_and_importance_sampling_is_unbiased():
    lt = _table(_world_scene)
    rng = np.random.default_rng(2)
    d = rng.normal(size=(N, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    assert abs(lt.world_pdf(d).mean() * 4 * np.pi - 1) < 0.02
    uniform = lt.world_radiance(d).mean(0) * 4 * np.pi  # total radiance over the sphere
    ls = lights.sample(lt, np.zeros((N, 3)), np.zeros(N), rng.random((N, 2)), rng.random(N))
    np.testing.assert_allclose((ls.radiance / ls.pdf[:, None]).mean(0), uniform, rtol=0.02)
    # the bright patch sits at +X (Blender: +X is the centre of an equirect image), above the horizon
    strong = ls.wi[ls.radiance[:, 0] > 10]
    assert len(strong) > N / 4
    assert np.all(strong[:, 0] > 0.7) and np.all(strong[:, 2] > 0.1)


def test_world_map_with_nan_texels_stays_finite():
    def setup(b):
        img = np.full((8, 16, 3), 0.5)
        img[2, 3] = np.nan
        img[5, 9] = np.inf
        b.set_world((1, 1, 1), b.texture(img))
    lt = _table(setup)
    e, ls = _irradiance(lt, (0, 0, 0), n=20000)
    assert np.all(np.isfinite(e)) and np.all(np.isfinite(ls.pdf)) and np.all(np.isfinite(ls.radiance))
    np.testing.assert_allclose(e, 0.5 * np.pi, rtol=0.03)


def test_selection_probabilities_and_zero_size_lights():
    def setup(b):
        b.rect_light((1, 1, 1), 0.0, 1.0, translate(0, 0, 1))  # zero area: emits nothing
        b.rect_light((1, 1, 1), 1.0, 1.0, translate(0, 0, 1))
        b.point_light((100, 100, 100), (0, 0, 1))
        b.disk_light((5, 5, 5), 0.0, translate(0, 0, 1))
    lt = _table(setup)
    assert lt.prob[0] == 0 and lt.prob[3] == 0 and lt.prob[lt.n] == 0  # world black
    np.testing.assert_allclose(lt.prob.sum(), 1.0)
    assert lt.prob[2] > lt.prob[1] > 0
    e, ls = _irradiance(lt, (0, 0, 0), n=20000)
    assert np.all(np.isfinite(e)) and set(np.unique(ls.light)) <= {1, 2}
    np.testing.assert_allclose(e, 4 * _rect_quadrant(0.5, 0.5) + 100, rtol=0.02)
    empty = lights.LightTable(SceneBuilder(4, 4).build())
    ls = lights.sample(empty, np.zeros((3, 3)), np.zeros(3), np.zeros((3, 2)), np.zeros(3))
    assert np.all(ls.pdf == 0) and np.all(ls.radiance == 0)


def test_moving_light_interpolates_translation_and_rotation():
    keys = [translate(t, 0, 2) @ rotate((0, 0, 1), np.pi / 2 * t) for t in (0.0, 0.5, 1.0)]
    lt = _table(lambda b: b.rect_light((1, 1, 1), 2.0, 1.0, keys), motion_keys=3)
    c, ax, ay, az = lt.frames(np.zeros(3, int), np.array([0.0, 0.25, 1.0]))
    np.testing.assert_allclose(c, [[0, 0, 2], [0.25, 0, 2], [1, 0, 2]], atol=1e-12)
    np.testing.assert_allclose(ax[1], [np.cos(np.pi / 8), np.sin(np.pi / 8), 0], atol=1e-12)
    np.testing.assert_allclose(az, np.tile([0, 0, 1], (3, 1)), atol=1e-12)
    # the light is above (0, 0, 0) at t = 0 and has moved on at t = 1, as the irradiance shows
    e0, _ = _irradiance(lt, (0, 0, 0), time=0.0, n=20000)
    e1, _ = _irradiance(lt, (0, 0, 0), time=1.0, n=20000)
    assert e0[0] > e1[0] * 1.05


def _emitter_scene(b):
    from core.build import plane_mesh
    v, f, uv = plane_mesh(1.0, 0.6)
    b.mesh(v, f, b.material(diffuse=(0, 0, 0), emission=(3, 2, 1)), xform=translate(0, 0, 2))
    v, f, uv = plane_mesh(0.2, 0.2)
    b.mesh(v, f, b.material(diffuse=(0.5, 0.5, 0.5)), xform=translate(5, 5, 0))  # not an emitter


def test_emissive_triangles_are_two_sided_lights_with_matching_bsdf_pdf():
    lt = _table(_emitter_scene)
    assert lt.emit_tri.tolist() == [0, 1] and lt.prob[lt.n + 1] == 1.0
    want = 4 * _rect_quadrant(0.5 / 2, 0.3 / 2) * np.array([3, 2, 1])
    below, ls = _irradiance(lt, (0, 0, 0))
    np.testing.assert_allclose(below, want, rtol=0.01)
    above, _ = _irradiance(lt, (0, 0, 4), normal=(0, 0, -1))
    np.testing.assert_allclose(above, want, rtol=0.01)
    assert np.all(ls.light == lights.EMITTERS)
    ok = ls.pdf > 0
    # a BSDF ray along the sampled direction hits the triangle at ls.dist: same density
    c = lt.tri_corners(np.array([0, 1]), np.zeros(2))
    # find which triangle each direction crosses (point-in-triangle on the z = 2 plane)
    q = ls.wi[ok] * ls.dist[ok, None]
    a, b_, cc = c[0]
    v0, v1, v2 = b_ - a, cc - a, q - a
    d00, d01, d11 = v0 @ v0, v0 @ v1, v1 @ v1
    d20, d21 = v2 @ v0, v2 @ v1
    den = d00 * d11 - d01 * d01
    bv = (d11 * d20 - d01 * d21) / den
    bw = (d00 * d21 - d01 * d20) / den
    tri = np.where((bv >= -1e-9) & (bw >= -1e-9) & (bv + bw <= 1 + 1e-9), 0, 1)
    pdf = lt.emitter_pdf(tri, ls.wi[ok], ls.dist[ok], np.zeros(ok.sum()))
    np.testing.assert_allclose(pdf, ls.pdf[ok], rtol=1e-6)
    assert np.all(lt.emitter_pdf(np.array([2, 3]), ls.wi[:2], ls.dist[:2], np.zeros(2)) == 0)


def test_functions_accept_a_scene_instead_of_a_table():
    b = SceneBuilder(4, 4)
    b.disk_light((2, 2, 2), 1.0, translate(0, 0, 1.5))
    scene = b.build()
    rng = np.random.default_rng(3)
    u, ul = rng.random((50, 2)), rng.random(50)
    a = lights.sample(scene, np.zeros((50, 3)), np.zeros(50), u, ul)
    t = lights.sample(lights.LightTable(scene), np.zeros((50, 3)), np.zeros(50), u, ul)
    np.testing.assert_array_equal(a.pdf, t.pdf)
    assert len(lights.hit_emission(scene, np.zeros((50, 3)), a.wi, np.zeros(50), np.full(50, np.inf))) == 1


@pytest.mark.parametrize("setup", [
    lambda b: b.rect_light((3, 2, 1), 1.0, 0.5, translate(0, 0, 2)),                   # one area light
    lambda b: b.point_light((3, 2, 1), (0.5, 0, 2)),                                    # one point light
    lambda b: b.set_world((0.3, 0.4, 0.5)),                                              # the world alone
    lambda b: (b.rect_light((3, 2, 1), 1.0, 0.5, translate(0, 0, 2)), b.set_world((0.3, 0.4, 0.5))),
])
def test_a_single_pickable_light_is_sampled_as_by_the_selection(setup):
    # with one entry of positive selection probability, sample skips the selection search:
    # the very samples the search gives
    lt = _table(setup)
    assert lt.single == (int(np.flatnonzero(lt.prob > 0)[0]) if np.count_nonzero(lt.prob > 0) == 1 else None)
    rng = np.random.default_rng(5)
    n = 500
    p = np.column_stack([rng.uniform(-1, 1, (n, 2)), np.zeros(n)])
    t, u, ul = rng.random(n), rng.random((n, 2)), rng.random(n)
    fast = lights.sample(lt, p, t, u, ul)
    lt.single = None
    ref = lights.sample(lt, p, t, u, ul)
    for name in ("wi", "dist", "radiance", "pdf", "delta", "light"):
        np.testing.assert_array_equal(getattr(fast, name), getattr(ref, name), err_msg=name)
    assert np.all(ref.pdf > 0) and (lt.single is None or np.all(ref.light == ref.light[0]))

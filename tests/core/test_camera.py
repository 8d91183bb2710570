import numpy as np
import pytest

from core.build import SceneBuilder, look_at, rotate, scale, translate
from core.camera import Camera
from core.scene import FIT_HORIZONTAL, FIT_VERTICAL


def _scene(w=64, h=36, keys=1, xform=None, **cam):
    b = SceneBuilder(w, h, keys)
    b.set_camera(np.eye(4) if xform is None else xform, **cam)
    return b.build()


def _tan(cam, px):
    org, d = cam.rays(np.atleast_2d(px), np.full((1, 2), 0.5), np.zeros(1))
    return d[0, :2] / -d[0, 2]


def test_field_of_view_auto_fit_uses_the_wider_side():
    lens, sw = 35.0, 36.0
    wide = Camera(_scene(64, 36, lens_mm=lens, sensor_mm=(sw, 24)))
    assert _tan(wide, (64, 18))[0] == pytest.approx(sw / 2 / lens, rel=1e-12)
    assert _tan(wide, (32, 0))[1] == pytest.approx(sw / 2 / lens * 36 / 64, rel=1e-12)
    tall = Camera(_scene(36, 64, lens_mm=lens, sensor_mm=(sw, 24)))
    assert _tan(tall, (18, 0))[1] == pytest.approx(sw / 2 / lens, rel=1e-12)
    assert wide.pixels_per_tan == pytest.approx(64 * lens / sw)


def test_explicit_sensor_fits_and_pixel_aspect():
    horiz = Camera(_scene(36, 64, lens_mm=50, sensor_mm=(36, 24), fit=FIT_HORIZONTAL))
    assert _tan(horiz, (36, 32))[0] == pytest.approx(36 / 2 / 50, rel=1e-12)
    vert = Camera(_scene(64, 36, lens_mm=50, sensor_mm=(36, 24), fit=FIT_VERTICAL))
    assert _tan(vert, (32, 0))[1] == pytest.approx(24 / 2 / 50, rel=1e-12)
    # pixels twice as wide as tall: a square-pixel-count image covers half the height in tan
    sq = Camera(_scene(40, 40, lens_mm=50, sensor_mm=(36, 24)).replace(pixel_aspect=2.0))
    tx = _tan(sq, (40, 20))[0]
    ty = _tan(sq, (20, 0))[1]
    assert tx == pytest.approx(36 / 2 / 50) and ty == pytest.approx(tx / 2)


def test_shift_moves_the_image_by_a_fraction_of_the_fitted_side():
    cam = Camera(_scene(64, 36, lens_mm=50, sensor_mm=(36, 24), shift=(0.1, -0.05)))
    t = _tan(cam, (32, 18))
    assert t[0] == pytest.approx(0.1 * 36 / 50) and t[1] == pytest.approx(-0.05 * 36 / 50)


@pytest.mark.parametrize("z", [2.0, 3.5, 9.0, 40.0])
def test_circle_of_confusion_matches_the_thin_lens_formula(z):
    lens, sensor, w, zf = 50.0, 36.0, 320, 5.0
    radius = lens * 1e-3 / (2 * 2.0)
    cam = Camera(_scene(w, 180, lens_mm=lens, sensor_mm=(sensor, 24), fstop=2.0, focus_distance=zf))
    assert cam.aperture_radius == pytest.approx(radius)
    k = 256
    ang = np.arange(k) / k
    lens_uv = np.stack([np.full(k, 0.999999), ang], 1)  # blade-free disk edge: concentric map corners
    lens_uv = np.concatenate([lens_uv, np.stack([ang, np.full(k, 0.999999)], 1)])
    px = np.full((len(lens_uv), 2), [w / 2, 90.0])
    org, d = cam.rays(px, lens_uv, np.zeros(len(px)))
    s = (-z - org[:, 2]) / d[:, 2]
    hit = org + s[:, None] * d
    r_px = np.max(np.linalg.norm(hit[:, :2], axis=1)) / z * cam.pixels_per_tan
    expected = radius * (lens / sensor) * w * abs(1 / z - 1 / zf)
    assert r_px == pytest.approx(expected, rel=1e-3)


def test_rays_of_one_pixel_meet_on_the_focus_plane():
    cam = Camera(_scene(64, 36, fstop=1.4, focus_distance=3.0, blades=6, blade_rotation=0.3,
                        aperture_ratio=1.5))
    rng = np.random.default_rng(0)
    lens = rng.random((500, 2))
    px = np.full((500, 2), [10.3, 30.7])
    org, d = cam.rays(px, lens, np.zeros(500))
    hit = org + ((-3.0 - org[:, 2]) / d[:, 2])[:, None] * d
    assert np.ptp(hit[:, 0]) < 1e-12 and np.ptp(hit[:, 1]) < 1e-12
    assert np.ptp(org[:, 0]) > 0.01  # but they start across the aperture


def test_blade_polygon_and_aperture_ratio_bound_the_lens_points():
    radius, blades, rot, ratio = 0.01, 5, 0.4, 2.0
    cam = Camera(_scene(fstop=2.0, lens_mm=40, blades=blades, blade_rotation=rot, aperture_ratio=ratio))
    lens = np.random.default_rng(1).random((20000, 2))
    p = cam.lens_point(lens) / cam.aperture_radius
    p[:, 0] *= ratio
    # inside the polygon: every edge's half-plane (apothem cos(pi/n) along each edge normal)
    normals = rot + np.arange(blades) * 2 * np.pi / blades
    proj = p @ np.stack([np.cos(normals), np.sin(normals)])
    assert np.all(proj <= np.cos(np.pi / blades) + 1e-12)
    # uniform: the polygon's area, pi-free, from the fraction inside the inscribed circle
    inside = np.mean(np.linalg.norm(p, axis=1) < np.cos(np.pi / blades))
    area = blades * np.sin(np.pi / blades) * np.cos(np.pi / blades)
    assert inside == pytest.approx(np.pi * np.cos(np.pi / blades) ** 2 / area, abs=0.015)
    round_cam = Camera(_scene(fstop=2.0, lens_mm=40))
    q = round_cam.lens_point(lens) / round_cam.aperture_radius
    assert np.max(np.linalg.norm(q, axis=1)) <= 1 + 1e-12
    assert np.mean(np.linalg.norm(q, axis=1) < 0.5) == pytest.approx(0.25, abs=0.015)


def test_pinhole_and_focus_at_infinity_are_finite():
    pin = Camera(_scene(fstop=None, aperture_radius=0.0))
    lens = np.random.default_rng(2).random((50, 2))
    px = np.full((50, 2), 5.5)
    org, d = pin.rays(px, lens, np.zeros(50))
    assert np.ptp(org, axis=0).max() == 0 and np.ptp(d, axis=0).max() == 0
    far = Camera(_scene(fstop=2.0, focus_distance=1e300))
    org_f, d_f = far.rays(px, lens, np.zeros(50))
    assert np.all(np.isfinite(d_f)) and np.ptp(org_f, axis=0).max() > 0
    np.testing.assert_allclose(d_f, d, atol=1e-12)  # parallel rays: a point at infinity is sharp


def test_near_and_far_clip():
    cam = Camera(_scene(clip=(0.5, 20.0)))
    px = np.array([[0.0, 0.0], [32.0, 18.0]])
    org, d = cam.rays(px, np.full((2, 2), 0.5), np.zeros(2))
    depth = -org[:, 2]
    np.testing.assert_allclose(depth, 0.5)
    end = org + cam.clip_tmax(px)[:, None] * d
    np.testing.assert_allclose(-end[:, 2], 20.0)
    org2, d2, tmax = cam.rays(px, np.full((2, 2), 0.5), np.zeros(2), with_tmax=True)
    np.testing.assert_array_equal(tmax, cam.clip_tmax(px))
    np.testing.assert_array_equal(org2, org) and np.testing.assert_array_equal(d2, d)


@pytest.mark.parametrize("xform", [look_at((1, -3, 2), (0, 0, 0.5)), look_at((1, -3, 2), (0, 0, 0.5)) @ np.diag([2.0, 0.5, 3.0, 1.0])])
def test_ray_directions_are_unit_under_rotated_and_scaled_cameras(xform):
    cam = Camera(_scene(xform=xform, fstop=2.8, focus_distance=3.0))
    rng = np.random.default_rng(5)
    org, d = cam.rays(rng.random((300, 2)) * [64, 36], rng.random((300, 2)), np.zeros(300))
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-14)


def test_camera_motion_interpolates_translation_and_slerps_rotation():
    keys = [translate(0, 0, 0) @ rotate((0, 0, 1), 0.0),
            translate(1, 0, 0) @ rotate((0, 0, 1), np.pi / 4),
            translate(4, 0, 0) @ rotate((0, 0, 1), np.pi / 2)]
    base = look_at((0, 0, 0), (0, 1, 0))
    cam = Camera(_scene(keys=3, xform=[k @ base for k in keys]))
    assert cam.moving
    t = np.array([0.0, 0.25, 0.5, 0.75, 1.0])
    np.testing.assert_allclose(cam.position(t)[:, 0], [0, 0.5, 1, 2.5, 4], atol=1e-12)
    ang = np.arctan2(cam.forward(t)[:, 1], cam.forward(t)[:, 0])
    np.testing.assert_allclose(ang, np.pi / 2 + np.array([0, 1, 2, 3, 4]) * np.pi / 8, atol=1e-9)


def test_project_inverts_rays_with_shift_aspect_and_motion():
    keys = [look_at((0, -5, 1), (0, 0, 0)), look_at((0.5, -4, 1.5), (0.2, 0, 0))]
    scene = _scene(50, 30, keys=2, xform=keys, shift=(0.05, 0.1)).replace(pixel_aspect=1.3)
    cam = Camera(scene)
    rng = np.random.default_rng(4)
    px = rng.random((200, 2)) * [50, 30]
    t = rng.random(200)
    org, d = cam.rays(px, np.full((200, 2), 0.5), t)
    p = org + (rng.random(200) * 10 + 1)[:, None] * d
    back, depth = cam.project(p, t)
    np.testing.assert_allclose(back, px, atol=1e-9)
    assert np.all(depth > 0)
    behind = cam.position(t[:3]) - 2 * cam.forward(t[:3])
    px_b, depth_b = cam.project(behind, t[:3])
    assert np.all(depth_b < 0) and np.all(px_b == 0)


@pytest.mark.parametrize("fstop", [None, 2.8])
def test_still_scaled_camera_rays_equal_the_camera_space_rays_transformed(fstop):
    # a still camera whose matrix is not a pure rotation (exported cameras carry a scale) builds
    # its rays column by column: the very rays of rays_camera, moved to the near clip, under
    # the camera matrix, renormalised
    from core.geometry import dot_rows, scale_rows, transform_rows
    b = SceneBuilder(32, 18, 1)
    b.set_camera(look_at((1, -6, 2), (0, 0, 0.5)) @ scale(1.3, 1.3, 1.3), lens_mm=40, fstop=fstop,
                 focus_distance=5.0)
    cam = Camera(b.build())
    assert not cam.moving and not cam._rotation0 and (cam.aperture_radius > 0) == (fstop is not None)
    rng = np.random.default_rng(2)
    px, lens = rng.random((500, 2)) * [32, 18], rng.random((500, 2))
    org, d, tmax = cam.rays(px, lens, np.zeros(500), with_tmax=True)
    o, dc, cos = cam.rays_camera(px, lens)
    o = o + scale_rows(dc, cam.clip[0] / cos)
    a, t = cam.motion.lin0[0], cam.motion.trans[0, 0]
    ref_d = transform_rows(dc, a)
    scale_rows(ref_d, 1.0 / np.sqrt(dot_rows(ref_d, ref_d)), out=ref_d)
    np.testing.assert_array_equal(org, transform_rows(o, a, t))
    np.testing.assert_array_equal(d, ref_d)
    np.testing.assert_array_equal(tmax, cam.clip_tmax(px))

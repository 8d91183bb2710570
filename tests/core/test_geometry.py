import numpy as np
import pytest

from core.accel import Accel
from core.build import SceneBuilder, box_mesh, look_at, plane_mesh, rotate, scale, sphere_mesh, translate
from core.camera import Camera
from core.geometry import MotionKeys, ray_offset, surface
from core.sampling import stratified_samples


def _trace(scene, org, d, t):
    acc = Accel(scene)
    h = acc.intersect(org, d, t)
    return acc, h, surface(scene, h, t, d, acc.motion)



def _downward_rays(rng, n, xs, ys):
    """n rays from z = 6 over the box xs x ys, pointing down within about 3 degrees, at random
    shutter times: (origins (n, 3), directions (n, 3), times (n,))."""
    org = np.column_stack([rng.uniform(*xs, n), rng.uniform(*ys, n), np.full(n, 6.0)])
    d = np.column_stack([rng.normal(0, 0.05, (n, 2)), -np.ones(n)])
    return org, d, rng.random(n)

def test_motion_keys_reproduce_keys_and_interpolate():
    keys = np.stack([translate(1, 2, 3) @ rotate((1, 1, 0), 0.4) @ scale(2, 1, 0.5),
                     translate(-1, 0, 3) @ rotate((1, 1, 0), 2.0) @ scale(2, 1, 0.5)])
    mk = MotionKeys(keys)
    a, b = mk.at(np.array([0.0, 1.0]))
    np.testing.assert_allclose(a, keys[:, :3, :3], atol=1e-12)
    np.testing.assert_allclose(b, keys[:, :3, 3], atol=1e-12)
    a, b = mk.at(np.array([0.5]))
    np.testing.assert_allclose(a[0], (rotate((1, 1, 0), 1.2) @ scale(2, 1, 0.5))[:3, :3], atol=1e-12)
    ainv, binv = mk.inverse_at(np.array([0.3]))
    a, b = mk.at(np.array([0.3]))
    np.testing.assert_allclose(ainv[0] @ a[0], np.eye(3), atol=1e-12)


def test_normals_uv_material_under_nonuniform_scale():
    v, f, uv = sphere_mesh(1.0, 64, 32)
    b = SceneBuilder(4, 4)
    m0, m1 = b.material(), b.material(diffuse=(1, 0, 0))
    b.mesh(v, f, m1, xform=scale(2.0, 1.0, 0.5), uvs=uv, normals=v)
    scene = b.build()
    rng = np.random.default_rng(0)
    d = -rng.normal(size=(300, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    org = -6 * d
    _, h, s = _trace(scene, org, d, np.zeros(300))
    assert s.valid.all() and np.all(s.material == m1) and np.all(s.obj == 0) and s.front.all()
    # the ellipsoid x^2/4 + y^2 + z^2/0.25 = 1: normal along its gradient
    grad = s.p * [1 / 4, 1, 4]
    grad /= np.linalg.norm(grad, axis=1, keepdims=True)
    assert np.min(np.sum(s.ns * grad, axis=1)) > 0.999
    assert np.min(np.sum(s.ng * grad, axis=1)) > 0.97  # facets
    assert np.all(np.sum(s.ng * d, axis=1) < 0)
    np.testing.assert_allclose(np.linalg.norm(s.ns, axis=1), 1, atol=1e-12)
    np.testing.assert_allclose(np.sum((s.p * [0.5, 1, 2]) ** 2, axis=1), 1, atol=0.01)
    # UVs: u follows the longitude of the object-space point
    lon = np.mod(np.arctan2(s.p[:, 1], s.p[:, 0] / 2), 2 * np.pi) / (2 * np.pi)
    dist = np.abs(((s.uv[:, 0] - lon) + 0.5) % 1 - 0.5)
    assert np.median(dist) < 0.01


def test_backface_hits_flip_normals_towards_the_ray():
    v, f, _ = plane_mesh(2, 2)
    b = SceneBuilder(4, 4)
    b.mesh(v, f, b.material())
    scene = b.build()
    org = np.array([[0.1, 0.2, 1.0], [0.1, 0.2, -1.0]])
    d = np.array([[0, 0, -1.0], [0, 0, 1.0]])
    _, _, s = _trace(scene, org, d, np.zeros(2))
    assert s.front.tolist() == [True, False]
    np.testing.assert_allclose(s.ng, [[0, 0, 1], [0, 0, -1]])
    np.testing.assert_allclose(s.ns, s.ng)


def test_velocity_of_translating_rotating_and_deforming_objects():
    v, f, _ = box_mesh(1, 1, 1)
    b = SceneBuilder(4, 4, 3)
    m = b.material()
    b.mesh(v, f, m, xform=[translate(0.25 * k, 0, 0) for k in range(3)])  # 0.5 m per shutter
    w = 0.6
    b.mesh(v, f, m, xform=[translate(5, 0, 0) @ rotate((0, 0, 1), w * k / 2) for k in range(3)])
    pv, pf, _ = plane_mesh(1, 1)
    keys = np.stack([pv + [10, 0, 0.4 * k] for k in range(3)])                               # 0.8 m/shutter
    b.mesh(pv, pf, m, vertex_keys=keys)
    scene = b.build()
    org = np.array([[0.3, 0.2, 5.0], [5.2, 0.1, 5.0], [10.1, 0.1, 5.0]])
    d = np.tile([0, 0, -1.0], (3, 1))
    for t in (0.0, 0.4, 0.5, 1.0):
        _, h, s = _trace(scene, org, d, np.full(3, t))
        assert s.valid.all()
        np.testing.assert_allclose(s.velocity[0], [0.5, 0, 0], atol=1e-9)
        r = s.p[1] - [5, 0, 0]
        np.testing.assert_allclose(s.velocity[1], np.cross([0, 0, w], r), atol=1e-6)
        np.testing.assert_allclose(s.velocity[2], [0, 0, 0.8], atol=1e-9)
        assert s.p[2, 2] == pytest.approx(0.8 * t, abs=1e-6)  # exact time, not the slice's


@pytest.mark.parametrize("size", [1e-3, 1.0, 1e3, 1e4])
def test_spawned_rays_do_not_self_intersect_at_any_scale(size):
    v, f, _ = sphere_mesh(size, 48, 24)
    pv, pf, _ = plane_mesh(8 * size, 8 * size)
    b = SceneBuilder(4, 4, 2)
    m = b.material()
    b.mesh(v, f, m, xform=[translate(3 * size, 0, 2 * size), translate(3.2 * size, 0, 2 * size)])
    b.mesh(pv, pf, m, xform=translate(3 * size, 0, 0))
    scene = b.build()
    rng = np.random.default_rng(1)
    n = 2000
    eye = np.array([3 * size, -6 * size, 3 * size])
    target = np.array([3 * size, 0, size]) + rng.uniform(-3, 3, (n, 3)) * size
    d = target - eye
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    t = rng.random(n)
    acc, h, s = _trace(scene, np.tile(eye, (n, 1)), d, t)
    assert s.valid.mean() > 0.5
    sel = s.valid
    # rays leaving into the hemisphere of ng must not hit the surface they start on
    out = rng.normal(size=(n, 3))
    out = np.where((np.sum(out * s.ng, axis=1) < 0)[:, None], -out, out)
    out = np.where(sel[:, None], out, [0, 0, 1])
    origin = s.spawn(out)
    h2 = acc.intersect(origin[sel], out[sel], t[sel])
    same = (h2.tri == s.tri[sel]) & (h2.t < 1e-3 * size)
    assert same.sum() == 0
    # and reach points just in front of them without being blocked by their own surface
    near = origin[sel] + 1e-2 * size * s.ng[sel]
    blocked = acc.occluded(origin[sel], near - origin[sel], t[sel], np.full(sel.sum(), 1 - 1e-6))
    assert blocked.mean() < 0.01
    assert np.all(ray_offset(s.p[sel]) > 0)


def test_camera_inside_closed_geometry_sees_only_its_inside():
    v, f, _ = sphere_mesh(2.0, 32, 16)
    b = SceneBuilder(32, 18)
    b.mesh(v, f, b.material())
    b.set_camera(look_at((0.3, -0.2, 0.1), (1, 1, 0.5)), fstop=2.0, focus_distance=1.0)
    scene = b.build()
    cam = Camera(scene)
    smp = stratified_samples(np.full(32 * 18, 4), np.arange(32 * 18), 32, np.random.default_rng(0),
                             scene.active_dims())
    org, d = cam.rays(smp.px, smp.lens, smp.time)
    acc, h, s = _trace(scene, org, d, smp.time)
    assert s.valid.all() and not s.front.any()
    assert np.all(np.linalg.norm(s.p, axis=1) <= 2.0 + 1e-6) and np.all(np.linalg.norm(s.p, axis=1) > 1.9)
    assert np.all(np.sum(s.ng * d, axis=1) < 0)
    assert np.all(np.isfinite(s.ng)) and np.all(np.isfinite(s.velocity))


def test_front_follows_object_space_winding_under_mirroring():
    v, f, _ = plane_mesh(2, 2)
    b = SceneBuilder(4, 4)
    m = b.material()
    b.mesh(v, f, m, xform=scale(-1.0, 1.0, 1.0))                    # mirrored in x
    b.mesh(v, f, m, xform=translate(5, 0, 0) @ scale(1.0, 1.0, -1.0))  # mirrored in z: faces -Z
    scene = b.build()
    org = np.array([[0.1, 0.2, 1.0], [5.1, 0.2, 1.0], [5.1, 0.2, -1.0]])
    d = np.array([[0, 0, -1.0], [0, 0, -1.0], [0, 0, 1.0]])
    _, _, s = _trace(scene, org, d, np.zeros(3))
    assert s.front.tolist() == [True, False, True]
    np.testing.assert_allclose(s.ng, [[0, 0, 1], [0, 0, 1], [0, 0, -1]], atol=1e-12)


def test_world_corners_follow_object_and_vertex_keys():
    from core.build import SceneBuilder, plane_mesh, translate
    from core.geometry import MotionKeys, world_corners

    b = SceneBuilder(8, 8, motion_keys=3)
    v, f, _ = plane_mesh(1, 1)
    keys = np.stack([v, v + (0, 0, 1.0), v + (0, 0, 2.0)])          # deforming: z rises 2 over the shutter
    b.mesh(v, f, b.material(), xform=[translate(2.0 * k, 0, 0) for k in range(3)], vertex_keys=keys)
    scene = b.build()
    t = np.array([0.0, 0.25, 1.0])
    c = world_corners(scene, MotionKeys(scene.object_xform), np.array([0, 1, 1]), t)
    want = v[f[[0, 1, 1]]] + np.stack([4.0 * t, np.zeros(3), 2.0 * t], 1)[:, None, :]
    np.testing.assert_allclose(c, want, atol=1e-6)


def _random_keys(rng, m):
    """Keys (m, 4, 4) of a random rigid motion with a fixed non-uniform scale."""
    axis = rng.normal(size=3)
    s = scale(*rng.uniform(0.3, 3.0, 3))
    return np.stack([translate(*rng.normal(size=3)) @ rotate(axis, rng.uniform(-4, 4)) @ s for _ in range(m)])


@pytest.mark.parametrize("m", [2, 3])
def test_inverse_transforms_match_numpy_inverse_of_the_interpolated_transform(m):
    rng = np.random.default_rng(7)
    keys = [_random_keys(rng, m) for _ in range(3)]
    keys.append(np.stack([rotate((1, 2, 3), 3.5 * k) @ scale(2.0, 1.0, 0.5) for k in range(m)]))  # > 180 deg per key
    keys.append(np.stack([translate(k, 0, 0) @ rotate((0, 1, 0), 1.0 * k) @ scale(1 + 0.5 * k, 1, 2 - 0.3 * k)
                          for k in range(m)]))                                       # scale varies: S(t) per ray
    keys.append(np.stack([translate(0.5 * k, 1, 0) for k in range(m)]))              # pure translation
    keys.append(np.stack([translate(1, 2, 3) @ scale(0.7)] * m))                     # still
    mk = MotionKeys(np.stack(keys))
    assert mk.rest_static.tolist() == [True, True, True, True, False, True, True]
    n = 500
    t = rng.random(n)
    t[:3] = [0.0, 1.0, 0.5]
    p, v = rng.normal(size=(n, 3)) * 4, rng.normal(size=(n, 3))
    late = 0.5 + 0.5 * t        # with m = 3, every row in the second key segment
    for o in range(mk.k):
        for tt in (t, late):
            a, b = mk.at(tt, np.full(n, o))
            inv = np.linalg.inv(a)
            lp, lv = mk.to_local(tt, o, p, v)
            np.testing.assert_allclose(lp, np.einsum("nij,nj->ni", inv, p - b), rtol=1e-10, atol=1e-10)
            np.testing.assert_allclose(lv, np.einsum("nij,nj->ni", inv, v), rtol=1e-10, atol=1e-10)
        a, b = mk.at(t, np.full(n, o))
        inv = np.linalg.inv(a)
        ainv, binv = mk.inverse_at(t, np.full(n, o))
        np.testing.assert_allclose(ainv, inv, rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(binv, -np.einsum("nij,nj->ni", inv, b), rtol=1e-10, atol=1e-10)
        a2, b2, ainv2 = mk.at_and_inverse(t, np.full(n, o))
        np.testing.assert_array_equal(a2, a)
        np.testing.assert_allclose(ainv2, inv, rtol=1e-10, atol=1e-10)
    # the keys themselves are reproduced, the > 180 degree turn included
    for j in range(m):
        a, b = mk.at(np.full(mk.k, j / (m - 1)), np.arange(mk.k))
        np.testing.assert_allclose(a, np.stack(keys)[:, j, :3, :3], atol=1e-12)
        np.testing.assert_allclose(b, np.stack(keys)[:, j, :3, 3], atol=1e-12)


def test_float32_rounded_keys_share_one_scale_and_stay_within_rounding():
    keys = np.stack([translate(0, 0, 1) @ rotate((0, 0, 1), 2.0 * k) @ scale(1.5) for k in range(3)])
    keys32 = keys.astype(np.float32).astype(np.float64)  # Blender's matrices are float32
    mk = MotionKeys(keys32)
    assert mk.rest_static[0]  # S differs between keys by float32 rounding only
    a, b = mk.at(np.array([0.0, 0.5, 1.0]))
    np.testing.assert_allclose(a, keys32[:, :3, :3], atol=1e-6)
    # a real scale change of 1e-4 is kept exactly
    keys[2] = keys[2] @ scale(1 + 1e-4)
    mk = MotionKeys(keys)
    assert not mk.rest_static[0]
    a, _ = mk.at(np.array([1.0]))
    np.testing.assert_allclose(a[0], keys[2, :3, :3], atol=1e-12)
    ainv, _ = mk.inverse_at(np.array([0.75]))
    a, _ = mk.at(np.array([0.75]))
    np.testing.assert_allclose(ainv[0] @ a[0], np.eye(3), atol=1e-12)


def test_zero_scale_keys_give_a_finite_pseudo_inverse():
    keys = np.stack([scale(1.0, 1.0, 0.0), rotate((0, 0, 1), 1.0) @ scale(1.0, 1.0, 0.0)])
    mk = MotionKeys(keys)
    t = np.linspace(0, 1, 7)
    ainv, binv = mk.inverse_at(t)
    a, _ = mk.at(t)
    assert np.all(np.isfinite(ainv)) and np.all(np.isfinite(binv))
    np.testing.assert_allclose(ainv, np.linalg.pinv(a), atol=1e-12)
    lp, lv = mk.to_local(t, 0, np.ones((7, 3)), np.ones((7, 3)))
    assert np.all(np.isfinite(lp)) and np.all(np.isfinite(lv))


def test_row_helpers_match_matrix_products():
    from core.geometry import dot_rows, transform_rows
    rng = np.random.default_rng(3)
    x, y, a, b = rng.normal(size=(50, 3)), rng.normal(size=(50, 3)), rng.normal(size=(3, 3)), rng.normal(size=3)
    np.testing.assert_allclose(dot_rows(x, y), np.sum(x * y, axis=1), rtol=1e-14)
    np.testing.assert_allclose(dot_rows(b, x), x @ b, rtol=1e-13)
    np.testing.assert_allclose(transform_rows(x, a, b), x @ a.T + b, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(transform_rows(x, a), x @ a.T, rtol=1e-13, atol=1e-15)
    from core.geometry import scale_rows
    s = rng.normal(size=50)
    np.testing.assert_array_equal(scale_rows(x, s), x * s[:, None])
    inplace = x.copy()
    assert scale_rows(inplace, s, out=inplace) is inplace and np.array_equal(inplace, x * s[:, None])


def test_surface_of_a_mixed_batch_equals_the_surfaces_of_its_rays():
    v, f, _ = box_mesh(1, 1, 1)
    b = SceneBuilder(4, 4, 3)
    m0, m1 = b.material(), b.material(diffuse=(1, 0, 0))
    pv, pf, puv = plane_mesh(4, 4)
    b.mesh(pv, pf, m0, uvs=puv)                                                   # still
    b.mesh(v, f, m1, xform=[translate(0.4 * k, 0, 1) @ rotate((0, 0, 1), 0.3 * k) for k in range(3)])  # rigid
    b.mesh(pv, pf, m1, uvs=puv, vertex_keys=np.stack([pv + [5, 0, 0.2 * k] for k in range(3)]))  # deforming
    scene = b.build()
    n = 200
    org, d, t = _downward_rays(np.random.default_rng(4), n, (-2, 8), (-2.5, 2.5))
    acc, h, s = _trace(scene, org, d, t)
    kinds = np.where(h.tri < 0, -1, scene.tri_object[np.maximum(h.tri, 0)])
    assert {-1, 0, 1, 2} <= set(kinds.tolist())
    for i in range(n):  # reference: one ray at a time (a single kind per batch)
        one = surface(scene, acc.intersect(org[i:i + 1], d[i:i + 1], t[i:i + 1]), t[i:i + 1], d[i:i + 1], acc.motion)
        for name in ("p", "ng", "ns", "uv", "velocity", "offset", "t"):
            np.testing.assert_allclose(getattr(s, name)[i], getattr(one, name)[0], rtol=1e-12, atol=1e-12)
        for name in ("material", "obj", "tri", "front", "valid"):
            assert getattr(s, name)[i] == getattr(one, name)[0]
    assert np.all(s.material[kinds < 0] == -1) and np.all(s.t[kinds < 0] == np.inf)
    # the hit rows alone (uniform's path): the same rows, and expanded back the same Surface
    from core.geometry import expand_surface, hit_surface
    idx, rows = hit_surface(scene, h, t, d, acc.motion)
    np.testing.assert_array_equal(idx, np.flatnonzero(kinds >= 0))
    full = expand_surface(rows, idx, h)
    for name in ("p", "ng", "ns", "uv", "velocity", "offset", "t", "material", "obj", "tri", "front", "valid"):
        np.testing.assert_array_equal(getattr(rows, name), getattr(s, name)[idx])
        np.testing.assert_array_equal(getattr(full, name), getattr(s, name))


def test_rates_match_central_differences_of_the_interpolated_transform():
    rng = np.random.default_rng(11)
    keys = [_random_keys(rng, 3) for _ in range(3)]
    keys.append(np.stack([rotate((1, 2, 3), 3.5 * k) @ scale(2.0, 1.0, 0.5) for k in range(3)]))   # > 180 deg
    keys.append(np.stack([rotate((0, 0, 1), 0.01 * k) for k in range(3)]))          # linear-interpolation segments
    keys.append(np.stack([rotate((0, 1, 0), 1.0 * k) @ scale(1 + 0.5 * k, 1, 1) for k in range(3)]))  # S varies
    mk = MotionKeys(np.stack(keys))
    assert mk.seg_lerp[4].all() and not mk.rest_static[5]
    n = 400
    t = np.clip(rng.random(n), 0.01, 0.99)
    t = np.where(np.abs(t - 0.5) < 0.01, 0.45, t)  # away from the key in the middle
    for o in range(mk.k):
        idx = np.full(n, o)
        da, db = mk.rates(t, idx)
        a, _ = mk.at(t, idx)
        np.testing.assert_array_equal(mk.rates(t, idx, a)[0], da)
        h = 1e-6
        ap, bp = mk.at(t + h, idx)
        am, bm = mk.at(t - h, idx)
        np.testing.assert_allclose(da, (ap - am) / (2 * h), atol=1e-6 * (1 + np.abs(da).max()))
        np.testing.assert_allclose(db, (bp - bm) / (2 * h), atol=1e-6 * (1 + np.abs(db).max()))


def test_translating_objects_from_the_triangle_table_match_their_keys():
    # a translating object (turned, scaled and mirrored, the same linear part at every key) is
    # read from the TriangleTable at key 0 and moved; the keys' own evaluation is the reference
    import dataclasses

    from core.geometry import _SHIFTED
    v, f, uv = sphere_mesh(0.8, 24, 12)
    b = SceneBuilder(4, 4, 3)
    m0 = b.material()
    lin = rotate((1, 2, 0), 0.7) @ scale(1.5, -0.8, 1.2)
    b.mesh(v, f, m0, uvs=uv, normals=v, xform=[translate(0.7 * k, 0.2 * k * k, 1) @ lin for k in range(3)])
    scene = b.build()
    n = 400
    org, d, t = _downward_rays(np.random.default_rng(8), n, (-1, 2.5), (-1.2, 1.6))
    acc, h, s = _trace(scene, org, d, t)
    assert np.all(acc.triangles.kind == _SHIFTED) and np.count_nonzero(s.valid) > n // 4
    ref = surface(scene, dataclasses.replace(h, triangles=None), t, d, acc.motion)
    for name, tol in (("p", 1e-12), ("ng", 1e-12), ("ns", 1e-6), ("velocity", 1e-12), ("offset", 1e-15),
                      ("uv", 0.0)):
        np.testing.assert_allclose(getattr(s, name), getattr(ref, name), rtol=0, atol=tol, err_msg=name)
    np.testing.assert_array_equal(s.front, ref.front)
    assert np.abs(s.velocity[s.valid]).max() > 0.5


def test_turning_objects_from_the_triangle_table_match_their_keys():
    # objects turning rigidly (one S at every key, slerp segments: a scaled and mirrored one
    # spinning past 180 degrees while it moves, and a turning one next to a translating one) are
    # read from the TriangleTable in their S x space and turned at the ray's time; the keys' own
    # evaluation is the reference (the offset is a bound, of the same size)
    import dataclasses

    from core.geometry import _SHIFTED, _TURNING
    v, f, uv = sphere_mesh(0.6, 24, 12)
    b = SceneBuilder(4, 4, 3)
    m0 = b.material()
    lin = scale(1.4, -0.7, 1.1)
    b.mesh(v, f, m0, uvs=uv, normals=v,
           xform=[translate(-0.6 + 0.3 * k, 0.1 * k, 1) @ rotate((0.3, 0.2, 1), 1.9 * k) @ lin for k in range(3)])
    b.mesh(v, f, m0, uvs=uv, normals=v, xform=[translate(1.2, 0.2 * k, 1) @ rotate((1, 0, 0), 0.4 * k) for k in range(3)])
    b.mesh(v, f, m0, uvs=uv, normals=v, xform=[translate(0.3 * k, -1.3, 1) for k in range(3)])
    scene = b.build()
    n = 1500
    org, d, t = _downward_rays(np.random.default_rng(9), n, (-1.6, 2.0), (-2.0, 1.3))
    acc, h, s = _trace(scene, org, d, t)
    kinds = acc.triangles.kind[h.tri[s.valid]]
    assert set(np.unique(kinds).tolist()) == {_TURNING, _SHIFTED} and np.count_nonzero(kinds == _TURNING) > n // 8
    ref = surface(scene, dataclasses.replace(h, triangles=None), t, d, acc.motion)
    for name, tol in (("p", 1e-12), ("ng", 1e-12), ("ns", 1e-6), ("velocity", 1e-11), ("uv", 0.0)):
        np.testing.assert_allclose(getattr(s, name), getattr(ref, name), rtol=0, atol=tol, err_msg=name)
    np.testing.assert_array_equal(s.front, ref.front)
    hit = s.valid   # |R S x|_inf <= |S x|_2 <= sqrt(3) |A|_inf |x|_inf: at most sqrt(3) times the keys' bound
    assert np.all(s.offset[hit] >= ray_offset(s.p[hit])) and np.all(s.offset[hit] <= 1.75 * ref.offset[hit])
    assert np.abs(s.velocity[hit]).max() > 1.0

import numpy as np
import pytest

from core.accel import Accel
from core.build import SceneBuilder, box_mesh, plane_mesh, rotate, scale, sphere_mesh, translate
from core.scene import empty_scene


def _down(n, x=0.0, y=0.0, z=10.0):
    org = np.tile([x, y, z], (n, 1)).astype(float)
    return org, np.tile([0.0, 0.0, -1.0], (n, 1))


def _snapshot(xform, verts, faces):
    b = SceneBuilder(4, 4)
    b.mesh(verts, faces, b.material(), xform=xform)
    return Accel(b.build())


def test_static_hit_distance_triangle_and_barycentrics():
    b = SceneBuilder(4, 4)
    v, f, _ = plane_mesh(4, 4)
    b.mesh(v, f, b.material(), xform=translate(0, 0, 1))
    scene = b.build()
    acc = Accel(scene)
    rng = np.random.default_rng(0)
    xy = rng.uniform(-1.9, 1.9, (100, 2))
    org = np.column_stack([xy, np.full(100, 5.0)])
    h = acc.intersect(org, np.tile([0, 0, -1.0], (100, 1)), 0.5)
    np.testing.assert_allclose(h.t, 4.0, rtol=1e-6)
    p = scene.positions[0][scene.tri_vertices[h.tri]].astype(float)
    q = (1 - h.u - h.v)[:, None] * p[:, 0] + h.u[:, None] * p[:, 1] + h.v[:, None] * p[:, 2]
    np.testing.assert_allclose(q[:, :2], xy, atol=1e-5)
    miss = acc.intersect([[5.0, 5, 5]], [[0, 0, -1.0]], 0.0)
    assert miss.tri[0] == -1 and np.isinf(miss.t[0])
    short = acc.intersect(org[:3], np.tile([0, 0, -1.0], (3, 1)), 0.5, tmax=3.9)
    assert np.all(short.tri == -1)


@pytest.mark.parametrize("motion", ["translate", "rotate", "scale"])
def test_rigid_motion_is_exact_against_still_snapshots(motion):
    v, f, _ = box_mesh(1.0, 0.6, 0.3)
    if motion == "translate":
        keys = [translate(0.7 * k, 0.2 * k, 0) for k in range(3)]
    elif motion == "rotate":
        keys = [translate(0, 0, 0.1 * k) @ rotate((0.2, 0.3, 1.0), 1.1 * k) for k in range(3)]
    else:
        keys = [scale(1 + 0.5 * k, 1.0, 1 - 0.2 * k) @ rotate((0, 0, 1), 0.3 * k) for k in range(3)]
    b = SceneBuilder(4, 4, 3)
    b.mesh(v, f, b.material(), xform=keys)
    acc = Accel(b.build())
    assert [g.kind for g in acc.groups] == ["rigid"]
    rng = np.random.default_rng(1)
    n = 400
    org = rng.uniform(-1.5, 1.5, (n, 3)) + [0.7, 0.2, 6.0]
    target = rng.uniform(-0.8, 0.8, (n, 3)) + [0.7, 0.2, 0]
    d = target - org
    times = (0.0, 0.3, 0.5, 0.85, 1.0)
    pick = rng.integers(0, len(times), n)
    mixed = acc.intersect(org, d, np.take(times, pick))   # rays in every key segment in one query
    for k, t in enumerate(times):
        h = acc.intersect(org, d, np.full(n, t))
        np.testing.assert_array_equal(mixed.t[pick == k], h.t[pick == k])
        np.testing.assert_array_equal(mixed.tri[pick == k], h.tri[pick == k])
        a, b_ = acc.motion.at(np.array([t]))
        xf = np.eye(4)
        xf[:3, :3], xf[:3, 3] = a[0], b_[0]
        ref = _snapshot(xf, v, f).intersect(org, d, 0.0)
        assert h.hit.sum() > 50
        np.testing.assert_array_equal(h.hit, ref.hit)
        np.testing.assert_allclose(h.t[h.hit], ref.t[h.hit], rtol=1e-5, atol=1e-6)


def test_deforming_mesh_uses_time_slices_within_the_documented_error():
    v, f, _ = plane_mesh(2, 2)
    keys = np.stack([v + [0, 0, z] for z in (0.0, 1.0, 1.5)])
    b = SceneBuilder(4, 4, 3)
    b.mesh(v, f, b.material(), vertex_keys=keys)
    acc = Accel(b.build())
    (g,) = acc.groups
    assert g.kind == "deform" and g.n_slices > 2
    t = np.linspace(0, 1, 41)
    org, d = _down(41)
    h = acc.intersect(org, d, t)
    z_exact = np.interp(t, [0, 0.5, 1], [0, 1, 1.5])
    widths = np.diff(g.slice_edges)
    # within half a slice of motion: slope (2 or 1 per shutter unit) times half the widest slice
    assert np.all(np.abs((10 - h.t) - z_exact) <= 2.0 * widths.max() / 2 + 1e-6)


def test_occluded_respects_tmax_and_moving_blockers():
    v, f, _ = plane_mesh(1, 1)
    b = SceneBuilder(4, 4, 2)
    b.mesh(v, f, b.material(), xform=[translate(0, 0, 2), translate(3, 0, 2)])
    acc = Accel(b.build())
    org, d = _down(4)
    occ = acc.occluded(org, d, np.array([0.0, 0.0, 1.0, 0.5]), np.array([9.0, 7.0, 9.0, 9.0]))
    assert occ.tolist() == [True, False, False, False]


def test_bad_triangles_are_dropped_with_warnings_and_bad_rays_miss():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [2, 2, 0], [np.nan, 0, 0]], float)
    f = np.array([[0, 1, 2], [0, 1, 3 - 2], [0, 1, 4], [1, 3, 3]])
    b = SceneBuilder(4, 4)
    b.mesh(v, f, b.material(), name="bad")
    acc = Accel(b.build())
    text = " ".join(acc.warnings)
    assert "1 triangle(s) with non-finite" in text and "2 zero-area" in text and "'bad'" in text
    org = np.array([[0.2, 0.2, 1.0], [np.nan, 0, 1], [0.2, 0.2, 1.0], [0.2, 0.2, 1.0]])
    d = np.array([[0, 0, -1.0], [0, 0, -1], [0, 0, 0], [0, 0, -1.0]])
    h = acc.intersect(org, d, np.array([0, 0, 0, np.nan]))
    assert h.tri[0] == 0 and h.tri[1] == -1 and h.tri[2] == -1
    assert np.all(np.isfinite(h.u)) and np.all(np.isfinite(h.v))


def test_empty_scene_misses_everything():
    for scene in (empty_scene(), SceneBuilder(4, 4, 3).build()):
        acc = Accel(scene)
        org, d = _down(5)
        h = acc.intersect(org, d, 0.5)
        assert np.all(h.tri == -1) and np.all(np.isinf(h.t))
        assert not acc.occluded(org, d, 0.5, 100.0).any()


def test_threaded_batches_equal_single_thread():
    v, f, _ = sphere_mesh(1.0, 32, 16)
    b = SceneBuilder(4, 4, 2)
    m = b.material()
    b.mesh(v, f, m)
    b.mesh(v, f, m, xform=[translate(2, 0, 0), translate(2, 1, 0)])
    scene = b.build()
    rng = np.random.default_rng(2)
    n = 40000
    org = np.tile([1.0, 0.5, 6.0], (n, 1))
    d = np.column_stack([rng.uniform(-0.4, 0.4, (n, 2)), -np.ones(n)])
    t = rng.random(n)
    one = Accel(scene, threads=1).intersect(org, d, t)
    two_acc = Accel(scene, threads=2)
    two = two_acc.intersect(org, d, t)
    two_acc.close()
    np.testing.assert_array_equal(one.tri, two.tri)
    np.testing.assert_array_equal(one.t, two.t)
    assert 0.2 < one.hit.mean() < 0.95


def test_very_fast_motion_stays_exact_and_identical_keys_are_still():
    v, f, _ = box_mesh(0.1, 0.1, 0.1)
    b = SceneBuilder(4, 4, 2)
    m = b.material()
    b.mesh(v, f, m, xform=[translate(-500, 0, 0), translate(500, 0, 0)])   # 10^4 sizes per shutter
    b.mesh(v, f, m, xform=[translate(0, 3, 0)] * 2)                        # keys equal: still
    scene = b.build()
    acc = Accel(scene)
    assert sorted(g.kind for g in acc.groups) == ["rigid", "static"]
    t = np.array([0.5, 0.5 + 1e-5, 0.25, 0.5005])
    xs = -500 + 1000 * t[:3]
    org = np.column_stack([np.r_[xs, 0.0], [0, 0, 0, 3], np.full(4, 5.0)])
    h = acc.intersect(org, np.tile([0, 0, -1.0], (4, 1)), t)
    np.testing.assert_allclose(h.t, 4.95, rtol=1e-6)
    assert h.hit.all() and np.all(scene.tri_object[h.tri] == [0, 0, 0, 1])
    # a ray 1e-4 of the shutter late has moved by 0.1 m: it misses the box's centre column
    late = acc.intersect([[0.0, 0, 5]], [[0, 0, -1.0]], [0.5 + 1e-4])
    assert not late.hit[0]


def test_deforming_and_moving_object_combines_both_motions():
    from core.geometry import surface
    v, f, _ = plane_mesh(2, 2)
    keys = np.stack([v + [0, 0, 0.1 * k] for k in range(3)])          # rises 0.2 over the shutter
    b = SceneBuilder(4, 4, 3)
    b.mesh(v, f, b.material(), vertex_keys=keys, xform=[translate(0.3 * k, 0, 0) for k in range(3)])
    scene = b.build()
    acc = Accel(scene)
    assert [g.kind for g in acc.groups] == ["deform"]
    t = np.array([0.0, 0.3, 0.7, 1.0])
    org = np.column_stack([0.6 * t, np.zeros(4), np.full(4, 5.0)])
    d = np.tile([0, 0, -1.0], (4, 1))
    h = acc.intersect(org, d, t)
    s = surface(scene, h, t, d, acc.motion)
    assert h.hit.all()
    np.testing.assert_allclose(s.p[:, 2], 0.2 * t, atol=1e-6)
    np.testing.assert_allclose(s.velocity, np.tile([0.6, 0, 0.2], (4, 1)), atol=1e-6)
    assert np.all(np.abs((5 - h.t) - 0.2 * t) <= 0.2 * np.diff(acc.groups[0].slice_edges).max())


@pytest.mark.parametrize("motion", ["spin", "scale", "deform"])
def test_box_cull_keeps_every_ray_that_hits_grazing_rays_included(motion):
    from core.geometry import world_corners
    v, f, _ = plane_mesh(1, 1)
    v = v * [1.0, 0.2, 1.0]                                          # a flat blade, 1 x 0.2
    b = SceneBuilder(4, 4, 3)
    if motion == "spin":
        keys = [translate(5, 0, 0.3 * k) @ rotate((0, 0.1, 1.0), 1.4 * k) for k in range(3)]
        b.mesh(v, f, b.material(), xform=keys)
    elif motion == "scale":
        keys = [translate(5, 0, 0) @ rotate((1, 0, 0), 0.5 * k) @ scale(1, 1 + 3 * k, 1) for k in range(3)]
        b.mesh(v, f, b.material(), xform=keys)
    else:
        b.mesh(v, f, b.material(), vertex_keys=np.stack([v + [0.4 * k, 0, 0.2 * k * k] for k in range(3)]),
               xform=translate(5, 0, 0))
    scene = b.build()
    acc, ref = Accel(scene, threads=1), Accel(scene, threads=1)
    (g,) = ref.groups
    assert g.kind == ("deform" if motion == "deform" else "rigid")
    g.lo, g.hi = np.full(3, -1e30), np.full(3, 1e30)                 # no cull: every ray is cast
    rng = np.random.default_rng(3)
    n = 6000
    t = rng.random(n)
    tri = rng.integers(0, scene.n_triangles, n)
    corners = world_corners(scene, acc.motion, tri, t)               # (n, 3, 3) at each ray's time
    w = rng.dirichlet([0.3, 0.3, 0.3], n)
    third = n // 3
    w[:third, 2] = 0.0                                               # aimed at edges
    w[third:2 * third] = np.eye(3)[rng.integers(0, 3, third)]       # aimed at vertices
    w /= w.sum(1, keepdims=True)
    target = np.einsum("nc,nci->ni", w, corners)
    far = rng.random(n) < 0.3
    org = rng.normal(size=(n, 3)) * np.where(far, 1e4, 3.0)[:, None] + [5, 0, 0]
    d = target - org
    org[0] = np.nan                                                  # a ray that is not valid (misses)
    # (segments ending at the target; directions 1e-12 long: the float64 cull)
    for tmax, length in ((None, 1.0), (1.0 + 1e-9 * rng.random(n), 1.0), (None, 1e-12)):
        ds, lim = d * length, None if tmax is None else tmax / length
        h, r = acc.intersect(org, ds, t, lim), ref.intersect(org, ds, t, lim)
        assert r.hit.mean() > 0.2 and not h.hit[0]
        for a, b_ in zip((h.t, h.tri, h.u, h.v), (r.t, r.tri, r.u, r.v)):
            np.testing.assert_array_equal(a, b_)
        lim = np.inf if lim is None else lim
        np.testing.assert_array_equal(acc.occluded(org, ds, t, lim), ref.occluded(org, ds, t, lim))
    # the cull is not vacuous: rays passing 0.3 m beside the swept box are dropped, rays through it kept
    lo, hi = acc.groups[0].lo, acc.groups[0].hi
    mid = 0.5 * (lo + hi)
    side = np.array([mid - [mid[0] - lo[0] + 0.3, 0, 0], mid + [hi[0] - mid[0] + 0.3, 0, 0], mid, mid, mid])
    dirs = np.array([[0, 0, 1.0], [0, 0, -1], [0, 0, 1], [0, 1, 0], [np.nan, 0, 1]])   # (the last not valid)
    for length in (1.0, 1e-12):                                       # float32 and float64 culls
        org, d, time, limit, valid, dd = acc._prepare(side - 10 * dirs, dirs * length, 0.0, None)
        slabs = acc._query_rays(org, d, time, valid, dd).slabs
        assert slabs.dtype == (np.float32 if length == 1.0 else np.float64)
        assert slabs.cull(acc.groups[0], limit, valid).tolist() == [2, 3]


def test_swept_box_of_a_spinning_blade_is_flat():
    v, f, _ = plane_mesh(1, 1)
    b = SceneBuilder(4, 4, 3)
    b.mesh(v * [1.0, 0.1, 1.0], f, b.material(), xform=[translate(0, 0, 2) @ rotate((0, 0, 1), 2.0 * k) for k in range(3)])
    (g,) = Accel(b.build()).groups
    size = g.hi - g.lo
    # a bounding sphere would be 1 m thick; the box is thin in z and about 1 m across
    assert size[2] < 0.05 and 0.95 < size[0] < 1.1 and 0.95 < size[1] < 1.1
    assert g.lo[2] < 2.0 < g.hi[2]

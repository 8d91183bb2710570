import numpy as np

from core.build import SceneBuilder, box_mesh, plane_mesh, rotate, translate
from core.occlusion_grid import OcclusionGrid


def _plane_scene():
    b = SceneBuilder(8, 8)
    m = b.material()
    v, f, uv = plane_mesh(4, 4)
    b.mesh(v, f, m)                                                  # z = 0, normal +z
    b.mesh(v, f, m, xform=translate(0, 0, 2) @ rotate((0, 1, 0), np.pi / 2))  # x = 0 plane at z=2
    return b.build()


def _project(N, d):
    """Trace of N projected on the plane orthogonal to unit d."""
    d = np.asarray(d, float) / np.linalg.norm(d)
    return np.trace(N, axis1=-2, axis2=-1) - np.einsum("i,nij,j->n", d, N, d)


def test_grid_holds_normal_second_moments():
    g = OcclusionGrid.build(_plane_scene(), 16, np.random.default_rng(0))
    assert g.occupied > 0
    np.testing.assert_allclose(np.trace(g.cov, axis1=1, axis2=2), 1.0, rtol=1e-9)
    # voxels of the floor (lowest layer) hold e_z e_z^T
    x = g.origin[0] + (np.arange(g.shape[0]) + 0.5) * g.cell
    lowest = g.index[np.abs(x) > 2 * g.cell, :, 0]       # away from the wall's foot at x = 0
    rows = lowest[lowest >= 0]
    assert rows.size > 10
    np.testing.assert_allclose(g.cov[rows, 2, 2], 1.0, atol=1e-9)


def test_march_sees_silhouettes_not_facing_surfaces_and_skips_ends():
    g = OcclusionGrid.build(_plane_scene(), 16, np.random.default_rng(0))
    # along the wall x = 0 (normals along x, across the ray): strong blocker
    a = np.array([[0.0, -3.0, 2.5], [0.0, 0.0, 0.6], [1.0, 0.5, 0.0], [3.0, 0.3, 2.5]])
    b = np.array([[0.0, 3.0, 2.5], [0.0, 0.0, 3.6], [1.0, 0.5, 1.5], [-3.0, 0.3, 2.5]])
    N, s = g.march(a, b)
    along_wall = _project(N[:1], b[0] - a[0])[0]
    through_wall = _project(N[3:], b[3] - a[3])[0]        # crossing the wall head-on
    assert along_wall > 5.0
    assert through_wall < 1e-6 * along_wall
    assert N[3].trace() > 0.5                              # it did meet the wall voxels
    assert abs(s[3] - 0.5) < 0.1                           # wall at the middle of that segment
    # leaving the floor: its own normal is projected out near the start, even at grazing angles
    a2 = np.array([[1.0, 0.5, 0.0], [1.0, -1.5, 0.0]])
    b2 = np.array([[1.0, 0.5, 1.5], [1.9, -1.0, 0.6]])
    up = np.array([[0.0, 0.0, 1.0]] * 2)
    Nf, _ = g.march(a2, b2, n_a=up)
    np.testing.assert_allclose(Nf, 0.0, atol=1e-12)
    Nr, _ = g.march(a2, b2)
    assert _project(Nr[1:], b2[1] - a2[1])[0] > 0.1             # without it: self-occlusion


def test_moving_occluder_fills_its_sweep_and_mean_position():
    b = SceneBuilder(8, 8, motion_keys=2)
    m = b.material()
    v, f, uv = box_mesh(0.2, 0.2, 0.2)
    b.mesh(v, f, m, xform=[translate(-1, 0, 1), translate(1, 0, 1)])
    v, f, uv = plane_mesh(4, 4)
    b.mesh(v, f, m)
    g = OcclusionGrid.build(b.build(), 32, np.random.default_rng(1))
    xs = np.linspace(-0.9, 0.9, 7)
    a = np.stack([xs, np.full(7, -1.0), np.full(7, 1.0)], 1)
    e = np.stack([xs, np.full(7, 1.0), np.full(7, 1.0)], 1)
    N, _ = g.march(a, e)
    assert np.all(N.trace(axis1=1, axis2=2) > 0)           # the whole sweep blocks
    still = SceneBuilder(8, 8)
    mm = still.material()
    still.mesh(v, f, mm)
    vb, fb, _ = box_mesh(0.2, 0.2, 0.2)
    still.mesh(vb, fb, mm, xform=translate(-1, 0, 1))
    gs = OcclusionGrid.build(still.build(), 32, np.random.default_rng(1))
    Ns, _ = gs.march(a, e)
    assert Ns[0].trace() > 0 and np.all(Ns[3:].trace(axis1=1, axis2=2) == 0)
    # a blocker a quarter of the way along the segment
    a1 = np.array([[-1.0, -1.0, 1.0]])
    b1 = np.array([[-1.0, 3.0, 1.0]])
    _, s1 = gs.march(a1, b1)
    assert abs(s1[0] - 0.25) < 0.05


def test_empty_and_degenerate_scenes():
    empty = OcclusionGrid.build(SceneBuilder(4, 4).build(), 8, np.random.default_rng(0))
    N, s = empty.march(np.zeros((2, 3)), np.ones((2, 3)))
    assert empty.occupied == 0 and np.all(N == 0) and np.all(s == 0.5)
    b = SceneBuilder(4, 4)
    m = b.material()
    b.mesh(np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0.0]]), np.array([[0, 1, 2]]), m)  # zero area
    b.mesh(*plane_mesh(1, 1)[:2], m)
    g = OcclusionGrid.build(b.build(), 8, np.random.default_rng(0))
    N, s = g.march(np.array([[0, 0, np.inf], [-1, 0.1, 0.0]]), np.array([[0, 0, 1.0], [1, 0.1, 0.0]]))
    assert np.all(np.isfinite(N)) and np.all(np.isfinite(s))


def test_project_out_is_the_projector_sandwich():
    from core.occlusion_grid import _UPPER, _project_out6

    rng = np.random.default_rng(2)
    a = rng.normal(size=(50, 3, 3))
    c = a @ np.swapaxes(a, 1, 2)
    n = rng.normal(size=(50, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    P = np.eye(3) - n[:, :, None] * n[:, None, :]
    upper = np.stack([c[:, i, j] for i, j in _UPPER])
    want = P @ c @ P
    np.testing.assert_allclose(_project_out6(upper, n.T), np.stack([want[:, i, j] for i, j in _UPPER]), atol=1e-12)


def test_march_components_is_march_in_the_component_first_layout():
    g = OcclusionGrid.build(_plane_scene(), 8, np.random.default_rng(0))
    rng = np.random.default_rng(3)
    a = rng.uniform(-3, 3, (64, 3))
    b = rng.uniform(-3, 3, (64, 3))
    up = np.tile([0.0, 0.0, 1.0], (64, 1))
    N, s = g.march(a, b, n_a=up)
    C, s9 = g.march_components(a.T.copy(), b.T.copy(), n_a=up.T.copy())
    assert np.any(N != 0)
    np.testing.assert_array_equal(C.T.reshape(-1, 3, 3), N)
    np.testing.assert_array_equal(s9, s)


def test_group_skipping_of_empty_space_changes_nothing():
    b = SceneBuilder(8, 8)
    m = b.material()
    v, f, _ = box_mesh(0.3, 0.3, 0.3)
    b.mesh(v, f, m)
    b.mesh(*box_mesh(0.1, 0.1, 0.1)[:2], m, xform=translate(2.0, 2.0, 2.0))   # stretches the bounds
    g = OcclusionGrid.build(b.build(), 32, np.random.default_rng(0))
    assert g._dilated is not None                          # mostly empty: groups get tested
    rng = np.random.default_rng(4)
    a = rng.uniform(-0.4, 0.4, (300, 3))                   # from around the box
    e = rng.uniform(-0.5, 2.5, (300, 3))
    e[:100] = a[:100] + rng.normal(size=(100, 3)) * 0.05   # short segments, some of one sample
    up = np.tile([0.0, 0.0, 1.0], (300, 1))
    N, s = g.march(a, e, n_b=up)
    dilated, g._dilated = g._dilated, None
    N0, s0 = g.march(a, e, n_b=up)
    g._dilated = dilated
    assert np.count_nonzero(N0.trace(axis1=1, axis2=2)) > 30
    np.testing.assert_array_equal(N, N0)
    np.testing.assert_array_equal(s, s0)


def test_group_reach_per_axis_keeps_every_sample_that_meets_something():
    # segments along an axis and along diagonals grazing a small box at 0 to 3 voxels: the group
    # test reaches 1 voxel across the axes a group barely moves along, 2 along the others
    b = SceneBuilder(8, 8)
    m = b.material()
    b.mesh(*box_mesh(0.2, 0.2, 0.2)[:2], m)
    b.mesh(*box_mesh(0.05, 0.05, 0.05)[:2], m, xform=translate(3.0, 3.0, 3.0))   # mostly empty grid
    g = OcclusionGrid.build(b.build(), 48, np.random.default_rng(1))
    assert g._dilated is not None
    rng = np.random.default_rng(5)
    n = 400
    off = (rng.integers(0, 4, (n, 1)) + rng.random((n, 1))) * g.cell * np.array([[0.0, 1.0, 1.0]])
    direction = np.where(np.arange(n)[:, None] % 2 == 0, [1.0, 0.0, 0.0],
                         rng.normal(size=(n, 3)))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    centre = np.array([0.2, 0.2, 0.2]) * rng.choice([-1.0, 1.0], (n, 3)) + off
    a, e = centre - 2.0 * direction, centre + 2.0 * direction
    N, s = g.march(a, e)
    dilated, g._dilated = g._dilated, None
    N0, s0 = g.march(a, e)
    g._dilated = dilated
    assert np.count_nonzero(N0.trace(axis1=1, axis2=2)) > n // 10
    np.testing.assert_array_equal(N, N0)
    np.testing.assert_array_equal(s, s0)

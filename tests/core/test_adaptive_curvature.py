import numpy as np

from core.build import SceneBuilder, plane_mesh, scale, sphere_mesh
from core.curvature import shape_operators, to_world


def test_sphere_curvature_is_one_over_radius_and_flat_is_zero():
    b = SceneBuilder(4, 4)
    m = b.material()
    v, f, uv = sphere_mesh(2.0, 64, 32)
    b.mesh(v, f, m, normals=v / 2.0)
    pv, pf, _ = plane_mesh()
    b.mesh(pv, pf, m)
    s = b.build()
    K = shape_operators(s)
    nt = len(f)
    ev = np.linalg.eigvalsh(K[:nt])
    # two principal curvatures ~ 1/R, one ~ 0 (the normal direction)
    np.testing.assert_allclose(np.median(ev[:, 1:], axis=0), [0.5, 0.5], rtol=0.05)
    assert np.median(np.abs(ev[:, 0])) < 0.02
    np.testing.assert_allclose(K[nt:], 0.0, atol=1e-12)
    # scaling the object by 3 divides the curvature by 3
    Kw = to_world(K[:nt], np.broadcast_to(scale(3.0)[:3, :3], (nt, 3, 3)))
    np.testing.assert_allclose(np.median(np.linalg.eigvalsh(Kw)[:, 2]), 0.5 / 3, rtol=0.05)


def test_cylinder_curvature_is_anisotropic_and_degenerates_are_zero():
    a = np.linspace(0, 2 * np.pi, 33)[:-1]
    ring = np.stack([np.cos(a), np.sin(a)], 1)
    v = np.concatenate([np.c_[ring, np.zeros(32)], np.c_[ring, np.ones(32)]])
    i = np.arange(32)
    j = (i + 1) % 32
    f = np.concatenate([np.stack([i, j, i + 32], 1), np.stack([j, j + 32, i + 32], 1)])
    b = SceneBuilder(4, 4)
    m = b.material()
    n = np.c_[v[:, :2], np.zeros(64)]
    b.mesh(v, f, m, normals=n)
    b.mesh(np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0.0]]), np.array([[0, 1, 2]]), m)
    K = shape_operators(b.build())
    w, vec = np.linalg.eigh(K[:-1])
    np.testing.assert_allclose(w[:, 2], 1.0, rtol=0.02)        # around the axis: 1 / radius
    np.testing.assert_allclose(w[:, :2], 0.0, atol=0.02)
    assert np.all(np.abs(vec[:, 2, 2]) < 0.05)                   # not along the axis (z)
    np.testing.assert_allclose(K[-1], 0.0)


def test_closed_form_texture_world_matches_the_pseudo_inverse():
    from core import covariance_chain as ch
    rng = np.random.default_rng(0)
    u, v = rng.normal(size=(50, 3)), rng.normal(size=(50, 3))
    v[0] = 2 * u[0]                                  # rank-deficient uv map: no texture spectrum
    C = rng.normal(size=(50, 2, 2))
    C = C @ np.swapaxes(C, 1, 2)
    Jp = np.linalg.pinv(np.stack([u, v], axis=-1))                  # T = J^+T C J^+, J = [u v]
    want = np.swapaxes(Jp, -1, -2) @ C @ Jp
    got = ch.texture_world(C, u, v)
    np.testing.assert_allclose(got[1:], want[1:], rtol=1e-9, atol=1e-12 * np.abs(want).max())
    np.testing.assert_allclose(got[0], 0.0)


def test_world_map_angular_spectrum_follows_the_map():
    from core.covariance_pass import _environment, _texture_tiles
    h, w = 64, 128
    rows = ((np.arange(h) // 2) % 2).astype(float)                  # bands of constant elevation
    tiles_theta = _texture_tiles(np.repeat(rows[:, None, None], w, 1) * np.ones(3), 16)
    tiles_phi = _texture_tiles(np.swapaxes(np.repeat(((np.arange(w) // 4) % 2.0)[:, None, None], h, 1), 0, 1)
                               * np.ones(3), 16)
    wi = np.array([[1.0, 0.0, 0.0]])                                 # on the horizon, towards +x
    e_theta, e_phi = np.array([[0.0, 0.0, -1.0]]), np.array([[0.0, 1.0, 0.0]])
    Ct = _environment(tiles_theta, wi, e_theta, e_phi)[0]
    Cp = _environment(tiles_phi, wi, e_theta, e_phi)[0]
    assert Ct[0, 0] > 5 * abs(Ct[1, 1]) and Cp[1, 1] > 5 * abs(Cp[0, 0])   # (tile windows add a little)
    # stripes 2 texels wide (period 4 rows = pi/16 rad) vs 4 texels (period 8 columns = pi/8 rad)
    assert Ct[0, 0] > Cp[1, 1]
    assert np.all(np.isfinite(_environment(tiles_theta, np.array([[0.0, 0.0, 1.0]]), e_phi, np.array([[1.0, 0, 0]]))))


def test_factored_texture_in_a_frame_matches_texture_world():
    from core import covariance_chain as ch
    rng = np.random.default_rng(1)
    u, v = rng.normal(size=(40, 3)), rng.normal(size=(40, 3))
    C = rng.normal(size=(40, 2, 2))
    C = C @ np.swapaxes(C, 1, 2)
    C[:, 0, 1] += 0.3                                     # not symmetric: the order of the factors shows
    r0, r1 = ch.texture_rows(u, v)
    e1, e2 = rng.normal(size=(3, 40)), rng.normal(size=(3, 40))
    Tf = np.concatenate([C.reshape(-1, 4).T, r0.T, r1.T])
    got = np.stack(ch._texture_in_frame(None, Tf, e1, e2))
    T = np.ascontiguousarray(np.moveaxis(ch.texture_world(C, u, v), 0, -1))   # (3, 3, N)
    want = np.stack(ch._texture_in_frame(T, None, e1, e2))
    np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-12 * np.abs(want).max())

"""Operators against exact ray geometry: the first-order map between local light-field coordinates,
differentiated numerically from real rays (mirror planes and spheres at oblique incidence, moving
and spinning spheres, the thin lens), must give the same covariance as the operator chain.
S_out = J^T S_in J with z_in = J z_out (a primal map), compared relative to the largest entry."""
import numpy as np
import pytest

from core import covariance as cv
from core import covariance_chain as ch

RTOL = 2e-5


def random_psd(rng, static=False):
    A = rng.normal(size=(5, 5))
    S = A @ A.T
    if static:
        S[4, :] = S[:, 4] = 0.0
    return S


def unit(v):
    return v / np.linalg.norm(v)


def jacobian(f, z0, h=1e-6):
    J = np.empty((5, 5))
    for k in range(5):
        e = np.zeros(5)
        e[k] = h
        J[:, k] = (f(z0 + e) - f(z0 - e)) / (2 * h)
    return J


def local_coords(org, direction, p0, ex, ey):
    """Light-field coordinates (x, y, theta, phi) of a ray in the frame (ex, ey, d) at p0."""
    d = np.cross(ex, ey)
    s = -np.dot(org - p0, d) / np.dot(direction, d)
    q = org + s * direction - p0
    return np.array([q @ ex, q @ ey, direction @ ex / (direction @ d), direction @ ey / (direction @ d)])


def sphere_case(rng, radius, centre_velocity=np.zeros(3)):
    """Central incoming ray hitting a sphere (centre 0 at t=0) obliquely; returns the geometry."""
    n0 = unit(rng.normal(size=3))
    p0 = radius * n0
    tang = unit(np.cross(n0, rng.normal(size=3)))
    a = rng.uniform(0.2, 1.2)                             # incidence angle
    d = unit(-np.cos(a) * n0 + np.sin(a) * tang)
    ex, ey = ch.any_frame(d)
    ang = rng.uniform(0, 2 * np.pi)
    ex, ey = cv.rotate_frame(ex, ey, ang)
    return p0, n0, d, ex, ey


def exact_sphere_map(radius, p0, d, dm, ex, ey, exo, eyo, vel):
    """z_out (outgoing light field at p0 along dm) -> z_in, for a mirror sphere whose centre moves
    with velocity vel (spinning does not change a sphere's shape)."""
    def f(z):
        x, y, th, ph, t = z
        o = p0 + x * exo + y * eyo
        u = unit(dm + th * exo + ph * eyo)
        c = vel * t
        # intersect o - s u with the sphere, root closest to 0
        oc = o - c
        b = -np.dot(oc, u)
        disc = b * b - (np.dot(oc, oc) - radius ** 2)
        roots = np.array([-b - np.sqrt(disc), -b + np.sqrt(disc)])
        s = roots[np.argmin(np.abs(roots))]
        q = o - s * u
        nq = (q - c) / radius
        din = u - 2 * np.dot(u, nq) * nq
        return np.concatenate([local_coords(q, din, p0, ex, ey), [t]])
    return f


@pytest.mark.parametrize("seed", range(4))
def test_mirror_sphere_matches_exact_geometry(seed):
    rng = np.random.default_rng(seed)
    R = rng.uniform(0.5, 3.0)
    p0, n0, d, ex, ey = sphere_case(rng, R)
    S_in = random_psd(rng)
    K = (np.eye(3) - np.outer(n0, n0)) / R
    dm = d - 2 * np.dot(d, n0) * n0
    S_out, exo, eyo = ch.reflect(S_in[None], ex[None], ey[None], n0[None], dm[None],
                                 cv.brdf_mirror(1), shape_op=K[None], cosine_term=False)
    J = jacobian(exact_sphere_map(R, p0, d, dm, ex, ey, exo[0], eyo[0], np.zeros(3)), np.zeros(5))
    S_exact = J.T @ S_in @ J
    assert np.abs(S_out[0] - S_exact).max() <= RTOL * np.abs(S_exact).max()


@pytest.mark.parametrize("seed", range(3))
def test_mirror_plane_and_back_side_normal(seed):
    """Flat mirror (huge radius limit without curvature), normal given on the wrong side."""
    rng = np.random.default_rng(10 + seed)
    p0, n0, d, ex, ey = sphere_case(rng, 1.0)
    S_in = random_psd(rng)
    dm = d - 2 * np.dot(d, n0) * n0
    S_out, exo, eyo = ch.reflect(S_in[None], ex[None], ey[None], -n0[None], dm[None],
                                 cv.brdf_mirror(1), cosine_term=False)

    def f(z):
        x, y, th, ph, t = z
        o = p0 + x * exo[0] + y * eyo[0]
        u = unit(dm + th * exo[0] + ph * eyo[0])
        s = np.dot(o - p0, n0) / np.dot(u, n0)
        q = o - s * u
        din = u - 2 * np.dot(u, n0) * n0
        return np.concatenate([local_coords(q, din, p0, ex, ey), [t]])
    J = jacobian(f, np.zeros(5))
    S_exact = J.T @ S_in @ J
    assert np.abs(S_out[0] - S_exact).max() <= RTOL * np.abs(S_exact).max()


@pytest.mark.parametrize("seed", range(3))
def test_translating_mirror_sphere_motion_operators(seed):
    """Moving frame in and out (eq. 4-5, 10-11) against a mirror sphere translating during the shutter."""
    rng = np.random.default_rng(20 + seed)
    R = rng.uniform(0.5, 2.0)
    p0, n0, d, ex, ey = sphere_case(rng, R)
    vel = rng.normal(size=3)
    S_in = random_psd(rng)
    K = (np.eye(3) - np.outer(n0, n0)) / R
    dm = d - 2 * np.dot(d, n0) * n0
    S_out, exo, eyo = ch.reflect(S_in[None], ex[None], ey[None], n0[None], dm[None],
                                 cv.brdf_mirror(1), shape_op=K[None], velocity=vel[None],
                                 cosine_term=False)
    J = jacobian(exact_sphere_map(R, p0, d, dm, ex, ey, exo[0], eyo[0], vel), np.zeros(5))
    S_exact = J.T @ S_in @ J
    assert np.abs(S_exact[4, :4]).max() > 1e-3 * np.abs(S_exact).max()   # motion matters here
    assert np.abs(S_out[0] - S_exact).max() <= RTOL * np.abs(S_exact).max()


def test_rotating_mirror_sphere_is_sharp_and_textured_one_is_not():
    """Section 4.7: a mirror sphere spinning about its centre reflects a static light field with
    zero angle-time (and space-time) covariance; with a texture moving with it, it does not."""
    rng = np.random.default_rng(5)
    R = 1.3
    N = 8
    S_in = np.stack([random_psd(rng, static=True) for _ in range(N)])
    out_plain, out_tex = [], []
    for i in range(N):
        p0, n0, d, ex, ey = sphere_case(rng, R)
        omega = rng.normal(size=3)
        vel = np.cross(omega, p0)
        K = (np.eye(3) - np.outer(n0, n0)) / R
        dm = d - 2 * np.dot(d, n0) * n0
        args = dict(shape_op=K[None], velocity=vel[None], spin=omega[None], cosine_term=False)
        S1, _, _ = ch.reflect(S_in[i:i + 1], ex[None], ey[None], n0[None], dm[None],
                              cv.brdf_mirror(1), **args)
        T = 50.0 * (np.eye(3) - np.outer(n0, n0))
        S2, _, _ = ch.reflect(S_in[i:i + 1], ex[None], ey[None], n0[None], dm[None],
                              cv.brdf_mirror(1), texture=T[None], **args)
        out_plain.append(S1[0])
        out_tex.append(S2[0])
    for S1, S2 in zip(out_plain, out_tex):
        scale = np.abs(S1).max()
        assert np.abs(S1[4, :]).max() <= 1e-12 * scale
        assert np.abs(S2[4, :4]).max() >= 1e-3 * np.abs(S2).max()


def test_thin_lens_matches_exact_camera_rays():
    """lens(): integration-domain coordinates (px, py, u, v, t) -> light field at the lens, from the
    thin-lens camera's own ray construction (focus plane at camera depth D, y pixels down)."""
    rng = np.random.default_rng(3)
    ppt, a, D = 800.0, 0.03, 3.0
    W, H = 640, 480
    p0 = np.array([500.0, 100.0])                        # off-axis pixel

    def ray(px, uv):
        tan = np.array([(px[0] - W / 2) / ppt, (H / 2 - px[1]) / ppt])
        org = np.array([a * uv[0], a * uv[1], 0.0])
        return org, unit(np.array([tan[0], tan[1], -1.0]) - org / D)
    o0, c = ray(p0, np.zeros(2))
    d = -c                                               # light propagates toward the lens
    ex, ey = ch.any_frame(d)
    ex, ey = cv.rotate_frame(ex, ey, 0.7)

    def f(z):
        o, r = ray(p0 + z[:2], z[2:4])
        return np.concatenate([local_coords(o, -r, o0, ex, ey), [z[4]]])
    J = jacobian(f, np.zeros(5), h=1e-5)
    S_lf = random_psd(rng)
    S_exact = J.T @ S_lf @ J
    S = cv.lens(S_lf[None], ex[None], ey[None], c[None], D, a, ppt)[0]
    assert np.abs(S - S_exact).max() <= 1e-4 * np.abs(S_exact).max()
    # through the chain helper with a rotated camera
    Rc = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    Rc *= np.linalg.det(Rc)
    S2 = ch.camera_lens(S_lf[None], (Rc @ ex)[None], (Rc @ ey)[None], Rc, D, a, ppt)[0]
    assert np.abs(S2 - S_exact).max() <= 1e-4 * np.abs(S_exact).max()


def test_travel_and_rotate_match_exact_rays():
    rng = np.random.default_rng(8)
    d = unit(rng.normal(size=3))
    ex, ey = ch.any_frame(d)
    S_in = random_psd(rng)
    dist, ang = 2.7, 0.9
    ex2, ey2 = cv.rotate_frame(ex, ey, ang)
    p1 = d * dist

    def f(z):
        o = p1 + z[0] * ex2 + z[1] * ey2
        u = unit(d + z[2] * ex2 + z[3] * ey2)
        return np.concatenate([local_coords(o, u, np.zeros(3), ex, ey), [z[4]]])
    J = jacobian(f, np.zeros(5))
    S_exact = J.T @ S_in @ J
    S = cv.travel(cv.rotate(S_in, ang), dist)
    assert np.abs(S - S_exact).max() <= RTOL * np.abs(S_exact).max()


def _rodrigues(w, t):
    th = np.linalg.norm(w) * t
    if th == 0:
        return np.eye(3)
    k = w / np.linalg.norm(w)
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(th) * Kx + (1 - np.cos(th)) * Kx @ Kx


@pytest.mark.parametrize("seed", range(4))
def test_mirror_quadric_anisotropic_curvature(seed):
    """Saddle/cylinder-like surface h = x^T H x / 2 along n0 with random principal frame, oblique
    incidence: the cos-weighted sagittal curvature and the cross terms of the shape operator."""
    rng = np.random.default_rng(40 + seed)
    p0, n0, d, ex, ey = sphere_case(rng, 1.0)
    t1 = unit(np.cross(n0, rng.normal(size=3)))
    t2 = np.cross(n0, t1)
    Hm = rng.normal(size=(2, 2))
    Hm = Hm + Hm.T
    T = np.stack([t1, t2])                               # (2, 3)
    K = -T.T @ Hm @ T                                    # dn = K dp (world)
    S_in = random_psd(rng)
    dm = d - 2 * np.dot(d, n0) * n0
    S_out, exo, eyo = ch.reflect(S_in[None], ex[None], ey[None], n0[None], dm[None],
                                 cv.brdf_mirror(1), shape_op=K[None], cosine_term=False)

    def surf(q):
        r = q - p0
        xt = T @ r
        return r @ n0 - 0.5 * xt @ Hm @ xt

    def grad(q):
        xt = T @ (q - p0)
        return n0 - T.T @ (Hm @ xt)

    def f(z):
        x, y, th, ph, t = z
        o = p0 + x * exo[0] + y * eyo[0]
        u = unit(dm + th * exo[0] + ph * eyo[0])
        s = 0.0
        for _ in range(30):                              # Newton on surf(o - s u) = 0
            s -= surf(o - s * u) / (-grad(o - s * u) @ u)
        q = o - s * u
        nq = unit(grad(q))
        din = u - 2 * np.dot(u, nq) * nq
        return np.concatenate([local_coords(q, din, p0, ex, ey), [t]])
    J = jacobian(f, np.zeros(5))
    S_exact = J.T @ S_in @ J
    assert np.abs(S_out[0] - S_exact).max() <= RTOL * np.abs(S_exact).max()


@pytest.mark.parametrize("seed", range(3))
def test_rotating_mirror_plane_spin_operator(seed):
    """A flat mirror rotating about an axis through a point c off the hit point: the angular
    velocity term r of the moving frame, against the exact time-dependent plane."""
    rng = np.random.default_rng(60 + seed)
    p0, n0, d, ex, ey = sphere_case(rng, 1.0)
    c = p0 + rng.normal(size=3)
    omega = rng.normal(size=3)
    vel = np.cross(omega, p0 - c)
    S_in = random_psd(rng)
    dm = d - 2 * np.dot(d, n0) * n0
    S_out, exo, eyo = ch.reflect(S_in[None], ex[None], ey[None], n0[None], dm[None],
                                 cv.brdf_mirror(1), velocity=vel[None], spin=omega[None],
                                 cosine_term=False)

    def f(z):
        x, y, th, ph, t = z
        Rt = _rodrigues(omega, t)
        nt = Rt @ n0
        pt = c + Rt @ (p0 - c)
        o = p0 + x * exo[0] + y * eyo[0]
        u = unit(dm + th * exo[0] + ph * eyo[0])
        s = np.dot(o - pt, nt) / np.dot(u, nt)
        q = o - s * u
        din = u - 2 * np.dot(u, nt) * nt
        return np.concatenate([local_coords(q, din, p0, ex, ey), [t]])
    J = jacobian(f, np.zeros(5))
    S_exact = J.T @ S_in @ J
    assert np.abs(S_exact[4, :4]).max() > 1e-3 * np.abs(S_exact).max()
    assert np.abs(S_out[0] - S_exact).max() <= RTOL * np.abs(S_exact).max()


@pytest.mark.parametrize("left_handed", [False, True])
def test_light_leave_matches_exact_geometry(left_handed):
    """An area light's spatial emission spectrum (surface frame) re-expressed for an oblique ray."""
    rng = np.random.default_rng(70 + left_handed)
    n = unit(rng.normal(size=3))
    tx = unit(np.cross(n, rng.normal(size=3)))
    ty = np.cross(n, tx) * (-1 if left_handed else 1)
    d = unit(n + 0.9 * rng.normal(size=3))
    if d @ n < 0.2:
        d = unit(d + n)
    S_l = np.zeros((5, 5))
    A = rng.normal(size=(2, 2))
    S_l[:2, :2] = A @ A.T
    S, ex, ey = ch.light_leave(S_l[None], tx[None], ty[None], n[None], d[None])

    def f(z):
        o = z[0] * ex[0] + z[1] * ey[0]
        u = unit(d + z[2] * ex[0] + z[3] * ey[0])
        s = np.dot(o, n) / np.dot(u, n)
        q = o - s * u
        return np.array([q @ tx, q @ ty, 0.0, 0.0, z[4]])
    J = jacobian(f, np.zeros(5))
    S_exact = J.T @ S_l @ J
    assert np.abs(S[0] - S_exact).max() <= RTOL * np.abs(S_exact).max()
    assert np.allclose(np.cross(ex[0], ey[0]), d)


def test_area_leave_is_light_leave_of_a_diagonal_light_spectrum():
    """The covariance pass's rect/disk shortcut gives light_leave's spectrum and frame, both
    handednesses of the light frame, grazing emission included."""
    rng = np.random.default_rng(72)
    m = 200
    n = rng.normal(size=(m, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    tx = np.cross(n, rng.normal(size=(m, 3)))
    tx /= np.linalg.norm(tx, axis=1, keepdims=True)
    ty = np.cross(n, tx) * np.where(rng.random(m) < 0.5, -1.0, 1.0)[:, None]
    d = rng.normal(size=(m, 3))
    d[0] = np.cross(n[0], tx[0])                               # grazing: along the light's plane
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    a, b = rng.uniform(0.1, 10.0, m), rng.uniform(0.1, 10.0, m)
    S_l = np.zeros((m, 5, 5))
    S_l[:, 0, 0], S_l[:, 1, 1] = a, b
    S, ex, ey = ch.light_leave(S_l, tx, ty, n, d)
    X, ex2, ey2 = ch._area_leave(a, b, tx.T.copy(), ty.T.copy(), n.T.copy(), d.T.copy())
    np.testing.assert_allclose(np.moveaxis(X, -1, 0), S, rtol=1e-12, atol=1e-12 * np.abs(S).max())
    np.testing.assert_allclose(ex2.T, ex, atol=1e-12)
    np.testing.assert_allclose(ey2.T, ey, atol=1e-12)


def test_angular_velocity_of_scaled_rotations_and_singular_maps():
    """The covariance pass's spin: the rotation between two scaled rotations about an axis over dt,
    whatever the (shared) scale; a singular first map is taken as the identity (finite output)."""
    from core.covariance_pass import _angular_velocity

    def rot(axis, angle):
        k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k

    rng = np.random.default_rng(4)
    axes = np.array([unit(rng.normal(size=3)) for _ in range(6)])
    rates = rng.uniform(0.5, 3.0, 6)
    dt = np.full(6, 1e-3)
    scale = np.diag([2.0, 0.5, 3.0])
    a0 = np.stack([rot(a, 0.7) @ scale for a in axes])
    a1 = np.stack([rot(a, r * 1e-3) @ rot(a, 0.7) @ scale for a, r in zip(axes, rates)])
    np.testing.assert_allclose(_angular_velocity(a0, a1, dt), axes * rates[:, None], rtol=1e-5)
    a0[0] = 0.0
    w = _angular_velocity(a0, a1, dt)
    assert np.all(np.isfinite(w))
    expect = 0.5 * np.array([a1[0, 2, 1] - a1[0, 1, 2], a1[0, 0, 2] - a1[0, 2, 0], a1[0, 1, 0] - a1[0, 0, 1]]) / 1e-3
    np.testing.assert_allclose(w[0], expect, rtol=1e-12)

"""Operator-level checks: each sparse operator equals the dense congruence A^T S A of its stated
primal map, the algebraic identities between operators hold, the BRDF update is the Woodbury
form (no invented variance), and sources, lobes, textures, occluders and eq. 21 are as documented."""
import numpy as np
import pytest

from core import covariance as cv

rng = np.random.default_rng(0)


def psd(n=3, rank=5):
    A = rng.normal(size=(n, 5, rank))
    return A @ np.swapaxes(A, 1, 2)


def cong(S, A):
    return np.swapaxes(A, -1, -2) @ S @ A


def close(a, b, tol=1e-12):
    return np.abs(a - b).max() <= tol * max(1.0, np.abs(b).max())


def test_sparse_operators_equal_dense_maps():
    S = psd(4)
    d = rng.uniform(-3, 3, 4)
    A = np.tile(np.eye(5), (4, 1, 1))
    A[:, 0, 2] = A[:, 1, 3] = -d                       # x_old = x - d theta
    assert close(cv.travel(S, d), cong(S, A))
    a = rng.uniform(0, 6, 4)
    A = np.tile(np.eye(5), (4, 1, 1))
    for i in (0, 2):
        A[:, i, i] = A[:, i + 1, i + 1] = np.cos(a)
        A[:, i, i + 1] = -np.sin(a)
        A[:, i + 1, i] = np.sin(a)
    assert close(cv.rotate(S, a), cong(S, A))
    c = rng.uniform(0.1, 1, 4)
    A = np.tile(np.eye(5), (4, 1, 1))
    A[:, 1, 1] = c
    assert close(cv.project(S, c), cong(S, A))
    A[:, 1, 1] = 1 / c
    assert close(cv.unproject(S, c), cong(S, A))
    K = rng.normal(size=(4, 2, 2))
    A = np.tile(np.eye(5), (4, 1, 1))
    A[:, 2:4, 0:2] = -K                                # w_old = w - K x
    assert close(cv.curvature_matrix(S, K), cong(S, A))
    A = np.diag([1.0, -1, 1, -1, 1])
    assert close(cv.symmetry(S), cong(S, A))
    v, r = rng.normal(size=(4, 2)), rng.normal(size=(4, 2))
    A = np.tile(np.eye(5), (4, 1, 1))
    A[:, 0:2, 4] = v
    A[:, 2:4, 4] = r                                   # x_world = x_st + v t, w_world = w_st + r t
    assert close(cv.to_moving_frame(S, v, r), cong(S, A))
    assert close(cv.from_moving_frame(S, v, r), cong(S, np.linalg.inv(A)))


def test_operator_identities():
    S = psd(5)
    assert close(cv.travel(cv.travel(S, 1.5), -0.25), cv.travel(S, 1.25))
    assert close(cv.rotate(cv.rotate(S, 0.7), -0.7), S)
    assert close(cv.rotate(S, 2 * np.pi), S, 1e-11)
    assert close(cv.unproject(cv.project(S, 0.3), 0.3), S)
    assert close(cv.symmetry(cv.symmetry(S)), S)
    v, r = rng.normal(size=2), rng.normal(size=2)
    assert close(cv.from_moving_frame(cv.to_moving_frame(S, v, r), v, r), S)
    assert close(cv.curvature(S, 0.4, -1.2), cv.curvature_matrix(S, np.diag([0.4, -1.2])))
    # G (eq. 5) is the frequency map w_t' = w_t + v.w_x + r.w_w: check on a rank-1 spectrum
    w = rng.normal(size=5)
    Sm = cv.to_moving_frame(np.outer(w, w), v, r)
    w2 = w.copy()
    w2[4] = w[4] + v @ w[:2] + r @ w[2:4]
    assert close(Sm, np.outer(w2, w2))


def test_inputs_are_not_modified_and_shapes_checked():
    S = psd(2)
    S0 = S.copy()
    for op in (lambda s: cv.travel(s, 1.0), lambda s: cv.rotate(s, 1.0), cv.symmetry,
               lambda s: cv.brdf(s, cv.brdf_diffuse()), lambda s: cv.cosine(s, 0.5)):
        op(S)
    assert np.array_equal(S, S0)
    with pytest.raises(ValueError, match=r"\(\.\.\., 5, 5\)"):
        cv.travel(np.eye(4), 1.0)
    with pytest.raises(ValueError, match="positive"):
        cv.light_rect(0.0, 1.0)
    with pytest.raises(ValueError, match="2x2"):
        cv.texture_covariance(np.ones(4), 1.0)


def test_brdf_is_woodbury_information_form_for_full_rank():
    S = psd(6)
    B = np.einsum("nij,nkj->nik", *(2 * [rng.normal(size=(6, 2, 2))]))
    P = np.zeros((2, 5))
    P[0, 2] = P[1, 3] = 1
    ref = np.linalg.inv(np.linalg.inv(S) + P.T @ np.linalg.inv(B) @ P)
    assert close(cv.brdf(S, B), ref, 1e-8)


def test_brdf_rank_deficient_adds_no_variance():
    """Pitfalls note: rank-1 input along (x, theta). The literal pseudo-inverse form of eq. 18
    invents variance; the Woodbury form keeps the null space and shrinks along the lobe."""
    u = np.array([1.0, 0, 1.0, 0, 0])
    S = np.outer(u, u)
    B = np.eye(2) * 0.5
    Sp = cv.brdf(S, B)
    # exact for a rank-1 Gaussian: the variance along u shrinks by b / (b + s_theta)
    assert close(Sp, S * 0.5 / 1.5)
    null = np.array([0, 1.0, 0, 0, 0])
    assert np.abs(Sp @ null).max() == 0.0
    # Loewner order and mirror/diffuse limits on random rank-deficient inputs
    for rank in (1, 2, 3):
        S = psd(8, rank)
        for Bk in (cv.brdf_ggx(0.4), cv.brdf_phong(50.0), cv.brdf_diffuse()):
            Sp = cv.brdf(S, Bk)
            assert np.linalg.eigvalsh(S - Sp).min() >= -1e-9 * np.abs(S).max()
            assert cv.is_psd(Sp, scale=np.abs(S).max()).all()
            _, V = np.linalg.eigh(S)
            nullv = V[:, :, : 5 - rank]
            assert np.abs(Sp @ nullv).max() <= 1e-9 * np.abs(S).max()
        assert close(cv.brdf(S, cv.brdf_mirror(8)), S)
        Sd = cv.brdf(S, cv.brdf_diffuse(8))
        assert np.abs(Sd[:, 2:4, :]).max() <= 1e-9 * np.abs(S).max()
    # zero angular content with a diffuse lobe: nothing to remove, nothing invented
    S = np.zeros((5, 5))
    S[0, 0] = 3.0
    assert close(cv.brdf(S, cv.brdf_diffuse()), S)


def test_lobes():
    assert np.allclose(cv.brdf_ggx(0.5), np.eye(2) / (2 * np.pi * 0.25) ** 2)
    assert np.isinf(np.diagonal(cv.brdf_ggx(0.0))).all()
    S0 = psd(1)
    assert close(cv.brdf(S0, cv.brdf_ggx(0.0)), S0)
    assert np.allclose(cv.brdf_phong(100.0), np.eye(2) * 100 / (4 * np.pi ** 2))
    assert cv.brdf_ggx(np.array([0.2, 0.8])).shape == (2, 2, 2)
    assert cv.brdf_diffuse(3).shape == (3, 2, 2) and np.isinf(cv.brdf_mirror((2,))).all()
    # rougher lobes remove more angular variance
    S = psd(1)
    a = cv.brdf(S, cv.brdf_ggx(0.2))[0, 2:4, 2:4].trace()
    b = cv.brdf(S, cv.brdf_ggx(0.7))[0, 2:4, 2:4].trace()
    assert b < a


def test_cosine_term_is_clamped_at_grazing():
    S = np.zeros((5, 5))
    normal = cv.cosine(S, 1.0)
    grazing = cv.cosine(S, 0.0)
    assert np.isclose(normal[3, 3], 1 / (2 * np.pi * np.pi / 2) ** 2)
    assert np.isclose(grazing[3, 3], 1 / (2 * np.pi * cv.COSINE_HORIZON_MIN) ** 2)
    assert np.isclose(normal[2, 2], 1 / np.pi ** 4) and np.isfinite(grazing).all()
    assert normal[:2].sum() == 0 and normal[4].sum() == 0


def test_projection_clamp_named():
    S = np.eye(5)
    assert np.isclose(cv.unproject(S, 0.0)[1, 1], 1 / cv.COS_MIN ** 2)
    assert np.isclose(cv.project(S, 0.0)[1, 1], cv.COS_MIN ** 2)
    assert np.isclose(cv.project(S, -0.5)[1, 1], 0.25)


def test_light_sources():
    S = cv.light_rect(2.0, 0.5)
    assert np.isclose(S[0, 0], 0.5 / 4) and np.isclose(S[1, 1], 0.5 / 0.25)
    assert np.abs(S[2:]).sum() == 0
    assert np.allclose(cv.light_disk(2.0, 0.5), S)
    P = cv.light_point(np.array([0.0, 0.01]))
    assert np.isclose(P[0, 0, 0], 0.5 / (2 * cv.POINT_MIN_RADIUS) ** 2)
    assert np.isclose(P[1, 0, 0], 0.5 / 0.02 ** 2)
    assert np.isclose(cv.light_point(0.0, min_radius=1.0)[0, 0], 0.125)
    sp = cv.light_spot(0.01, 0.3, 0.0)
    assert np.isclose(sp[2, 2], 0.5 / 0.6 ** 2) and cv.light_spot(0.01, 0.3, 1.0)[2, 2] < sp[2, 2]
    sun = cv.light_sun(0.0)
    assert np.isclose(sun[2, 2], 0.5 / cv.SUN_MIN_ANGLE ** 2) and sun[0, 0] == 0
    # environment window: stripes along theta (columns) at 20 cycles/rad
    th = np.arange(64) * 0.01
    patch = 1.0 + np.cos(2 * np.pi * 20.0 * th)[None, :] * np.ones((64, 1))
    E = cv.light_environment(patch, (0.01, 0.01))
    assert E[2, 2] > 10 * E[3, 3] and np.abs(E[:2]).sum() == 0


def test_texture_covariance_of_cosine_patch():
    x = np.arange(128) * 0.01                          # 1 cm texels
    f = 7.0                                            # cycles per metre, along x
    patch = np.cos(2 * np.pi * f * x)[None, :] * np.ones((128, 1))
    C = cv.texture_covariance(patch, (0.01, 0.01))
    assert abs(C[0, 0] / f ** 2 - 1) < 0.05 and C[1, 1] < 0.02 * C[0, 0]
    assert np.allclose(cv.texture_covariance(np.full((8, 8), 0.7), 1.0), 0.0)
    assert cv.texture_covariance(np.stack([patch, patch.T]), 0.01).shape == (2, 2, 2)


def test_occlusion_matrix_projects_normals():
    n = np.array([0.0, 0.6, 0.8])
    C = cv.occlusion_matrix(np.outer(n, n), np.array([0, 1.0, 0]), np.array([0, 0, 1.0]), 0.5)
    assert np.allclose(C, np.outer([0.6, 0.8], [0.6, 0.8]) / (2 * np.pi * 0.5) ** 2)
    # a normal along the ray (no silhouette) adds nothing
    C = cv.occlusion_matrix(np.diag([1.0, 0, 0]), np.array([0, 1.0, 0]), np.array([0, 0, 1.0]), 0.5)
    assert np.allclose(C, 0)


def test_accumulate_eq21():
    S = psd(5)
    w = np.array([1.0, 3.0, 0.0, 2.0, 1.0])
    pix = np.array([0, 0, 1, 2, 2])
    S[4, 0, 0] = np.nan
    out, tot = cv.accumulate(S, w, pix, 4)
    assert close(out[0], (S[0] + 3 * S[1]) / 4)
    assert close(out[2], S[3])                          # NaN row ignored
    assert np.all(out[1] == 0) and np.all(out[3] == 0)
    assert np.allclose(tot, [4, 0, 2, 0])
    with pytest.raises(ValueError, match="pixel indices"):
        cv.accumulate(S, w, pix + 3, 4)
    with pytest.raises(ValueError, match="same length"):
        cv.accumulate(S, w[:3], pix, 4)


def test_lens_limits():
    S = psd(1)
    ex, ey, c = np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]]), np.array([[0, 0, -1.0]])
    pin = cv.lens(S, ex, ey, c, 2.0, 0.0, 100.0)
    assert np.abs(pin[:, 2:4, :]).max() == 0.0         # pinhole: lens dims structurally empty
    inf = cv.lens(S, ex, ey, c, np.inf, 0.1, 100.0)
    assert np.isfinite(inf).all() and cv.is_psd(inf).all()
    # pixel y down: the image spectrum's xy term flips sign against the light field's
    S2 = np.zeros((1, 5, 5))
    S2[0, 2, 2] = S2[0, 3, 3] = 1.0
    S2[0, 2, 3] = S2[0, 3, 2] = 0.5
    out = cv.lens(S2, ex, ey, c, 2.0, 0.0, 100.0)
    assert out[0, 0, 1] < 0 and np.isclose(out[0, 0, 0], 1e-4)


def test_frames():
    ex, ey = np.array([1.0, 0, 0]), np.array([0, 1.0, 0])
    t = np.array([1.0, 1.0, 5.0])
    a = cv.frame_angle(ex, ey, t)
    ex2, ey2 = cv.rotate_frame(ex, ey, a)
    assert np.allclose(ex2, [2 ** -0.5, 2 ** -0.5, 0]) and np.allclose(np.cross(ex2, ey2), [0, 0, 1])


def test_pathcov_matches_function_chain():
    """The fast PathCov chain equals the step-by-step public functions."""
    from core import covariance_chain as ch
    r = np.random.default_rng(4)
    n = 7

    def unit(a):
        return a / np.linalg.norm(a, axis=1, keepdims=True)
    nl = unit(r.normal(size=(n, 3)))
    lx, ly = ch.any_frame(nl)
    d = unit(nl + 0.5 * r.normal(size=(n, 3)))
    ns = unit(-d + 0.4 * r.normal(size=(n, 3)))
    dout = unit(ns + 0.5 * r.normal(size=(n, 3)))
    K = np.einsum("ni,nj->nij", *(2 * [r.normal(size=(n, 3))]))
    T = np.tile(np.eye(3) * 30, (n, 1, 1))
    v, w = r.normal(size=(n, 3)), r.normal(size=(n, 3))
    Nc = np.tile(np.diag([0.2, 0.5, 0.3]), (n, 1, 1))
    Rc = np.linalg.qr(r.normal(size=(3, 3)))[0]
    Rc *= np.linalg.det(Rc)
    B = cv.brdf_ggx(r.uniform(0.1, 0.9, n))
    S, ex, ey = ch.light_leave(cv.light_rect(np.full(n, 0.3), 0.2), lx, ly, nl, d)
    S = cv.travel(S, 2.0)
    S = cv.add_spatial(S, cv.occlusion_matrix(Nc, ex, ey, np.full(n, 0.2)))
    S, ex, ey = ch.reflect(S, ex, ey, ns, dout, B, shape_op=K, texture=T, velocity=v, spin=w)
    S = ch.camera_lens(cv.travel(S, 3.0), ex, ey, Rc, 4.0, 0.05, 500.0)
    pc = ch.PathCov.area_light(cv.light_rect(np.full(n, 0.3), 0.2), lx, ly, nl, d)
    pc.travel(2.0).occlude(Nc, np.full(n, 0.2))
    pc.reflect(ns, dout, B, shape_op=K, texture=T, velocity=v, spin=w)
    S2 = pc.travel(3.0).lens(Rc, 4.0, 0.05, 500.0)
    assert close(S2, S)
    assert S2.shape == (n, 5, 5) and cv.is_psd(S2).all()


def test_add_angular_and_phong_mirror_clamp():
    S = cv.add_angular(np.zeros((5, 5)), [[2.0, 1.0], [1.0, 3.0]])
    assert S[2, 3] == 1.0 and S[3, 3] == 3.0 and np.abs(S[:2]).sum() == 0
    assert np.isinf(np.diagonal(cv.brdf_phong(2 * cv.PHONG_MAX))).all()
    S0 = psd(1)
    assert close(cv.brdf(S0, cv.brdf_phong(2 * cv.PHONG_MAX)), S0)
    assert not close(cv.brdf(S0, cv.brdf_phong(0.5 * cv.PHONG_MAX)), S0, 1e-15)


def test_travel_distance_clip_and_nan():
    S = cv.light_sun(0.01)
    out = cv.travel(S, np.inf)
    assert np.isfinite(out).all() and np.allclose(out, S)      # angular-only: travel is a no-op
    R = cv.travel(cv.light_rect(1.0, 1.0), np.inf)
    assert np.isfinite(R).all() and np.isclose(R[2, 2], 0.5 * cv.TRAVEL_MAX ** 2)
    with pytest.raises(ValueError, match="NaN"):
        cv.travel(S, np.nan)

"""Predicted covariances against spectra measured by brute force (tests/core/spectrum_probe.py) on
analytic light fields, in the spirit of paper section 7.1 (Figs. 10-12), plus glossy reflection
and thin-lens defocus. Agreement is stated as: principal directions within ANGLE_DEG, every
eigenvalue within a factor RATIO, and the signs of the correlations that the physics decides.
Predictions include the probe window's own spectrum (the window convolves the spectrum); for
edges, whose spectra have no finite variance, the window is removed from the measurement instead
and only directions (within EDGE_ANGLE_DEG) and anisotropy are compared."""
import os

import numpy as np
import pytest

from core import covariance as cv
from core import covariance_chain as ch
from tests.core.spectrum_probe import correlation, eigen_ratios, measure, principal_angle_deg

ANGLE_DEG = 5.0
RATIO = 1.5
EDGE_ANGLE_DEG = 1.0     # edges: direction of the measured spectrum minus the window
TWO_PI = 2.0 * np.pi


def sub(S, dims):
    return S[np.ix_(dims, dims)]


def agree(pred, meas, angle=ANGLE_DEG, ratio=RATIO):
    ang = principal_angle_deg(pred, meas)
    r = eigen_ratios(meas, pred)
    if os.environ.get("COVBLUR_PROBE_REPORT"):    # pytest -s: print the agreement figures
        print(f"\n  angle {ang:5.2f} deg, eigenvalue ratios meas/pred {np.round(r, 3)}")
    assert ang <= angle, f"principal directions differ by {ang:.2f} deg"
    assert np.all((r <= ratio) & (r >= 1.0 / ratio)), f"eigenvalue ratios {r}"


def cos_texture(freqs, phases):
    """Sum of unit cosines at well-separated frequencies (k, dims) (cycles/m); returns (f, T), T
    the exact amplitude-weighted second moment of its spectrum (the deltas at +-f)."""
    freqs = np.asarray(freqs, np.float64)
    T = freqs.T @ freqs / len(freqs)

    def f(p):
        return np.cos(TWO_PI * p @ freqs.T + phases).sum(axis=-1)
    return f, T


def edge(s, width):
    return 0.5 * (1.0 + np.tanh(s / width))


def test_travel_of_textured_plane():
    f, T = cos_texture([[1.0, 0.2], [0.4, 0.9], [-0.8, 0.5], [1.6, -0.7], [0.5, -0.4]],
                       [0.1, 2.0, 4.0, 1.0, 5.5])
    d = 0.6
    S0 = np.zeros((5, 5))
    S0[:2, :2] = T
    pred = cv.travel(S0, d)

    def field(z):
        return f(np.stack([z[:, 0] - d * z[:, 2], z[:, 1] - d * z[:, 3]], axis=1))
    for dims in ([0, 2], [1, 3], [0, 3], [0, 1]):
        meas, win = measure(field, dims, 6.0, 128)
        agree(sub(pred, dims) + win, meas)
        assert np.sign(correlation(meas, 0, 1)) == np.sign(correlation(sub(pred, dims), 0, 1))
    assert correlation(pred, 0, 2) < -0.5 and correlation(pred, 1, 3) < -0.5


def test_textured_plane_moving_across_the_ray_fig10():
    f, T = cos_texture([[0.7], [-1.2], [1.9]], [0.3, 1.7, 4.1])
    d, v = 0.5, 0.8                                    # m, m per shutter unit
    S_st = np.zeros((5, 5))
    S_st[0, 0] = T[0, 0]                               # stripes static in the plane's frame
    pred = cv.travel(cv.from_moving_frame(S_st, [v, 0.0], [0.0, 0.0]), d)

    def field(z):
        return f((z[:, 0] - d * z[:, 2] - v * z[:, 4])[:, None])
    dims = [0, 2, 4]
    meas, win = measure(field, dims, [2.5, 5.0, 3.0], 48)
    agree(sub(pred, dims) + win, meas)
    for i, j in ((0, 2), (0, 1), (1, 2)):              # x-theta < 0, x-t < 0, theta-t > 0
        assert np.sign(correlation(meas, i, j)) == np.sign(correlation(sub(pred, dims), i, j))
    assert correlation(meas, 0, 2) < -0.5 and correlation(meas, 1, 2) > 0.5


@pytest.mark.parametrize("alpha_deg", [0.0, 30.0, 75.0, 120.0])
def test_edge_occluder_rotations_fig11(alpha_deg):
    """Half-plane blocker with edge normal at alpha, d_b upstream of the probe: the occlusion
    matrix from its (projected) normal, travelled, predicts the direction of the measured spectrum."""
    a = np.radians(alpha_deg)
    nrm = np.array([np.cos(a), np.sin(a), 0.0])
    db = 0.4
    L = 0.1
    C = cv.occlusion_matrix(np.outer(nrm, nrm), np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), L)
    pred = cv.travel(cv.add_spatial(np.zeros((5, 5)), C), db)

    def field(z):
        p = z[:, 0:2] - db * z[:, 2:4]
        return edge(p @ nrm[:2], 0.03)
    # an edge's spectrum has no finite variance, so only directions are predicted: compare them
    # with the measurement minus the window's own spectrum
    meas, win = measure(field, [0, 1], 0.6, 96)
    assert principal_angle_deg(sub(pred, [0, 1]), meas - win) <= EDGE_ANGLE_DEG
    ev = np.linalg.eigvalsh(meas)
    assert ev[1] / ev[0] > 10.0                        # strongly anisotropic, as predicted
    # space-angle: the line spectrum w_theta = -d_b (w . n)
    dims = [0, 2] if abs(np.cos(a)) > 0.5 else [1, 3]
    meas2, win2 = measure(field, dims, [0.6, 1.5], 96)
    assert principal_angle_deg(sub(pred, dims), meas2 - win2) <= EDGE_ANGLE_DEG
    assert correlation(meas2, 0, 1) < -0.5 and correlation(sub(pred, dims), 0, 1) < -0.5


def test_moving_occluder_fig12():
    """An edge moving across the ray gives space-time correlation of the predicted sign; moving
    along its own edge it gives no time content (the region where motion does not matter)."""
    db, v, L = 0.3, 0.5, 0.1
    nrm = np.array([1.0, 0.0, 0.0])
    C = cv.occlusion_matrix(np.outer(nrm, nrm), np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), L)
    Sb = cv.add_spatial(np.zeros((5, 5)), C)
    for vel, crossing in (([v, 0.0], True), ([0.0, v], False)):
        pred = cv.travel(cv.from_moving_frame(Sb, vel, [0.0, 0.0]), db)

        def field(z):
            return edge(z[:, 0] - db * z[:, 2] - vel[0] * z[:, 4], 0.05)
        dims = [0, 2, 4] if crossing else [1, 3, 4]
        meas, win = measure(field, [0, 2, 4] if crossing else [0, 1, 4], [0.6, 1.5, 1.0], 48)
        if crossing:
            P = sub(pred, dims)
            assert principal_angle_deg(P, meas - win) <= EDGE_ANGLE_DEG
            assert correlation(meas, 0, 2) < -0.5 and correlation(P, 0, 2) < -0.5
            assert meas[2, 2] > 3 * win[2, 2]                # time content well above the window
        else:
            assert np.abs(sub(pred, dims)[:, 2]).max() == 0.0
            assert meas[2, 2] < 1.2 * win[2, 2]        # only the window's own time spectrum


@pytest.mark.parametrize("roughness", [0.3, 0.55])
def test_glossy_reflection_of_small_light(roughness):
    """Small Gaussian emitter at d1 above a GGX plane (normal incidence), observed d2 after the
    reflection: the real 2D GGX lobe (slopes doubled) convolved by quadrature, against
    light -> travel -> reflect(brdf_ggx) -> travel."""
    s, d1, d2 = 0.03, 0.8, 0.5
    alpha = roughness ** 2
    S_l = np.zeros((1, 5, 5))
    S_l[0, 0, 0] = S_l[0, 1, 1] = 1.0 / (TWO_PI * s) ** 2
    d = np.array([[0.0, 0.0, -1.0]])
    S, ex, ey = ch.point_leave(S_l, d)
    S = cv.travel(S, d1)
    S, ex, ey = ch.reflect(S, ex, ey, -d, -d, cv.brdf_ggx(roughness)[None], cosine_term=False)
    pred = cv.travel(S, d2)[0]
    # quadrature over the emitter's narrow support (incoming angles th', ph'), lobe evaluated there
    q = np.linspace(-5 * s / d1, 5 * s / d1, 41)
    UT, UP = (a.reshape(-1) for a in np.meshgrid(q, q, indexing="ij"))
    E = np.exp(-((d1 * UT) ** 2 + (d1 * UP) ** 2) / (2 * s * s))

    def field(z):                                    # probe at y = phi = 0
        xs = z[:, 0] - d2 * z[:, 2]                    # back to the surface
        dth = (xs / d1)[:, None] + UT[None, :] - z[:, 2][:, None]
        g = (1.0 + (dth ** 2 + UP[None, :] ** 2) / (4 * alpha ** 2)) ** -2.0
        return (g * E).sum(axis=1)
    dims = [0, 2]
    meas, win = measure(field, dims, [0.4, 0.8], 48)
    agree(sub(pred, dims) + win, meas)
    assert correlation(meas, 0, 1) < 0 and correlation(pred, 0, 2) < 0


@pytest.mark.parametrize("depth", [1.0, 4.0])
def test_defocus_of_a_point_through_thin_lens(depth):
    """Fuzzy point at camera depth `depth` (focus at D): the image-domain function over (px, u)
    and (py, v) from exact thin-lens rays, against travel -> lens. Near and far points give
    opposite pixel-lens correlations."""
    ppt, a, D, W, H = 400.0, 0.05, 2.0, 200, 200
    p0 = np.array([130.0, 80.0])
    tan0 = np.array([(p0[0] - W / 2) / ppt, (H / 2 - p0[1]) / ppt])
    c = np.array([tan0[0], tan0[1], -1.0])
    P = depth * c                                      # on the central ray, camera depth `depth`
    c = c / np.linalg.norm(c)
    s = 0.004 * depth
    S = np.zeros((1, 5, 5))
    S[0, 0, 0] = S[0, 1, 1] = 1.0 / (TWO_PI * s) ** 2
    S, ex, ey = ch.point_leave(S, -c[None])
    S = cv.travel(S, np.linalg.norm(P))
    pred = cv.lens(S, ex, ey, c[None], D, a, ppt)[0]

    def field(z):
        px = p0 + z[:, 0:2]
        tan = np.stack([(px[:, 0] - W / 2) / ppt, (H / 2 - px[:, 1]) / ppt, -np.ones(len(z))], 1)
        org = np.zeros((len(z), 3))
        org[:, :2] = a * z[:, 2:4]
        r = tan - org / D
        r /= np.linalg.norm(r, axis=1, keepdims=True)
        w = P - org
        dist2 = np.sum(w * w, 1) - np.sum(w * r, 1) ** 2
        return np.exp(-dist2 / (2 * s * s))
    signs = []
    for dims in ([0, 2], [1, 3]):
        meas, win = measure(field, dims, [30.0, 1.5], 64)
        agree(sub(pred, dims) + win, meas)
        signs.append(np.sign(correlation(meas, 0, 1)))
        assert signs[-1] == np.sign(correlation(sub(pred, dims), 0, 1))
    # y pixels point down, camera y up: the two axes correlate with opposite signs
    assert signs[0] == -signs[1]


def test_point_in_focus_has_no_lens_content():
    ppt, a, D = 400.0, 0.05, 2.0
    c = np.array([0.1, 0.05, -1.0])
    c /= np.linalg.norm(c)
    S = np.zeros((1, 5, 5))
    S[0, 0, 0] = S[0, 1, 1] = 1e4
    S, ex, ey = ch.point_leave(S, -c[None])
    S = cv.travel(S, D / abs(c[2]))
    S = cv.lens(S, ex, ey, c[None], D, a, ppt)[0]
    assert np.abs(S[2:4, :]).max() <= 1e-9 * np.abs(S).max()


@pytest.mark.parametrize("view_deg", [0.0, 50.0])
def test_moving_striped_diffuse_plane_through_reflect(view_deg):
    """Paper Fig. 10 through the full surface operator: a diffuse plane with a striped texture
    moving across the view, lit uniformly, seen obliquely at distance dist. Measured from exact
    observer rays traced back to the moving plane; predicted by reflect(diffuse, texture, velocity)
    then travel."""
    f, T2 = cos_texture([[1.2, 0.3], [-0.6, 0.9], [0.4, -1.1]], [0.5, 2.5, 4.5])
    T = np.zeros((3, 3))
    T[:2, :2] = T2
    V = np.array([0.9, -0.4, 0.0])                     # m per shutter unit, in the plane
    b = np.radians(view_deg)
    d_out = np.array([np.sin(b), 0.2 * np.cos(b), np.cos(b)])
    d_out /= np.linalg.norm(d_out)
    d_in = np.array([0.3, -0.5, -1.0]) / np.linalg.norm([0.3, -0.5, -1.0])
    n = np.array([0.0, 0.0, 1.0])
    ex, ey = ch.any_frame(d_in)
    S, ax, ay = ch.reflect(np.zeros((1, 5, 5)), ex[None], ey[None], n[None], d_out[None],
                           cv.brdf_diffuse(1), texture=T[None], velocity=V[None])
    dist = 12.0                                        # far enough for small probe angles
    pred = cv.travel(S, dist)[0]
    ax, ay = ax[0], ay[0]
    p_obs = dist * d_out

    def field(z):
        o = p_obs + z[:, 0:1] * ax + z[:, 1:2] * ay
        u = d_out + z[:, 2:3] * ax + z[:, 3:4] * ay
        s = o[:, 2] / u[:, 2]
        q = o - s[:, None] * u                         # back to the plane z = 0
        return f(q[:, :2] - V[:2] * z[:, 4:5])
    for dims in ([0, 2, 4], [1, 3, 4], [0, 1, 4]):     # angles kept paraxial (+-0.15 rad)
        meas, win = measure(field, dims, [3.0, 0.15, 3.0] if dims[1] > 1 else [3.0, 3.0, 3.0], 40)
        agree(sub(pred, dims) + win, meas)
        for i, j in ((0, 1), (0, 2), (1, 2)):
            if abs(correlation(sub(pred, dims), i, j)) > 0.3:
                assert np.sign(correlation(meas, i, j)) == np.sign(correlation(sub(pred, dims), i, j))


@pytest.mark.parametrize("incidence_deg, roughness", [(30.0, 0.6), (50.0, 0.4), (70.0, 0.3)])
def test_oblique_glossy_reflection_of_small_light(incidence_deg, roughness):
    """Small Gaussian emitter reflected by a GGX plane at oblique incidence, seen along the mirror
    direction: the true D(h) of the half vector, integrated over the emitter, against
    reflect(brdf_ggx). Checks the lobe's narrowing across the plane of incidence (B_thth / cos^2)."""
    inc = np.radians(incidence_deg)
    alpha = roughness ** 2
    s, d1, d2 = 0.02, 1.0, 1.5
    n = np.array([0.0, 0.0, 1.0])
    d = np.array([np.sin(inc), 0.0, -np.cos(inc)])    # light propagation toward p0 = 0
    P_l = -d1 * d
    dm = d - 2 * np.dot(d, n) * n
    S = np.zeros((1, 5, 5))
    S[0, 0, 0] = S[0, 1, 1] = 1.0 / (TWO_PI * s) ** 2
    S, ex, ey = ch.point_leave(S, d[None])
    S, ax, ay = ch.reflect(cv.travel(S, d1), ex, ey, n[None], dm[None],
                           cv.brdf_ggx(roughness)[None], cosine_term=False)
    pred = cv.travel(S, d2)[0]
    ax, ay = ax[0], ay[0]
    p_obs = d2 * dm
    e1, e2 = ch.any_frame(d)
    q = np.linspace(-4 * s, 4 * s, 33)
    A, Bq = (a.reshape(-1) for a in np.meshgrid(q, q, indexing="ij"))
    W = np.exp(-(A ** 2 + Bq ** 2) / (2 * s * s))
    E = P_l + A[:, None] * e1 + Bq[:, None] * e2       # emitter points (K, 3)

    def field(z):
        o = p_obs + z[:, 0:1] * ax + z[:, 1:2] * ay
        u = dm + z[:, 2:3] * ax + z[:, 3:4] * ay
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        qq = o - (o[:, 2] / u[:, 2])[:, None] * u       # surface point
        wi = E[None] - qq[:, None]
        wi /= np.linalg.norm(wi, axis=2, keepdims=True)
        h = wi + u[:, None]
        slope2 = (h[..., 0] ** 2 + h[..., 1] ** 2) / h[..., 2] ** 2
        return ((1.0 + slope2 / alpha ** 2) ** -2.0 * W).sum(axis=1)
    for dims, hw in (([0, 2], [0.15, 0.3]), ([1, 3], [0.15, 0.3]), ([2, 3], [0.3, 0.3]),
                     ([0, 1], [0.15, 0.15])):
        meas, win = measure(field, dims, hw, 40)
        P = sub(pred, dims) + win
        ev = np.linalg.eigvalsh(P)
        if ev[1] > 1.05 * ev[0]:                         # a principal direction exists
            assert principal_angle_deg(P, meas) <= ANGLE_DEG
        agree(P, meas, angle=90.0)

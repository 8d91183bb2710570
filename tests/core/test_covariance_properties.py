"""Property tests (hypothesis): random chains of operators, including the numerical hard cases of
DESIGN.md (grazing cos -> 0, point lights, mirrors, zero/huge aperture, zero shutter, very fast
motion, focus at infinity, scene scales from mm to km, rank-deficient inputs), keep covariances
finite and symmetric PSD, densities inside their clamps and filters positive definite, without a
single NumPy warning."""
import warnings

import numpy as np
from hypothesis import given, note, settings, strategies as st

from core import covariance as cv
from core import covariance_chain as ch
from core import density as dn

SETTINGS = dict(max_examples=800, deadline=None)
N = 6
ROUND_OFF = 1e-9        # eigenvalues may dip to -ROUND_OFF * (largest entry along the chain, with
                        # earlier entries amplified by each operator's norm squared)

scales = st.sampled_from([1e-3, 1e-1, 1.0, 10.0, 1e3, 1e4])
cosines = st.one_of(st.sampled_from([0.0, 1e-9, 1e-4, 1.0, -0.3]), st.floats(-1, 1))


def strict():
    warnings.simplefilter("error")
    return np.errstate(all="raise", under="ignore")


@st.composite
def psd_batch(draw):
    seed = draw(st.integers(0, 2 ** 31))
    rank = draw(st.integers(0, 5))
    mag = draw(st.sampled_from([0.0, 1e-6, 1.0, 1e6]))
    note(f"psd_batch seed={seed} rank={rank} mag={mag}")
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(N, 5, rank)) * mag
    return A @ np.swapaxes(A, 1, 2)


def op_strategy():
    two = st.tuples(st.floats(-1e3, 1e3), st.floats(-1e3, 1e3))
    return st.one_of(
        st.tuples(st.just("travel"), scales),
        st.tuples(st.just("rotate"), st.floats(-10, 10)),
        st.tuples(st.just("project"), cosines),
        st.tuples(st.just("unproject"), cosines),
        st.tuples(st.just("curvature"), two),
        st.tuples(st.just("symmetry"), st.none()),
        st.tuples(st.just("cosine"), cosines),
        st.tuples(st.just("brdf"), st.sampled_from(["diffuse", "mirror", 0.0, 0.01, 0.3, 1.0,
                                                    "phong1", "phong1e6"])),
        st.tuples(st.just("spatial"), st.sampled_from([0.0, 1e-3, 1.0, 1e6])),
        st.tuples(st.just("to_moving"), st.tuples(two, two)),
        st.tuples(st.just("from_moving"), st.tuples(two, two)),
    )


def apply(S, op, arg):
    if op == "travel":
        return cv.travel(S, arg)
    if op == "rotate":
        return cv.rotate(S, arg)
    if op == "project":
        return cv.project(S, arg)
    if op == "unproject":
        return cv.unproject(S, arg)
    if op == "curvature":
        return cv.curvature(S, *arg)
    if op == "symmetry":
        return cv.symmetry(S)
    if op == "cosine":
        return cv.cosine(S, arg)
    if op == "brdf":
        B = {"diffuse": cv.brdf_diffuse(), "mirror": cv.brdf_mirror(),
             "phong1": cv.brdf_phong(1.0), "phong1e6": cv.brdf_phong(1e6)}.get(arg)
        return cv.brdf(S, cv.brdf_ggx(arg) if B is None else B)
    if op == "spatial":
        return cv.add_spatial(S, arg * np.array([[2.0, 1.0], [1.0, 1.0]]))
    v, r = arg
    return (cv.to_moving_frame if op == "to_moving" else cv.from_moving_frame)(S, v, r)


def gain(op, arg):
    """Bound on how much the operator can amplify earlier round-off (its norm squared)."""
    if op == "travel":
        return (1 + abs(arg)) ** 2
    if op == "unproject":
        return 1 / max(abs(arg), cv.COS_MIN) ** 2
    if op == "curvature":
        return (1 + max(abs(arg[0]), abs(arg[1]))) ** 2
    if op in ("to_moving", "from_moving"):
        return (1 + sum(abs(a) for a in arg[0] + arg[1])) ** 2
    return 1.0


def check_psd(S, scale):
    assert np.isfinite(S).all()
    assert cv.is_psd(S, rtol=ROUND_OFF, scale=scale).all()


@settings(**SETTINGS)
@given(psd_batch(), st.lists(op_strategy(), min_size=1, max_size=8))
def test_random_chains_stay_psd(S, ops):
    with strict():
        scale = max(np.abs(S).max(), 1e-300)
        for op, arg in ops:
            S = apply(S, op, arg)
            scale = max(scale * gain(op, arg), np.abs(S).max())
            check_psd(S, scale)


@st.composite
def camera(draw):
    return dict(focus=draw(st.sampled_from([1e-3, 0.5, 10.0, 1e4, np.inf])),
                aperture=draw(st.sampled_from([0.0, 1e-4, 0.05, 10.0])),
                ppt=draw(st.sampled_from([1.0, 500.0, 1e5])),
                shutter=draw(st.booleans()))


@settings(**SETTINGS)
@given(st.integers(0, 2 ** 31), scales, camera(), st.sampled_from(["rect", "point", "sun", "spot"]),
       st.sampled_from([0.0, 0.2, 1.0]), st.sampled_from([0.0, 1.0, 1e3]),
       st.sampled_from([0.0, 1e-3, 1.0]), cosines)
def test_light_surface_lens_chain_density_filter(seed, scale, cam, light, rough, speed, curv, cos_in):
    """Full light -> surface -> lens chains at random geometry, then density and filter."""
    rng = np.random.default_rng(seed)
    with strict():
        n = np.tile([0.0, 0.0, 1.0], (N, 1))
        c = np.clip(abs(cos_in), 0.0, 1.0)
        d_in = np.stack([np.sqrt(1 - c * c) * np.ones(N), np.zeros(N), -c * np.ones(N)], 1)
        d_in = d_in / np.linalg.norm(d_in, axis=1, keepdims=True)
        if light == "rect":
            nl = np.tile([0.0, 0.0, -1.0], (N, 1))      # parallel to the receiver: grazing too
            lx, ly = ch.any_frame(nl)
            S, ex, ey = ch.light_leave(cv.light_rect(np.full(N, 0.1 * scale), np.full(N, scale)),
                                       lx, ly, nl, d_in)
        else:
            r0 = 1e-4 * scale                          # scene-scaled size floor (docstring)
            S0 = {"point": cv.light_point(np.zeros(N), r0), "sun": cv.light_sun(np.zeros(N)),
                  "spot": cv.light_spot(np.zeros(N), 0.3, 0.1, r0)}[light]
            S, ex, ey = ch.point_leave(S0, d_in)
        S = cv.travel(S, 2.0 * scale)
        S = cv.add_spatial(S, cv.occlusion_matrix(np.tile(np.eye(3) / 3, (N, 1, 1)), ex, ey,
                                                  np.full(N, 0.05 * scale)))
        d_out = rng.normal(size=(N, 3))
        d_out[:, 2] = np.abs(d_out[:, 2])
        d_out /= np.linalg.norm(d_out, axis=1, keepdims=True)
        K = np.tile(np.diag([curv, -curv, 0.0]) / scale, (N, 1, 1))
        vel = rng.normal(size=(N, 3)) * speed * scale
        spin = rng.normal(size=(N, 3)) * speed
        tex = np.tile(np.diag([1.0, 3.0, 0.0]) / scale ** 2, (N, 1, 1))
        S, ex, ey = ch.reflect(S, ex, ey, n, d_out, cv.brdf_ggx(np.full(N, rough)), shape_op=K,
                               texture=tex, velocity=vel, spin=spin)
        S = cv.travel(S, 5.0 * scale)
        check_psd(S, np.abs(S).max())
        Rc = np.linalg.qr(rng.normal(size=(3, 3)))[0]
        Rc *= np.linalg.det(Rc)
        Si = ch.camera_lens(S, ex, ey, Rc, cam["focus"] * scale, cam["aperture"] * scale, cam["ppt"])
        check_psd(Si, np.abs(Si).max())
        mask = dn.active_mask(cam["aperture"] > 0, cam["shutter"] and speed > 0)
        Sp, _ = cv.accumulate(Si, rng.uniform(0, 1, N), rng.integers(0, 3, N), 3)
        for X in (Si, Sp):
            dens = dn.density(X, mask, min_samples=1.0, max_samples=512.0)
            assert np.isfinite(dens).all() and dens.min() >= 1.0 and dens.max() <= 512.0
            F = dn.image_filter(X, mask, filter_window=6.0)
            ev = np.linalg.eigvalsh(F)
            assert np.isfinite(F).all() and np.allclose(F, np.swapaxes(F, 1, 2))
            assert ev.min() >= dn.FILTER_STD_MIN ** 2 * (1 - 1e-9) and ev.max() <= 36.0 * (1 + 1e-9)


@settings(**SETTINGS)
@given(psd_batch(), st.sampled_from([[True, True, False, False, False],
                                     [True, True, True, True, False],
                                     [True, True, False, False, True],
                                     [True, True, True, True, True]]),
       st.sampled_from([0.5, 8.0, 100.0]))
def test_density_filter_defined_for_every_psd_input(S, mask, window):
    with strict():
        dens = dn.density(S, mask, min_samples=0.5, max_samples=1000.0, filter_window=window)
        F = dn.image_filter(S, mask, filter_window=window)
        assert np.isfinite(dens).all() and dens.min() >= 0.5 and dens.max() <= 1000.0
        ev = np.linalg.eigvalsh(F)
        lo = min(dn.FILTER_STD_MIN, window) ** 2
        assert ev.min() >= lo * (1 - 1e-9) > 0 and ev.max() <= window ** 2 * (1 + 1e-9)

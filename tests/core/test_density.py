"""Sampling density (eq. 23) and image filter (eq. 24) in the active subspace, with their windows
and clamps; physical behaviour for motion blur and defocus."""
import numpy as np
import pytest

from core import covariance as cv
from core import density as dn

M2 = dn.active_mask(False, False)
M5 = dn.active_mask(True, True)
TWO_PI = 2 * np.pi


def test_masks_and_volume():
    assert dn.active_mask(True, False).tolist() == [True, True, True, True, False]
    assert dn.integration_volume(M2) == 1.0
    assert np.isclose(dn.integration_volume(M5), np.pi)
    assert np.isclose(dn.integration_volume(dn.active_mask(False, True)), 1.0)
    with pytest.raises(ValueError, match="active mask"):
        dn.density(np.zeros((1, 5, 5)), [False, True, False, False, False])
    with pytest.raises(ValueError, match="min_samples"):
        dn.density(np.zeros((1, 5, 5)), M2, min_samples=5, max_samples=2)


def test_2d_density_and_filter_formulas():
    a, b = 0.04, 0.01                                  # cycles^2 per pixel^2
    S = np.zeros((1, 5, 5))
    S[0, 0, 0], S[0, 1, 1] = a, b
    W = 1 / (TWO_PI * 8.0) ** 2
    n = dn.density(S, M2, min_samples=1e-6, max_samples=1e6)
    assert np.isclose(n[0], 4 * np.sqrt((a + W) * (b + W)))
    F = dn.image_filter(S, M2)
    assert np.allclose(F[0], np.diag([1 / (TWO_PI ** 2 * (a + W)), 1 / (TWO_PI ** 2 * (b + W))]))


def test_clamps_and_empty_and_bad_input():
    S = np.zeros((4, 5, 5))
    S[1] = np.eye(5) * 1e30                            # far above the pixel rate
    S[2, 0, 0] = np.nan                                # documented fallback
    S[3, :2, :2] = [[1.0, 0.999], [0.999, 1.0]]        # almost rank 1
    n = dn.density(S, M5, min_samples=2, max_samples=64)
    assert n[0] == 2 and n[1] == 64 and n[2] == 64 and 2 <= n[3] <= 64
    F = dn.image_filter(S, M5, filter_window=5.0)
    ev = np.linalg.eigvalsh(F)
    assert np.all(ev >= dn.FILTER_STD_MIN ** 2 * (1 - 1e-9)) and np.all(ev <= 25.0 * (1 + 1e-9))
    assert np.allclose(F[0], 25.0 * np.eye(2))       # empty spectrum: widest filter
    assert np.allclose(F[2], dn.FILTER_STD_MIN ** 2 * np.eye(2))
    assert np.allclose(F[1], dn.FILTER_STD_MIN ** 2 * np.eye(2))
    # the almost-rank-1 spectrum gives a filter long across its frequency direction
    evals, vecs = np.linalg.eigh(F[3])
    assert evals[1] > 10 * evals[0] and abs(abs(vecs[:, 1] @ [1, -1]) / np.sqrt(2) - 1) < 1e-6


def test_inactive_dimensions_are_ignored():
    rng = np.random.default_rng(1)
    A = rng.normal(size=(3, 5, 5))
    S = A @ np.swapaxes(A, 1, 2)
    S2 = S.copy()
    S2[:, 2:, :] = S2[:, :, 2:] = 0.0
    S2[:, :2, :2] = S[:, :2, :2]
    assert np.allclose(dn.density(S, M2), dn.density(S2, M2))
    assert np.allclose(dn.image_filter(S, M2), dn.image_filter(S2, M2))
    # structurally empty lens dims (pinhole) but declared active: still finite, window only
    n = dn.density(S2, M5, max_samples=1e9)
    assert np.isfinite(n).all()


def test_slice_is_schur_complement_of_inverse():
    rng = np.random.default_rng(2)
    A = rng.normal(size=(5, 5))
    S = (A @ A.T)[None]
    Sa, _ = dn.active_block(S, M5)
    sl = np.linalg.inv(np.linalg.inv(Sa[0])[:2, :2])
    assert np.allclose(dn.image_spectrum(Sa)[0], sl)


def _eq23(S, mask, fw=8.0):
    Sa, _ = dn.active_block(S, mask, fw)
    return 4 * dn.integration_volume(mask) * np.sqrt(np.linalg.det(Sa))


def test_motion_blur_widens_filter_along_motion():
    """Texture moving at 6 px per shutter along x: the shutter integrates it, so the image has
    fewer x frequencies (wider filter along x). The 3D density is eq. 23: a shear keeps the
    spectrum's volume, only the shutter window adds, and the blurred image's own Nyquist rate drops."""
    S = np.zeros((1, 5, 5))
    S[0, 0, 0] = S[0, 1, 1] = 0.02
    mask = dn.active_mask(False, True)
    moving = cv.from_moving_frame(S, [6.0, 0.0], [0.0, 0.0])
    F_static, F_moving = dn.image_filter(S, mask), dn.image_filter(moving, mask)
    assert F_moving[0, 0, 0] > 2 * F_static[0, 0, 0]
    assert np.isclose(F_moving[0, 1, 1], F_static[0, 1, 1])
    args = dict(min_samples=1e-6, max_samples=1e6)
    n_mov, n_sta = dn.density(moving, mask, **args)[0], dn.density(S, mask, **args)[0]
    assert np.isclose(n_mov, _eq23(moving, mask)[0])
    assert np.isclose(n_sta, 4 * np.sqrt(np.linalg.det(dn.image_spectrum(dn.active_block(S, mask)[0])[0])))
    assert n_mov >= _eq23(S, mask)[0]


def test_defocus_widens_filter():
    """Point out of focus: the lens integrates the pixel-lens shear, so the filter widens; the
    focused point keeps a sharp filter and the 2D Nyquist density."""
    c = np.array([[0.0, 0.0, -1.0]])
    ex, ey = np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]])
    mask = dn.active_mask(True, False)
    S = np.zeros((1, 5, 5))
    S[0, 0, 0] = S[0, 1, 1] = 1.0 / (TWO_PI * 0.004) ** 2
    S = cv.travel(S, 1.0)
    focused = cv.lens(S, ex, ey, c, 1.0, 0.05, 400.0)
    blurred = cv.lens(S, ex, ey, c, 2.0, 0.05, 400.0)
    Ff, Fb = dn.image_filter(focused, mask), dn.image_filter(blurred, mask)
    assert Fb[0, 0, 0] > 4 * Ff[0, 0, 0]
    assert np.isclose(Ff[0, 0, 0], (0.004 * 400) ** 2, rtol=0.05)   # the point's own image size
    args = dict(min_samples=1e-6, max_samples=1e6)
    assert np.isclose(dn.density(blurred, mask, **args)[0], _eq23(blurred, mask)[0])


def test_density_and_filter_equals_separate_calls():
    rng = np.random.default_rng(5)
    A = rng.normal(size=(6, 5, 3))
    S = A @ np.swapaxes(A, 1, 2)
    n, F = dn.density_and_filter(S, M5, 1.0, 100.0, 4.0)
    assert np.allclose(n, dn.density(S, M5, 1.0, 100.0, 4.0))
    assert np.allclose(F, dn.image_filter(S, M5, 4.0))


def test_lens_area_for_blades_and_ratio():
    assert np.isclose(dn.lens_area(), np.pi)
    assert np.isclose(dn.lens_area(4), 2.0) and np.isclose(dn.lens_area(6), 1.5 * np.sqrt(3))
    assert np.isclose(dn.lens_area(0, 2.0), np.pi / 2)
    with pytest.raises(ValueError, match="ratio"):
        dn.lens_area(0, 0.0)
    S = np.zeros((1, 5, 5))
    S[0] = np.diag([0.3, 0.3, 2.0, 2.0, 1.0])
    args = dict(min_samples=1e-6, max_samples=1e6)
    n_disk = dn.density(S, M5, **args)[0]
    n_sq = dn.density(S, M5, lens_area=dn.lens_area(4), **args)[0]
    assert np.isclose(n_sq / n_disk, 2.0 / np.pi)


def test_indefinite_row_takes_the_clipped_path_for_the_batch():
    """One input row with an eigenvalue far below minus its window: the Cholesky fast path fails,
    so every row is analysed with its input eigenvalues clipped at zero (as active_block)."""
    rng = np.random.default_rng(4)
    A = rng.normal(size=(3, 5, 5))
    S = A @ np.swapaxes(A, 1, 2)
    bad = S.copy()
    bad[1] -= 50.0 * np.eye(5)                      # indefinite
    clipped = bad.copy()
    ev, U = np.linalg.eigh(bad[1])
    clipped[1] = (U * np.maximum(ev, 0.0)) @ U.T
    assert np.allclose(dn.density(bad, M5, max_samples=1e9), dn.density(clipped, M5, max_samples=1e9))
    assert np.allclose(dn.image_filter(bad, M5), dn.image_filter(clipped, M5))
    assert np.allclose(dn.density(bad, M5, max_samples=1e9)[[0, 2]], dn.density(S[[0, 2]], M5, max_samples=1e9))


def test_rows_are_analysed_alike_whether_or_not_the_batch_needs_clipping():
    # a batch whose entries are all finite and within SPECTRUM_MAX skips the clip and the
    # finiteness mask; adding a non-finite and an out-of-range row must leave the other rows'
    # results bit for bit, and the out-of-range row equals its clipped copy
    rng = np.random.default_rng(4)
    A = rng.normal(size=(6, 5, 5))
    S = A @ np.swapaxes(A, 1, 2) * np.logspace(-3, 2, 6)[:, None, None]
    bad = np.concatenate([S, np.zeros((2, 5, 5))])
    bad[6, 1, 3] = np.inf
    bad[7] = S[0]
    bad[7, 0, 0] = 3.0 * dn.SPECTRUM_MAX
    for mask in (M5, M2, dn.active_mask(True, False), dn.active_mask(False, True)):
        n, F = dn.density_and_filter(S, mask, 1e-6, 1e9)
        nb, Fb = dn.density_and_filter(bad, mask, 1e-6, 1e9)
        np.testing.assert_array_equal(nb[:6], n)
        np.testing.assert_array_equal(Fb[:6], F)
        clipped = S[:1].copy()
        clipped[0, 0, 0] = dn.SPECTRUM_MAX
        nc, Fc = dn.density_and_filter(clipped, mask, 1e-6, 1e9)
        assert nb[7] == nc[0] and np.array_equal(Fb[7], Fc[0])
        assert nb[6] == 1e9                                # non-finite row: the documented fallback

"""Per-pixel sampling density (paper eq. 23) and 2D reconstruction filter (eq. 24).

Input: spectrum covariances over the renderer's integration domain (px, py, u, v, t) as produced by
core.covariance.lens (cycles per pixel, per aperture radius, per shutter unit), (N, 5, 5) float64,
and the scene's active mask (5,) bool over (x, y, u, v, t) (Scene.active_dims()). Everything is
computed in the active subspace only; inactive dimensions are never inverted.

Windows. Integrating over a bounded domain multiplies the light field by the domain's window, which
convolves the spectrum by the window's (paper Fig. 9 b-c). We add Gaussian equivalents of the
windows to the active diagonal, which makes the active block positive definite for every PSD input:
    image dims: the largest reconstruction filter, std `filter_window` pixels: 1/(2 pi W)^2
    lens dims: unit disk, std 1/2 per axis: 1/pi^2;  shutter: [0, 1] box, std 1/sqrt(12): 12/(2 pi)^2
Density N = max(4 k sqrt(det S_a), 4 sqrt(det S_img)) clamped to [min_samples, max_samples], k the
domain volume (pixel 1, lens pi, shutter 1) and S_img the sliced image spectrum; the second term
keeps at least the Nyquist rate of the final 2D image. Filter: S_img = ((S_a^-1)_xy)^-1 (the slice
of the inverse = Schur complement); its primal Gaussian has covariance S_img^-1 / (2 pi)^2 pixels^2,
eigenvalues clamped to [FILTER_STD_MIN^2, filter_window^2]. All of it comes from one Cholesky
factorisation of the windowed block with the image dims ordered last (log det from its diagonal,
the Schur complement from its trailing 2 x 2 block); where that fails, from an eigen-decomposition
of the block with its input eigenvalues clipped at zero, so no input (huge, rank-deficient, zero)
can make it fail.
Non-finite input rows fall back to max_samples and the smallest filter (documented, tested).
"""
from __future__ import annotations

import numpy as np

PIXEL_AREA = 1.0                        # pixels^2
LENS_AREA = np.pi                       # unit disk, lens coordinates in aperture radii
SHUTTER_LENGTH = 1.0                    # shutter units
LENS_WINDOW_VAR = 1.0 / np.pi ** 2      # spectrum variance of the unit-disk window (std 1/2)
SHUTTER_WINDOW_VAR = 12.0 / (2.0 * np.pi) ** 2   # spectrum variance of the [0, 1] box (std 1/sqrt 12)
FILTER_STD_MIN = 0.3                    # pixels: narrowest reconstruction filter
DEFAULT_FILTER_WINDOW = 8.0             # pixels: widest filter std (RenderSettings.filter_window)
NYQUIST_FACTOR = 4.0                    # eq. 23's 4 (2 per image dimension, half-overlap elsewhere)
SPECTRUM_MAX = 1e12                     # clip of input eigenvalues (cycles^2 per domain unit^2)


def active_mask(has_lens: bool, has_motion: bool) -> np.ndarray:
    """(5,) bool over (x, y, u, v, t): image always, lens if the aperture is open, time if moving."""
    return np.array([True, True, bool(has_lens), bool(has_lens), bool(has_motion)])


def _mask(mask):
    m = np.asarray(mask, bool).reshape(-1)
    if m.shape != (5,) or not (m[0] and m[1]):
        raise ValueError(f"active mask must be (5,) bool with x and y active, got {mask!r}")
    return m


def lens_area(blades: int = 0, ratio: float = 1.0) -> float:
    """Area of the lens domain in aperture-radius units: unit disk (pi), or the regular polygon
    of `blades` >= 3 corners on the unit circle ((n/2) sin(2 pi/n)), x divided by the anamorphic
    aperture `ratio` (core.camera's lens_point)."""
    if not ratio > 0:
        raise ValueError(f"aperture ratio must be positive, got {ratio}")
    n = int(blades)
    area = 0.5 * n * np.sin(2.0 * np.pi / n) if n >= 3 else LENS_AREA
    return float(area / ratio)


def integration_volume(mask, lens_area=LENS_AREA) -> float:
    """k of eq. 23: volume of the active integration domain (pixel x lens x shutter)."""
    m = _mask(mask)
    return float(PIXEL_AREA * (lens_area if m[2] else 1.0) * (SHUTTER_LENGTH if m[4] else 1.0))


def window_variances(mask, filter_window=DEFAULT_FILTER_WINDOW) -> np.ndarray:
    """Spectrum variances (n_active,) of the integration-domain windows on the active dims."""
    m = _mask(mask)
    if not filter_window > 0:
        raise ValueError(f"filter_window must be positive, got {filter_window}")
    w = np.array([1.0 / (2.0 * np.pi * filter_window) ** 2] * 2
                 + [LENS_WINDOW_VAR] * 2 + [SHUTTER_WINDOW_VAR])
    return w[m]


def active_block(S, mask, filter_window=DEFAULT_FILTER_WINDOW):
    """Windowed active block (N, n, n) and a (N,) bool of finite input rows (others set to 0).
    Eigenvalues of the input block are clipped to [0, SPECTRUM_MAX] first (round-off negatives,
    absurd frequencies), so the block is positive definite with eigenvalues >= min(window)."""
    m = _mask(mask)
    A, ok = _input_block(S, m)
    ev, U = np.linalg.eigh(A)
    A = (U * np.clip(ev, 0.0, SPECTRUM_MAX)[:, None, :]) @ np.swapaxes(U, 1, 2)
    A = A + np.diag(window_variances(m, filter_window))
    return 0.5 * (A + np.swapaxes(A, 1, 2)), ok


def _input_block(S, m, order=None):
    """The active block (N, n, n) of S (..., 5, 5), symmetrised, entries clipped to
    +-SPECTRUM_MAX, non-finite rows zeroed, and the (N,) bool of finite rows; ``order`` (n,)
    permutes the active dims (rows and columns). One fancy index of the block's flat columns
    and its transpose added (np.take along axis 1, twice, was 13 x slower: 132 -> 10 ms for
    57 600 rows)."""
    S = np.asarray(S, np.float64)
    if S.shape[-2:] != (5, 5):
        raise ValueError(f"covariances must be (..., 5, 5), got {S.shape}")
    S = S.reshape(-1, 25)
    lo, hi = (float(S.min()), float(S.max())) if S.size else (0.0, 0.0)   # NaN if any is
    if -SPECTRUM_MAX <= lo and hi <= SPECTRUM_MAX:      # all finite and in range: nothing to do
        ok = np.ones(S.shape[0], bool)
    else:
        ok = np.isfinite(S).all(axis=1)
        S = np.clip(np.where(ok[:, None], S, 0.0), -SPECTRUM_MAX, SPECTRUM_MAX)
    idx = np.flatnonzero(m)
    if order is not None:
        idx = idx[order]
    n = idx.size
    B = S[:, (idx[:, None] * 5 + idx[None, :]).ravel()].reshape(-1, n, n)
    A = B + np.swapaxes(B, 1, 2)
    A *= 0.5
    return A, ok


def image_spectrum(A):
    """Sliced image spectrum (N, 2, 2) of windowed blocks A (N, n, n): ((A^-1)_xy)^-1, the Schur
    complement of the non-image block."""
    if A.shape[-1] == 2:
        return A.copy()
    Sxx, Sxr, Srr = A[:, :2, :2], A[:, :2, 2:], A[:, 2:, 2:]
    out = Sxx - Sxr @ np.linalg.solve(Srr, np.swapaxes(Sxr, 1, 2))
    return 0.5 * (out + np.swapaxes(out, 1, 2))


def _analyse(S, mask, filter_window):
    """(logdet (N,), inverse slice (A^-1)_xy (N, 2, 2), ok (N,)) of the windowed active block A.
    Fast path: the Cholesky factor L of the input block plus its window with the image dims
    ordered last: log det A = 2 sum log diag L, and the trailing 2 x 2 block L_x gives the Schur
    complement ((A^-1)_xy)^-1 = L_x L_x^T (round-off negatives of the input smaller than the
    window stay, moving the results by less than the window does). If any row is not positive
    definite that way, every row goes through ``active_block``'s eigenvalue clipping and an
    eigen-decomposition floored at the smallest window variance (huge or rank-deficient input)."""
    m = _mask(mask)
    last = np.r_[2:int(m.sum()), 0:2]
    A, ok = _input_block(S, m, last)
    window = window_variances(m, filter_window)
    try:
        L = np.linalg.cholesky(A + np.diag(window[last]))
    except np.linalg.LinAlgError:
        A, ok = active_block(S, m, filter_window)
        lam, V = np.linalg.eigh(A)
        lam = np.maximum(lam, window.min())   # known lower bound
        P = (V[:, :2, :] / lam[:, None, :]) @ np.swapaxes(V[:, :2, :], 1, 2)
        return np.log(lam).sum(axis=1), 0.5 * (P + np.swapaxes(P, 1, 2)), ok
    logdet = 2.0 * np.log(np.diagonal(L, axis1=1, axis2=2)).sum(axis=1)
    a, c, d = L[:, -2, -2], L[:, -1, -2], L[:, -1, -1]   # L_x = [[a, 0], [c, d]]
    ia, id_, ic = 1.0 / a, 1.0 / d, -c / (a * d)        # L_x^-1 = [[ia, 0], [ic, id_]]
    P = np.empty((L.shape[0], 2, 2))                    # (L_x L_x^T)^-1 = L_x^-T L_x^-1
    P[:, 0, 0] = ia * ia + ic * ic
    P[:, 0, 1] = P[:, 1, 0] = ic * id_
    P[:, 1, 1] = id_ * id_
    return logdet, P, ok


def _density(logdet, P, ok, m, min_samples, max_samples, area):
    if not 0 < min_samples <= max_samples:
        raise ValueError(f"need 0 < min_samples <= max_samples, got {min_samples}, {max_samples}")
    cap = 2.0 * np.log(max_samples) + 2.0                # beyond this the clamp decides anyway
    n5 = NYQUIST_FACTOR * integration_volume(m, area) * np.exp(0.5 * np.minimum(logdet, cap))
    detP = P[:, 0, 0] * P[:, 1, 1] - P[:, 0, 1] * P[:, 1, 0]
    n2 = NYQUIST_FACTOR / np.sqrt(np.maximum(detP, (NYQUIST_FACTOR / max_samples) ** 2))
    n = np.clip(np.maximum(n5, n2), min_samples, max_samples)
    return np.where(ok, n, max_samples)


def _filter(P, ok, filter_window):
    lo = min(FILTER_STD_MIN, float(filter_window)) ** 2
    F = clamp_2x2(P / (2.0 * np.pi) ** 2, lo, float(filter_window) ** 2)
    F[~ok] = lo * np.eye(2)
    return F


def clamp_2x2(cov, lo, hi) -> np.ndarray:
    """Symmetric 2 x 2 matrices (..., 2, 2) with their eigenvalues clamped to [lo, hi] (scalars
    or (...,)), by ``clamp_rows``. Returns float64 (..., 2, 2)."""
    c = np.asarray(cov, np.float64)
    a, b, d = clamp_rows(c[..., 0, 0], c[..., 0, 1], c[..., 1, 1], lo, hi)
    out = np.empty(c.shape)
    out[..., 0, 0] = a
    out[..., 1, 1] = d
    out[..., 0, 1] = out[..., 1, 0] = b
    return out


def clamp_rows(a, b, d, lo, hi):
    """The entries (a, b, d) of symmetric matrices [[a, b], [b, d]] (arrays of one shape) with
    their eigenvalues clamped to [lo, hi], by the closed-form eigen-decomposition: eigenvalues
    mid -+ rad, the larger one's unit eigenvector (cos t, sin t) with cos^2 t = (1 + (a - d) /
    (2 rad)) / 2 and cos t sin t = b / (2 rad) (any split of an isotropic matrix, rad = 0, is
    exact). Returns the clamped (a, b, d), float64."""
    a, b, d = (np.asarray(x, np.float64) for x in (a, b, d))
    mid, rad = 0.5 * (a + d), np.hypot(0.5 * (a - d), b)
    big = np.clip(mid + rad, lo, hi)
    small = np.clip(mid - rad, lo, hi)
    r2 = np.maximum(2.0 * rad, 1e-300)
    cc = 0.5 + 0.5 * (a - d) / r2
    span = big - small
    return small + span * cc, span * (b / r2), big - span * cc


def density(S, mask, min_samples=1.0, max_samples=256.0, filter_window=DEFAULT_FILTER_WINDOW,
            lens_area=LENS_AREA):
    """Samples per pixel (N,) float64 in [min_samples, max_samples] from S (N, 5, 5) over
    (px, py, u, v, t) (see module docstring); lens_area from lens_area() for bladed apertures."""
    m = _mask(mask)
    return _density(*_analyse(S, m, filter_window), m, min_samples, max_samples, lens_area)


def image_filter(S, mask, filter_window=DEFAULT_FILTER_WINDOW):
    """Reconstruction filter (N, 2, 2): covariance in PIXELS^2 (x right, y down) of the primal
    Gaussian filter, (A^-1)_xy / (2 pi)^2, positive definite, eigenvalues clamped to
    [min(FILTER_STD_MIN, filter_window)^2, filter_window^2]."""
    _, P, ok = _analyse(S, mask, filter_window)
    return _filter(P, ok, filter_window)


def density_and_filter(S, mask, min_samples=1.0, max_samples=256.0,
                       filter_window=DEFAULT_FILTER_WINDOW, lens_area=LENS_AREA):
    """Both outputs from one analysis: (density (N,), filter (N, 2, 2)), as density() and
    image_filter()."""
    m = _mask(mask)
    logdet, P, ok = _analyse(S, m, filter_window)
    return (_density(logdet, P, ok, m, min_samples, max_samples, lens_area),
            _filter(P, ok, filter_window))

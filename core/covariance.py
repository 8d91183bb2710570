"""5D covariance algebra of local light-field spectra (Belcour et al. 2013, sections 3-5).

A local light field around a ray is l(x, y, theta, phi, t) in the ray's right-handed frame
(ex, ey, d), d the direction light PROPAGATES: a nearby ray passes through p0 + x ex + y ey with
direction ~ d + theta ex + phi ey at shutter time t. Its spectrum covariance S has the order
(wx, wy, wtheta, wphi, wt), in CYCLES per unit (metres, radians, shutter units), float64,
batched as (..., 5, 5). A primal linear map l'(z) = l(A z) gives S' = A^T S A (normalised: no
determinant factor). Every operator takes (..., 5, 5) and per-path parameters broadcastable to
S.shape[:-2], returns a new array, and is implemented as sparse row/column operations.
The derivations, sign conventions and the paper's misprints are in docs/math.md.
"""
from __future__ import annotations

import numpy as np

# ---- named clamps -------------------------------------------------------------------------
COS_MIN = 1e-3               # |cos| floor of project/unproject (grazing incidence)
COSINE_HORIZON_MIN = 1e-2    # rad: floor of the angular distance to the horizon in cosine()
PINV_RTOL = 1e-12            # relative eigenvalue cut of the 2x2 pseudo-inverse in brdf()
POINT_MIN_RADIUS = 1e-4      # m: default size floor of point and spot lights
SUN_MIN_ANGLE = 1e-4         # rad: floor of the sun's angular diameter
LIGHT_SIZE_GAIN = 0.5        # S = LIGHT_SIZE_GAIN / size^2: paper's 2 (pi/s)^2 in cycles per unit
ROUGHNESS_MIN = 1e-3         # roughness below this is a mirror (no band-limiting)
PHONG_MAX = 1e8              # Phong exponents above this are mirrors

__all__ = [
    "travel", "rotate", "project", "unproject", "curvature", "curvature_matrix", "symmetry",
    "cosine", "brdf", "add_spatial", "add_angular", "lens", "to_moving_frame",
    "from_moving_frame", "light_rect", "light_disk", "light_point", "light_spot", "light_sun",
    "light_environment", "brdf_diffuse", "brdf_ggx", "brdf_phong", "brdf_mirror",
    "texture_covariance", "occlusion_matrix", "accumulate", "frame_angle", "rotate_frame",
    "is_psd",
]


def _f(a):
    return np.asarray(a, dtype=np.float64)


def _col(a, S):
    """Per-path scalar parameter, shaped to broadcast against S[..., :, j] (..., 5)."""
    a = _f(a)
    return a[..., None] if a.ndim else a


def _check(S):
    S = _f(S)
    if S.shape[-2:] != (5, 5):
        raise ValueError(f"covariance batches must have shape (..., 5, 5), got {S.shape}")
    return S


# ---- geometric operators -------------------------------------------------------------------
def travel(S, d):
    """Free-space travel by distance d (same units as x, y) along the ray: l'(x, w) = l(x - d w, w)."""
    S = _check(S).copy()
    d = _col(d, S)
    S[..., :, 2] -= d * S[..., :, 0]
    S[..., :, 3] -= d * S[..., :, 1]
    S[..., 2, :] -= d * S[..., 0, :]
    S[..., 3, :] -= d * S[..., 1, :]
    return S


def rotate(S, angle):
    """Express S in the frame turned by `angle` (rad) about d: ex' = cos ex + sin ey, ey' = d x ex'."""
    S = _check(S)
    c = _col(np.cos(angle), S)
    s = _col(np.sin(angle), S)
    out = S.copy()
    for i, j in ((0, 1), (2, 3)):
        a, b = S[..., :, i], S[..., :, j]
        out[..., :, i] = c * a + s * b
        out[..., :, j] = c * b - s * a
    T = out.copy()
    for i, j in ((0, 1), (2, 3)):
        a, b = T[..., i, :], T[..., j, :]
        out[..., i, :] = c * a + s * b
        out[..., j, :] = c * b - s * a
    return out


def _scale_y(S, a):
    S = _check(S).copy()
    a = _col(a, S)
    S[..., :, 1] *= a
    S[..., 1, :] *= a
    return S


def project(S, cos_theta):
    """Onto a surface: y (in the incidence plane, ex normal to it) becomes surface length: wy *= |cos|."""
    return _scale_y(S, np.maximum(np.abs(_f(cos_theta)), COS_MIN))


def unproject(S, cos_theta):
    """From a surface to the transverse plane of the leaving ray: wy /= max(|cos|, COS_MIN)."""
    return _scale_y(S, 1.0 / np.maximum(np.abs(_f(cos_theta)), COS_MIN))


def curvature_matrix(S, K):
    """Angular shear by position: l'(x, w) = l(x, w - K x), K (..., 2, 2) angle per unit length."""
    S = _check(S)
    K = _f(K)
    out = S.copy()
    for j in (0, 1):
        out[..., :, j] = S[..., :, j] - _col(K[..., 0, j], S) * S[..., :, 2] \
            - _col(K[..., 1, j], S) * S[..., :, 3]
    T = out.copy()
    for j in (0, 1):
        out[..., j, :] = T[..., j, :] - _col(K[..., 0, j], S) * T[..., 2, :] \
            - _col(K[..., 1, j], S) * T[..., 3, :]
    return out


def curvature(S, kx, ky):
    """Curvature shear with principal (effective) curvatures kx, ky along the frame axes (1/unit)."""
    kx, ky = np.broadcast_arrays(_f(kx), _f(ky))
    K = np.zeros(kx.shape + (2, 2))
    K[..., 0, 0] = kx
    K[..., 1, 1] = ky
    return curvature_matrix(S, K)


def symmetry(S):
    """Mirror reparametrisation into the reflected frame (ex kept, ey' = d' x ex): y, phi negated."""
    S = _check(S).copy()
    for i in (1, 3):
        S[..., :, i] *= -1.0
        S[..., i, :] *= -1.0
    return S


def cosine(S, cos_theta):
    """Convolution by the clamped-cosine spectrum at incidence cos_theta (frame aligned with the
    incidence plane: theta normal to it, phi in it): adds 1/pi^4 to S_tt and 1/(2 pi h)^2 to S_pp,
    h = max(pi/2 - acos|cos|, COSINE_HORIZON_MIN) the angular distance to the horizon."""
    S = _check(S).copy()
    c = np.clip(np.abs(_f(cos_theta)), 0.0, 1.0)
    h = np.maximum(0.5 * np.pi - np.arccos(c), COSINE_HORIZON_MIN)
    S[..., 2, 2] += 1.0 / np.pi ** 4
    S[..., 3, 3] += 1.0 / (2.0 * np.pi * h) ** 2
    return S


def _pinv2(M):
    """Pseudo-inverse of symmetric PSD 2x2 batches, eigenvalues below PINV_RTOL * max cut."""
    a, b, d = M[..., 0, 0], 0.5 * (M[..., 0, 1] + M[..., 1, 0]), M[..., 1, 1]
    r = np.hypot(0.5 * (a - d), b)
    l1 = 0.5 * (a + d) + r
    l2 = 0.5 * (a + d) - r
    phi = 0.5 * np.arctan2(2.0 * b, a - d)
    c, s = np.cos(phi), np.sin(phi)
    tol = PINV_RTOL * np.abs(l1) + 1e-300
    i1 = np.divide(1.0, l1, out=np.zeros_like(l1), where=l1 > tol)
    i2 = np.divide(1.0, l2, out=np.zeros_like(l2), where=l2 > tol)
    out = np.empty(M.shape)
    out[..., 0, 0] = i1 * c * c + i2 * s * s
    out[..., 1, 1] = i1 * s * s + i2 * c * c
    out[..., 0, 1] = out[..., 1, 0] = (i1 - i2) * c * s
    return out


def brdf(S, B):
    """BRDF band-limiting (eq. 18, Woodbury form): S' = S - S P^T (P S P^T + B)^+ P S, P the
    angular (theta, phi) rows, B (..., 2, 2) the lobe's angular spectrum covariance (cycles/rad).
    B = 0: diffuse (all angular content removed); B infinite (brdf_mirror): S unchanged.
    Adds no variance to directions that had none; defined for rank-deficient S."""
    S = _check(S)
    B = np.broadcast_to(_f(B), S.shape[:-2] + (2, 2))
    mirror = ~np.isfinite(B).all(axis=(-1, -2))
    Bf = np.where(mirror[..., None, None], 0.0, B)
    U = S[..., :, 2:4]                                   # S P^T, (..., 5, 2)
    Minv = _pinv2(S[..., 2:4, 2:4] + Bf)
    Minv = np.where(mirror[..., None, None], 0.0, Minv)
    K = U[..., :, 0:1] * Minv[..., None, 0, :] + U[..., :, 1:2] * Minv[..., None, 1, :]
    # Joseph form (I - K P) S (I - K P)^T + K B K^T: equal to S - K P S for this K, but PSD by
    # construction and insensitive to first order to round-off in K (long travels, huge S)
    T = S - (K[..., :, 0:1] * S[..., None, 2, :] + K[..., :, 1:2] * S[..., None, 3, :])
    T = T - (T[..., :, 2:3] * K[..., None, :, 0] + T[..., :, 3:4] * K[..., None, :, 1])
    KB = K[..., :, 0:1] * Bf[..., None, 0, :] + K[..., :, 1:2] * Bf[..., None, 1, :]
    out = T + (KB[..., :, 0:1] * K[..., None, :, 0] + KB[..., :, 1:2] * K[..., None, :, 1])
    # angular rows and columns in the cancellation-free form S M^+ B (exactly 0 when diffuse)
    out[..., :, 2:4] = KB
    out[..., 2:4, :] = np.swapaxes(KB, -1, -2)
    out = 0.5 * (out + np.swapaxes(out, -1, -2))
    return np.where(mirror[..., None, None], S, out)


def add_spatial(S, C):
    """Convolution by a spatial spectrum (occlusion eq. 13, texture eq. 19): S[:2, :2] += C (..., 2, 2)."""
    S = _check(S).copy()
    S[..., 0:2, 0:2] += _f(C)
    return S


def add_angular(S, C):
    """Convolution by an angular spectrum: S[2:4, 2:4] += C (..., 2, 2) (cycles per radian)."""
    S = _check(S).copy()
    S[..., 2:4, 2:4] += _f(C)
    return S


def _motion(S, v, r, sign):
    S = _check(S)
    v = _f(v)
    r = _f(r)
    out = S.copy()
    coef = [sign * v[..., 0], sign * v[..., 1], sign * r[..., 0], sign * r[..., 1]]
    col = S[..., :, 4].copy()
    for i in range(4):
        col = col + _col(coef[i], S) * S[..., :, i]
    out[..., :, 4] = col
    row = out[..., 4, :].copy()
    for i in range(4):
        row = row + _col(coef[i], S) * out[..., i, :]
    out[..., 4, :] = row
    return out


def to_moving_frame(S, v, r):
    """Into the frame of an object moving with velocity v (..., 2) (units per shutter unit, along
    ex, ey) and angular velocity r (..., 2) (rad per shutter unit: rate of change of the ray angles,
    theta, phi): eq. 4-5, l_st(x, w, t) = l(x + v t, w + r t, t), so w_t' = w_t + v.w_x + r.w_w."""
    return _motion(S, v, r, +1.0)


def from_moving_frame(S, v, r):
    """Back from the moving frame (inverse of to_moving_frame with the same v, r)."""
    return _motion(S, v, r, -1.0)


def lens(S, frame_x, frame_y, ray_dir, focus_distance, aperture_radius, pixels_per_tan):
    """Thin lens + sensor: spectrum of the light field at the lens centre, re-expressed over the
    renderer's integration domain (px, py, u, v, t): image position in PIXELS (y down), lens
    position in units of the aperture RADIUS (unit disk), shutter time. Inputs are in CAMERA space
    (x right, y up, looking down -z): frame_x, frame_y (..., 3) the light field's axes at the lens,
    ray_dir (..., 3) the camera ray's direction (from the lens into the scene); focus_distance
    camera-space depth (inf allowed), aperture_radius, pixels_per_tan scalar or (..., 2).
    S must already be travelled to the lens (travel(S, hit distance of the camera ray))."""
    S = _check(S)
    ex = _f(frame_x)
    ey = _f(frame_y)
    c = _f(ray_dir)
    c = c / np.linalg.norm(c, axis=-1, keepdims=True)
    cos_g = np.abs(c[..., 2])
    ppt = np.broadcast_to(_f(pixels_per_tan), S.shape[:-2] + (2,)) if np.ndim(pixels_per_tan) \
        else np.full(S.shape[:-2] + (2,), float(pixels_per_tan))
    a = _f(aperture_radius)
    inv_f = 1.0 / _f(focus_distance)
    E = np.stack([ex[..., :2], ey[..., :2]], axis=-2)          # (..., 2, 2) rows ex, ey
    A = np.zeros(S.shape[:-2] + (5, 5))
    A[..., 0:2, 2:4] = a[..., None, None] * E if a.ndim else a * E
    Jp = np.zeros(S.shape[:-2] + (2, 2))
    Jp[..., 0, 0] = 1.0 / ppt[..., 0]
    Jp[..., 1, 1] = -1.0 / ppt[..., 1]
    A[..., 2:4, 0:2] = -cos_g[..., None, None] * (E @ Jp)
    A[..., 2:4, 2:4] = (a * cos_g * inv_f)[..., None, None] * E
    A[..., 4, 4] = 1.0
    return np.swapaxes(A, -1, -2) @ S @ A


# ---- frames -----------------------------------------------------------------------------------
def frame_angle(ex, ey, target):
    """Angle (rad) for rotate() so the new ex is along target's component normal to d (all (..., 3)).
    A target (anti)parallel to d gives angle 0."""
    return np.arctan2(np.sum(_f(target) * _f(ey), -1), np.sum(_f(target) * _f(ex), -1))


def rotate_frame(ex, ey, angle):
    """The frame axes after rotate(S, angle): ex' = cos ex + sin ey, ey' = cos ey - sin ex."""
    c = np.cos(_f(angle))[..., None]
    s = np.sin(_f(angle))[..., None]
    return c * ex + s * ey, c * ey - s * ex


# ---- sources, lobes, textures, occluders ----------------------------------------------------
def _spatial(sx, sy):
    sx, sy = np.broadcast_arrays(_f(sx), _f(sy))
    S = np.zeros(sx.shape + (5, 5))
    S[..., 0, 0] = LIGHT_SIZE_GAIN / sx ** 2
    S[..., 1, 1] = LIGHT_SIZE_GAIN / sy ** 2
    return S


def _positive(name, a):
    a = _f(a)
    if not np.all(np.isfinite(a)) or np.any(a <= 0):
        raise ValueError(f"{name} must be positive and finite")
    return a


def light_rect(size_x, size_y):
    """Rectangle light in its own frame (ex along size_x), emission side: spatial 0.5/size^2
    (cycles/m), no angular or time content. Leave obliquely with unproject(S, cos_emission)."""
    return _spatial(_positive("size_x", size_x), _positive("size_y", size_y))


def light_disk(diameter_x, diameter_y):
    """Disk/ellipse light in its own frame: as light_rect with the diameters."""
    return _spatial(_positive("diameter_x", diameter_x), _positive("diameter_y", diameter_y))


def light_point(radius, min_radius=POINT_MIN_RADIUS):
    """Point light of Blender radius (m, 0 allowed) in the frame of the leaving ray: spatial
    0.5/(2 max(radius, min_radius))^2; pass a scene-scaled min_radius for tiny or huge scenes."""
    r = np.maximum(_f(radius), _f(min_radius))
    return _spatial(2.0 * r, 2.0 * r)


def light_spot(radius, half_angle, blend=0.0, min_radius=POINT_MIN_RADIUS):
    """Spot light: light_point plus angular content of the cone (width 2*half_angle, softened by
    blend in [0, 1]): S_angle = 0.5 / (2 half_angle (1 + blend))^2 per axis (cycles/rad)."""
    S = light_point(radius, min_radius)
    w = 2.0 * np.maximum(_f(half_angle), SUN_MIN_ANGLE) * (1.0 + np.clip(_f(blend), 0.0, 1.0))
    S[..., 2, 2] = S[..., 3, 3] = LIGHT_SIZE_GAIN / w ** 2
    return S


def light_sun(angular_diameter):
    """Sun (distant disk): angular 0.5/max(diameter, SUN_MIN_ANGLE)^2 (cycles/rad), no spatial content."""
    b = np.maximum(_f(angular_diameter), SUN_MIN_ANGLE)
    S = np.zeros(b.shape + (5, 5))
    S[..., 2, 2] = S[..., 3, 3] = LIGHT_SIZE_GAIN / b ** 2
    return S


def light_environment(window, texel_angle):
    """Environment window: angular covariance (cycles/rad) of a local patch (..., h, w) of the map
    around the direction (axes along theta, phi), texel_angle (2,) rad per texel (rows, cols)."""
    C = texture_covariance(window, texel_angle)
    S = np.zeros(C.shape[:-2] + (5, 5))
    S[..., 2:4, 2:4] = C
    return S


def _shape(shape):
    return (int(shape),) if np.ndim(shape) == 0 and shape != () else tuple(shape)


def brdf_diffuse(shape=()):
    """Lambertian lobe: B = 0 (removes all angular frequencies), shape shape + (2, 2)."""
    return np.zeros(_shape(shape) + (2, 2))


def brdf_mirror(shape=()):
    """Perfect mirror: B infinite (no band-limiting), shape shape + (2, 2)."""
    return np.full(_shape(shape) + (2, 2), np.inf)


def _iso2(b):
    out = np.zeros(np.shape(b) + (2, 2))
    out[..., 0, 0] = out[..., 1, 1] = b
    return out


def brdf_ggx(roughness):
    """GGX of Blender roughness r (alpha = r^2): the lobe over reflected directions (half-vector
    slopes doubled), (1 + |w|^2 / (4 alpha^2))^-2, has an amplitude spectrum of covariance
    exactly I / (2 pi alpha)^2 (docs/math.md): B = that; r < ROUGHNESS_MIN is a mirror."""
    r = _f(roughness)
    sigma = np.maximum(r, ROUGHNESS_MIN) ** 2
    return _iso2(np.where(r < ROUGHNESS_MIN, np.inf, 1.0 / (2.0 * np.pi * sigma) ** 2))


def brdf_phong(exponent):
    """Phong lobe cos^n ~ exp(-n a^2 / 2): sigma^2 = 1/n, B = n / (4 pi^2) I; n > PHONG_MAX: mirror."""
    n = np.maximum(_f(exponent), 0.0)
    return _iso2(np.where(n > PHONG_MAX, np.inf, n / (4.0 * np.pi ** 2)))


def texture_covariance(window, texel_size):
    """Spectrum covariance (..., 2, 2) in cycles per unit of a local texture window (..., h, w),
    rows along y, columns along x; texel_size (dy, dx) units per texel. Hann-windowed FFT
    amplitude of the variation about the mean; the mean weighs in at frequency 0 (a flat texture
    gives 0, low contrast gives little); the window spreads content by about 1/extent^2.
    The result is in (wx, wy) order."""
    w = _f(window)
    if w.ndim < 2 or min(w.shape[-2:]) < 2:
        raise ValueError("texture window must be at least 2x2")
    h, wd = w.shape[-2:]
    dy, dx = np.broadcast_to(_f(texel_size), (2,))
    win = np.outer(np.hanning(h + 2)[1:-1], np.hanning(wd + 2)[1:-1])
    mean = w.mean(axis=(-1, -2), keepdims=True)
    F = np.abs(np.fft.fft2((w - mean) * win))
    fy = np.fft.fftfreq(h, dy)[:, None]
    fx = np.fft.fftfreq(wd, dx)[None, :]
    # the mean (DC) weighs in with its windowed amplitude but at frequency zero
    tot = F.sum(axis=(-1, -2)) + np.abs(mean[..., 0, 0]) * np.abs(np.fft.fft2(win)).sum()
    tot = np.where(tot > 0, tot, 1.0)
    C = np.empty(w.shape[:-2] + (2, 2))
    C[..., 0, 0] = (F * fx * fx).sum(axis=(-1, -2)) / tot
    C[..., 1, 1] = (F * fy * fy).sum(axis=(-1, -2)) / tot
    C[..., 0, 1] = C[..., 1, 0] = (F * fx * fy).sum(axis=(-1, -2)) / tot
    return C


def occlusion_matrix(normal_cov, ex, ey, length):
    """Blocker spectrum (..., 2, 2) (cycles/unit^2) from a 3x3 normal covariance E[n n^T] (..., 3, 3)
    (world), projected on the ray's (ex, ey) (..., 3), edges treated as transitions of width
    `length` (the voxel size): C = E N E^T / (2 pi length)^2. Add with add_spatial."""
    E = np.stack([_f(ex), _f(ey)], axis=-2)
    C = E @ _f(normal_cov) @ np.swapaxes(E, -1, -2)
    return 0.5 * (C + np.swapaxes(C, -1, -2)) / (2.0 * np.pi * _f(length)[..., None, None]) ** 2


def accumulate(S, weight, pixel, n_pixels):
    """Radiance-weighted average per pixel (eq. 21): S (N, 5, 5), weight (N,) >= 0 (luminance),
    pixel (N,) int in [0, n_pixels) -> ((n_pixels, 5, 5), total weight (n_pixels,)); pixels
    without weight get zeros. Non-finite rows or weights are ignored."""
    S = _check(S).reshape(-1, 25)
    w = np.asarray(weight, np.float64).reshape(-1)
    ok = np.isfinite(S).all(axis=1) & np.isfinite(w) & (w > 0)
    p = np.asarray(pixel).reshape(-1)[ok]
    w = w[ok]
    tot = np.bincount(p, weights=w, minlength=n_pixels)
    out = np.empty((n_pixels, 25))
    for k in range(25):
        out[:, k] = np.bincount(p, weights=w * S[ok, k], minlength=n_pixels)
    out /= np.where(tot > 0, tot, 1.0)[:, None]
    return out.reshape(n_pixels, 5, 5), tot


def is_psd(S, rtol=1e-9, scale=None):
    """True per matrix when S is finite, symmetric and its eigenvalues >= -rtol * scale, scale
    (default max|S| per matrix) e.g. the largest entry of the input of a chain."""
    S = _f(S)
    fin = np.isfinite(S).all(axis=(-1, -2))
    Sf = np.where(fin[..., None, None], S, 0.0)
    scale = (np.abs(Sf).max(axis=(-1, -2)) if scale is None else _f(scale)) + 1e-300
    sym = np.abs(Sf - np.swapaxes(Sf, -1, -2)).max(axis=(-1, -2)) <= rtol * scale
    ev = np.linalg.eigvalsh(0.5 * (Sf + np.swapaxes(Sf, -1, -2)))
    return fin & sym & (ev.min(axis=-1) >= -rtol * scale)

"""5D covariance algebra of local light-field spectra (Belcour et al. 2013, sections 3-5).

A local light field around a ray is l(x, y, theta, phi, t) in the ray's right-handed frame
(ex, ey, d), d the direction light PROPAGATES: a nearby ray passes through p0 + x ex + y ey with
direction ~ d + theta ex + phi ey at shutter time t. Its spectrum covariance S has the order
(wx, wy, wtheta, wphi, wt), in CYCLES per unit (metres, radians, shutter units), float64,
batched as (..., 5, 5). A primal linear map l'(z) = l(A z) gives S' = A^T S A (normalised: no
determinant factor). Every operator takes (..., 5, 5) and per-path parameters broadcastable to
S.shape[:-2], returns a new array, and is implemented as sparse row/column operations.
Non-finite covariance entries are not checked per operator (they propagate); accumulate() skips
such rows and core.density gives them a documented fallback. Travel distances are clipped.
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
TRAVEL_MAX = 1e9             # |distance| clip of travel() (a sun light or a miss passes inf)

__all__ = [
    "travel", "rotate", "project", "unproject", "curvature", "curvature_matrix", "symmetry",
    "cosine", "brdf", "add_spatial", "add_angular", "lens", "to_moving_frame",
    "from_moving_frame", "light_rect", "light_disk", "light_point", "light_spot", "light_sun",
    "light_environment", "brdf_diffuse", "brdf_ggx", "brdf_phong", "brdf_mirror",
    "texture_covariance", "occlusion_matrix", "accumulate", "frame_angle", "rotate_frame",
    "is_psd", "to_internal", "from_internal",
]


def _f(a):
    return np.asarray(a, dtype=np.float64)


def _check(S):
    S = _f(S)
    if S.shape[-2:] != (5, 5):
        raise ValueError(f"covariance batches must have shape (..., 5, 5), got {S.shape}")
    return S


# ---- internal layer ---------------------------------------------------------------------------
# The operators work in place on the matrix-first layout X (5, 5, *batch), so every row X[i] and
# column X[:, j] is a contiguous (5, *batch) block and per-path parameters broadcast directly.
# The public (..., 5, 5) functions below wrap them; core.covariance_chain uses them directly.
# Every operator but _motion also takes the (4, 4, *batch) block over (x, y, theta, phi) alone:
# no other operator feeds time into it, so it evolves the same without the time row and column
# (paths no motion reaches, whose time row and column stay 0).
def to_internal(S):
    """(..., 5, 5) -> a contiguous matrix-first copy (5, 5, ...)."""
    return np.array(np.moveaxis(_check(S), (-2, -1), (0, 1)), order="C")


def from_internal(X):
    """(5, 5, ...) -> (..., 5, 5) view."""
    return np.moveaxis(X, (0, 1), (-2, -1))


def _api(fn, S, *args):
    return from_internal(fn(to_internal(S), *args))


def _travel(X, d):
    X[:, 2] -= d * X[:, 0]
    X[:, 3] -= d * X[:, 1]
    X[2] -= d * X[0]
    X[3] -= d * X[1]
    return X


def _rotate(X, c, s):
    """R^T X R with R = blockdiag(Q, Q, 1), Q = [[c, -s], [s, c]], block by block (symmetric)."""
    blocks = ((0, 1), (2, 3))
    for bi, (i0, i1) in enumerate(blocks):
        for (j0, j1) in blocks[bi:]:
            a00, a01, a10, a11 = X[i0, j0], X[i0, j1], X[i1, j0], X[i1, j1]
            u0, u1 = c * a00 + s * a10, c * a01 + s * a11          # row 0 of Q^T A
            w0, w1 = c * a10 - s * a00, c * a11 - s * a01          # row 1 of Q^T A
            n00, n01 = c * u0 + s * u1, c * u1 - s * u0
            n10, n11 = c * w0 + s * w1, c * w1 - s * w0
            X[i0, j0], X[i0, j1], X[i1, j0], X[i1, j1] = n00, n01, n10, n11
            X[j0, i0], X[j1, i0], X[j0, i1], X[j1, i1] = n00, n01, n10, n11
        if X.shape[0] > 4:
            v0, v1 = X[i0, 4], X[i1, 4]
            n0, n1 = c * v0 + s * v1, c * v1 - s * v0
            X[i0, 4], X[i1, 4] = n0, n1
            X[4, i0], X[4, i1] = n0, n1
    return X


def _scale_y(X, a):
    X[:, 1] *= a
    X[1] *= a
    return X


def _curvature(X, k00, k01, k10, k11):
    """l'(x, w) = l(x, w - K x): column j of X gains -K[0, j] col 2 - K[1, j] col 3."""
    X[:, 0] -= k00 * X[:, 2] + k10 * X[:, 3]
    X[:, 1] -= k01 * X[:, 2] + k11 * X[:, 3]
    X[0] -= k00 * X[2] + k10 * X[3]
    X[1] -= k01 * X[2] + k11 * X[3]
    return X


def _symmetry(X):
    X[:, 1] *= -1.0
    X[:, 3] *= -1.0
    X[1] *= -1.0
    X[3] *= -1.0
    return X


def _cosine(X, cos_theta):
    c = np.minimum(np.abs(cos_theta), 1.0)
    h = np.maximum(0.5 * np.pi - np.arccos(c), COSINE_HORIZON_MIN)
    X[2, 2] += 1.0 / np.pi ** 4
    X[3, 3] += 1.0 / (2.0 * np.pi * h) ** 2
    return X


def _pinv2(a, b, d):
    """Pseudo-inverse (entries i00, i01, i11) of symmetric PSD 2x2 [[a, b], [b, d]],
    eigenvalues below PINV_RTOL * max cut. The eigenvector (c, s) of the larger eigenvalue enters
    through c^2, s^2, c s = (1 +- cos 2 phi) / 2, sin 2 phi / 2 with cos 2 phi = (a - d) / 2r,
    sin 2 phi = b / r (no trigonometric calls; c = 1, s = 0 where r = 0)."""
    h = 0.5 * (a - d)
    r = np.hypot(h, b)
    l1 = 0.5 * (a + d) + r
    l2 = 0.5 * (a + d) - r
    inv_2r = np.divide(0.5, r, out=np.zeros_like(r), where=r > 0)
    cos2 = _fill_unless_positive(h * (2.0 * inv_2r), r, 1.0)
    cc, ss, cs = 0.5 + 0.5 * cos2, 0.5 - 0.5 * cos2, b * inv_2r
    tol = PINV_RTOL * np.abs(l1) + 1e-300
    i1 = np.divide(1.0, l1, out=np.zeros_like(l1), where=l1 > tol)
    i2 = np.divide(1.0, l2, out=np.zeros_like(l2), where=l2 > tol)
    return i1 * cc + i2 * ss, (i1 - i2) * cs, i1 * ss + i2 * cc


def _fill_unless_positive(x, test, value):
    """np.where(test > 0, x, value) for a fresh array x (filled in place: np.where costs 3x)."""
    if np.ndim(x) == 0:
        return np.where(test > 0, x, value)
    np.copyto(x, value, where=~(test > 0))
    return x


_REST = (0, 1, 4)


def _brdf(X, B):
    """Woodbury/Joseph BRDF update in place; B (2, 2, *batch) (inf entries: mirror)."""
    mirror = ~np.isfinite(B).all(axis=(0, 1))
    anym = bool(mirror.any())
    Bf = np.where(mirror, 0.0, B) if anym else B
    b00, b01, b11 = Bf[0, 0], 0.5 * (Bf[0, 1] + Bf[1, 0]), Bf[1, 1]
    M00, M01, M11 = X[2, 2] + b00, 0.5 * (X[2, 3] + X[3, 2]) + b01, X[3, 3] + b11
    m00, m01, m11 = _pinv2(M00, M01, M11)
    if anym:
        m00, m01, m11 = (np.where(mirror, 0.0, m) for m in (m00, m01, m11))
    C0, C1 = X[:, 2].copy(), X[:, 3].copy()                  # S P^T columns, (5, *batch)
    K0 = C0 * m00 + C1 * m01                                 # gain K = S P^T M^+
    K1 = C0 * m01 + C1 * m11
    KB0 = K0 * b00 + K1 * b01                                # S M^+ B
    KB1 = K0 * b01 + K1 * b11
    rest = _REST if X.shape[0] > 4 else _REST[:2]
    K0r, K1r = K0[list(rest)], K1[list(rest)]                # K M on the rest rows only
    KM0 = dict(zip(rest, K0r * M00 + K1r * M01))
    KM1 = dict(zip(rest, K0r * M01 + K1r * M11))
    # rest block (x, y, t) in the Joseph form (I - K P) S (I - K P)^T + K B K^T: equal to
    # S - K P S for this K, but PSD by construction and insensitive to first order to round-off
    # in K (long travels, huge S); angular rows and columns in the cancellation-free form S M^+ B
    # (exactly 0 when diffuse)
    keep = ~mirror
    for a, i in enumerate(rest):
        for j in rest[a:]:
            v = (X[i, j] - K0[i] * C0[j] - K1[i] * C1[j] - C0[i] * K0[j] - C1[i] * K1[j]
                 + K0[i] * KM0[j] + K1[i] * KM1[j])
            X[i, j] = X[j, i] = np.where(keep, v, X[i, j]) if anym else v
    for k, KB in ((2, KB0), (3, KB1)):
        col = np.where(keep, KB, X[:, k]) if anym else KB
        X[:, k] = col
        X[k] = col
    X[2, 3] = X[3, 2] = 0.5 * (X[2, 3] + X[3, 2])
    return X


def _motion(X, v0, v1, r0, r1):
    """Moving frame with x_world = x_st + v t, w_world = w_st + r t (primal)."""
    X[:, 4] += v0 * X[:, 0] + v1 * X[:, 1] + r0 * X[:, 2] + r1 * X[:, 3]
    X[4] += v0 * X[0] + v1 * X[1] + r0 * X[2] + r1 * X[3]
    return X


def _lens(X, e00, e01, e10, e11, cos_g, a, inv_f, ppx, ppy):
    """A^T X A for the lens map (docs/math.md), E = [[e00, e01], [e10, e11]] (rows ex, ey).
    Entry by entry on contiguous (batch,) rows (broadcasting a (batch,) factor over a strided
    (4, batch) column block costs 1.6x as much at batch 16384)."""
    # A columns: px -> rows (2, 3): -cos_g * E[:, 0] / ppx; py -> +cos_g * E[:, 1] / ppy;
    # u -> rows (0, 1): a E[:, 0], rows (2, 3): a cos_g inv_f E[:, 0]; v likewise with E[:, 1].
    g = a * cos_g * inv_f
    cols = (((2, -cos_g * e00 / ppx), (3, -cos_g * e10 / ppx)),
            ((2, cos_g * e01 / ppy), (3, cos_g * e11 / ppy)),
            ((0, a * e00), (1, a * e10), (2, g * e00), (3, g * e10)),
            ((0, a * e01), (1, a * e11), (2, g * e01), (3, g * e11)))
    n = X.shape[0]
    Y = np.empty_like(X)
    _by_columns(Y, X, cols, n)                        # Y = X A
    if n > 4:
        Y[:, 4] = X[:, 4]
    _by_columns(X.swapaxes(0, 1), Y.swapaxes(0, 1), cols, n)   # X^T = Y^T A, i.e. X = A^T Y
    if n > 4:
        X[4] = Y[4]
    return X


def _by_columns(out, src, cols, n):
    """out[i, j] = sum over (k, c) of cols[j] of c src[i, k] for rows i < n, entry by entry on the
    contiguous (batch,) rows of (n, m, batch) arrays (views, transposed or not)."""
    for j, ((k0, c0), *rest) in enumerate(cols):
        for i in range(n):
            o = out[i, j]
            np.multiply(c0, src[i, k0], out=o)
            for k, c in rest:
                o += c * src[i, k]


# ---- geometric operators (public, (..., 5, 5) in, new (..., 5, 5) out) -----------------------
def _distance(d):
    d = _f(d)
    if np.isnan(d).any():
        raise ValueError("travel distance is NaN")
    return np.minimum(np.maximum(d, -TRAVEL_MAX), TRAVEL_MAX)


def travel(S, d):
    """Free-space travel by distance d (same units as x, y) along the ray: l'(x, w) = l(x - d w, w).
    Distances are clipped to +-TRAVEL_MAX (inf is allowed); NaN raises ValueError."""
    return _api(_travel, S, _distance(d))


def rotate(S, angle):
    """Express S in the frame turned by `angle` (rad) about d: ex' = cos ex + sin ey, ey' = d x ex'."""
    a = _f(angle)
    return _api(_rotate, S, np.cos(a), np.sin(a))


def project(S, cos_theta):
    """Onto a surface: y (in the incidence plane, ex normal to it) becomes surface length: wy *= |cos|."""
    return _api(_scale_y, S, np.maximum(np.abs(_f(cos_theta)), COS_MIN))


def unproject(S, cos_theta):
    """From a surface to the transverse plane of the leaving ray: wy /= max(|cos|, COS_MIN)."""
    return _api(_scale_y, S, 1.0 / np.maximum(np.abs(_f(cos_theta)), COS_MIN))


def curvature_matrix(S, K):
    """Angular shear by position: l'(x, w) = l(x, w - K x), K (..., 2, 2) angle per unit length."""
    K = _f(K)
    return _api(_curvature, S, K[..., 0, 0], K[..., 0, 1], K[..., 1, 0], K[..., 1, 1])


def curvature(S, kx, ky):
    """Curvature shear with principal (effective) curvatures kx, ky along the frame axes (1/unit)."""
    return _api(_curvature, S, _f(kx), 0.0, 0.0, _f(ky))


def symmetry(S):
    """Mirror reparametrisation into the reflected frame (ex kept, ey' = d' x ex): y, phi negated."""
    return _api(_symmetry, S)


def cosine(S, cos_theta):
    """Convolution by the clamped-cosine spectrum at incidence cos_theta (frame aligned with the
    incidence plane: theta normal to it, phi in it): adds 1/pi^4 to S_tt and 1/(2 pi h)^2 to S_pp,
    h = max(pi/2 - acos|cos|, COSINE_HORIZON_MIN) the angular distance to the horizon."""
    return _api(_cosine, S, _f(cos_theta))


def brdf(S, B):
    """BRDF band-limiting (eq. 18, Woodbury form): S' = S - S P^T (P S P^T + B)^+ P S, P the
    angular (theta, phi) rows, B (..., 2, 2) the lobe's angular spectrum covariance (cycles/rad).
    B = 0: diffuse (all angular content removed); B infinite (brdf_mirror): S unchanged.
    Adds no variance to directions that had none; defined for rank-deficient S. Computed in the
    Joseph form, PSD by construction."""
    S = _check(S)
    B = np.broadcast_to(_f(B), S.shape[:-2] + (2, 2))
    return _api(_brdf, S, np.moveaxis(B, (-2, -1), (0, 1)))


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


def to_moving_frame(S, v, r):
    """Into the frame of an object moving with velocity v (..., 2) (units per shutter unit, along
    ex, ey) and angular velocity r (..., 2) (rad per shutter unit: rate of change of the ray angles,
    theta, phi): eq. 4-5, l_st(x, w, t) = l(x + v t, w + r t, t), so w_t' = w_t + v.w_x + r.w_w."""
    v, r = _f(v), _f(r)
    return _api(_motion, S, v[..., 0], v[..., 1], r[..., 0], r[..., 1])


def from_moving_frame(S, v, r):
    """Back from the moving frame (inverse of to_moving_frame with the same v, r)."""
    v, r = _f(v), _f(r)
    return _api(_motion, S, -v[..., 0], -v[..., 1], -r[..., 0], -r[..., 1])


def _lens_args(frame_x, frame_y, ray_dir, focus_distance, aperture_radius, pixels_per_tan):
    ex, ey, c = _f(frame_x), _f(frame_y), _f(ray_dir)
    cos_g = np.abs(c[..., 2]) / np.linalg.norm(c, axis=-1)
    ppt = _f(pixels_per_tan)
    ppx, ppy = (ppt[..., 0], ppt[..., 1]) if ppt.ndim else (ppt, ppt)
    return (ex[..., 0], ex[..., 1], ey[..., 0], ey[..., 1], cos_g, _f(aperture_radius),
            1.0 / _f(focus_distance), ppx, ppy)


def lens(S, frame_x, frame_y, ray_dir, focus_distance, aperture_radius, pixels_per_tan):
    """Thin lens + sensor: spectrum of the light field at the lens centre, re-expressed over the
    renderer's integration domain (px, py, u, v, t): image position in PIXELS (y down), lens
    position in units of the aperture RADIUS (unit disk), shutter time. Inputs are in CAMERA space
    (x right, y up, looking down -z): frame_x, frame_y (..., 3) the light field's axes at the lens,
    ray_dir (..., 3) the camera ray's direction (from the lens into the scene); focus_distance
    camera-space depth (inf allowed), aperture_radius, pixels_per_tan scalar or (..., 2).
    S must already be travelled to the lens: travel(S, distance from the surface point to the
    camera ray's lens point), not to the near-clip origin of Camera.rays."""
    return _api(_lens, S, *_lens_args(frame_x, frame_y, ray_dir, focus_distance,
                                      aperture_radius, pixels_per_tan))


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


def _area_light(sx, sy):
    """The two non-zero entries (S_xx, S_yy) of light_rect / light_disk of sizes sx, sy (n,)."""
    sx, sy = _positive("light size_x", sx), _positive("light size_y", sy)
    return LIGHT_SIZE_GAIN / sx ** 2, LIGHT_SIZE_GAIN / sy ** 2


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
    p = np.asarray(pixel).reshape(-1)
    if p.size != w.size or S.shape[0] != w.size:
        raise ValueError("accumulate: S, weight and pixel must have the same length")
    if p.size and (p.min() < 0 or p.max() >= n_pixels):
        raise ValueError(f"accumulate: pixel indices must lie in [0, {n_pixels})")
    ok = np.isfinite(S).all(axis=1) & np.isfinite(w) & (w > 0)
    p = p[ok]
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

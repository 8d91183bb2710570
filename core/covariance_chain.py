"""Frame bookkeeping for covariance light paths: the light -> surface -> lens chain.

The operators of core.covariance act in whatever frame the caller holds; these functions keep the
frame of each path as world-space unit vectors (ex, ey) (N, 3), with d = ex x ey the direction light
propagates, and apply the operators in the order of paper section 4.5. All arrays are (N, ...)
float64; world space; time in shutter units. See docs/math.md for the conventions.

Typical use (one bounce, as the adaptive renderer does it):
    S, ex, ey = light_leave(cv.light_rect(sx, sy), light_ex, light_ey, light_n, d_light_to_hit)
    S = cv.travel(S, dist_light_to_hit)
    S = cv.add_spatial(S, cv.occlusion_matrix(...))            # optional, along the segment
    S, ex, ey = reflect(S, ex, ey, n, d_hit_to_cam, B=cv.brdf_ggx(r), shape_op=..., ...)
    S = cv.travel(S, dist_hit_to_lens)
    S = camera_lens(S, ex, ey, cam_to_world_rot, focus, aperture, pixels_per_tan)
    S = cv.accumulate(S, luminance, pixel, n_pixels)  ->  core.density.density / image_filter
"""
from __future__ import annotations

import numpy as np

from . import covariance as cv

DEGENERATE_SIN = 1e-6   # below this |d x n| the incidence plane is undefined: keep the frame

# Internally vectors are (3, N) and covariances (5, 5, N) (core.covariance's internal layer),
# so every arithmetic step runs on contiguous (N,) rows; the public functions convert.
# core.covariance_pass calls the internal functions directly and stays in that layout.


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _cross(a, b):
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))   # rows written in place (no np.stack copy)
    np.subtract(a[1] * b[2], a[2] * b[1], out=out[0])
    np.subtract(a[2] * b[0], a[0] * b[2], out=out[1])
    np.subtract(a[0] * b[1], a[1] * b[0], out=out[2])
    return out


def _unit(a):
    """Unit vectors (3, N), scaled first so tiny inputs do not underflow; zero stays zero."""
    m = np.abs(a).max(axis=0)
    b = a / cv._fill_unless_positive(m, m, 1.0)
    return b / np.maximum(np.sqrt(_dot(b, b)), 1e-300)


def _vec(a, n=None):
    """(N, 3) or (3,) world vectors -> contiguous (3, N) float64."""
    a = np.asarray(a, np.float64)
    if a.ndim == 1:
        a = np.broadcast_to(a, (1 if n is None else n, 3))
    return np.ascontiguousarray(a.T)


def _any_frame(d):
    helper = np.where(np.abs(d[0]) < 0.9, np.array([[1.0], [0.0], [0.0]]),
                      np.array([[0.0], [1.0], [0.0]]))
    ex = _unit(_cross(helper, d))
    return ex, _cross(d, ex)


def any_frame(d):
    """An orthonormal right-handed frame (ex, ey) (N, 3) around unit directions d (N, 3) or (3,)."""
    ex, ey = _any_frame(_vec(d))
    return (ex[:, 0], ey[:, 0]) if np.ndim(d) == 1 else (ex.T, ey.T)


def _axis(cand, fallback, d):
    """Unit axis normal to d: cand where it is not degenerate, else fallback made normal to d,
    else any normal to d (degenerate frames never leave this function)."""
    out = None
    for c in (cand, fallback, None):
        if c is None:
            c = _any_frame(d)[0]
        c = c - _dot(c, d) * d
        nrm = np.sqrt(_dot(c, c))
        ok = nrm > DEGENERATE_SIN
        unit = c / np.maximum(nrm, 1e-300)
        out = unit if out is None else np.where(bad & ok, unit, out)
        bad = ~ok if out is unit else bad & ~ok
        if not bad.any():
            return out
    return out


def _turn(ex, ey, target):
    """(cos, sin) (N,) of the turn about d bringing ex along target's part normal to d (1, 0
    where that part vanishes)."""
    tx, ty = _dot(target, ex), _dot(target, ey)
    h = np.hypot(tx, ty)
    ok = h > DEGENERATE_SIN
    if ok.all():
        return tx / h, ty / h
    return (np.where(ok, tx / np.where(ok, h, 1.0), 1.0),
            np.where(ok, ty / np.where(ok, h, 1.0), 0.0))


def _rotate_to(X, ex, ey, target):
    """Rotate X and its frame about d so ex lies along target's part normal to d (unchanged where
    that part vanishes)."""
    c, s = _turn(ex, ey, target)
    cv._rotate(X, c, s)
    return X, c * ex + s * ey, c * ey - s * ex


def _flip_y(X, where):
    if not where.any():
        return X
    sign = np.where(where, -1.0, 1.0)
    for i in (1, 3):
        X[:, i] *= sign
        X[i] *= sign
    return X


def _light_leave(X, tx, ty, n, d):
    left = _dot(_cross(tx, ty), n) < 0                       # make (tx, ty, n) right-handed
    X = _flip_y(X, left)
    ty = np.where(left, -ty, ty)
    ax = _axis(_cross(d, n), tx, d)
    X, _, _ = _rotate_to(X, tx, ty, ax)                      # surface frame: tx along ax
    cv._scale_y(X, 1.0 / np.maximum(np.abs(_dot(d, n)), cv.COS_MIN))
    return X, ax, _cross(d, ax)


def _right_handed(tx, ty, n):
    """ty, negated where (tx, ty, n) (3, N) is left-handed."""
    return np.where(_dot(_cross(tx, ty), n) < 0, -ty, ty)


def _area_leave(a, b, tx, ty, n, d, dim=5, right_handed=False):
    """_light_leave of a light spectrum diag(a, b, 0, 0, 0) (rect and disk lights, a, b (N,)):
    the same arithmetic on its three non-zero entries; returns (X (dim, dim, N), ex, ey (3, N))
    (dim 4: without the time row and column, see core.covariance's internal layer);
    right_handed: ty is already _right_handed(tx, ty, n)."""
    if not right_handed:
        ty = _right_handed(tx, ty, n)
    ax = _axis(_cross(d, n), tx, d)
    c, s = _turn(tx, ty, ax)                                  # surface frame: tx along ax
    u0, u1, w0, w1 = c * a, s * b, -(s * a), c * b            # rows of Q^T diag(a, b) (cv._rotate)
    f = 1.0 / np.maximum(np.abs(_dot(d, n)), cv.COS_MIN)      # unproject y
    X = np.zeros((dim, dim) + a.shape)
    X[0, 0] = c * u0 + s * u1
    X[0, 1] = (c * w0 + s * w1) * f
    X[1, 0] = (c * u1 - s * u0) * f
    X[1, 1] = (c * w1 - s * w0) * f * f
    return X, ax, _cross(d, ax)


def light_leave(S_light, light_ex, light_ey, light_n, d):
    """Light-field spectrum leaving an area light along d (N, 3): S_light (N, 5, 5) in the light's
    surface frame (light_ex, light_ey) with emission normal light_n (all (N, 3), world).
    Returns (S, ex, ey) in the leaving ray's frame (at the light's surface)."""
    X = cv.to_internal(S_light)
    n = X.shape[-1]
    X, ex, ey = _light_leave(X, _vec(light_ex, n), _vec(light_ey, n), _vec(light_n, n),
                             _unit(_vec(d, n)))
    return cv.from_internal(X), ex.T, ey.T


def point_leave(S_light, d):
    """Point/spot/sun lights (isotropic covariance): (S, ex, ey) for rays leaving along d (N, 3)."""
    ex, ey = any_frame(_unit(_vec(d)).T)
    return np.array(S_light, np.float64), ex, ey


def _tensor2(K, t1, t2):
    """Components (k11, k12, k21, k22) t_i . K t_j of world tensors K (3, 3, N)."""
    Kt1 = np.stack([K[i, 0] * t1[0] + K[i, 1] * t1[1] + K[i, 2] * t1[2] for i in range(3)])
    Kt2 = np.stack([K[i, 0] * t2[0] + K[i, 1] * t2[1] + K[i, 2] * t2[2] for i in range(3)])
    return _dot(t1, Kt1), _dot(t1, Kt2), _dot(t2, Kt1), _dot(t2, Kt2)


def _lobe_in_frame(B, cos_i):
    """Lobe spectrum (2, 2, N) over the reflected-direction angles at incidence cos_i: a half-vector
    tilt delta turns the reflection by (2 cos delta_x, 2 delta_y) (x normal to the plane of
    incidence), so the lobe is narrower across the plane: B' = D^-1 B D^-1, D = diag(cos, 1)."""
    c = np.maximum(cos_i, cv.COS_MIN)
    out = np.array(B, np.float64)                    # mirrors (inf) stay inf, diffuse (0) stays 0
    out[0, 0] = B[0, 0] / (c * c)
    out[0, 1] = B[0, 1] / c
    out[1, 0] = B[1, 0] / c
    return out


def _rows_nonzero(*arrays):
    """Indices (k,) of the last-axis rows where any of the given arrays (..., N) (None skipped) is
    non-zero, or None when there is none."""
    nz = None
    for a in arrays:
        if a is not None:
            m = np.any(a.reshape(-1, a.shape[-1]) != 0, axis=0)
            nz = m if nz is None else nz | m
    if nz is None:
        return None
    r = np.flatnonzero(nz)
    return r if r.size else None


def _on_rows(X, r, op, *args):
    """op(X, *args) applied to the last-axis rows r of X (5, 5, N) in place (r None: none;
    all rows: no copy); args are (N,) or (3, N)-indexed by those rows by the caller."""
    if r is None:
        return X
    if r.size == X.shape[-1]:
        op(X, *args)
        return X
    Xr = np.take(X, r, axis=-1)
    op(Xr, *args)
    X[..., r] = Xr
    return X


def _texture_in_frame(T, Tf, e1, e2):
    """Components (t11, t12, t21, t22) e_i . T e_j of the world texture spectrum: T (3, 3, N), or
    its factors Tf (10, N) (C_uv's entries c00, c01, c10, c11 and the rows r0, r1 of J^+, see
    texture_rows: T = J^+T C_uv J^+, so e_i . T e_j = (J^+ e_i)^T C_uv (J^+ e_j))."""
    if T is not None:
        return _tensor2(T, e1, e2)
    a0, a1, b0, b1 = _dot(Tf[4:7], e1), _dot(Tf[7:10], e1), _dot(Tf[4:7], e2), _dot(Tf[7:10], e2)
    ca0, ca1 = Tf[0] * a0 + Tf[1] * a1, Tf[2] * a0 + Tf[3] * a1      # C_uv J^+ e1
    cb0, cb1 = Tf[0] * b0 + Tf[1] * b1, Tf[2] * b0 + Tf[3] * b1      # C_uv J^+ e2
    return a0 * ca0 + a1 * ca1, a0 * cb0 + a1 * cb1, b0 * ca0 + b1 * ca1, b0 * cb0 + b1 * cb1


def _reflect(X, ex, ey, n, d_out, B, K=None, T=None, v=None, w=None, cosine_term=True, Tf=None):
    # operators whose parameters vanish on a row leave it unchanged (motion of still surfaces,
    # curvature of flat ones, the second curvature where the lobe removed all angular content):
    # they run on the rows that have them only
    d = _cross(ex, ey)
    n = n * (1.0 - 2.0 * (_dot(n, d) > 0))                 # facing against d (x -1: exact)
    X, ex, ey = _rotate_to(X, ex, ey, _cross(d, n))          # ex normal to the incidence plane
    cos_i = -_dot(d, n)
    mv = _rows_nonzero(v, w) if X.shape[0] > 4 else None    # (4, 4): motion feeds only time
    if mv is not None:   # transverse velocity of the surface point and rate of change of ray angles
        vm = np.zeros((3, mv.size)) if v is None else v[:, mv]
        wm = np.zeros((3, mv.size)) if w is None else w[:, mv]
        wd = _cross(wm, d[:, mv])
        exm, eym = ex[:, mv], ey[:, mv]
        _on_rows(X, mv, cv._motion, _dot(vm, exm), _dot(vm, eym), _dot(wd, exm), _dot(wd, eym))
    cv._scale_y(X, np.maximum(np.abs(cos_i), cv.COS_MIN))    # project
    ty = -_cross(n, ex)                 # tangent axis along which y was projected (ex is normal to n)
    ca = np.abs(cos_i)
    kr = None if K is None else _rows_nonzero(K)
    if kr is not None:                                      # sagittal curvature weighted by cos
        k11, k12, k21, k22 = _tensor2(K[..., kr], ex[:, kr], ty[:, kr])
        cak = ca[kr]
        _on_rows(X, kr, cv._curvature, cak * k11, cak * k12, k21, k22)
    cv._symmetry(X)
    dm = d - 2.0 * _dot(d, n) * n
    ey = _cross(dm, ex)
    ty = -ty
    if cosine_term:
        cv._cosine(X, cos_i)
    if T is not None or Tf is not None:
        t11, t12, t21, t22 = _texture_in_frame(T, Tf, ex, ty)
        X[0, 0] += t11
        X[0, 1] += t12
        X[1, 0] += t21
        X[1, 1] += t22
    cv._brdf(X, _lobe_in_frame(B, ca))
    if kr is not None:
        # the same tensor in the outgoing tangent frame (ex, -ty) for the second shear, on rows
        # whose lobe is not diffuse (there the angular rows and columns are now 0)
        keep = np.flatnonzero(np.any(np.take(B, kr, axis=-1).reshape(4, -1) != 0, axis=0))
        if keep.size:
            kk = kr[keep]
            cak = cak[keep]
            _on_rows(X, kk, cv._curvature, cak * k11[keep], cak * -k12[keep], -k21[keep], k22[keep])
    ax = _axis(_cross(d_out, n), ex, d_out)
    X, _, _ = _rotate_to(X, ex, ty, ax)                      # in the tangent plane (ex, ty)
    cv._scale_y(X, 1.0 / np.maximum(np.abs(_dot(d_out, n)), cv.COS_MIN))   # unproject
    ay = _cross(d_out, ax)
    if mv is not None:
        wd = _cross(wm, d_out[:, mv])
        axm, aym = ax[:, mv], ay[:, mv]
        _on_rows(X, mv, cv._motion, -_dot(vm, axm), -_dot(vm, aym), -_dot(wd, axm), -_dot(wd, aym))
    return X, ax, ay


def reflect(S, ex, ey, n, d_out, B, shape_op=None, texture=None, velocity=None, spin=None,
            cosine_term=True):
    """Reflection at a surface (paper 4.5 with 3.2's change of frame for motion).

    S (N, 5, 5) incoming spectrum at the hit point in frame (ex, ey) (N, 3); n (N, 3) unit shading
    normal (either side); d_out (N, 3) unit outgoing direction (toward the next vertex or camera);
    B (N, 2, 2) lobe spectrum (cv.brdf_*); shape_op (N, 3, 3) world shape operator (dn = K dp,
    e.g. (I - n n^T)/R on a convex sphere) or None; texture (N, 3, 3) world tangent-plane spectrum
    covariance (cycles/m, see texture_world) or None; velocity (N, 3) m per shutter unit and spin
    (N, 3) angular velocity rad per shutter unit of the surface, or None.
    Returns (S', ex', ey') in the outgoing ray's frame at the hit point."""
    X = cv.to_internal(S)
    N = X.shape[-1]

    def mat3(a):
        return None if a is None else np.ascontiguousarray(
            np.moveaxis(np.broadcast_to(np.asarray(a, np.float64), (N, 3, 3)), 0, -1))
    Bi = np.moveaxis(np.broadcast_to(np.asarray(B, np.float64), (N, 2, 2)), 0, -1)
    X, ax, ay = _reflect(X, _vec(ex, N), _vec(ey, N), _vec(n, N), _unit(_vec(d_out, N)), Bi,
                         mat3(shape_op), mat3(texture),
                         None if velocity is None else _vec(velocity, N),
                         None if spin is None else _vec(spin, N), cosine_term)
    return cv.from_internal(X), ax.T, ay.T


def texture_world(C_uv, dpdu, dpdv):
    """World tangent-plane spectrum covariance (N, 3, 3) (cycles/m) of a texture whose spectrum
    covariance is C_uv (N, 2, 2) in cycles per uv unit, with surface derivatives dpdu, dpdv (N, 3)
    (m per uv unit): frequencies map as w_uv = J^T w_world, so T = J^+T C_uv J^+, J = [dpdu dpdv],
    with the pseudo-inverse in closed form J^+ = (J^T J)^-1 J^T (0 where J is rank-deficient)."""
    Jp = np.stack(texture_rows(dpdu, dpdv), axis=1)                   # (N, 2, 3)
    return np.swapaxes(Jp, 1, 2) @ np.asarray(C_uv, np.float64) @ Jp


def texture_rows(dpdu, dpdv):
    """Rows (r0, r1) (N, 3) of the pseudo-inverse J^+ = (J^T J)^-1 J^T of J = [dpdu dpdv] (N, 3)
    (0 where J is rank-deficient), as texture_world uses them."""
    dpdu, dpdv = np.asarray(dpdu, np.float64), np.asarray(dpdv, np.float64)
    a, b, d = (np.einsum("ij,ij->i", p, q) for p, q in ((dpdu, dpdu), (dpdu, dpdv), (dpdv, dpdv)))
    det = a * d - b * b
    ok = det > 1e-24 * np.maximum(a * d, 1e-300)
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    r0 = (d[:, None] * dpdu - b[:, None] * dpdv) * inv[:, None]
    r1 = (a[:, None] * dpdv - b[:, None] * dpdu) * inv[:, None]
    return r0, r1


def _camera_lens(X, ex, ey, cam_rot, focus_distance, aperture_radius, pixels_per_tan):
    R = np.asarray(cam_rot, np.float64)
    if R.ndim == 2:
        exc, eyc = (np.stack([_dot(R[:, i], v) for i in range(3)]) for v in (ex, ey))   # R^T v, no BLAS
    else:                                                   # (N, 3, 3) per path
        Rt = np.moveaxis(R, 0, -1)                          # (3, 3, N): Rt[i, j] = R[:, i, j]
        exc = np.stack([_dot(Rt[:, i], ex) for i in range(3)])
        eyc = np.stack([_dot(Rt[:, i], ey) for i in range(3)])
    dz = exc[0] * eyc[1] - exc[1] * eyc[0]                  # z of d = ex x ey (camera space)
    ppt = np.asarray(pixels_per_tan, np.float64)
    ppx, ppy = (ppt[..., 0], ppt[..., 1]) if ppt.ndim else (ppt, ppt)
    return cv._lens(X, exc[0], exc[1], eyc[0], eyc[1], np.abs(dz),
                    np.asarray(aperture_radius, np.float64),
                    1.0 / np.asarray(focus_distance, np.float64), ppx, ppy)


def camera_lens(S, ex, ey, cam_rot, focus_distance, aperture_radius, pixels_per_tan):
    """cv.lens for a path whose frame (ex, ey) (N, 3) is in world space at the lens (S already
    travelled there), cam_rot (3, 3) or (N, 3, 3) the camera-to-world rotation. The camera ray
    direction is -d. Returns S over (px, py, u, v, t): pixels, aperture-radius units, shutter."""
    X = cv.to_internal(S)
    N = X.shape[-1]
    return cv.from_internal(_camera_lens(X, _vec(ex, N), _vec(ey, N), cam_rot, focus_distance,
                                         aperture_radius, pixels_per_tan))


class PathCov:
    """A batch of N covariance light paths kept in the fast internal layout from the light to the
    lens: spectrum X (5, 5, N) and world frame ex, ey (3, N) (d = ex x ey, light's direction).
    Each step returns self; `lens` ends the chain with (N, 5, 5) over (px, py, u, v, t).
    Same operators and conventions as the functions of this module (which wrap one step each):

        pc = PathCov.area_light(cv.light_rect(sx, sy), light_ex, light_ey, light_n, d_to_hit)
        pc.travel(dist_to_hit).occlude(normal_cov, voxel_size)
        pc.reflect(n, d_to_cam, cv.brdf_ggx(rough), shape_op=K, texture=T, velocity=v, spin=w)
        S_img = pc.travel(dist_to_lens).lens(cam_rot, focus, aperture, pixels_per_tan)
    """

    def __init__(self, S, ex, ey):
        """S (N, 5, 5) in the frame ex, ey (N, 3)."""
        self.X = cv.to_internal(np.asarray(S, np.float64).reshape(-1, 5, 5))
        n = self.X.shape[-1]
        self.ex, self.ey = _vec(ex, n), _vec(ey, n)

    @classmethod
    def area_light(cls, S_light, light_ex, light_ey, light_n, d):
        """Rect/disk lights: as light_leave()."""
        pc = cls(S_light, light_ex, light_ey)
        n = pc.X.shape[-1]
        pc.X, pc.ex, pc.ey = _light_leave(pc.X, pc.ex, pc.ey, _vec(light_n, n),
                                          _unit(_vec(d, n)))
        return pc

    @classmethod
    def point_light(cls, S_light, d):
        """Point, spot and sun lights (isotropic covariance) leaving along d (N, 3)."""
        ex, ey = _any_frame(_unit(_vec(d)))
        return cls(S_light, ex.T, ey.T)

    @property
    def n(self):
        """Number of paths N."""
        return self.X.shape[-1]

    def travel(self, dist):
        """Free-space travel by dist (N,) along d (as cv.travel: clipped, NaN raises)."""
        cv._travel(self.X, cv._distance(dist))
        return self

    def add_spatial(self, C):
        """Add a (N, 2, 2) spatial spectrum in the current frame (occlusion, texture)."""
        C = np.asarray(C, np.float64)
        for i in range(2):
            for j in range(2):
                self.X[i, j] += C[..., i, j]
        return self

    def occlude(self, normal_cov, length):
        """Add the blocker spectrum of a world normal covariance (N, 3, 3) with edge width
        `length` (N,) (cv.occlusion_matrix)."""
        K = np.moveaxis(np.broadcast_to(np.asarray(normal_cov, np.float64), (self.n, 3, 3)), 0, -1)
        c = _tensor2(K, self.ex, self.ey)
        f = 1.0 / (2.0 * np.pi * np.asarray(length, np.float64)) ** 2
        off = 0.5 * (c[1] + c[2]) * f
        self.X[0, 0] += c[0] * f
        self.X[1, 1] += c[3] * f
        self.X[0, 1] += off
        self.X[1, 0] += off
        return self

    def reflect(self, n, d_out, B, shape_op=None, texture=None, velocity=None, spin=None,
                cosine_term=True):
        """Reflection: as reflect() (all arguments (N, ...), world space)."""
        N = self.n

        def mat3(a):
            return None if a is None else np.ascontiguousarray(np.moveaxis(
                np.broadcast_to(np.asarray(a, np.float64), (N, 3, 3)), 0, -1))
        Bi = np.moveaxis(np.broadcast_to(np.asarray(B, np.float64), (N, 2, 2)), 0, -1)
        self.X, self.ex, self.ey = _reflect(
            self.X, self.ex, self.ey, _vec(n, N), _unit(_vec(d_out, N)), Bi, mat3(shape_op),
            mat3(texture), None if velocity is None else _vec(velocity, N),
            None if spin is None else _vec(spin, N), cosine_term)
        return self

    def lens(self, cam_rot, focus_distance, aperture_radius, pixels_per_tan):
        """End at the lens: (N, 5, 5) over (px, py, u, v, t) (camera_lens())."""
        X = _camera_lens(self.X.copy(), self.ex, self.ey, cam_rot, focus_distance,
                         aperture_radius, pixels_per_tan)
        return np.ascontiguousarray(cv.from_internal(X))

    def covariance(self):
        """Current (N, 5, 5) spectrum covariance and frame (ex, ey) (N, 3)."""
        return np.ascontiguousarray(cv.from_internal(self.X)), self.ex.T.copy(), self.ey.T.copy()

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


def _dot(a, b):
    return np.sum(a * b, axis=-1)


def _unit(a):
    return a / np.maximum(np.linalg.norm(a, axis=-1, keepdims=True), 1e-300)


def any_frame(d):
    """An orthonormal right-handed frame (ex, ey) (N, 3) around unit directions d (N, 3)."""
    d = np.asarray(d, np.float64)
    helper = np.where((np.abs(d[..., 0]) < 0.9)[..., None], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    ex = _unit(np.cross(helper, d))
    return ex, np.cross(d, ex)


def _axis(cand, fallback, d):
    """Unit axis normal to d: cand where it is not degenerate, else fallback made normal to d,
    else any normal to d (degenerate frames never leave this function)."""
    out = np.empty_like(d)
    for c in (any_frame(d)[0], fallback, cand):
        c = c - _dot(c, d)[..., None] * d
        nrm = np.linalg.norm(c, axis=-1, keepdims=True)
        out = np.where(nrm > DEGENERATE_SIN, c / np.maximum(nrm, 1e-300), out)
    return out


def _align(S, ex, ey, target):
    """Rotate S and its frame about d so ex lies along `target` (where target is not ~parallel to d)."""
    ok = np.linalg.norm(target - _dot(target, np.cross(ex, ey))[..., None] * np.cross(ex, ey),
                        axis=-1) > DEGENERATE_SIN
    ang = np.where(ok, cv.frame_angle(ex, ey, target), 0.0)
    ex2, ey2 = cv.rotate_frame(ex, ey, ang)
    return cv.rotate(S, ang), ex2, ey2


def light_leave(S_light, light_ex, light_ey, light_n, d):
    """Light-field spectrum leaving an area light along d (N, 3): S_light (N, 5, 5) in the light's
    surface frame (light_ex, light_ey) with emission normal light_n (all (N, 3), world).
    Returns (S, ex, ey) in the leaving ray's frame (at the light's surface)."""
    d = _unit(np.asarray(d, np.float64))
    S = np.array(S_light, np.float64)
    tx, ty, n = (np.asarray(a, np.float64) for a in (light_ex, light_ey, light_n))
    left = _dot(np.cross(tx, ty), n) < 0                 # make (tx, ty, n) right-handed
    S = np.where(left[..., None, None], cv.symmetry(S), S)
    ty = np.where(left[..., None], -ty, ty)
    ax = _axis(np.cross(d, n), tx, d)
    beta = np.arctan2(_dot(ax, ty), _dot(ax, tx))
    S = cv.rotate(S, beta)
    S = cv.unproject(S, _dot(d, n))
    return S, ax, np.cross(d, ax)


def point_leave(S_light, d):
    """Point/spot/sun lights (isotropic covariance): (S, ex, ey) for rays leaving along d (N, 3)."""
    ex, ey = any_frame(_unit(np.asarray(d, np.float64)))
    return np.array(S_light, np.float64), ex, ey


def _tensor2(K, t1, t2):
    """2x2 components t_i . K t_j of world tensors K (N, 3, 3) in the tangent basis (t1, t2)."""
    T = np.stack([t1, t2], axis=-2)
    return T @ K @ np.swapaxes(T, -1, -2)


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
    ex = np.asarray(ex, np.float64)
    ey = np.asarray(ey, np.float64)
    d = np.cross(ex, ey)
    n = np.asarray(n, np.float64)
    n = np.where((_dot(n, d) > 0)[..., None], -n, n)
    S, ex, ey = _align(S, ex, ey, np.cross(d, n))
    cos_i = -_dot(d, n)
    moving = velocity is not None or spin is not None
    if moving:       # transverse velocity of the surface point and rate of change of ray angles
        v = np.zeros_like(d) if velocity is None else np.asarray(velocity, np.float64)
        w = np.zeros_like(d) if spin is None else np.asarray(spin, np.float64)
        S = cv.to_moving_frame(S, np.stack([_dot(v, ex), _dot(v, ey)], -1),
                               np.stack([_dot(np.cross(w, d), ex), _dot(np.cross(w, d), ey)], -1))
    S = cv.project(S, cos_i)
    ty = _unit(ey - _dot(ey, n)[..., None] * n)
    D = np.stack([np.abs(cos_i), np.ones_like(cos_i)], -1)[..., :, None]
    if shape_op is not None:
        S = cv.curvature_matrix(S, D * _tensor2(np.asarray(shape_op, np.float64), ex, ty))
    S = cv.symmetry(S)
    dm = d - 2.0 * _dot(d, n)[..., None] * n
    ey = np.cross(dm, ex)
    ty = -ty
    if cosine_term:
        S = cv.cosine(S, cos_i)
    if texture is not None:
        S = cv.add_spatial(S, _tensor2(np.asarray(texture, np.float64), ex, ty))
    S = cv.brdf(S, B)
    if shape_op is not None:
        S = cv.curvature_matrix(S, D * _tensor2(np.asarray(shape_op, np.float64), ex, ty))
    d_out = _unit(np.asarray(d_out, np.float64))
    ax = _axis(np.cross(d_out, n), ex, d_out)
    beta = np.arctan2(_dot(ax, ty), _dot(ax, ex))
    S = cv.rotate(S, beta)
    S = cv.unproject(S, _dot(d_out, n))
    ay = np.cross(d_out, ax)
    if moving:
        S = cv.from_moving_frame(S, np.stack([_dot(v, ax), _dot(v, ay)], -1),
                                 np.stack([_dot(np.cross(w, d_out), ax),
                                           _dot(np.cross(w, d_out), ay)], -1))
    return S, ax, ay


def texture_world(C_uv, dpdu, dpdv):
    """World tangent-plane spectrum covariance (N, 3, 3) (cycles/m) of a texture whose spectrum
    covariance is C_uv (N, 2, 2) in cycles per uv unit, with surface derivatives dpdu, dpdv (N, 3)
    (m per uv unit): frequencies map as w_uv = J^T w_world, so T = J^+T C_uv J^+."""
    J = np.stack([dpdu, dpdv], axis=-1).astype(np.float64)         # (N, 3, 2)
    Jp = np.linalg.pinv(J)                                          # (N, 2, 3)
    return np.swapaxes(Jp, -1, -2) @ np.asarray(C_uv, np.float64) @ Jp


def camera_lens(S, ex, ey, cam_rot, focus_distance, aperture_radius, pixels_per_tan):
    """cv.lens for a path whose frame (ex, ey) (N, 3) is in world space at the lens (S already
    travelled there), cam_rot (3, 3) or (N, 3, 3) the camera-to-world rotation. The camera ray
    direction is -d. Returns S over (px, py, u, v, t): pixels, aperture-radius units, shutter."""
    R = np.asarray(cam_rot, np.float64)
    to_cam = np.swapaxes(R, -1, -2)
    exc = (to_cam @ np.asarray(ex, np.float64)[..., None])[..., 0]
    eyc = (to_cam @ np.asarray(ey, np.float64)[..., None])[..., 0]
    return cv.lens(S, exc, eyc, -np.cross(exc, eyc), focus_distance, aperture_radius,
                   pixels_per_tan)

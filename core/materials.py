"""BSDFs: Lambert, GGX microfacet (height-correlated Smith, no Fresnel), perfect mirror, and the
Scene's mix ``(1 - w) * Lambert(diffuse * texture) + w * GGX(specular, roughness)``.

Conventions (as Cycles, see docs/units.md): directions are unit world vectors pointing away from
the surface (``wo`` towards the viewer, ``wi`` towards the light); every value returned as ``f``
already includes the cosine |n_s . wi| ("f cos"); alpha = roughness^2 and alpha below
``MIRROR_ALPHA`` is a perfect mirror (a delta lobe: never returned by ``eval``, only by ``sample``).
Reflection only: a light direction below the geometric or the shading normal gets zero; the
glossy lobes also need the viewer above the shading normal (Lambert does not, as Cycles).
Lobes are picked with probability proportional to their weighted albedo (luminance); ``pdf`` is the
solid-angle density of ``sample`` over all non-delta lobes, as needed for multiple importance sampling.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import textures
from .geometry import add_rows, dot_rows, put_rows, rows_like, scale_rows, take_rows

MIRROR_ALPHA = 1e-4
LUMA = np.array([0.2126, 0.7152, 0.0722])
_TINY = 1e-12


@dataclass
class Shading:
    """Per-hit BSDF parameters and frame, built once per surface batch by ``prepare``.

    t, b, n: (N, 3) orthonormal shading frame (n = shading normal); ng (N, 3) geometric normal;
    wo_l (N, 3) ``wo`` in the frame; kd, ks (N, 3) weighted lobe colours ((1 - w) * diffuse * tex,
    w * specular); alpha (N,); mirror (N,) bool; p_spec (N,) probability of picking the specular lobe;
    glossy (N,) bool: the GGX lobe can reflect (viewer above the shading normal, not a mirror,
    p_spec > 0). The (N, 3) arrays are column-major (``geometry.rows_like``) when ``prepare``
    builds them.
    """

    t: np.ndarray
    b: np.ndarray
    n: np.ndarray
    ng: np.ndarray
    wo_l: np.ndarray
    kd: np.ndarray
    ks: np.ndarray
    alpha: np.ndarray
    mirror: np.ndarray
    p_spec: np.ndarray
    glossy: np.ndarray


def frame(n: np.ndarray):
    """Orthonormal tangents (t, b) (N, 3) completing unit normals ``n`` (N, 3) (Duff et al. 2017)."""
    nx, ny, nz = n[:, 0], n[:, 1], n[:, 2]
    sign = np.where(nz >= 0.0, 1.0, -1.0)
    a = -1.0 / (sign + nz)
    c = nx * ny * a
    t = np.empty_like(n)
    b = np.empty_like(n)
    t[:, 0] = 1.0 + sign * nx * nx * a
    t[:, 1] = sign * c
    t[:, 2] = -sign * nx
    b[:, 0] = c
    b[:, 1] = sign + ny * ny * a
    b[:, 2] = -ny
    return t, b


def _local(v, t, b, n):
    """(N, 3) components (column-major) of world vectors ``v`` (N, 3) in the frames (t, b, n)."""
    out = rows_like(v.shape[0])
    out[:, 0] = _dot(v, t)
    out[:, 1] = _dot(v, b)
    out[:, 2] = _dot(v, n)
    return out


_dot = dot_rows


def _safe_unit(v, fallback):
    length = np.sqrt(_dot(v, v))
    ok = np.isfinite(length) & (length > _TINY)
    out = scale_rows(v, 1.0 / np.where(ok, length, 1.0))
    bad = np.flatnonzero(~ok)
    if bad.size:  # (a masked fallback: broadcast np.where on (n, 3) is slow)
        out[bad] = fallback if np.ndim(fallback) == 1 else fallback[bad]
    return out


def lobe_colours(scene, material, uv):
    """Weighted lobe colours (kd, ks) (N, 3) float64 and alpha (N,) for materials (N,) int at
    ``uv`` (N, 2): kd = (1 - w) * diffuse * texture, ks = w * specular."""
    m = np.asarray(material, np.int64)
    w = np.asarray(scene.mat_specular_weight, np.float64)[:, None]   # per-material tables, gathered
    kd = take_rows(np.asfortranarray(scene.mat_diffuse * (1.0 - w)), m)  # (column-major rows)
    tex = np.take(scene.mat_diffuse_tex, m)
    if np.any(tex >= 0):
        kd *= textures.lookup(scene, tex, uv)
    ks = take_rows(np.asfortranarray(scene.mat_specular * w), m)
    rough = np.asarray(scene.mat_roughness, np.float64)
    return kd, ks, np.take(rough * rough, m)


def prepare(scene, surf, wo: np.ndarray) -> Shading:
    """Build the shading state for surface rows ``surf`` (core.geometry.Surface: ns, ng, uv,
    material) seen from unit directions ``wo`` (N, 3) world space."""
    n = _safe_unit(np.asarray(surf.ns, np.float64), np.asarray(surf.ng, np.float64))
    t, b = frame(n)
    wo_l = _local(np.asarray(wo, np.float64), t, b, n)
    kd, ks, alpha = lobe_colours(scene, surf.material, surf.uv)
    ld, ls = dot_rows(kd, LUMA), dot_rows(ks, LUMA)
    total = ld + ls
    p_spec = np.divide(ls, total, out=np.zeros_like(ls), where=total > 0)
    mirror = alpha < MIRROR_ALPHA
    glossy = (wo_l[:, 2] > 0) & ~mirror & (p_spec > 0)
    return Shading(t=t, b=b, n=n, ng=np.asarray(surf.ng, np.float64), wo_l=wo_l, kd=kd, ks=ks,
                   alpha=alpha, mirror=mirror, p_spec=p_spec, glossy=glossy)


def _ggx_lambda(w_l, alpha):
    cos2 = w_l[:, 2] ** 2
    sin2 = np.maximum(1.0 - cos2, 0.0)
    tan2 = sin2 / np.maximum(cos2, _TINY)
    return 0.5 * (np.sqrt(1.0 + alpha * alpha * tan2) - 1.0)


def _ggx_d(cos_h, alpha):
    a2 = alpha * alpha
    c2 = cos_h * cos_h
    denom = c2 * (a2 - 1.0) + 1.0
    return a2 / (np.pi * np.maximum(denom * denom, _TINY))


def _eval_local(sh: Shading, wi_l: np.ndarray, wi: np.ndarray):
    """(f cos (N, 3), pdf (N,)) of the non-delta lobes for local directions ``wi_l``."""
    cos_i = wi_l[:, 2]
    ok = (cos_i > 0) & (_dot(wi, sh.ng) > 0)  # Lambert, as Cycles, ignores the viewer's side of ns
    ci = cos_i * ok  # (cos_i is finite: a sign product, no branches)
    ci *= 1.0 / np.pi
    f = scale_rows(sh.kd, ci)
    pdf = (1.0 - sh.p_spec) * ci
    glossy = ok & sh.glossy
    if np.any(glossy):
        g = np.flatnonzero(glossy)
        wo_g, wi_g, a = take_rows(sh.wo_l, g), take_rows(wi_l, g), sh.alpha[g]
        h = _safe_unit(wo_g + wi_g, np.array([0.0, 0.0, 1.0]))
        d = _ggx_d(h[:, 2], a)
        lo, li = _ggx_lambda(wo_g, a), _ggx_lambda(wi_g, a)
        co = wo_g[:, 2]
        add_rows(f, g, scale_rows(take_rows(sh.ks, g), d / (4.0 * co * (1.0 + lo + li))))
        pdf[g] += sh.p_spec[g] * d / (4.0 * co * (1.0 + lo))
    return f, pdf


def eval_shading(sh: Shading, wi: np.ndarray):
    """BSDF times cosine for world directions ``wi`` (N, 3): returns (f cos (N, 3) float64,
    pdf (N,) solid-angle density of ``sample_shading`` excluding delta lobes)."""
    wi = np.asarray(wi, np.float64)
    return _eval_local(sh, _local(wi, sh.t, sh.b, sh.n), wi)


def _cosine_hemisphere(u):
    """(N, 3) local cosine-distributed directions from u (N, 2) (the azimuth's cosine and sine in
    float32, 10x faster than float64: components within 3e-7, far below Cycles' float32 shading)."""
    r = np.sqrt(u[:, 0])
    phi = (2.0 * np.pi * u[:, 1]).astype(np.float32)
    out = rows_like(u.shape[0])
    np.multiply(r, np.cos(phi), out=out[:, 0])
    np.multiply(r, np.sin(phi), out=out[:, 1])
    np.sqrt(np.maximum(1.0 - u[:, 0], 0.0), out=out[:, 2])
    return out


def _ggx_vndf(wo_l, alpha, u):
    """Heitz 2018 visible-normal sampling; returns reflected local directions."""
    a = alpha[:, None]
    vh = _safe_unit(np.concatenate([a * wo_l[:, :2], wo_l[:, 2:]], axis=1), np.array([0.0, 0.0, 1.0]))
    lensq = vh[:, 0] ** 2 + vh[:, 1] ** 2
    inv = np.where(lensq > 0, 1.0 / np.sqrt(np.where(lensq > 0, lensq, 1.0)), 0.0)
    t1 = np.where((lensq > 0)[:, None], np.stack([-vh[:, 1] * inv, vh[:, 0] * inv, np.zeros_like(inv)], 1),
                  np.array([1.0, 0.0, 0.0]))
    t2 = np.cross(vh, t1)
    r = np.sqrt(u[:, 0])
    phi = (2.0 * np.pi * u[:, 1]).astype(np.float32)  # (as _cosine_hemisphere)
    p1 = r * np.cos(phi)
    p2 = r * np.sin(phi)
    s = 0.5 * (1.0 + vh[:, 2])
    p2 = (1.0 - s) * np.sqrt(np.maximum(1.0 - p1 * p1, 0.0)) + s * p2
    nh = (p1[:, None] * t1 + p2[:, None] * t2
          + np.sqrt(np.maximum(1.0 - p1 * p1 - p2 * p2, 0.0))[:, None] * vh)
    ne = _safe_unit(np.stack([alpha * nh[:, 0], alpha * nh[:, 1], np.maximum(nh[:, 2], 0.0)], 1),
                    np.array([0.0, 0.0, 1.0]))
    return 2.0 * _dot(wo_l, ne)[:, None] * ne - wo_l


def sample_shading(sh: Shading, u: np.ndarray, u_lobe: np.ndarray):
    """Sample a direction per row with ``u`` (N, 2) and ``u_lobe`` (N,) in [0, 1).

    Returns (wi (N, 3) world unit, weight (N, 3) = f cos / pdf (zero where invalid), pdf (N,)
    solid-angle density over the non-delta lobes (0 for a delta sample), is_delta (N,) bool)."""
    spec = u_lobe < sh.p_spec
    wi_l = _cosine_hemisphere(u)
    glossy = spec & ~sh.mirror
    if np.any(glossy):
        g = np.flatnonzero(glossy)
        put_rows(wi_l, g, _ggx_vndf(take_rows(sh.wo_l, g), sh.alpha[g], take_rows(u, g)))
    delta = spec & sh.mirror
    if np.any(delta):
        d = np.flatnonzero(delta)
        put_rows(wi_l, d, np.take(sh.wo_l, d, axis=0) * np.array([-1.0, -1.0, 1.0]))
    wi = np.empty_like(wi_l)
    x, y, z = wi_l[:, 0], wi_l[:, 1], wi_l[:, 2]
    col, tmp = np.empty(x.shape[0]), np.empty(x.shape[0])  # (reused: fresh (N,) arrays cost more)
    for c in range(3):  # loop over the world axes: wi = x t + y b + z n
        np.multiply(x, sh.t[:, c], out=col)
        col += np.multiply(y, sh.b[:, c], out=tmp)
        col += np.multiply(z, sh.n[:, c], out=tmp)
        wi[:, c] = col
    f, pdf = _eval_local(sh, wi_l, wi)
    weight = scale_rows(f, np.divide(1.0, pdf, out=np.zeros_like(pdf), where=pdf > 0))
    if np.any(delta):
        ok = (wi_l[d, 2] > 0) & (sh.wo_l[d, 2] > 0) & (_dot(np.take(wi, d, axis=0), np.take(sh.ng, d, axis=0)) > 0)
        put_rows(weight, d, np.where(ok[:, None], np.take(sh.ks, d, axis=0) / np.maximum(sh.p_spec[d], _TINY)[:, None],
                                     0.0))
        pdf[d] = 0.0
    return wi, weight, pdf, delta


def eval(scene, surf, wo: np.ndarray, wi: np.ndarray):
    """BSDF times |cos| for surface rows ``surf`` (N), viewer directions ``wo`` and light
    directions ``wi`` (N, 3) world unit. Returns (f (N, 3) float64, pdf (N,) solid angle)."""
    return eval_shading(prepare(scene, surf, wo), wi)


def sample(scene, surf, wo: np.ndarray, u: np.ndarray, u_lobe: np.ndarray):
    """Sample the BSDF of ``surf`` seen from ``wo``; see ``sample_shading`` for the outputs."""
    return sample_shading(prepare(scene, surf, wo), u, u_lobe)


def albedo(scene, surf) -> np.ndarray:
    """(N, 3) float64 reflectance colour for the Albedo pass: kd + ks (lobe weights applied)."""
    kd, ks, _ = lobe_colours(scene, surf.material, surf.uv)
    return kd + ks


def emission(scene, material: np.ndarray) -> np.ndarray:
    """Emitted radiance (N, 3) float64 of materials (N,) int; two-sided, as Cycles' Emission."""
    return scene.mat_emission[np.asarray(material, np.int64)].astype(np.float64)

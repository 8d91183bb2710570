"""Image texture lookups: bilinear filtering with repeat wrapping, Cycles' "Linear" interpolation.

Texels are centred at ((i + 0.5) / W, (j + 0.5) / H) in UV space; UV v points up while texture
row 0 is the top of the image (``Scene`` convention), so v = 1 is row 0's upper edge.
"""
from __future__ import annotations

import numpy as np

from .geometry import put_rows, take_rows


def lookup(scene, tex: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear lookup of textures ``tex`` (N,) int (-1: no texture, returns 1) at ``uv`` (N, 2)
    (Blender UVs, u right, v up, repeat wrapping). Returns (N, 3) float64 linear RGB, stored
    column-major. Non-finite UVs read texel (0, 0) and non-finite texels read as 0, so no NaN
    comes out."""
    tex = np.asarray(tex, np.int64)
    n = tex.shape[0]
    out = np.ones((n, 3), order="F")
    has = tex >= 0
    if not np.any(has):
        return out
    every = bool(has.all())
    rows = None if every else np.flatnonzero(has)
    t = tex if every else tex[rows]
    uvs = np.asarray(uv, np.float64) if every else take_rows(np.asarray(uv, np.float64), rows)
    uvs = np.where(np.isfinite(uvs), uvs, 0.0)
    shape = np.take(scene.tex_shape, t, axis=0)
    h, w = shape[:, 0], shape[:, 1]
    x = uvs[:, 0] * w - 0.5
    y = (1.0 - uvs[:, 1]) * h - 0.5
    x0 = np.floor(x)
    y0 = np.floor(y)
    fx = x - x0
    fy = y - y0
    x0 = x0.astype(np.int64) % w
    y0 = y0.astype(np.int64) % h
    x1 = (x0 + 1) % w
    y1 = (y0 + 1) % h
    base = scene.tex_offset[t]
    r0 = base + y0 * w
    r1 = base + y1 * w
    with np.errstate(invalid="ignore", over="ignore"):  # inf texels: handled below
        val = _bilinear(scene.tex_pixels, r0 + x0, r0 + x1, r1 + x0, r1 + x1, fx, fy, False)
    # a non-finite texel makes its rows non-finite: only those are read again, such texels as black
    bad = np.flatnonzero(~np.isfinite(val[:, 0] + val[:, 1] + val[:, 2]))
    if bad.size:
        put_rows(val, bad, _bilinear(scene.tex_pixels, (r0 + x0)[bad], (r0 + x1)[bad], (r1 + x0)[bad],
                                     (r1 + x1)[bad], fx[bad], fy[bad], True))
    if every:
        return val
    put_rows(out, rows, val)
    return out


def _bilinear(pix, i00, i01, i10, i11, fx, fy, sanitise) -> np.ndarray:
    """(n, 3) column-major bilinear blend of texels ``pix`` rows i00 .. i11 (n,) with weights
    fx, fy (n,), channel by channel; sanitise: read NaN/inf texels as 0."""
    def texel(i):
        v = np.take(pix, i, axis=0)
        return np.where(np.isfinite(v), v, 0.0) if sanitise else v

    c00, c01, c10, c11 = texel(i00), texel(i01), texel(i10), texel(i11)
    gx, gy = 1.0 - fx, 1.0 - fy
    out = np.empty((fx.shape[0], 3), order="F")
    for c in range(3):  # loop over the colour channels
        top = c00[:, c] * gx
        top += c01[:, c] * fx
        bot = c10[:, c] * gx
        bot += c11[:, c] * fx
        top *= gy
        bot *= fy
        np.add(top, bot, out=out[:, c])
    return out


def direction_to_equirect(d: np.ndarray) -> np.ndarray:
    """World directions (N, 3) -> equirectangular UV (N, 2) as Cycles' Environment Texture:
    u = 0.5 - atan2(y, x) / (2 pi), v = 1 - acos(z) / pi (so +X is the image centre, +Z the top)."""
    d = np.asarray(d, np.float64)
    length = np.sqrt(np.einsum("ij,ij->i", d, d))
    z = np.clip(d[:, 2] / np.maximum(length, 1e-300), -1.0, 1.0)
    u = 0.5 - np.arctan2(d[:, 1], d[:, 0]) / (2.0 * np.pi)
    v = 1.0 - np.arccos(z) / np.pi
    return np.stack([u, v], axis=1)


def equirect_to_direction(uv: np.ndarray) -> np.ndarray:
    """Inverse of ``direction_to_equirect``: UV (N, 2) -> unit world directions (N, 3)."""
    phi = np.pi - 2.0 * np.pi * uv[:, 0]
    theta = np.pi * (1.0 - uv[:, 1])
    s = np.sin(theta)
    return np.stack([s * np.cos(phi), s * np.sin(phi), np.cos(theta)], axis=1)

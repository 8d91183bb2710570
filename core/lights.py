"""Light sampling and evaluation for every light type, for next-event estimation with MIS.

Light types (``Scene`` fields light_*; units in docs/units.md), each possibly moving (keys
interpolated at the sample time as Cycles, with ``geometry.MotionKeys``):
- rect / disk area lights: one-sided, emitting along their local -Z, uniform area sampling
  converted to solid angle; radiance ``light_color``.
- point (radius 0: a delta light of intensity ``light_color`` W/sr; radius > 0: a sphere of radiance
  I / (pi r^2), sampled uniformly in its cone of directions).
- spot: a point or sphere light times Cycles' cone factor smoothstep((cos - cos_half) /
  ((1 - cos_half) * blend)), cos measured between the light's -Z axis and the direction of each
  ray (from the sampled point of a sphere spot, as Cycles).
- sun: a direction (+Z of the light, towards the sun) of irradiance E; with an angular diameter a
  cone of half-angle angle/2 and radiance E / (pi sin^2(angle/2)) (Cycles' normalisation).
- world: ``world_color`` times the equirectangular ``world_tex``; sampled uniformly on the sphere
  (constant colour) or by luminance over texels (with a 3x3 max so bilinear tails keep a density).
- emissive triangles (materials with emission, two-sided, as Cycles' mesh lights): one selection
  entry; a triangle is picked by area x luminance (key 0), then a point uniformly on it.
Selection: probability 0.5 * power_i / sum(power) + 0.5 / n_lit over the lights that emit (power
estimates in ``LightTable``). Lights are invisible to camera rays and do not occlude anything
(as in Cycles); BSDF rays see every area/sphere light and the world (see ``hit_emission``).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import textures
from .geometry import MotionKeys, dot_rows, put_rows, scale_rows, take_rows, world_corners
from .scene import LIGHT_DISK, LIGHT_POINT, LIGHT_RECT, LIGHT_SPOT, LIGHT_SUN

WORLD = -2  # light index used for the world in LightSample.light
EMITTERS = -3  # light index used for emissive triangles in LightSample.light
LUMA = np.array([0.2126, 0.7152, 0.0722])
_TINY = 1e-12
_FAR = 1e30


@dataclass
class LightSample:
    """One light sample per shading point (N rows).

    wi (N, 3) unit direction towards the light; dist (N,) distance to the sampled point (inf for
    sun/world); radiance (N, 3) emitted radiance along -wi (for delta lights: the irradiance at
    normal incidence, I / d^2 or E); pdf (N,) solid-angle density including the selection
    probability (for delta lights: the selection probability); delta (N,) bool; light (N,) int
    (index into the scene's lights, WORLD for the world, -1 where nothing was sampled: pdf 0)."""

    wi: np.ndarray
    dist: np.ndarray
    radiance: np.ndarray
    pdf: np.ndarray
    delta: np.ndarray
    light: np.ndarray


def _dotb(a, b):
    """Row-wise dot products of (N, 3) and/or (3,) arrays, broadcasting a single vector."""
    if a.ndim == 1 and b.ndim == 1:
        return a @ b
    return dot_rows(a, b)


_dot = dot_rows


def _unitb(v):
    """Unit vectors of (N, 3) or (3,) ``v``."""
    return v / np.maximum(np.sqrt(_dotb(v, v)), _TINY)[..., None]


def _norm(v):
    return np.sqrt(_dot(v, v))


def _unit(v):
    n = _norm(v)
    return v / np.where(n > _TINY, n, 1.0)[:, None]


def _basis(w):
    """Two unit vectors orthogonal to unit ``w`` (N, 3)."""
    sign = np.where(w[:, 2] >= 0.0, 1.0, -1.0)
    a = -1.0 / (sign + w[:, 2])
    c = w[:, 0] * w[:, 1] * a
    t = np.stack([1.0 + sign * w[:, 0] * w[:, 0] * a, sign * c, -sign * w[:, 0]], axis=1)
    b = np.stack([c, sign + w[:, 1] * w[:, 1] * a, -w[:, 1]], axis=1)
    return t, b


def _cone(axis, one_minus_cos, u):
    """Uniform directions in cones about unit ``axis`` (N, 3) with 1 - cos(half angle) (N,)."""
    cos_t = 1.0 - u[:, 0] * one_minus_cos
    sin_t = np.sqrt(np.maximum(0.0, 1.0 - cos_t * cos_t))
    phi = 2.0 * np.pi * u[:, 1]
    t, b = _basis(axis)
    return (sin_t * np.cos(phi))[:, None] * t + (sin_t * np.sin(phi))[:, None] * b + cos_t[:, None] * axis


def _concentric(u):
    a = 2.0 * u[:, 0] - 1.0
    b = 2.0 * u[:, 1] - 1.0
    first = np.abs(a) > np.abs(b)
    big = np.where(first, a, b)
    small = np.where(first, b, a)
    ratio = np.where(big != 0, small / np.where(big != 0, big, 1.0), 0.0)
    phi = np.where(first, np.pi / 4 * ratio, np.pi / 2 - np.pi / 4 * ratio)
    return big * np.cos(phi), big * np.sin(phi)


def smoothstep(x):
    """Cycles' smoothstepf: 0 below 0, 1 above 1, 3x^2 - 2x^3 between."""
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


class LightTable:
    """Per-render light data: decomposed motion keys, selection probabilities and the world's
    sampling distribution. Build once per render with ``LightTable(scene)``."""

    def __init__(self, scene):
        self.scene = scene
        x = np.asarray(scene.light_xform, np.float64)
        self.n = int(x.shape[0])
        self.type = np.asarray(scene.light_type, np.int64)
        self.color = np.asarray(scene.light_color, np.float64)
        self.size = np.asarray(scene.light_size, np.float64)
        self.spot = np.asarray(scene.light_spot, np.float64)
        self.motion = MotionKeys(x) if self.n else None
        self._geo0 = self._geometry(np.arange(self.n), np.zeros(self.n)) if self.n else None  # key 0
        # world
        self.world_color = np.asarray(scene.world_color, np.float64)
        self.world_tex = int(scene.world_tex)
        self.world_lit = bool(np.any(self.world_color > 0))
        self._world_dist()
        self._emitters()
        self.prob = self._selection()
        self.cdf = np.cumsum(self.prob)
        lit = np.flatnonzero(self.prob > 0)
        self.single = int(lit[0]) if lit.size == 1 else None  # the only entry ``sample`` can pick

    # ---- geometry of lights at sample times ----
    def frames(self, idx: np.ndarray, time: np.ndarray):
        """Light-to-world at the rows' times: (centre (N, 3), ax, ay, az (N, 3)) where a* are the
        transformed local axes (scaled) of lights ``idx`` (N,) int at ``time`` (N,) in [0, 1]."""
        idx = np.asarray(idx, np.int64)
        a, c = self.motion.at(np.clip(np.nan_to_num(np.asarray(time, np.float64)), 0.0, 1.0), idx)
        return c, a[:, :, 0], a[:, :, 1], a[:, :, 2]

    def geometry(self, idx: np.ndarray, time: np.ndarray):
        """Per-row light geometry at the rows' times: centre c, half-edge vectors ex, ey (rect
        half sizes / disk radii), unit normal zn (+Z side; lights emit along -zn), area A (rect/disk
        meaning) and unit z (the light's +Z axis), as (N, 3) arrays (A (N,)). Still lights are
        gathered from tables built once; ``idx`` may be one int for every row, then a still
        light's geometry comes as (3,) vectors (A a scalar) that broadcast over the rows."""
        idx = np.asarray(idx, np.int64)
        if self.motion.static[idx].all():
            return tuple(np.take(g, idx, axis=0) for g in self._geo0)
        time = np.asarray(time, np.float64)
        return self._geometry(np.broadcast_to(idx, time.shape), time)

    def _geometry(self, idx, time):
        c, ax, ay, az = self.frames(idx, time)
        ex = ax * (0.5 * self.size[idx, 0])[:, None]
        ey = ay * (0.5 * self.size[idx, 1])[:, None]
        nrm = np.cross(ex, ey)
        par = _norm(nrm)
        zn = nrm / np.where(par > _TINY, par, 1.0)[:, None]
        zn *= np.where(_dot(zn, az) < 0, -1.0, 1.0)[:, None]
        A = np.where(self.type[idx] == LIGHT_RECT, 4.0, np.pi) * par
        return c, ex, ey, zn, A, _unit(az)

    def _scene_radius(self):
        s = self.scene
        if s.positions.shape[1] == 0 or s.object_xform.shape[0] == 0:
            return 1.0
        v = np.asarray(s.positions[0], np.float64)
        vo = np.zeros(v.shape[0], np.int64)
        tv = np.asarray(s.tri_vertices, np.int64).reshape(-1)
        vo[tv] = np.repeat(np.asarray(s.tri_object, np.int64), 3)
        x = np.asarray(s.object_xform[:, 0])[vo]
        w = np.einsum("nij,nj->ni", x[:, :3, :3], v) + x[:, :3, 3]
        w = w[np.all(np.isfinite(w), axis=1)]
        if len(w) == 0:
            return 1.0
        r = 0.5 * float(np.linalg.norm(w.max(0) - w.min(0)))
        return r if r > 0 else 1.0

    def _selection(self):
        """Selection probabilities (n + 2,): scene lights, the world (index n), the emissive
        triangles as one entry (index n + 1)."""
        lum = self.color @ LUMA if self.n else np.zeros(0)
        t = self.type
        radius = self._scene_radius()
        area = self._geo0[4] if self.n else np.zeros(0)
        cos_h = np.cos(np.clip(self.spot[:, 0], 0.0, np.pi)) if self.n else np.zeros(0)
        power = np.select(
            [(t == LIGHT_RECT) | (t == LIGHT_DISK), t == LIGHT_POINT, t == LIGHT_SPOT, t == LIGHT_SUN],
            [np.pi * area * lum, 4 * np.pi * lum, 2 * np.pi * (1 - cos_h) * lum, np.pi * radius ** 2 * lum],
            0.0) if self.n else np.zeros(0)
        world_power = 4 * np.pi ** 2 * radius ** 2 * self.world_mean_lum if self.world_lit else 0.0
        power = np.append(power, [world_power, np.pi * self.emit_power])
        power = np.where(np.isfinite(power) & (power > 0), power, 0.0)
        lit = power > 0
        if not np.any(lit):
            return np.zeros_like(power)
        return np.where(lit, 0.5 * power / power.sum() + 0.5 / lit.sum(), 0.0)

    def _world_dist(self):
        self.world_mean_lum = float(self.world_color @ LUMA)
        if self.world_tex < 0 or not self.world_lit:
            self.env = None
            return
        img = self.scene.texture(self.world_tex).astype(np.float64)
        img = np.where(np.isfinite(img), img, 0.0)  # as textures.lookup reads them
        h, w = img.shape[:2]
        lum = np.maximum(img @ LUMA, 0.0) * max(float(self.world_color @ LUMA), 0.0)
        big = lum.copy()  # 3x3 max: wrap in u, clamp in v (bilinear support)
        for dy in (-1, 0, 1):
            rows = np.clip(np.arange(h) + dy, 0, h - 1)
            for dx in (-1, 0, 1):
                big = np.maximum(big, np.roll(lum[rows], dx, axis=1))
        cos_edges = np.cos(np.pi * np.arange(h + 1) / h)  # row j spans theta in [pi j/h, pi (j+1)/h]
        omega_row = (2 * np.pi / w) * (cos_edges[:-1] - cos_edges[1:])
        weight = big * omega_row[:, None]
        total = weight.sum()
        if not total > 0:
            weight = np.broadcast_to(omega_row[:, None], (h, w)).copy()
            total = weight.sum()
        prob = (weight / total).reshape(-1)
        self.env = dict(h=h, w=w, prob=prob, cdf=np.cumsum(prob), cos_edges=cos_edges,
                        density=(prob.reshape(h, w) / omega_row[:, None]).reshape(-1))
        lum_mean = float((np.maximum(img @ LUMA, 0) * omega_row[:, None]).sum() / (4 * np.pi))
        self.world_mean_lum = lum_mean * float(self.world_color @ LUMA)

    # ---- emissive triangles ----
    def _emitters(self):
        """Emissive triangles (materials with emission), picked by area x luminance at key 0."""
        s = self.scene
        self.emit_index = np.full(s.n_triangles, -1, np.int64)
        self.emit_power = 0.0
        lum = np.asarray(s.mat_emission, np.float64) @ LUMA
        tri = np.flatnonzero(lum[s.tri_material] > 0) if s.n_triangles else np.zeros(0, np.int64)
        self.obj_motion = MotionKeys(s.object_xform) if s.object_xform.shape[0] else None
        if tri.size == 0:
            self.emit_tri = tri
            return
        corners = self.tri_corners(tri, np.zeros(tri.size))
        area = 0.5 * _norm(np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]))
        weight = np.where(np.isfinite(area), area, 0.0) * lum[s.tri_material[tri]]
        keep = weight > 0
        tri, weight = tri[keep], weight[keep]
        self.emit_tri = tri
        if tri.size == 0:
            return
        self.emit_power = float(weight.sum())
        self.emit_p = weight / weight.sum()
        self.emit_cdf = np.cumsum(self.emit_p)
        self.emit_index[tri] = np.arange(tri.size)

    def tri_corners(self, tri: np.ndarray, time: np.ndarray) -> np.ndarray:
        """World corners (N, 3, 3) of triangles ``tri`` (N,) at shutter times ``time`` (N,)."""
        return world_corners(self.scene, self.obj_motion, tri, np.asarray(time, np.float64))

    def emitter_pdf(self, tri: np.ndarray, d: np.ndarray, t_hit: np.ndarray, time: np.ndarray) -> np.ndarray:
        """Solid-angle density (N,) with which ``sample`` picks the hit point of a ray with unit
        direction ``d`` (N, 3) hitting triangle ``tri`` (N,) at distance ``t_hit`` (0 for
        triangles that do not emit)."""
        out = np.zeros(len(tri))
        k = self.emit_index[tri] if self.emit_tri.size else np.full(len(tri), -1)
        e = np.flatnonzero(k >= 0)
        if e.size == 0 or self.prob[self.n + 1] <= 0:
            return out
        c = self.tri_corners(tri[e], time[e])
        nrm = np.cross(c[:, 1] - c[:, 0], c[:, 2] - c[:, 0])
        area2 = _norm(nrm)
        cos = np.abs(_dot(d[e], nrm)) / np.where(area2 > 0, area2, 1.0)
        ok = (area2 > 0) & (cos > 1e-9) & np.isfinite(area2)
        den = np.where(ok, 0.5 * area2 * cos, 1.0)
        out[e] = np.where(ok, self.prob[self.n + 1] * self.emit_p[k[e]] * t_hit[e] ** 2 / den, 0.0)
        return out

    def _sample_emitters(self, u, u_tri, p, time):
        """Points on emissive triangles seen from ``p``: (wi, dist, radiance, solid-angle pdf
        without the selection probability)."""
        n = len(u)
        k = np.minimum(np.searchsorted(self.emit_cdf, u_tri * self.emit_cdf[-1], side="right"),
                       self.emit_tri.size - 1)
        tri = self.emit_tri[k]
        c = self.tri_corners(tri, time)
        su = np.sqrt(u[:, 0])
        b0 = 1.0 - su
        b1 = u[:, 1] * su
        q = c[:, 0] * b0[:, None] + c[:, 1] * b1[:, None] + c[:, 2] * (1.0 - b0 - b1)[:, None]
        nrm = np.cross(c[:, 1] - c[:, 0], c[:, 2] - c[:, 0])
        area2 = _norm(nrm)
        v = q - p
        dd = _norm(v)
        wi = v / np.where(dd > 0, dd, 1.0)[:, None]
        cos = np.abs(_dot(wi, nrm)) / np.where(area2 > 0, area2, 1.0)
        ok = (area2 > 0) & (dd > 0) & (cos > 1e-9) & np.isfinite(dd) & np.isfinite(area2)
        pdf = np.where(ok, self.emit_p[k] * dd * dd / np.where(ok, 0.5 * area2 * cos, 1.0), 0.0)
        rad = np.where(ok[:, None], self.scene.mat_emission[self.scene.tri_material[tri]].astype(np.float64), 0.0)
        wi = np.where(ok[:, None], wi, np.array([0.0, 0.0, 1.0]))
        return wi, np.where(ok, dd, 0.0), rad, pdf

    # ---- world ----
    def world_radiance(self, d: np.ndarray) -> np.ndarray:
        """World radiance (N, 3) arriving along -d for unit directions ``d`` (N, 3)."""
        out = np.broadcast_to(self.world_color, (len(d), 3)).copy()
        if self.world_tex >= 0 and len(d):
            uv = textures.direction_to_equirect(d)
            out *= textures.lookup(self.scene, np.full(len(d), self.world_tex), uv)
        return out

    def world_pdf(self, d: np.ndarray) -> np.ndarray:
        """Solid-angle density (N,) of sampling direction ``d`` from the world (selection included)."""
        p = self.prob[self.n]
        if p == 0 or self.env is None:
            return np.full(len(d), p / (4 * np.pi))
        e = self.env
        uv = textures.direction_to_equirect(d)
        i = np.clip((uv[:, 0] % 1.0 * e["w"]).astype(np.int64), 0, e["w"] - 1)
        j = np.clip(((1.0 - uv[:, 1]) * e["h"]).astype(np.int64), 0, e["h"] - 1)
        return p * e["density"][j * e["w"] + i]

    def _sample_world(self, u):
        n = len(u)
        if self.env is None:
            z = 1.0 - 2.0 * u[:, 0]
            r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
            phi = 2 * np.pi * u[:, 1]
            return np.stack([r * np.cos(phi), r * np.sin(phi), z], 1), np.full(n, 1 / (4 * np.pi))
        e = self.env
        k = np.minimum(np.searchsorted(e["cdf"], u[:, 0] * e["cdf"][-1], side="right"), len(e["prob"]) - 1)
        lo = e["cdf"][k] - e["prob"][k]
        fr = np.clip((u[:, 0] * e["cdf"][-1] - lo) / np.maximum(e["prob"][k], 1e-300), 0.0, 1.0)
        j, i = k // e["w"], k % e["w"]
        c0, c1 = e["cos_edges"][j], e["cos_edges"][j + 1]
        cos_t = c0 + (c1 - c0) * fr
        su = (i + u[:, 1]) / e["w"]
        phi = np.pi - 2.0 * np.pi * su
        s = np.sqrt(np.maximum(0.0, 1 - cos_t * cos_t))
        d = np.stack([s * np.cos(phi), s * np.sin(phi), cos_t], 1)
        return d, e["density"][k]


def _smooth_spot(lt, l, cos_axis):
    half, blend = lt.spot[l, 0], lt.spot[l, 1]
    cos_h = np.cos(half)
    span = (1.0 - cos_h) * blend
    soft = smoothstep((cos_axis - cos_h) / np.where(span > 0, span, 1.0))
    return np.where(span > 0, soft, (cos_axis > cos_h).astype(np.float64))


def _as_table(lights_or_scene) -> LightTable:
    return lights_or_scene if isinstance(lights_or_scene, LightTable) else LightTable(lights_or_scene)


def sample(lt: LightTable, p: np.ndarray, time: np.ndarray, u: np.ndarray, u_light: np.ndarray) -> LightSample:
    """Pick one light per row with ``u_light`` (N,) and sample a point/direction on it with ``u``
    (N, 2), as seen from world points ``p`` (N, 3) at shutter times ``time`` (N,).
    ``lt``: a LightTable (build it once per render) or a Scene (a table is built for this call)."""
    lt = _as_table(lt)
    n = len(p)
    light = np.full(n, -1, np.int64)
    if lt.cdf.size == 0 or lt.cdf[-1] <= 0 or n == 0:
        return LightSample(*_no_samples(n), light)
    if lt.single is not None:  # one entry can be picked: every row picks it
        pick, sel, one = None, np.full(n, lt.prob[lt.single]), lt.single
    else:
        x = u_light * lt.cdf[-1]
        pick = np.minimum(np.searchsorted(lt.cdf, x, side="right"), lt.n + 1)
        pick = np.where(lt.prob[pick] > 0, pick, np.argmax(lt.prob))
        sel = lt.prob[pick]
        one = int(pick[0])
    if one < lt.n and (pick is None or pick.min() == pick.max()) and _same_block(int(lt.type[one]), LIGHT_RECT):
        # one area light for every row (the common case): its table entries broadcast as (3,) vectors
        light[:] = one
        c, ex, ey, zn, A, _ = lt.geometry(one, time)
        return LightSample(*_sample_area(lt, one, p, u, sel, c, ex, ey, zn, A), np.zeros(n, bool), light)
    if pick is None:
        pick = np.full(n, one)
        x = u_light * lt.cdf[-1]
    world = pick == lt.n
    wi, dist, rad, pdf, delta = _no_samples(n)
    if np.any(world):
        r = np.flatnonzero(world)
        d, dens = lt._sample_world(u[r])
        wi[r], dist[r], rad[r], pdf[r] = d, np.inf, lt.world_radiance(d), sel[r] * dens
        light[r] = WORLD
    emit = pick == lt.n + 1
    if np.any(emit):
        r = np.flatnonzero(emit)
        frac = np.clip((x[r] - (lt.cdf[pick[r]] - sel[r])) / sel[r], 0.0, 1.0 - 1e-12)
        wi[r], dist[r], rad[r], dens = lt._sample_emitters(u[r], frac, p[r], time[r])
        pdf[r] = sel[r] * dens
        light[r] = EMITTERS
    rows = np.flatnonzero(~world & ~emit)
    if rows.size == 0:
        return LightSample(wi, dist, rad, pdf, delta, light)
    l = pick[rows]
    light[rows] = l
    full = rows.size == n
    pr, ur, sel_r = (p, u, sel) if full else (np.take(p, rows, axis=0), take_rows(u, rows), sel[rows])
    # one light for all these rows: its table entries broadcast as (3,) vectors
    one = int(l[0]) if l.min() == l.max() else None
    li = l if one is None else one
    c, ex_all, ey_all, zn_all, A_all, z_all = lt.geometry(li, time if full else time[rows])
    kind = lt.type[li]
    w_r = np.zeros((len(rows), 3))
    w_r[:, 2] = 1.0
    d_r = np.zeros(len(rows))
    L_r = np.zeros((len(rows), 3))
    pdf_r = np.zeros(len(rows))
    dl_r = np.zeros(len(rows), bool)

    for block in (LIGHT_RECT, LIGHT_POINT, LIGHT_SUN):  # loop over light kinds
        if one is not None:
            if not _same_block(int(kind), block):
                continue
            a = slice(None)
            take = _identity
        else:
            mask = _same_block(kind, block)
            if not np.any(mask):
                continue
            a = np.flatnonzero(mask)
            take = _identity if a.size == len(rows) else _rows_taker(a)
        lb, pa, ua, sa = take(li), take(pr), take(ur), take(sel_r)
        if block == LIGHT_RECT:
            w_r[a], d_r[a], L_r[a], pdf_r[a] = _sample_area(lt, lb, pa, ua, sa, take(c), take(ex_all),
                                                            take(ey_all), take(zn_all), take(A_all))
        elif block == LIGHT_POINT:
            w_r[a], d_r[a], L_r[a], pdf_r[a], dl_r[a] = _sample_point(lt, lb, pa, ua, sa, take(c),
                                                                      take(z_all))
        else:
            w_r[a], d_r[a], L_r[a], pdf_r[a], dl_r[a] = _sample_sun(lt, lb, ua, sa, take(z_all))

    if full:
        return LightSample(w_r, d_r, L_r, pdf_r, dl_r, light)
    put_rows(wi, rows, w_r)
    put_rows(rad, rows, L_r)
    dist[rows], pdf[rows], delta[rows] = d_r, pdf_r, dl_r
    return LightSample(wi, dist, rad, pdf, delta, light)


def _no_samples(n):
    """(wi (n, 3) +Z, dist, radiance, pdf, delta) of rows where nothing is sampled (pdf 0)."""
    wi = np.zeros((n, 3))
    wi[:, 2] = 1.0
    return wi, np.zeros(n), np.zeros((n, 3)), np.zeros(n), np.zeros(n, bool)


def _same_block(kind, block):
    """Light kinds sampled the same way: rect and disk (area), point and spot, sun."""
    if block == LIGHT_RECT:
        return (kind == LIGHT_RECT) | (kind == LIGHT_DISK)
    if block == LIGHT_POINT:
        return (kind == LIGHT_POINT) | (kind == LIGHT_SPOT)
    return kind == LIGHT_SUN


def _identity(x):
    return x


def _rows_taker(a):
    return lambda x: np.take(x, a, axis=0)


def _sample_area(lt, l, p, u, sel, c, ex, ey, zn, A):
    """Uniform points on rect/disk lights ``l`` (n,) int or one int (then c, ex, ey, zn (3,) and
    A scalar): (wi, dist, radiance, pdf) rows, pdf in solid angle with the selection ``sel``."""
    rect = lt.type[l] == LIGHT_RECT
    sx, sy = 2 * u[:, 0] - 1, 2 * u[:, 1] - 1
    if not np.all(rect):
        dx, dy = _concentric(u)
        sx, sy = np.where(rect, sx, dx), np.where(rect, sy, dy)
    if c.ndim == 1:  # one light: the point q - p by columns
        v = np.empty_like(p)
        col, tmp = np.empty(p.shape[0]), np.empty(p.shape[0])  # (reused: fresh arrays cost more)
        for i in range(3):  # loop over the three coordinates: (c + sx ex + sy ey) - p
            np.multiply(sx, ex[i], out=col)
            col += c[i]
            col += np.multiply(sy, ey[i], out=tmp)
            col -= p[:, i]
            v[:, i] = col
    else:
        v = (c + sx[:, None] * ex + sy[:, None] * ey) - p
    dd = _norm(v)
    wv = scale_rows(v, 1.0 / np.where(dd > 0, dd, 1.0), out=v)
    cos_l = _dotb(wv, zn)  # > 0: the point is on the emitting side (light emits along -zn)
    ok = (A > _TINY) & (dd > 0) & (cos_l > 1e-9) & np.isfinite(dd)
    # wv is finite; rows with pdf 0 are never used
    pdf = np.where(ok, sel * dd * dd / np.where(ok, A * cos_l, 1.0), 0.0)
    if c.ndim == 1:  # one light: its colour by columns, in v's layout
        rad = np.empty_like(v)
        for i in range(3):  # loop over the three colour channels
            np.multiply(ok, lt.color[l, i], out=rad[:, i])
        return wv, dd * ok, rad, pdf
    return wv, dd * ok, lt.color[l] * ok[:, None], pdf


def _sample_point(lt, l, p, u, sel, c, z):
    """Point and spot lights ``l`` (delta, or spheres sampled in their cone of directions):
    (wi, dist, radiance, pdf, delta) rows; shapes as ``_sample_area``."""
    radius = lt.size[l, 0]
    v = c - p
    dc = _norm(v)
    axis = v / np.where(dc > 0, dc, 1.0)[:, None]
    sphere = np.broadcast_to(radius > 0, dc.shape)
    inside = dc <= radius
    sin2 = np.where(sphere & ~inside, (radius / np.where(dc > 0, dc, 1.0)) ** 2, 0.0)
    cos_max = np.sqrt(np.maximum(0.0, 1.0 - sin2))
    omc = sin2 / (1.0 + cos_max)  # 1 - cos_max without cancellation
    dirs = np.where(sphere[:, None], _cone(axis, omc, u), axis)
    cos_t = _dot(dirs, axis)
    disc = radius ** 2 - dc ** 2 * np.maximum(0.0, 1.0 - cos_t ** 2)
    t_hit = np.where(sphere, dc * cos_t - np.sqrt(np.maximum(disc, 0.0)), dc)
    intensity = lt.color[l]
    spot = lt.type[l] == LIGHT_SPOT
    # cone factor of the ray's direction (Cycles: spot_light_attenuation of -D per sample)
    emit_axis = -z
    att = np.where(spot, _smooth_spot(lt, l, _dotb(-dirs, emit_axis)), 1.0)
    ok = (dc > 0) & np.isfinite(dc) & ~(sphere & inside) & (att > 0)
    ok_sph = ok & sphere & (omc > 0)
    ok_pt = ok & ~sphere
    L_sph = intensity / (np.pi * np.where(sphere, radius, 1.0) ** 2)[:, None]
    L_pt = intensity / np.where(dc > 0, dc * dc, 1.0)[:, None]
    L = np.where(ok_sph[:, None], L_sph, np.where(ok_pt[:, None], L_pt, 0.0)) * att[:, None]
    w = np.where((ok_sph | ok_pt)[:, None], dirs, np.array([0.0, 0.0, 1.0]))
    d = np.where(ok_sph | ok_pt, t_hit, 0.0)
    pdf = np.where(ok_sph, sel / (2 * np.pi * np.where(omc > 0, omc, 1.0)), np.where(ok_pt, sel, 0.0))
    return w, d, L, pdf, ok_pt


def _sample_sun(lt, l, u, sel, z):
    """Suns ``l`` (a delta direction, or a cone of half-angle angle / 2): (wi, dist, radiance,
    pdf, delta) rows; shapes as ``_sample_area``."""
    n = u.shape[0]
    half = np.broadcast_to(0.5 * lt.size[l, 0], (n,))
    to_sun = np.broadcast_to(z, (n, 3))
    cone = half > 0
    omc = 2.0 * np.sin(0.5 * half) ** 2
    w = np.where(cone[:, None], _cone(to_sun, omc, u), to_sun)
    sin2 = np.sin(half) ** 2
    L = lt.color[l] * np.where(cone, 1.0 / (np.pi * np.where(cone, sin2, 1.0)), 1.0)[:, None]
    pdf = np.where(cone, sel / (2 * np.pi * np.where(cone, omc, 1.0)), sel)
    return w, np.full(n, np.inf), L, pdf, ~cone


def hit_emission(lt: LightTable, org: np.ndarray, d: np.ndarray, time: np.ndarray, tmax: np.ndarray):
    """Radiance reaching ``org`` (N, 3) along -``d`` (N, 3 unit) from every area and sphere light
    crossed before distance ``tmax`` (N,) (inf: the ray escaped, then suns with an angle and the
    world count too). Lights do not occlude each other (Cycles). Returns a list with one
    entry per light that some row crossed: (mask (N,) bool, radiance (N, 3), pdf (N,) the solid-angle
    density with which ``sample`` would have produced that direction, selection included, t (N,)
    distance to the crossing, inf for suns and the world). ``lt``: a LightTable or a Scene."""
    lt = _as_table(lt)
    terms = []
    n = len(org)
    for l in range(lt.n):
        kind = lt.type[l]
        if lt.prob[l] <= 0 or (kind != LIGHT_RECT and kind != LIGHT_DISK and lt.size[l, 0] <= 0):
            continue  # not emitting, or a delta light (point/spot radius 0, sun angle 0)
        if lt.motion.static[l]:  # one frame, broadcast over the rows: (3,) vectors
            c, ax, ay, az = (v[0] for v in lt.frames(np.array([l]), np.zeros(1)))
        else:
            c, ax, ay, az = lt.frames(np.full(n, l), time)
        if kind == LIGHT_RECT or kind == LIGHT_DISK:
            ex = ax * (0.5 * lt.size[l, 0])
            ey = ay * (0.5 * lt.size[l, 1])
            nrm = np.cross(ex, ey)
            par = np.sqrt(_dotb(nrm, nrm))
            zn = nrm / np.where(par > _TINY, par, 1.0)[..., None]
            zn = zn * np.where(_dotb(zn, az) < 0, -1.0, 1.0)[..., None]
            den = _dotb(d, zn)  # > 0: travelling towards the emitting face
            front = den > 1e-9
            # dot products expanded (q = org + t d - c): no (N, 3) temporaries for a still light
            t = np.where(front, (_dotb(c, zn) - _dotb(org, zn)) / np.where(front, den, 1.0), -1.0)
            exx, eyy = _dotb(ex, ex), _dotb(ey, ey)
            s1 = (_dotb(org, ex) + t * _dotb(d, ex) - _dotb(c, ex)) / np.where(exx > 0, exx, 1.0)
            s2 = (_dotb(org, ey) + t * _dotb(d, ey) - _dotb(c, ey)) / np.where(eyy > 0, eyy, 1.0)
            inside = (np.abs(s1) <= 1) & (np.abs(s2) <= 1) if kind == LIGHT_RECT else (s1 * s1 + s2 * s2 <= 1)
            A = (4.0 if kind == LIGHT_RECT else np.pi) * par
            hit = front & inside & (t > 0) & (t < tmax) & (A > _TINY)
            if not np.any(hit):
                continue
            pdf = np.where(hit, lt.prob[l] * t * t / np.where(hit, A * den, 1.0), 0.0)
            terms.append((hit, np.broadcast_to(lt.color[l], (n, 3)), pdf, t))
        elif kind == LIGHT_POINT or kind == LIGHT_SPOT:
            r = lt.size[l, 0]
            oc = c - org
            dc2 = _dotb(oc, oc)
            b = _dotb(oc, d)
            disc = b * b - (dc2 - r * r)
            outside = dc2 > r * r
            t = b - np.sqrt(np.maximum(disc, 0.0))
            hit = outside & (disc >= 0) & (t > 0) & (t < tmax)
            if not np.any(hit):
                continue
            Le = np.broadcast_to(lt.color[l] / (np.pi * r * r), (n, 3))
            if kind == LIGHT_SPOT:
                # cone factor of the ray's direction (as in ``sample``)
                att = _smooth_spot(lt, np.full(n, l), _dotb(-d, _unitb(-az)))
                Le = Le * att[:, None]
            sin2 = np.where(outside, r * r / np.where(dc2 > 0, dc2, 1.0), 0.0)
            omc = sin2 / (1.0 + np.sqrt(np.maximum(0.0, 1.0 - sin2)))
            pdf = np.where(hit & (omc > 0), lt.prob[l] / (2 * np.pi * np.where(omc > 0, omc, 1.0)), 0.0)
            terms.append((hit, Le, pdf, t))
        else:  # sun with an angle
            half = 0.5 * lt.size[l, 0]
            hit = ~np.isfinite(tmax) & (_dotb(d, _unitb(az)) >= np.cos(half))
            if not np.any(hit):
                continue
            omc = 2.0 * np.sin(0.5 * half) ** 2
            Le = np.broadcast_to(lt.color[l] / (np.pi * np.sin(half) ** 2), (n, 3))
            terms.append((hit, Le, np.full(n, lt.prob[l] / (2 * np.pi * omc)), np.full(n, np.inf)))
    if lt.world_lit:
        esc = ~np.isfinite(tmax)
        if np.any(esc):
            Le = np.zeros((n, 3))
            Le[esc] = lt.world_radiance(d[esc])
            pdf = np.zeros(n)
            pdf[esc] = lt.world_pdf(d[esc])
            terms.append((esc, Le, pdf, np.full(n, np.inf)))
    return terms

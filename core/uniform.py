"""The uniform reference renderer: stratified camera samples, direct lighting with MIS.

Each camera sample follows lens -> first surface -> light (the paper's single-bounce setting, and
Cycles with max_bounces = 0): emission and the world seen by the camera ray, plus at the first hit
``light_samples`` light samples and one BSDF sample combined by the power heuristic. Lights are
invisible to camera rays but seen by BSDF rays (Cycles' defaults); emissive meshes are seen by both
and are light-sampled too (lights.LightTable's emitter entry), MIS-weighted like area lights. Delta
lights are reached by light sampling only and mirrors see lights by BSDF sampling only.

Passes (per pixel, over the samples that fall in it): Depth (H, W, 1) minimum camera-space depth in
metres (1e10 where every sample missed, as Cycles); Vector (H, W, 4) in Blender's convention
(measured on Cycles' Vector pass: (previous - current, current - next) screen positions in pixels,
y up), here over the open shutter: (p(0) - p(0.5), p(0.5) - p(1)) of the surface point seen;
Albedo (H, W, 3) mean BSDF colour (kd + ks);
Normal (H, W, 3) mean world shading normal. Misses contribute zero to Vector, Albedo and Normal.
"""
from __future__ import annotations

import os
import time as _time
from dataclasses import dataclass

import numpy as np

from . import geometry, lights, materials
from .accel import Accel
from .camera import Camera
from .geometry import take_rows
from .result import Result
from .sampling import stratified_samples
from .workers import in_order

SAMPLES_PER_CHUNK = 65536  # camera samples per chunk at 1 light sample (chunks are the unit of
#                            seeding: a fixed partition keeps renders reproducible); sized for two
#                            threads: fewer, longer NumPy calls leave the GIL free more of the time
#                            (bench scene, 2 threads: 1.45x the one-thread speed, 16384: 1.05x)
MISS_DEPTH = 1e10
FLOAT32_MAX = 3.0e38
_FAR = 1e30


class TraceContext:
    """Everything built once per render: camera, acceleration structure, light tables.

    scene: core.scene.Scene; settings: core.settings.RenderSettings (threads, light_samples);
    threads: ray-tracing threads per query if not ``settings.threads``."""

    def __init__(self, scene, settings, threads: int | None = None):
        self.scene = scene
        self.settings = settings
        self.camera = Camera(scene)
        threads = int(getattr(settings, "threads", 0)) if threads is None else threads
        self.accel = Accel(scene, threads=threads)
        self.motion = getattr(self.accel, "motion", None)
        self.lights = lights.LightTable(scene)
        self.light_samples = max(1, int(getattr(settings, "light_samples", 1)))
        self.has_emission = bool(np.any(scene.mat_emission > 0))
        self.dims = scene.active_dims()  # (scene properties that compare every key: once per render)
        self.has_motion = bool(scene.has_motion)
        self.warnings = list(getattr(self.accel, "warnings", []))


def _finite(x):
    return np.where(np.isfinite(x), x, 0.0)


def _positive(x) -> np.ndarray:
    """(N,) bool: some component of (N, 3) ``x`` is > 0 (column ops, no axis reduction)."""
    return (x[:, 0] > 0) | (x[:, 1] > 0) | (x[:, 2] > 0)


def trace(ctx: TraceContext, px, lens, time, rng, u_light=None, u_bsdf=None):
    """Radiance (N, 3) of camera samples and the first-hit Surface and camera ray directions.

    u_light (N, k', 3), u_bsdf (N, 3): the stratified light and BSDF random numbers of the
    samples (``sampling.Samples.light`` / ``.bsdf``); light samples beyond k' and missing
    arrays (None) draw from ``rng``."""
    out, (h, s, hits), d, _ = _trace_shading(ctx, px, lens, time, rng, u_light, u_bsdf)
    return out, s if h.size == len(out) else geometry.expand_surface(s, h, hits), d


def _trace_shading(ctx: TraceContext, px, lens, time, rng, u_light=None, u_bsdf=None):
    """As ``trace``, with the first hits as (h (H,) rows that hit, Surface of those rows, the
    accel.Hits), plus the materials.Shading of the rows h, or None."""
    scene, lt = ctx.scene, ctx.lights
    n = px.shape[0]
    time = np.broadcast_to(np.asarray(time, np.float64), (n,))
    org, d, tmax = ctx.camera.rays(px, lens, time, with_tmax=True)
    hits = ctx.accel.intersect(org, d, time, tmax)
    h, s = geometry.hit_surface(scene, hits, time, d, ctx.motion)
    out = np.zeros((n, 3))
    if lt.world_lit and h.size < n:
        m = np.flatnonzero(hits.tri < 0)
        geometry.put_rows(out, m, lt.world_radiance(np.take(d, m, axis=0)))
    if h.size == 0:
        return out, (h, s, hits), d, None
    if ctx.has_emission:
        geometry.add_rows(out, h, materials.emission(scene, s.material))
    sh = materials.prepare(scene, s, -(d if h.size == n else np.take(d, h, axis=0)))
    lit = np.flatnonzero(_positive(sh.kd) | _positive(sh.ks))
    if lit.size:
        rows = h[lit]
        def take(a):  # (rows are sorted and distinct: every row is the array itself)
            return a if a is None or rows.size == n else take_rows(a, rows)
        lo = _direct(ctx, s.rows(lit), _sub(sh, lit), take(time), rng, take(u_light), take(u_bsdf))
        if rows.size == n:
            out += lo
        else:
            geometry.add_rows(out, rows, lo)
    return out, (h, s, hits), d, sh


def _direct(ctx, s, sh, t, rng, u_light=None, u_bsdf=None):
    """Direct lighting (N, 3) at shading points ``s`` with shading state ``sh`` (light samples and
    one BSDF sample, power-heuristic MIS); random numbers from ``u_light`` (N, k', 3) and
    ``u_bsdf`` (N, 3) where given, else from ``rng``."""
    lt = ctx.lights
    n = t.shape[0]
    k = ctx.light_samples
    acc = np.zeros((n, 3), order="F")  # (column-major, as the shading arrays)
    if lt.cdf.size and lt.cdf[-1] > 0:
        for j in range(k):
            if u_light is not None and j < u_light.shape[1]:
                ls = lights.sample(lt, s.p, t, u_light[:, j, :2], u_light[:, j, 2])
            else:
                ls = lights.sample(lt, s.p, t, rng.random((n, 2)), rng.random(n))
            f, pb = materials.eval_shading(sh, ls.wi)
            contrib = f * ls.radiance
            use = (ls.pdf > 0) & _positive(contrib)
            if not np.any(use):
                continue
            r = np.flatnonzero(use)
            wi = take_rows(ls.wi, r)
            dist = ls.dist[r]
            pr = take_rows(s.p, r)
            org = s.spawn_rows(r, wi, pr)
            # shadow rays aim from the offset origin at the sampled point and stop short of it
            fin = np.isfinite(dist)
            if fin.all():  # points on lights only (no sun or world sample)
                target = geometry.scale_rows(wi, dist)
                target += pr
                seg = np.empty(org.shape)  # C-ordered, as org: shadow rays for Accel
                for c in range(3):  # loop over the three columns
                    np.subtract(target[:, c], org[:, c], out=seg[:, c])
            else:
                target = pr + wi * np.where(fin, dist, 0.0)[:, None]
                seg = np.where(fin[:, None], target - org, wi)
            seg_len = np.sqrt(geometry.dot_rows(seg, seg))
            inv = np.where(seg_len > 0, seg_len, 1.0)
            sdir = geometry.scale_rows(seg, np.divide(1.0, inv, out=inv), out=seg)  # (in place: seg is done)
            tmax = np.where(fin, seg_len - 2.0 * geometry.ray_offset(target), _FAR)
            blocked = ctx.accel.occluded(org, sdir, t[r], np.maximum(tmax, 0.0))
            pl = ls.pdf[r]
            kpl2 = (k * pl) ** 2
            w = np.where(ls.delta[r], 1.0, kpl2 / np.maximum(kpl2 + pb[r] ** 2, 1e-300))
            wl = w / (k * pl)  # finite (pl > 0): masked by a product, no branches
            wl *= ~blocked
            add = geometry.scale_rows(take_rows(contrib, r), wl)
            if j == 0:  # acc is still zero there
                geometry.put_rows(acc, r, add)
            else:
                geometry.add_rows(acc, r, add)
    # BSDF sample
    if u_bsdf is not None:
        wi, weight, pb, delta = materials.sample_shading(sh, u_bsdf[:, :2], u_bsdf[:, 2])
    else:
        wi, weight, pb, delta = materials.sample_shading(sh, rng.random((n, 2)), rng.random(n))
    use = _positive(weight)
    if np.any(use):
        r = np.flatnonzero(use)
        if not ctx.has_emission:
            # no emissive surface: find the lights first, then test only those crossings
            every = r.size == n
            wr, tr = (wi, t) if every else (take_rows(wi, r), t[r])
            org = s.spawn_rows(r, wr)
            for mask, le, pl, tl in lights.hit_emission(lt, org, wr, tr, np.full(r.size, np.inf)):
                m = np.flatnonzero(mask)
                reach = np.where(np.isfinite(tl[m]), tl[m] * (1.0 - 1e-6), _FAR)
                seen = ~ctx.accel.occluded(np.take(org, m, axis=0), take_rows(wr, m), tr[m], reach)
                m = m[seen]
                rm = r[m]
                kpl2 = (k * pl[m]) ** 2
                w = np.where(delta[rm], 1.0, pb[rm] ** 2 / np.maximum(pb[rm] ** 2 + kpl2, 1e-300))
                geometry.add_rows(acc, rm, take_rows(weight, rm) * le[m] * w[:, None])
            return acc
        wi, weight = take_rows(wi, r), take_rows(weight, r)
        pb, delta, tr = pb[r], delta[r], t[r]
        org = s.spawn_rows(r, wi)
        # emissive surfaces: the closest hit tells which emitter (if any) the ray sees
        hits = ctx.accel.intersect(org, wi, tr)
        tmax = np.where(hits.tri >= 0, hits.t, np.inf)
        got = np.flatnonzero(hits.tri >= 0)
        if got.size:
            tri = hits.tri[got]
            le = materials.emission(ctx.scene, ctx.scene.tri_material[tri])
            pl = lt.emitter_pdf(tri, wi[got], hits.t[got], tr[got])
            kpl2 = (k * pl) ** 2
            w = np.where(delta[got], 1.0, pb[got] ** 2 / np.maximum(pb[got] ** 2 + kpl2, 1e-300))
            geometry.add_rows(acc, r[got], take_rows(weight, got) * le * w[:, None])
        for mask, le, pl, _ in lights.hit_emission(lt, org, wi, tr, tmax):
            kpl2 = (k * pl) ** 2
            w = np.where(delta, 1.0, pb ** 2 / np.maximum(pb ** 2 + kpl2, 1e-300))
            geometry.add_rows(acc, r, np.where(mask[:, None], weight * le * w[:, None], 0.0))
    return acc


def _sub(sh, idx):
    if idx.size == sh.n.shape[0]:
        return sh
    return materials.Shading(**{f: take_rows(getattr(sh, f), idx) for f in sh.__dataclass_fields__})


def radiance(ctx: TraceContext, px, lens, time, rng, u_light=None, u_bsdf=None) -> np.ndarray:
    """Radiance estimates (N, 3) float64 of camera samples: px (N, 2) image coordinates (x right,
    y down), lens (N, 2) in [0, 1)^2, time (N,) shutter time; u_light (N, k', 3) / u_bsdf (N, 3)
    stratified light and BSDF random numbers (``sampling.Samples``), or None to draw them
    from the numpy Generator ``rng``. Non-finite estimates (never expected) are replaced by 0."""
    out, _, _ = trace(ctx, np.asarray(px, np.float64), np.asarray(lens, np.float64), time, rng, u_light, u_bsdf)
    return _finite(out)


def _region(scene, region):
    w, h = (int(v) for v in scene.resolution)
    if region is None:
        return 0, 0, w, h
    x0, y0, x1, y1 = (int(v) for v in region)
    x0, x1 = max(0, min(x0, w)), max(0, min(x1, w))
    y0, y1 = max(0, min(y0, h)), max(0, min(y1, h))
    if x1 <= x0 or y1 <= y0:
        raise ValueError(f"settings.region {tuple(region)} holds no pixel of the {w}x{h} image")
    return x0, y0, x1, y1


def chunk_pixels(pixels, spp: int, light_samples: int) -> list:
    """The fixed partition of a uniform render into chunks: (pixels (n,) int64, samples per pixel)
    pairs covering ``spp`` samples of each of ``pixels`` (P,), about SAMPLES_PER_CHUNK * 2 /
    (1 + light_samples) camera samples each (rays in a chunk: camera, BSDF and shadow rays). A
    pixel's samples come in passes of at most that many (huge spp still cancels promptly); each
    pass is cut into chunks of equal size (the last one smaller), an even number of them where
    the rounding allows, so two workers stay busy to the end (the partition does not depend on
    the thread count)."""
    budget = max(1, int(SAMPLES_PER_CHUNK * 2 / (1 + light_samples)))
    passes = [min(budget, spp - k) for k in range(0, spp, budget)]
    per_chunk = max(1, budget // passes[0])
    count = -(-len(pixels) // per_chunk)
    count += count % 2
    per_chunk = max(1, -(-len(pixels) // count))
    return [(pixels[i:i + per_chunk], c) for c in passes for i in range(0, len(pixels), per_chunk)]


def _row_order(y0: int, y1: int) -> np.ndarray:
    """(y1 - y0,) int64 rows y0..y1-1 ordered by the bit reversal of their offset (0, 1/2, 1/4,
    3/4, ... of the window): any run of consecutive rows spreads over the whole window, so chunks
    cut from it cost about the same (two workers finish together) and a cancelled render shows
    interlaced rows."""
    n = y1 - y0
    bits = max(1, (n - 1).bit_length())
    i = np.arange(n, dtype=np.int64)
    rev = np.zeros(n, np.int64)
    for b in range(bits):  # loop over the bits of the row offset
        rev |= ((i >> b) & 1) << (bits - 1 - b)
    return y0 + i[np.argsort(rev)]


@dataclass
class SampleChunk:
    """Per-sample values of one traced chunk: pixel (N,) flat pixel of each sample (grouped by
    pixel in the order listed), est (N, 3) radiance (non-finite replaced by 0), bad (count of
    those); of the hit samples (None when none hit): hit_pixel (H,), depth (H,) m, albedo (H, 3),
    normal (H, 3), hit_rows (H,) their sample rows; of the hit samples that can have motion (None
    without motion): vec_pixel (V,), vector (V, 4) px, vec_rows (V,) their sample rows."""

    pixel: np.ndarray
    est: np.ndarray
    bad: int
    hit_pixel: np.ndarray | None = None
    depth: np.ndarray | None = None
    albedo: np.ndarray | None = None
    normal: np.ndarray | None = None
    vec_pixel: np.ndarray | None = None
    vector: np.ndarray | None = None
    hit_rows: np.ndarray | None = None
    vec_rows: np.ndarray | None = None


def trace_chunk(ctx, key, counts, pixels) -> SampleChunk:
    """``counts`` (n,) stratified samples for each flat pixel of ``pixels`` (n,) over the scene's
    active dims, seeded by ``key`` (a tuple of ints), traced, with their pass values (the
    conventions of the module docstring). Runs in a worker thread: reads ``ctx`` only."""
    scene, cam = ctx.scene, ctx.camera
    rng = np.random.default_rng(np.random.SeedSequence(list(key)))
    smp = stratified_samples(counts, pixels, int(scene.resolution[0]), rng, ctx.dims,
                             scene.shutter_curve, ctx.light_samples)
    est, (hit, surf, _), _, sh = _trace_shading(ctx, smp.px, smp.lens, smp.time, rng, smp.light, smp.bsdf)
    fin = np.isfinite(est)
    bad = est.size - int(np.count_nonzero(fin))
    out = SampleChunk(pixel=smp.pixel, est=est if bad == 0 else np.where(fin, est, 0.0), bad=bad)
    if hit.size == 0:
        return out
    every = hit.size == len(smp)
    hp, th = (smp.pixel, smp.time) if every else (smp.pixel[hit], smp.time[hit])
    p = surf.p  # (the Surface of the hit rows)
    if cam.moving:
        dep = geometry.dot_rows(p - cam.position(th), cam.forward(th))
    else:
        dep = geometry.dot_rows(p - cam.position(np.zeros(1))[0], cam.forward(np.zeros(1))[0])
    out.hit_pixel, out.depth, out.hit_rows = hp, np.where(dep > 0, dep, MISS_DEPTH), hit
    out.albedo, out.normal = sh.kd + sh.ks, surf.ns  # albedo as materials.albedo
    if ctx.has_motion:
        v = surf.velocity
        # a still camera sees still points at the same place all shutter long: only moving
        # points can have a non-zero vector
        m = np.flatnonzero(_positive(np.abs(v))) if not cam.moving else np.arange(hit.size)
        v, p, tm = take_rows(v, m), take_rows(p, m), th[m]
        # the points at shutter times 0, 0.5 and 1, projected in one call (rows stacked)
        q, _ = cam.project(np.concatenate([p - v * tm[:, None], p + v * (0.5 - tm)[:, None],
                                           p + v * (1.0 - tm)[:, None]]),
                           np.repeat(np.array([0.0, 0.5, 1.0]), m.size))
        q0, qc, q1 = q[:m.size], q[m.size:2 * m.size], q[2 * m.size:]
        mv = np.concatenate([q0 - qc, qc - q1], axis=1) * np.array([1.0, -1.0, 1.0, -1.0])
        out.vec_pixel, out.vector, out.vec_rows = hp[m], _finite(mv), hit[m]
    return out




class PassSums:
    """Per-pixel sums of the Depth, Vector, Albedo and Normal passes and sample counts over
    SampleChunks, for ``npx`` pixels (the module docstring's conventions: box filter per pixel);
    with ``albedo_squares``, also the albedo's squares (``albedo_sq``, for ``albedo_moments``)."""

    def __init__(self, npx, albedo_squares: bool = False):
        self.count = np.zeros(npx)
        self.depth = np.full(npx, MISS_DEPTH)
        self.albedo = np.zeros((npx, 3))
        self.albedo_sq = np.zeros((npx, 3)) if albedo_squares else None
        self.normal = np.zeros((npx, 3))
        self.vector = np.zeros((npx, 4))

    def add(self, c: SampleChunk, pixels=None, spp: int = 0) -> None:
        """Accumulate chunk ``c``: given its distinct ``pixels`` (P,) with ``spp`` samples each
        (c.pixel their repeat, a uniform chunk), per pixel of the chunk; else (an adaptive chunk)
        its samples grouped by pixel in ascending order run by run, others binned over the
        chunk's span of pixels. (Runs: helicopter 320x180, 64 spp, one thread, 57 adaptive chunks
        0.136 -> 0.058 s; a bincount over 3 columns costs 8 x a run's reduceat.)"""
        if c.pixel.size == 0:
            return
        if pixels is not None and spp > 0:
            self._add_regular(c, pixels, spp)
            return
        runs = ascending_runs(c.pixel)
        if runs is not None:   # (so are its hits' and vector samples' pixels, subsequences of it)
            self.count[runs[0]] += np.diff(np.append(runs[1], c.pixel.size))
            self._add_runs(c, ascending_runs(c.hit_pixel), ascending_runs(c.vec_pixel))
            return
        lo = int(c.pixel.min())
        size = int(c.pixel.max()) + 1 - lo
        span = slice(lo, lo + size)
        self.count[span] += np.bincount(c.pixel - lo, None, size)
        if c.hit_pixel is not None:
            np.minimum.at(self.depth, c.hit_pixel, c.depth)
            bins = {}
            self.albedo[span] += _bin_rows(c.hit_pixel - lo, c.albedo, size, bins)
            if self.albedo_sq is not None:
                self.albedo_sq[span] += _bin_rows(c.hit_pixel - lo, c.albedo * c.albedo, size, bins)
            self.normal[span] += _bin_rows(c.hit_pixel - lo, c.normal, size, bins)
        if c.vec_pixel is not None:
            self.vector[span] += _bin_rows(c.vec_pixel - lo, c.vector, size, {})

    def _add_runs(self, c: SampleChunk, hits, vec) -> None:
        """Add the hit samples of ``c`` in runs, ``hits`` = (their distinct pixels, the runs' first
        rows) or None (no hits), and its vector samples in runs ``vec`` likewise."""
        if hits is not None:
            px, starts = hits
            self.depth[px] = np.minimum(self.depth[px], np.minimum.reduceat(c.depth, starts))
            geometry.add_rows(self.albedo, px, np.add.reduceat(c.albedo, starts, axis=0))
            if self.albedo_sq is not None:
                geometry.add_rows(self.albedo_sq, px, np.add.reduceat(c.albedo * c.albedo, starts, axis=0))
            geometry.add_rows(self.normal, px, np.add.reduceat(c.normal, starts, axis=0))
        if vec is not None:
            geometry.add_rows(self.vector, vec[0], np.add.reduceat(c.vector, vec[1], axis=0))

    def _add_regular(self, c: SampleChunk, pixels, spp: int) -> None:
        self.count[pixels] += spp

        def runs(rows):  # the runs of the samples ``rows`` by pixel (rows // spp: chunk-local pixels)
            got = None if rows is None else ascending_runs(rows // spp)
            return None if got is None else (pixels[got[0]], got[1])
        self._add_runs(c, runs(c.hit_rows), runs(c.vec_rows))

    def albedo_moments(self) -> tuple[np.ndarray, np.ndarray]:
        """(NPX, 3) mean and per-sample variance of the albedo within each pixel, over all its
        samples (misses count as albedo 0, as in the pass; ``sample_moments``); needs
        ``albedo_squares``."""
        return sample_moments(self.albedo, self.albedo_sq, self.count)

    def result(self, w, h, done) -> dict:
        """The passes (H, W, C) float32; Depth 0 outside the ``done`` (NPX,) pixels."""
        inv = np.where(self.count > 0, 1.0 / np.maximum(self.count, 1), 0.0)
        return {
            "Depth": finite32(self.depth, done).reshape(h, w, 1),
            "Vector": finite32(self.vector, inv).reshape(h, w, 4),
            "Albedo": finite32(self.albedo, inv).reshape(h, w, 3),
            "Normal": finite32(self.normal, inv).reshape(h, w, 3),
        }


def sample_moments(sums, squares, counts):
    """Per-pixel mean and unbiased per-sample variance (P, C) from the sums and the sums of
    squares (P, C) of ``counts`` (P,) samples each (variance 0 below two samples)."""
    n = np.maximum(counts, 1.0)[:, None]
    mean = sums / n
    return mean, np.maximum(squares / n - mean * mean, 0.0) * (n / np.maximum(n - 1.0, 1.0))


def ascending_runs(key):
    """(distinct keys (R,), first index of each run (R,)) of ``key`` (n,) ints whose equal values
    come in runs of ascending keys; None if they do not (or ``key`` is None or empty)."""
    if key is None or key.size == 0:
        return None
    new = np.empty(key.size, bool)
    new[0] = True
    np.not_equal(key[1:], key[:-1], out=new[1:])
    starts = np.flatnonzero(new)
    keys = key[starts]
    return (keys, starts) if np.all(keys[1:] > keys[:-1]) else None


def _bin_rows(pixel, x, size, bins) -> np.ndarray:
    """(size, k) per-pixel sums of the rows of ``x`` (n, k) falling in pixels ``pixel`` (n,) of
    [0, size): the components binned together in one bincount (bin k p + j of C-ordered rows,
    bin size j + p of column-major ones, which are then read without a copy), each bin's values
    added in sample order as per column. ``bins``: a dict caching the bin indices per layout
    and width for further arrays of the same samples."""
    k = x.shape[1]
    rows = x.flags.c_contiguous or not x.flags.f_contiguous
    at = bins.get((rows, k))
    if at is None:
        at = bins[(rows, k)] = ((pixel[:, None] * k + np.arange(k)).reshape(-1) if rows
                                else (np.arange(k)[:, None] * size + pixel).reshape(-1))
    if rows:
        return np.bincount(at, x.reshape(-1), k * size).reshape(size, k)
    return np.bincount(at, x.T.reshape(-1), k * size).reshape(k, size).T


def finite32(x, scale=None) -> np.ndarray:
    """float32 copy of ``x`` with NaN -> 0 and magnitudes clipped to the float32 range; with
    ``scale`` (R,), of ``x`` as R rows each times its scale (a NaN or inf times 0 is then 0). In
    pieces of about FINITE32_CHUNK values: whole-image float64 temporaries are fresh pages from
    the kernel (docs/math.md, tenth session; at 2560x1440 most of the passes' assembly was the
    kernel's page faults, thirteenth session)."""
    x = np.asarray(x)
    out = np.empty(x.shape, np.float32)
    if scale is None:
        src, dst, sc = x.reshape(-1, 1), out.reshape(-1, 1), None
    else:
        sc = np.asarray(scale, np.float64).reshape(-1, 1)
        src, dst = x.reshape(sc.shape[0], -1), out.reshape(sc.shape[0], -1)
    rows = max(1, FINITE32_CHUNK // max(src.shape[1], 1))
    for a in range(0, src.shape[0], rows):
        if sc is None:
            c = np.minimum(src[a:a + rows], FLOAT32_MAX, dtype=np.float64)   # (NaN stays NaN)
        else:
            with np.errstate(invalid="ignore"):     # (inf x 0: NaN, set to 0 below)
                c = np.multiply(src[a:a + rows], sc[a:a + rows])
            np.minimum(c, FLOAT32_MAX, out=c)
        np.maximum(c, -FLOAT32_MAX, out=c)
        np.copyto(c, 0.0, where=np.isnan(c))
        dst[a:a + rows] = c
    return out


FINITE32_CHUNK = 1 << 16


def render_uniform(scene, settings, progress, cancel) -> Result:
    """Render ``scene`` with ``settings.spp`` stratified samples per pixel (box filter: a sample
    counts for the pixel it falls in) over ``settings.region`` (other pixels stay zero).
    ``progress(stage, fraction)`` is called per chunk, ``cancel()`` before each chunk; a
    cancelled render returns the pixels done so far with ``Result.cancelled`` set. With more
    than one thread (``settings.threads``, 0 = one per core), two chunks are traced at once,
    each with half the ray-tracing threads (one's NumPy work overlaps the other's ray casting);
    they are accumulated in chunk order, so the image does not depend on the number of threads."""
    t_start = _time.perf_counter()
    progress = progress or (lambda stage, fraction: None)
    cancel = cancel or (lambda: False)
    w, h = (int(v) for v in scene.resolution)
    x0, y0, x1, y1 = _region(scene, settings.region)
    progress("setup", 0.0)
    threads = int(settings.threads) if settings.threads and settings.threads > 0 else (os.cpu_count() or 1)
    workers = min(2, threads)  # chunks traced at once, each query with its share of the threads
    ctx = TraceContext(scene, settings, threads=max(1, threads // workers))
    t_setup = _time.perf_counter() - t_start
    pixels = (_row_order(y0, y1)[:, None] * w + np.arange(x0, x1)).reshape(-1)
    spp = int(settings.spp)
    chunks = chunk_pixels(pixels, spp, ctx.light_samples)
    npx = w * h
    rgb = np.zeros((npx, 3))
    sums = PassSums(npx)
    done = np.zeros(npx, bool)
    samples = 0
    bad = 0
    jobs = (((chunk, chunk_spp), (lambda ci=ci, chunk=chunk, n=chunk_spp:
                                   trace_chunk(ctx, (int(settings.seed), ci), np.full(len(chunk), n), chunk)))
            for ci, (chunk, chunk_spp) in enumerate(chunks))
    consumed = 0
    for (chunk, spp_c), c in in_order(jobs, workers, cancel, "covblur-uniform"):
        bad += c.bad
        if spp_c <= 16:  # the pixel's samples (grouped by pixel) one after the other, as
            per = c.est.reshape(len(chunk), spp_c, 3)  # bincount adds them, on (P, spp, 3)
            tot = per[:, 0].copy()
            for j in range(1, spp_c):  # loop over the samples of a pixel (a few)
                tot += per[:, j]
            geometry.add_rows(rgb, chunk, tot)  # (a pixel's rows are distinct)
        else:  # sums over the chunk's span of pixels, not the whole image
            lo = int(chunk.min())
            size = int(chunk.max()) + 1 - lo
            for k in range(3):
                rgb[lo:lo + size, k] += np.bincount(c.pixel - lo, c.est[:, k], size)
        sums.add(c, chunk, spp_c)
        done[chunk] = True
        samples += len(c.pixel)
        consumed += 1
        progress("render", consumed / len(chunks))
    cancelled = consumed < len(chunks)
    ctx.accel.close()
    inv = np.where(sums.count > 0, 1.0 / np.maximum(sums.count, 1), 0.0)
    image = np.zeros((h, w, 4), np.float32)
    image[..., :3] = (rgb * inv[:, None]).reshape(h, w, 3)
    image[..., 3] = done.reshape(h, w)
    passes = sums.result(w, h, done)
    stats = {"setup": t_setup, "render": _time.perf_counter() - t_start - t_setup, "samples": samples,
             "nonfinite_samples": bad}
    warnings = list(ctx.warnings)
    if bad:
        warnings.append(f"{bad} non-finite radiance values were replaced by 0")
    return Result(image=image, passes=passes, stats=stats, cancelled=cancelled, warnings=warnings)

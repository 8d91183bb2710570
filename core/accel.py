"""Ray casting with motion through embreex: closest-hit and any-hit queries with per-ray time.

Geometry is split by how it moves over the shutter:
- still objects (transform and vertices equal at every key): one BVH in world space;
- rigidly moving objects (vertices still, transform varying): one BVH per object in object space;
  each ray is moved into it by the inverse of the object's transform interpolated at the ray's
  time (``geometry.MotionKeys``, as the camera and Cycles), which is exact for the interpolated
  motion. The direction is not renormalised, so hit distances are world distances. Rays are first
  culled against a world box holding the object over the whole shutter (``_swept_box``);
- deforming objects (vertex keys varying): time-sliced BVHs in world space. Each key interval is
  cut into enough slices that the geometry moves by at most ~2% of its size per slice (at most
  ``max_slices`` slices per object); a slice holds the geometry at its centre time and answers the
  rays whose time falls in it. This approximation (geometry frozen within a slice, error at most
  half a slice of motion) is the only one in this module; ``geometry.surface`` then places the
  hit point on the surface at the ray's exact time from the slice's barycentrics.
Triangles with non-finite vertices, or zero area at every key, are dropped with a message in
``Accel.warnings``. embreex releases the GIL, so each batch is split over a thread pool.
The box cull of moving groups is conservative: the boxes are padded for the float32 rounding of the
rays and of embree's arithmetic (``_RaySlabs``), so a culled ray cannot hit, and the surviving rays
are cast exactly as without the cull.
"""
from __future__ import annotations

import os
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
from embreex.mesh_construction import TriangleMesh
from embreex.rtcore_scene import EmbreeScene

from .geometry import MotionKeys, TriangleTable, apply

_T_MAX32 = np.float32(1e37)  # embree's "no limit"
_MIN_CHUNK = 8192            # rays per thread below which a batch is not split
_SLICE_MOTION = 0.02         # fraction of an object's size a deforming slice may move
# box padding per unit of coordinate magnitude (of the rays and the box): ~170 float32 ulps, far
# above the rounding of rays to float32 and of embree's float32 intersection arithmetic
_F32_PAD = 1e-5
_F32_RANGE = 1e18            # coordinates below which the box culls run in float32
_F32_MIN_DIR = 1e-10         # shortest direction for the float32 box culls
_CULL_BLOCK = 1 << 16        # bytes per array of a box cull's blocks of rays (temporaries stay in cache)
_BOX_SAMPLES = 256           # transform samples per key segment for a rigid object's swept box
_BOX_POINTS = 64             # more vertices than this: the swept box of the local box's corners


@dataclass
class Hits:
    """Closest hits of N rays: t (N,) float64 distance along the ray's direction (inf = miss),
    tri (N,) int64 scene triangle index (-1 = miss), u, v (N,) float64 barycentrics with
    p = (1 - u - v) p0 + u p1 + v p2 at the ray's time."""

    t: np.ndarray
    tri: np.ndarray
    u: np.ndarray
    v: np.ndarray
    triangles: TriangleTable | None = None  # surface data of the triangles ``tri`` indexes

    @property
    def hit(self) -> np.ndarray:
        return self.tri >= 0


@dataclass
class _Group:
    """One or several BVHs answering a subset of rays."""

    kind: str                       # "static", "rigid" or "deform"
    bvhs: list                      # EmbreeScene per slice (one for static/rigid)
    tri_map: np.ndarray             # (T_group,) local primitive -> scene triangle index
    obj: int = -1                   # object index (rigid, deform)
    slice_edges: np.ndarray | None = None  # (S+1,) shutter times bounding the slices (deform)
    lo: np.ndarray | None = None           # (3,) world box holding the object over the shutter
    hi: np.ndarray | None = None
    mag: float = 0.0                       # coordinate magnitude of the box and the transform's origin
    cond: float = 1.0                      # condition number of a rigid object's scale (its local
    n_slices: int = 1                      # frame's rounding, seen in the world, is this much larger)


class Accel:
    """BVHs over ``scene``'s triangles. threads: worker threads (0 = one per core); max_slices:
    cap on time slices per deforming object. Attributes: warnings (list of str), motion
    (MotionKeys of the object transforms, shared with ``geometry.surface``), triangles
    (geometry.TriangleTable, passed to ``geometry.surface`` with the hits), groups."""

    def __init__(self, scene, threads: int = 0, max_slices: int = 64):
        self.threads = int(threads) if threads and threads > 0 else (os.cpu_count() or 1)
        self.warnings: list[str] = []
        self.groups: list[_Group] = []
        self._pool = None
        self._pool_lock = threading.Lock()
        m = scene.motion_keys
        n_obj = int(scene.object_xform.shape[0])
        self.motion = MotionKeys(scene.object_xform) if n_obj else None
        self.triangles = TriangleTable(scene, self.motion)
        if scene.n_triangles == 0:
            return
        pos = scene.positions                                # (M, V, 3) float32 object space
        tv = scene.tri_vertices.astype(np.int64)
        finite_v = np.isfinite(pos).all(axis=(0, 2))                      # (V,)
        finite = finite_v[tv].all(axis=1)                                 # (T,)
        tri_obj = scene.tri_object.astype(np.int64)
        names = scene.object_names
        n_bad = np.bincount(tri_obj[~finite], minlength=n_obj)
        for o in np.flatnonzero(n_bad):
            self.warnings.append(f"object '{names[o]}': dropped {n_bad[o]} triangle(s) with non-finite vertices")
        obj_xs = self.motion.static                                       # (O,) transform still
        moving_v = (pos != pos[:1]).any(axis=(0, 2)) & finite_v           # (V,) vertex keys vary
        moving_verts = moving_v[tv].any(axis=1) & finite                  # (T,)
        obj_deform = np.bincount(tri_obj, weights=moving_verts, minlength=n_obj) > 0

        first, last = _object_ranges(tri_obj, n_obj)
        static_world = []
        static_ids = []
        for o in range(n_obj):  # loop over objects (BVH construction), not rays
            ids = np.arange(first[o], last[o])
            if ids.size == 0:
                continue
            ids = ids[finite[ids]]
            if obj_deform[o] and m > 1:
                self._add_deforming(o, ids, pos[:, tv[ids]].astype(np.float64), max_slices, names[o])
                continue
            local = pos[0][tv[ids]].astype(np.float64)                    # (t, 3, 3)
            if obj_xs[o]:
                a, b = self.motion.keys[o, 0, :3, :3], self.motion.keys[o, 0, :3, 3]
                world = (np.einsum("ij,tcj->tci", a, local) + b).astype(np.float32)
                keep = _nonzero_area(world)
                static_world.append(world[keep])
                static_ids.append(ids[keep])
                self._note_degenerate(names[o], int((~keep).sum()))
            else:
                local32 = local.astype(np.float32)
                keep = _nonzero_area(local32)
                self._note_degenerate(names[o], int((~keep).sum()))
                if keep.any():
                    self._add_rigid(o, ids[keep], local32[keep])
        if static_ids and sum(len(i) for i in static_ids):
            world = np.concatenate(static_world)
            self.groups.insert(0, _Group("static", [_bvh(world)], np.concatenate(static_ids)))

    # ---- construction -------------------------------------------------------------------
    def _note_degenerate(self, name, count):
        if count:
            self.warnings.append(f"object '{name}': dropped {count} zero-area triangle(s)")

    def _add_rigid(self, o, ids, local32):
        lo, hi, mag, cond = _swept_box(self.motion, o, local32)
        self.groups.append(_Group("rigid", [_bvh(local32)], ids, obj=o, lo=lo, hi=hi, mag=mag, cond=cond))

    def _add_deforming(self, o, ids, local_keys, max_slices, name):
        """local_keys (M, t, 3, 3) object-space corners per key of object o's triangles."""
        m = local_keys.shape[0]
        key_t = np.arange(m) / (m - 1)
        world_keys = np.stack([self._world(o, local_keys[k], key_t[k]) for k in range(m)])
        degenerate = np.all(~np.stack([_nonzero_area(w.astype(np.float32)) for w in world_keys]), axis=0)
        self._note_degenerate(name, int(degenerate.sum()))
        keep = ~degenerate
        if not keep.any():
            return
        ids, local_keys, world_keys = ids[keep], local_keys[:, keep], world_keys[:, keep]
        pts = world_keys.reshape(m, -1, 3)
        size = max(float(np.max(np.ptp(pts.reshape(-1, 3), axis=0))), 1e-30)
        per = max(1, max_slices // (m - 1))
        edges = [0.0]
        for k in range(m - 1):  # loop over key intervals
            disp = float(np.max(np.linalg.norm(pts[k + 1] - pts[k], axis=1)))
            n = int(np.clip(np.ceil(disp / (_SLICE_MOTION * size)), 1, per))
            edges += list(key_t[k] + (key_t[k + 1] - key_t[k]) * np.arange(1, n + 1) / n)
        edges = np.array(edges)
        edges[-1] = 1.0
        bvhs, lo_all, hi_all = [], np.full(3, np.inf), np.full(3, -np.inf)
        for lo, hi in zip(edges[:-1], edges[1:]):  # loop over slices
            c = 0.5 * (lo + hi)
            seg = min(int(np.floor(c * (m - 1))), m - 2)
            f = c * (m - 1) - seg
            local = local_keys[seg] + f * (local_keys[seg + 1] - local_keys[seg])
            world32 = self._world(o, local, c).astype(np.float32)
            bvhs.append(_bvh(world32))
            lo_all = np.minimum(lo_all, world32.reshape(-1, 3).min(0))
            hi_all = np.maximum(hi_all, world32.reshape(-1, 3).max(0))
        mag = float(max(np.max(np.abs(lo_all)), np.max(np.abs(hi_all))))
        self.groups.append(_Group("deform", bvhs, ids, obj=o, slice_edges=edges, n_slices=len(bvhs),
                                  lo=lo_all.astype(np.float64), hi=hi_all.astype(np.float64), mag=mag))

    def _world(self, o, local, t):
        a, b = self.motion.at(np.array([t]), np.array([o]))
        return np.einsum("ij,tcj->tci", a[0], local) + b[0]

    # ---- queries ------------------------------------------------------------------------
    def intersect(self, org, dir, time, tmax=None) -> Hits:
        """Closest hits of rays org (N, 3), dir (N, 3) (world, any non-zero length; t is in
        units of |dir|) at shutter times ``time`` (N,) (or a scalar), up to ``tmax`` (N,) or
        scalar (None = unlimited). Rays with non-finite or zero components miss."""
        org, dir, time, limit, valid, dd = self._prepare(org, dir, time, tmax)
        rays = self._query_rays(org, dir, time, valid, dd)
        n = org.shape[0]
        best = np.where(valid, limit, 0.0)
        tri = np.full(n, -1, np.int64)
        u = np.zeros(n)
        v = np.zeros(n)
        for g in self.groups:
            for (s, ids), o_l, d_l in self._rays_for(g, rays, best, valid):
                every = ids.size == n  # (the rays are distinct: all of them, in order)
                res = self._run(g.bvhs[s], o_l, d_l, best if every else best[ids], "INTERSECT")
                prim = res["primID"]
                hit = prim >= 0
                if every:  # (masked copies: no gather and scatter of the rows)
                    np.copyto(best, res["tfar"], where=hit)
                    np.copyto(tri, np.take(g.tri_map, prim), where=hit)
                    np.copyto(u, res["u"], where=hit)
                    np.copyto(v, res["v"], where=hit)
                    continue
                idx = ids[hit]
                best[idx] = res["tfar"][hit]
                tri[idx] = g.tri_map[prim[hit]]
                u[idx] = res["u"][hit]
                v[idx] = res["v"][hit]
        t = np.where(tri >= 0, best, np.inf)
        return Hits(t=t, tri=tri, u=u, v=v, triangles=self.triangles)

    def occluded(self, org, dir, time, tmax) -> np.ndarray:
        """(N,) bool: any hit at distance in (0, tmax) (units of |dir|) for rays org (N, 3),
        dir (N, 3) world space at shutter times ``time`` (N,). Shorten tmax by the offset at
        the far end when the target is itself geometry."""
        org, dir, time, limit, valid, dd = self._prepare(org, dir, time, tmax)
        rays = self._query_rays(org, dir, time, valid, dd)
        blocked = np.zeros(org.shape[0], bool)
        for g in self.groups:
            active = valid & ~blocked
            if not active.any():
                break
            for (s, ids), o_l, d_l in self._rays_for(g, rays, limit, active):
                res = self._run(g.bvhs[s], o_l, d_l, limit[ids], "OCCLUDED")
                blocked[ids[res >= 0]] = True
        return blocked

    def _prepare(self, org, dir, time, tmax):
        """(org, dir, time, limit, valid, |dir|^2) of a query; ``time`` (N,) is clipped to the
        shutter and ``limit`` (N,) to embree's limit, and neither is used for the rays that are
        not valid (not cast)."""
        org = np.asarray(org, np.float64).reshape(-1, 3)
        dir = np.asarray(dir, np.float64).reshape(-1, 3)
        n = org.shape[0]
        time = np.broadcast_to(np.asarray(time, np.float64), (n,))
        timed = time == time  # (not NaN; +-inf are clipped to the shutter's ends)
        time = np.fmax(np.fmin(time, 1.0), 0.0)  # (NaN: 1, for rays that are not valid)
        dd = dir[:, 0] * dir[:, 0]  # |dir|^2, column by column
        tmp = dir[:, 1] * dir[:, 1]
        dd += tmp
        dd += np.multiply(dir[:, 2], dir[:, 2], out=tmp)
        valid = np.isfinite(org[:, 0] + org[:, 1] + org[:, 2]) & np.isfinite(dd) & (dd > 0) & timed
        if tmax is None:
            limit = np.full(n, float(_T_MAX32))
        else:
            limit = np.broadcast_to(np.asarray(tmax, np.float64), (n,))
            valid &= limit > 0  # (False for NaN)
            limit = np.fmin(limit, float(_T_MAX32))
        return org, dir, time, limit, valid, dd

    def _query_rays(self, org, dir, time, valid, dd) -> "_QueryRays":
        """The query's rays in float64 and float32 (as embree takes world rays), with the
        _RaySlabs of the box culls if a group moves (dd (N,): |dir|^2)."""
        with np.errstate(over="ignore"):  # (coordinates beyond float32's range: inf, as before)
            org32, dir32 = org.astype(np.float32), dir.astype(np.float32)
        moving = [g.mag for g in self.groups if g.kind != "static"]
        slabs = _RaySlabs(org, dir, org32, dir32, valid, dd, max(moving)) if moving else None
        return _QueryRays(org, dir, time, org32, dir32, slabs)

    def _rays_for(self, g, q, limit, active):
        """Yield ((bvh index, ray ids), org, dir) batches of the rays of query ``q`` (_QueryRays)
        group g must see (world rays in float32, rigid objects' local rays in float64)."""
        if g.kind == "static":
            if active.all():
                yield (0, np.arange(active.size)), q.org32, q.dir32
                return
            ids = np.flatnonzero(active)
            if ids.size:
                yield (0, ids), np.take(q.org32, ids, axis=0), np.take(q.dir32, ids, axis=0)
            return
        ids = q.slabs.cull(g, limit, active)
        if ids.size == 0:
            return
        if g.kind == "deform":
            sl = np.clip(np.searchsorted(g.slice_edges, q.time[ids], side="right") - 1, 0, g.n_slices - 1)
            order = np.argsort(sl, kind="stable")
            ids, sl = ids[order], sl[order]
            bounds = np.searchsorted(sl, np.arange(g.n_slices + 1))
            for s in range(g.n_slices):  # loop over slices
                part = ids[bounds[s]:bounds[s + 1]]
                if part.size:
                    yield (s, part), np.take(q.org32, part, axis=0), np.take(q.dir32, part, axis=0)
            return
        parts = [ids]
        if self.motion.m > 2:  # one batch per key segment: to_local then maps each in one piece
            seg, _ = self.motion.segment(q.time[ids])
            if seg.min() != seg.max():
                order = np.argsort(seg.astype(np.int16), kind="stable")
                bounds = np.searchsorted(seg[order], np.arange(self.motion.m))
                parts = [p for p in np.split(ids[order], bounds[1:-1]) if p.size]
        for part in parts:  # loop over key segments
            o_l, d_l = self.motion.to_local(q.time[part], g.obj, np.take(q.org, part, axis=0),
                                            np.take(q.dir, part, axis=0))
            yield (0, part), o_l, d_l

    def _run(self, bvh, org, dir, tmax, query):
        org32 = np.ascontiguousarray(org, np.float32)
        dir32 = np.ascontiguousarray(dir, np.float32)
        t32 = tmax.astype(np.float32)
        # round down: the float32 just below for the values rounded up (t32 is finite and >= 0,
        # and > 0 wherever it rounded up, so one step down is one less in its bit pattern)
        t32.view(np.int32)[...] -= t32 > tmax
        n = org32.shape[0]
        chunks = min(self.threads, max(1, n // _MIN_CHUNK))
        output = 1 if query == "INTERSECT" else 0
        if chunks == 1:
            return bvh.run(org32, dir32, dists=t32, query=query, output=output)
        edges = np.linspace(0, n, chunks + 1).astype(int)
        parts = [slice(a, b) for a, b in zip(edges[:-1], edges[1:])]
        with self._pool_lock:  # queries may come from several threads at once
            if self._pool is None:
                self._pool = ThreadPoolExecutor(self.threads, thread_name_prefix="covblur-accel")
            pool = self._pool
        res = list(pool.map(lambda s: bvh.run(org32[s], dir32[s], dists=t32[s], query=query,
                                                     output=output), parts))
        if output:
            return {k: np.concatenate([r[k] for r in res]) for k in ("primID", "tfar", "u", "v")}
        return np.concatenate(res)

    def close(self):
        """Stop the worker threads (the Accel stays usable; threads restart on demand)."""
        with self._pool_lock:
            pool, self._pool = self._pool, None
        if pool is not None:
            pool.shutdown(wait=True)

    def __del__(self):
        pool = getattr(self, "_pool", None)
        if pool is not None:
            pool.shutdown(wait=False)


def _bvh(tris32) -> EmbreeScene:
    """An embree scene over a triangle soup (t, 3, 3) float32, committed (embreex commits on the
    first query, which must not happen in several threads at once)."""
    scene = EmbreeScene()
    TriangleMesh(scene, np.ascontiguousarray(tris32, np.float32))
    scene.run(np.zeros((1, 3), np.float32), np.ones((1, 3), np.float32), dists=np.zeros(1, np.float32))
    return scene


def _nonzero_area(tris) -> np.ndarray:
    """(t,) bool: triangles (t, 3, 3) with a non-zero, finite area (relative to their edges)."""
    t = np.asarray(tris, np.float64)
    e1, e2 = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
    cr = np.linalg.norm(np.cross(e1, e2), axis=1)
    scale = np.sum(e1 * e1, axis=1) + np.sum(e2 * e2, axis=1)
    return np.isfinite(cr) & (cr > 1e-12 * scale) & (cr > 0)


def _object_ranges(tri_obj, n_obj):
    """First and one-past-last triangle of each object (triangles are grouped by object)."""
    first = np.searchsorted(tri_obj, np.arange(n_obj), side="left")
    last = np.searchsorted(tri_obj, np.arange(n_obj), side="right")
    return first, last


def _swept_box(motion, o, local32):
    """World box (lo (3,), hi (3,)) holding rigid object ``o`` (triangles ``local32`` (t, 3, 3)
    float32 object space) over the whole shutter, its coordinate magnitude (with the transform's
    origin) and its scale's condition number. The vertices (or the corners of their local box,
    for large objects) are moved by ``motion`` at _BOX_SAMPLES times per key segment; between
    two samples a point strays from the earlier one by at most its rotation's chord (at most its
    step plus the translation's) plus the translation's step, so the box of the samples is padded
    by twice the largest step of a point and of the translation. Also clipped to the box of a
    sphere holding the object (its centre's path, padded by its step, plus its radius times the
    largest scale over the keys), which bounds the object independently."""
    pts = np.unique(local32.reshape(-1, 3), axis=0).astype(np.float64)
    lo_l, hi_l = pts.min(0), pts.max(0)
    if pts.shape[0] > _BOX_POINTS:
        pts = np.stack(np.meshgrid(*zip(lo_l, hi_l), indexing="ij"), axis=-1).reshape(-1, 3)
    ts = np.linspace(0.0, 1.0, _BOX_SAMPLES * (motion.m - 1) + 1)
    a, b = motion.at(ts, np.full(ts.size, o))
    world = np.einsum("kij,vj->kvi", a, pts) + b[:, None]             # (samples, points, 3)
    step = np.max(np.linalg.norm(np.diff(world, axis=0), axis=2)) if ts.size > 1 else 0.0
    shift = np.max(np.linalg.norm(np.diff(b, axis=0), axis=1)) if ts.size > 1 else 0.0
    pad = 2.0 * (step + shift)
    lo, hi = world.min(axis=(0, 1)) - pad, world.max(axis=(0, 1)) + pad
    sv = np.linalg.svd(motion.rest[o], compute_uv=False)               # (M, 3) scales per key
    centre = 0.5 * (lo_l + hi_l)
    path = apply(a, b, np.broadcast_to(centre, (ts.size, 3)))
    mid = 0.5 * (path.min(0) + path.max(0))
    c_step = np.max(np.linalg.norm(np.diff(path, axis=0), axis=1)) if ts.size > 1 else 0.0
    radius = np.max(np.linalg.norm(path - mid, axis=1)) + c_step + 0.5 * np.linalg.norm(hi_l - lo_l) * np.max(sv)
    lo, hi = np.maximum(lo, mid - radius), np.minimum(hi, mid + radius)
    mag = float(max(np.max(np.abs(lo)), np.max(np.abs(hi)), np.max(np.abs(b))))
    cond = float(np.max(sv) / max(np.min(sv), 1e-300))
    return lo, hi, mag, cond


@dataclass
class _QueryRays:
    """The rays (N,) of one query: org, dir (N, 3) float64 world, time (N,), their float32
    copies org32, dir32 (N, 3) and the _RaySlabs of the box culls (None without moving groups)."""

    org: np.ndarray
    dir: np.ndarray
    time: np.ndarray
    org32: np.ndarray
    dir32: np.ndarray
    slabs: "_RaySlabs | None"


class _RaySlabs:
    """Per-query data of rays (N,) for the box culls of moving groups: the origins (N, 3), the
    reciprocal directions and their magnitudes column by column (3, N), and the largest origin
    coordinate ``mag``. In float32 (the rays' float32 copies) when the coordinates stay below
    _F32_RANGE and every valid direction is longer than _F32_MIN_DIR, else in float64. A zero
    component's +-inf is clipped to +-1e18 (float32) or +-1e200 (float64): the ray then moves
    along that axis by 1e-18 (1e-200) per unit of t, which keeps it in a padded slab it starts
    in up to t = pad / 1e-18 >= 1e13 (mag + box mag), beyond any t at which a direction longer
    than _F32_MIN_DIR reaches the box (float64: up to t = 1e-30 / 1e-200, beyond embree's limit)."""

    def __init__(self, org, dir, org32, dir32, valid, dd, box_mag):
        with np.errstate(invalid="ignore"):  # (NaN origins: rays that are not valid)
            mag = max(float(org32.max()), -float(org32.min())) if org.size else 0.0
        if not np.isfinite(mag):  # (rays with non-finite origins are not valid and not cast)
            mag = float(np.abs(org[valid]).max(initial=0.0))
        single = max(mag, box_mag) < _F32_RANGE and (
            float(dd.min(initial=np.inf)) >= _F32_MIN_DIR ** 2
            or float(np.min(dd, where=valid, initial=np.inf)) >= _F32_MIN_DIR ** 2)
        self.org, d = (org32, dir32) if single else (org, dir)
        self.dtype = self.org.dtype
        cap = 1e18 if single else 1e200
        self.inv = np.empty((3, org.shape[0]), self.dtype)
        with np.errstate(divide="ignore", over="ignore", invalid="ignore"):
            np.divide(1.0, d.T, out=self.inv)
        self.abs_inv = np.abs(self.inv)
        if not self.abs_inv.max(initial=0.0) <= cap:  # (a zero component or a direction this short;
            # NaN: a ray that is not valid, with maybe others to clip)
            np.minimum(self.inv, cap, out=self.inv)
            np.maximum(self.inv, -cap, out=self.inv)
            np.minimum(self.abs_inv, cap, out=self.abs_inv)
        self.mag = mag
        self.block = _CULL_BLOCK // self.dtype.itemsize
        self._buf = np.empty((5, min(org.shape[0], self.block)), self.dtype)

    def cull(self, g, tmax, active) -> np.ndarray:
        """Sorted ids of the ``active`` (N,) bool rays whose segments [0, tmax (N,)] meet group
        g's box, padded by _F32_PAD times the coordinate magnitudes (of the rays and of the box,
        times the scale's condition number for a rigid object's local frame): a conservative
        slab test, rounding included (the slab distances' error, a few ulps of the cull's float
        type of (|centre - org| + half size) / |dir|, is far below the padding's). With centre c
        and half size h, the slab of an axis spans (c - o) / d -+ h / |d| (finite for the
        clipped reciprocals unless it overflows: then +-inf, and culled as it should be)."""
        pad = _F32_PAD * g.cond * (self.mag + g.mag) + 1e-30
        centre = (0.5 * (g.lo + g.hi)).astype(self.dtype)
        half = (0.5 * (g.hi - g.lo) + pad).astype(self.dtype)
        n = tmax.shape[0]
        ok = np.empty(n, bool)
        s, w, t, near, far = self._buf
        with np.errstate(over="ignore", invalid="ignore"):  # (NaN: rays that are not active)
            for start in range(0, n, self.block):  # loop over blocks of rays
                stop = min(n, start + self.block)
                m = stop - start
                sb, wb, tb, nb, fb = s[:m], w[:m], t[:m], near[:m], far[:m]
                for a in range(3):  # loop over the three axes
                    np.subtract(centre[a], self.org[start:stop, a], out=sb)
                    sb *= self.inv[a, start:stop]
                    np.multiply(self.abs_inv[a, start:stop], half[a], out=wb)
                    if a == 0:
                        np.subtract(sb, wb, out=nb)
                        np.add(sb, wb, out=fb)
                    else:
                        np.maximum(nb, np.subtract(sb, wb, out=tb), out=nb)
                        np.minimum(fb, np.add(sb, wb, out=tb), out=fb)
                o = ok[start:stop]
                np.less_equal(nb, fb, out=o)
                o &= fb >= 0.0
                o &= nb <= tmax[start:stop]
        ok &= active
        return np.flatnonzero(ok)

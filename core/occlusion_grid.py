"""Voxel grid of surface-normal distributions for occlusion (paper section 5.3, Fig. 7-8).

Each occupied voxel holds E[n n^T] (3x3, world space) of area-weighted random surface samples
inside it; moving objects are sampled at random shutter times, so a voxel holds what passes through
it during the shutter (the paper's conservative fill). Covariance paths march the grid along their
two travel segments; the blocker's spectrum is then ``covariance.occlusion_matrix`` of the summed
normal covariance, projected on the ray's frame (silhouette normals lie across the ray, normals
facing the ray project to nothing). Near a segment end lying on a surface, that surface's normal is
projected out of the voxels met (see ``march``): the surfaces a path starts or ends on never occlude
it, even at grazing angles, while other geometry in those voxels still does. In mostly empty grids
the march first tests groups of GROUP samples against the occupancy dilated by the group's reach
(1 voxel along an axis where the group moves at most 2/3 of a voxel per sample, else 2) and
samples only the groups that can meet something (the same samples, in the same order).

Measured (issue: cheaper covariance pass; bit-identical sums, captured march inputs of a whole
pass, best of 5, one thread, shared machine): helicopter 320x180 0.249 -> 0.19 s, snooker
0.154 -> 0.144 s. The per-axis reach keeps 30% fewer groups in the helicopter; lanes past a
segment's end repeat its last sample instead of a masked store and transposed copies. What stays
is at NumPy's per-element rate: in the helicopter ~28 samples per segment, 7 group tests, 2.5
kept groups and 1.2 hits; in the dense snooker grid (no group test pays) the 10 samples and 2
hits per segment, the end-class bookkeeping of the hits and the per-segment projections. Tried
and dropped: groups of 8 or 16 before the groups of 4 (most are kept: no fewer tests), pairs
(twice the tests for a third fewer lanes), int64 voxel indices, np.add.reduceat for the sums
(slower than np.bincount), 131072 or 524288 points per chunk (slower).
"""
from __future__ import annotations

import numpy as np

from .geometry import MOTION_H, MotionKeys, world_corners

SAMPLES_PER_CELL_AREA = 8.0   # surface samples per voxel face area of surface (density of the fill)
MAX_SURFACE_SAMPLES = 2_000_000
MIN_SURFACE_SAMPLES = 4096
NEAR_END = 2.0                # voxels from a surface end within which its own normal is projected out
STEP = 1.0                    # march step in voxel sizes
POINTS_PER_CHUNK = 262_144    # march points processed at once (cache-sized temporaries)
GROUP = 4                     # march samples per group tested at once against the dilated occupancy
REACH_MARGIN = 1e-3           # voxels: allowance of a group's reach in the group test (plus float32 rounding)
DILATED_FILL_MAX = 0.5        # use the group test when less than this share of voxels is near occupied ones


class OcclusionGrid:
    """Sparse voxel grid. origin (3,) world corner, cell (float, m), shape (3,) int voxels,
    index (nx, ny, nz) int32 row into ``cov`` (-1: empty), cov (K, 3, 3) float64 E[n n^T] per
    occupied voxel, hits (K,) samples per voxel, velocity (K, 3) float64 the samples' mean world
    velocity (m per shutter unit), or None when nothing in the grid moves."""

    def __init__(self, origin, cell, shape, index, cov, hits, velocity=None):
        self.origin = np.asarray(origin, np.float64)
        self.cell = float(cell)
        self.shape = np.asarray(shape, np.int64)
        self.index = index
        self.cov = cov
        self.hits = hits
        # index with a border of empty voxels: clipped march coordinates need no inside test
        self._padded = np.pad(index, 1, constant_values=-1).reshape(-1)
        # voxels within 1 or 2 of an occupied one per axis, for skipping groups of empty samples:
        # bit (rx - 1) + 2 (ry - 1) + 4 (rz - 1) set within rx, ry, rz voxels along x, y, z
        occ = self._padded.reshape(index.shape[0] + 2, index.shape[1] + 2, index.shape[2] + 2) >= 0
        self._dilated = None
        # float32 coordinates up to the grid's size are rounded twice each: 4 units of roundoff
        # (2^-24) of that size bound a difference of two, covered with a factor of 4
        self._reach_margin = np.float32(REACH_MARGIN + 8.0 * np.finfo(np.float32).eps * float(self.shape.max() + 6))
        if _dilate(occ, (2, 2, 2)).mean() < DILATED_FILL_MAX:
            bits = np.zeros(occ.size, np.uint8)
            for code in range(8):
                radii = (1 + (code & 1), 1 + (code >> 1 & 1), 1 + (code >> 2 & 1))
                bits |= _dilate(occ, radii).reshape(-1).astype(np.uint8) << code
            self._dilated = bits
        c9 = np.asarray(cov, np.float64).reshape(-1, 9)
        self._cov6 = np.ascontiguousarray(c9[:, [3 * i + j for i, j in _UPPER]].T)   # (6, K) upper entries
        moves = velocity is not None and bool(np.any(velocity))
        self.velocity = np.asarray(velocity, np.float64) if moves else None
        self._vel3 = np.ascontiguousarray(self.velocity.T) if moves else None      # (3, K)

    @property
    def occupied(self) -> int:
        """Number of occupied voxels."""
        return int(self.cov.shape[0])

    @classmethod
    def build(cls, scene, resolution: int, rng: np.random.Generator) -> "OcclusionGrid":
        """Fill a grid of ``resolution`` voxels along the longest side of the scene's bounds (over
        all motion keys) from area-weighted surface samples at random shutter times, with each
        voxel's mean sample velocity (central differences of MOTION_H shutter units). Degenerate
        and non-finite triangles are ignored; an empty scene gives an empty grid."""
        res = int(resolution)
        if res < 1:
            raise ValueError(f"grid_resolution must be at least 1, got {resolution}")
        corners, ok = _world_corners_all_keys(scene)
        if not np.any(ok):
            return _empty()
        pts = corners[:, ok].reshape(-1, 3)
        lo, hi = pts.min(0), pts.max(0)
        extent = float((hi - lo).max())
        if not np.isfinite(extent) or extent <= 0:
            extent = max(float(np.abs(lo).max()) * 1e-3, 1e-6)
        cell = extent / res
        lo = lo - 0.5 * cell  # a margin of half a voxel so flat scenes get one layer
        shape = np.maximum(np.ceil((hi - lo) / cell + 0.5).astype(np.int64), 1)
        area = 0.5 * np.linalg.norm(np.cross(corners[0, :, 1] - corners[0, :, 0],
                                             corners[0, :, 2] - corners[0, :, 0]), axis=1)
        area = np.where(ok & np.isfinite(area), area, 0.0)
        total = float(area.sum())
        if total <= 0:
            return _empty()
        n = int(np.clip(SAMPLES_PER_CELL_AREA * total / cell ** 2, MIN_SURFACE_SAMPLES, MAX_SURFACE_SAMPLES))
        tri = rng.choice(area.size, n, p=area / total)
        t = rng.random(n) if scene.motion_keys > 1 else np.zeros(n)
        keys = MotionKeys(scene.object_xform)
        verts = world_corners(scene, keys, tri, t)
        r1, r2 = rng.random(n), rng.random(n)
        s = np.sqrt(r1)
        w = np.stack([1 - s, s * (1 - r2), s * r2], 1)
        p = np.einsum("nc,nci->ni", w, verts)
        vel = None
        moving = np.flatnonzero(np.any(corners != corners[:1], axis=(0, 2, 3))[tri]) if scene.motion_keys > 1 else []
        if len(moving):        # velocities of the samples on triangles that move
            vel = np.zeros((n, 3))
            tm, wm = t[moving], w[moving]
            t0, t1 = np.clip(tm - MOTION_H, 0.0, 1.0), np.clip(tm + MOTION_H, 0.0, 1.0)
            p0 = np.einsum("nc,nci->ni", wm, world_corners(scene, keys, tri[moving], t0))
            p1 = np.einsum("nc,nci->ni", wm, world_corners(scene, keys, tri[moving], t1))
            vel[moving] = (p1 - p0) / (t1 - t0)[:, None]
        nrm = np.cross(verts[:, 1] - verts[:, 0], verts[:, 2] - verts[:, 0])
        length = np.linalg.norm(nrm, axis=1)
        good = np.isfinite(length) & (length > 0) & np.all(np.isfinite(p), axis=1)
        p, nrm = p[good], nrm[good] / length[good, None]
        ijk = np.floor((p - lo) / cell).astype(np.int64)
        inside = np.all((ijk >= 0) & (ijk < shape), axis=1)
        ijk, nrm = ijk[inside], nrm[inside]
        if vel is not None:
            vel = vel[good][inside]
        flat = (ijk[:, 0] * shape[1] + ijk[:, 1]) * shape[2] + ijk[:, 2]
        cells, inverse, hits = np.unique(flat, return_inverse=True, return_counts=True)
        outer = nrm[:, :, None] * nrm[:, None, :]
        cov = np.stack([np.bincount(inverse, outer[:, i, j], cells.size) for i in range(3) for j in range(3)], -1)
        cov = (cov / hits[:, None]).reshape(-1, 3, 3)
        index = np.full(int(np.prod(shape)), -1, np.int32)
        index[cells] = np.arange(cells.size, dtype=np.int32)
        if vel is not None:
            vel = np.stack([np.bincount(inverse, vel[:, k], cells.size) for k in range(3)], -1) / hits[:, None]
            vel = np.where(np.isfinite(vel), vel, 0.0)
        return cls(lo, cell, shape, index.reshape(tuple(shape)), cov, hits, vel)

    def march(self, a: np.ndarray, b: np.ndarray, n_a=None, n_b=None):
        """Sum the normal covariances met along segments a -> b (N, 3) world, sampled every STEP
        voxels. n_a, n_b: optional (N, 3) unit normals of the surfaces the segments start / end
        on: within NEAR_END voxels of that end the component along that normal is projected out
        of the voxels' covariances (the receiver never occludes itself, contact occluders still
        count). Returns (N_cov (N, 3, 3) float64: the sum of E[n n^T] over the samples times STEP,
        i.e. per voxel crossed; s (N,) float64 in [0, 1]: their mean position along the segment,
        weighted by trace, 0.5 where none)."""
        a = np.asarray(a, np.float64)
        n = a.shape[0]
        ends = [(None if e is None else np.ascontiguousarray(np.asarray(e, np.float64).T)) for e in (n_a, n_b)]
        total, s = self.march_components(np.ascontiguousarray(a.T),
                                         np.ascontiguousarray(np.asarray(b, np.float64).T), *ends)
        return np.ascontiguousarray(total.T).reshape(n, 3, 3), s

    def march_components(self, a: np.ndarray, b: np.ndarray, n_a=None, n_b=None, velocity=False):
        """``march`` on component-first arrays: a, b (3, N) float64 world, n_a, n_b None or
        (3, N) unit normals. Returns (N_cov (9, N) float64, row-major 3x3 entries first; s (N,)),
        and with ``velocity`` a third array V (3, N): the voxels' mean velocity weighted by the
        trace of their covariance (before the end projections), 0 where none is met or nothing
        moves."""
        n = a.shape[1]
        given = [e for e in (n_a, n_b) if e is not None]
        total = np.zeros((6, 1 << len(given), n))   # per end class: near none, the first, ... end
        pos = np.zeros(n)
        vel = np.zeros((4, n)) if velocity and self._vel3 is not None else None   # sums, trace
        if self.occupied == 0 or n == 0:
            out = np.zeros((9, n)), np.full(n, 0.5)
            return out + (np.zeros((3, n)),) if velocity else out
        bad = ~(np.isfinite(a).all(axis=0) & np.isfinite(b).all(axis=0))
        if bad.any():                             # non-finite segments meet nothing
            a = np.where(bad, 0.0, a)
            b = np.where(bad, a, b)
        d = b - a
        length = np.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
        f0, f1 = self._clip_to_grid(a, d)
        span = np.maximum(f1 - f0, 0.0) * length
        steps = np.where(np.isfinite(span), np.ceil(span / (STEP * self.cell)), 0).astype(np.int64)
        steps = np.minimum(steps, int(4 * self.shape.sum() / STEP))
        q0 = (a - self.origin[:, None]) / self.cell
        dq = d / self.cell
        near = NEAR_END * self.cell / np.maximum(length, 1e-300)   # as a fraction of the segment
        cum = np.cumsum(steps)
        start = 0
        while start < n:
            base = cum[start - 1] if start else 0
            stop = min(max(int(np.searchsorted(cum, base + POINTS_PER_CHUNK, side="right")), start + 1), n)
            self._march_chunk(start, stop, q0, dq, f0, f1, steps, near, (n_a, n_b), total, pos, vel)
            start = stop
        # samples near an end on a surface: projected once per segment and end class
        # (P (sum C) P = sum P C P: the normal is the segment's, not the sample's)
        acc = total[:, 0].copy()
        for k in range(1, total.shape[1]):
            part = total[:, k]
            for bit, normal in enumerate(given):
                if k >> bit & 1:
                    part = _project_out6(part, normal)
            acc += part
        total = acc
        weight = total[0] + total[3] + total[5]        # trace of the (projected) sum
        s = np.minimum(np.maximum(pos / np.maximum(weight, 1e-300), 0.0), 1.0)   # np.clip, cheaper
        np.copyto(s, 0.5, where=~(weight > 0))
        if STEP != 1.0:
            total *= STEP
        if not velocity:
            return total[list(_FULL6)], s
        v = np.zeros((3, n)) if vel is None else vel[:3] / np.maximum(vel[3], 1e-300)
        return total[list(_FULL6)], s, v

    def _clip_to_grid(self, a, d):
        """Parameters (tmin, tmax) (N,) of the part of segments a + t d (a, d (3, N)), t in [0, 1],
        inside the grid's box (slab test, axis by axis); tmin >= tmax where the segment misses it."""
        lo = self.origin
        hi = self.origin + self.shape * self.cell
        tmin = tmax = None
        for k in range(3):   # three axes, not rows
            moving = d[k] != 0
            every = bool(moving.all())                  # the common case: no branches
            safe = d[k] if every else np.where(moving, d[k], 1.0)
            t0 = (lo[k] - a[k]) / safe
            t1 = (hi[k] - a[k]) / safe
            near, far = np.minimum(t0, t1), np.maximum(t0, t1)
            if not every:
                inside = (a[k] >= lo[k]) & (a[k] <= hi[k])
                near = np.where(moving, near, np.where(inside, -np.inf, np.inf))
                far = np.where(moving, far, np.where(inside, np.inf, -np.inf))
            tmin = near if tmin is None else np.maximum(tmin, near)
            tmax = far if tmax is None else np.minimum(tmax, far)
        return np.minimum(np.maximum(tmin, 0.0), 1.0), np.minimum(np.maximum(tmax, 0.0), 1.0)

    def _voxels(self, seg, j, start, inc, last, live):
        """Padded flat voxel indices (same shape as j, int32) of samples j (float32 sample
        indices, (U,) or (G, U)) of the segments seg (U,) (voxel coordinates start + j inc per
        axis, start, inc lists of three (m,) float32). last (m,) float32: the largest j each
        segment uses, live (m,) bool: the segments with samples; coordinates are monotonic along a
        segment, so they are clipped (to the empty border 0, n_ax + 1) only if a live segment's
        sample 0 or ``last`` (same float32 rounding) leaves that range."""
        flat = None
        for ax in range(3):   # three axes, not points
            n_ax = int(self.shape[ax])
            c = np.take(inc[ax], seg) * j      # np.take: releases the GIL (np.repeat does not)
            c += np.take(start[ax], seg)
            s_ax = start[ax]
            end = inc[ax] * last + s_ax
            if not np.all(((s_ax >= 0) & (s_ax <= n_ax + 1) & (end >= 0) & (end <= n_ax + 1)) | ~live):
                np.clip(c, 0, n_ax + 1, out=c)
            if flat is None:
                flat = c.astype(np.int32)
            else:
                flat *= n_ax + 2
                flat += c.astype(np.int32)
        return flat

    def _near_occupied(self, seg, j, live, start, inc, j_last):
        """Which groups of GROUP consecutive samples may meet an occupied voxel: the groups (U,)
        of the segments seg (U,) with middle sample index j (U,) float32 (see _voxels; j_last
        (m,) float32 the middle of each segment's last group, live (m,) bool segments with
        samples): those whose middle lies in the occupancy dilated by the segment's reach. Every
        sample of a group is within (GROUP - 1) / 2 = 1.5 increments of its middle, so (float32
        rounding aside) within r = 1 voxel along an axis where 1.5 |increment| <= 1, else r = 2
        while increments are at most 1 voxel; segments with larger ones keep all their groups.
        Returns (U,) bool."""
        reach = [np.abs(x) * np.float32(0.5 * (GROUP - 1)) + self._reach_margin > 1.0 for x in inc]
        code = reach[0].astype(np.uint8) | (reach[1].astype(np.uint8) << 1) | (reach[2].astype(np.uint8) << 2)
        near = np.take(self._dilated, self._voxels(seg, j, start, inc, j_last, live))
        near &= np.take(np.left_shift(np.uint8(1), code), seg)
        keep = near != 0
        wide = (np.abs(inc[0]) > 1.0) | (np.abs(inc[1]) > 1.0) | (np.abs(inc[2]) > 1.0)
        if wide.any():
            keep |= np.take(wide, seg)
        return keep

    def _march_chunk(self, lo, hi, q0, dq, f0, f1, steps, near, ends, total, pos, vel=None):
        """Segments lo:hi of a march (component-first arrays, see march_components): adds their
        summed upper covariance entries to total (6, end classes, N) (class bit b set: samples
        within NEAR_END of the b-th given end normal), their trace-weighted sample positions to
        pos (N,) (weights after the end projections) and, given vel (4, N), their trace-weighted
        voxel velocities and traces (before the projections) to it."""
        cnt = steps[lo:hi]
        m = hi - lo
        if int(cnt.sum()) == 0:
            return
        live = cnt > 0
        step = (f1[lo:hi] - f0[lo:hi]) / np.maximum(cnt, 1)          # segment fraction per sample
        mid = f0[lo:hi] + 0.5 * step
        # voxel coordinates start + i * inc of sample i (float32: voxel units stay small), +1 for
        # the padded border
        start = [(q0[ax, lo:hi] + mid * dq[ax, lo:hi] + 1.0).astype(np.float32) for ax in range(3)]
        inc = [(step * dq[ax, lo:hi]).astype(np.float32) for ax in range(3)]
        # samples in groups of GROUP
        n_grp = -(-cnt // GROUP)
        seg = np.repeat(np.arange(m), n_grp)                                # local row of each group
        # first sample index of each group (float32: exact below 2^24)
        first = np.arange(seg.size, dtype=np.float32) - np.take((np.cumsum(n_grp) - n_grp).astype(np.float32), seg)
        first *= GROUP
        last = (cnt - 1).astype(np.float32)                                 # last sample of each segment
        if self._dilated is not None:       # only groups near occupied voxels
            j_last = ((n_grp - 0.5) * GROUP - 0.5).astype(np.float32)     # middle of the last group
            keep = np.flatnonzero(self._near_occupied(seg, first + np.float32(0.5 * (GROUP - 1)), live, start,
                                                      inc, j_last))
            seg, first = seg[keep], first[keep]
            if seg.size == 0:
                return
        # (GROUP, U) lanes by groups (contiguous rows); lanes past a segment's end repeat its last
        # sample and are dropped among the hits
        u = seg.size
        i = first + np.arange(GROUP, dtype=np.float32)[:, None]
        np.minimum(i, np.take(last, seg), out=i)
        row = np.take(self._padded, self._voxels(seg, i, start, inc, last, live))
        hit = np.flatnonzero((row >= 0).T)                  # samples in segment order
        if hit.size == 0:
            return
        grp = hit // GROUP
        lane = hit - grp * GROUP
        r_hit = np.take(seg, grp)
        ih = np.take(first, grp) + lane.astype(np.float32)  # sample index (float32, exact)
        inside = ih <= np.take(last, r_hit)
        if not inside.all():
            f = np.flatnonzero(inside)
            grp, lane, r_hit, ih = np.take(grp, f), np.take(lane, f), np.take(r_hit, f), np.take(ih, f)
        row = np.take(row.reshape(-1), lane * u + grp)
        g = np.take(mid, r_hit) + ih * np.take(step, r_hit)   # fraction along the segment
        c = np.take(self._cov6, row, axis=1)              # (6, hits) upper-triangle entries
        n_hit = row.size
        # samples near a segment end on a surface: summed per end class (projected by the caller)
        cls = None
        tr = c[0] + c[3] + c[5]
        wg = tr * g                                       # trace-weighted position, before projection
        given = [(e, dist) for e, dist in ((ends[0], g), (ends[1], 1.0 - g)) if e is not None]
        for bit, (normal, dist) in enumerate(given):
            near_h = np.flatnonzero(dist < np.take(near, r_hit + lo))
            if near_h.size:
                if cls is None:
                    cls = np.zeros(n_hit, np.int32)
                cls[near_h] += 1 << bit
                # the projection removes n^T C n from the trace of each such sample
                nn = np.take(normal[:, lo:hi], np.take(r_hit, near_h), axis=1)
                wg[near_h] -= _quad(np.take(c, near_h, axis=1), nn) * np.take(g, near_h)
        if len(given) == 2 and cls is not None:           # near both ends (short segments)
            both = np.flatnonzero(cls == 3)
            if both.size:
                na = np.take(given[0][0][:, lo:hi], np.take(r_hit, both), axis=1)
                nb = np.take(given[1][0][:, lo:hi], np.take(r_hit, both), axis=1)
                cb = np.take(c, both, axis=1)
                ab = na[0] * nb[0] + na[1] * nb[1] + na[2] * nb[2]
                # tr(Pb Pa C Pa Pb) = tr C - aCa - bCb + 2 (a.b) aCb - (a.b)^2 aCa
                wg[both] += (2.0 * ab * _bilinear(cb, na, nb) - ab * ab * _quad(cb, na)) * np.take(g, both)
        n_cls = 1 if cls is None else total.shape[1]
        idx = r_hit if cls is None else r_hit + m * cls
        for j in range(6):
            total[j, :n_cls, lo:hi] += np.bincount(idx, c[j], m * n_cls).reshape(n_cls, m)
        pos[lo:hi] += np.bincount(r_hit, wg, m)
        if vel is not None:
            for k in range(3):   # three components, not rows
                vel[k, lo:hi] += np.bincount(r_hit, tr * np.take(self._vel3[k], row), m)
            vel[3, lo:hi] += np.bincount(r_hit, tr, m)


_UPPER = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))   # the six entries of a symmetric 3x3
_FULL6 = (0, 1, 2, 1, 3, 4, 2, 4, 5)                         # row-major 3x3 entries -> those six


def _quad(c, v):
    """(n,) v^T C v for symmetric C given by its six upper entries c (6, n) and v (3, n)."""
    return (c[0] * v[0] * v[0] + c[3] * v[1] * v[1] + c[5] * v[2] * v[2]
            + 2.0 * (c[1] * v[0] * v[1] + c[2] * v[0] * v[2] + c[4] * v[1] * v[2]))


def _bilinear(c, a, b):
    """(n,) a^T C b for symmetric C given by its six upper entries c (6, n), a, b (3, n)."""
    return (c[0] * a[0] * b[0] + c[3] * a[1] * b[1] + c[5] * a[2] * b[2]
            + c[1] * (a[0] * b[1] + a[1] * b[0]) + c[2] * (a[0] * b[2] + a[2] * b[0])
            + c[4] * (a[1] * b[2] + a[2] * b[1]))


def _project_out6(c, nn):
    """(6, n) upper entries of P C P with P = I - nn nn^T, for symmetric C (6, n upper entries,
    _UPPER order) and unit nn (3, n): C - n u^T - u n^T + (n . u) n n^T with u = C n."""
    u = [c[_FULL6[3 * i]] * nn[0] + c[_FULL6[3 * i + 1]] * nn[1] + c[_FULL6[3 * i + 2]] * nn[2] for i in range(3)]
    s = u[0] * nn[0] + u[1] * nn[1] + u[2] * nn[2]
    w = [u[i] - 0.5 * s * nn[i] for i in range(3)]        # P C P = C - n w^T - w n^T
    out = np.empty_like(c)
    for k, (i, j) in enumerate(_UPPER):   # six entries, not points
        out[k] = c[k] - (nn[i] * w[j] + w[i] * nn[j])
    return out


def _dilate(occ, radii):
    """(X, Y, Z) bool: voxels within radii[ax] voxels of a True one along each axis ax (box
    dilation)."""
    out = occ
    for ax in range(3):
        src = np.moveaxis(out, ax, 0)
        grown = src.copy()
        for sh in range(1, radii[ax] + 1):
            grown[sh:] |= src[:-sh]
            grown[:-sh] |= src[sh:]
        out = np.moveaxis(grown, 0, ax)
    return out


def _empty() -> OcclusionGrid:
    return OcclusionGrid(np.zeros(3), 1.0, np.ones(3, np.int64), np.full((1, 1, 1), -1, np.int32),
                         np.zeros((0, 3, 3)), np.zeros(0, np.int64))


def _world_corners_all_keys(scene):
    """(M, T, 3, 3) world corners at every motion key and (T,) bool finite and non-degenerate."""
    m = scene.motion_keys
    pos = np.asarray(scene.positions, np.float64)[:, scene.tri_vertices.astype(np.int64)]  # (M,T,3,3)
    obj = scene.tri_object.astype(np.int64)
    x = np.asarray(scene.object_xform, np.float64)[obj]                                   # (T,M,4,4)
    x = np.swapaxes(x, 0, 1)                                                                # (M,T,4,4)
    w = np.einsum("mtij,mtcj->mtci", x[..., :3, :3], pos) + x[:, :, None, :3, 3]
    ok = np.all(np.isfinite(w), axis=(0, 2, 3))
    if m and w.shape[1]:
        cross = np.cross(w[0, :, 1] - w[0, :, 0], w[0, :, 2] - w[0, :, 0])
        ok &= np.linalg.norm(np.nan_to_num(cross), axis=1) > 0
    return np.where(ok[None, :, None, None], w, 0.0), ok



"""Voxel grid of surface-normal distributions for occlusion (paper section 5.3, Fig. 7-8).

Each occupied voxel holds E[n n^T] (3x3, world space) of area-weighted random surface samples
inside it; moving objects are sampled at random shutter times, so a voxel holds what passes through
it during the shutter (the paper's conservative fill). Covariance paths march the grid along their
two travel segments; the blocker's spectrum is then ``covariance.occlusion_matrix`` of the summed
normal covariance, projected on the ray's frame (silhouette normals lie across the ray, normals
facing the ray project to nothing). Voxels within END_SKIP voxels of a segment's ends are skipped:
the surfaces a path starts or ends on never occlude it.
"""
from __future__ import annotations

import numpy as np

from .geometry import MotionKeys

SAMPLES_PER_CELL_AREA = 8.0   # surface samples per voxel face area of surface (density of the fill)
MAX_SURFACE_SAMPLES = 2_000_000
MIN_SURFACE_SAMPLES = 4096
END_SKIP = 1                  # voxels (Chebyshev distance) around each segment end left out
STEP = 0.5                    # march step in voxel sizes
POINTS_PER_CHUNK = 4_000_000  # march points processed at once (memory bound)


class OcclusionGrid:
    """Sparse voxel grid. origin (3,) world corner, cell (float, m), shape (3,) int voxels,
    index (nx, ny, nz) int32 row into ``cov`` (-1: empty), cov (K, 3, 3) float64 E[n n^T] per
    occupied voxel, hits (K,) samples per voxel."""

    def __init__(self, origin, cell, shape, index, cov, hits):
        self.origin = np.asarray(origin, np.float64)
        self.cell = float(cell)
        self.shape = np.asarray(shape, np.int64)
        self.index = index
        self.cov = cov
        self.hits = hits

    @property
    def occupied(self) -> int:
        """Number of occupied voxels."""
        return int(self.cov.shape[0])

    @classmethod
    def build(cls, scene, resolution: int, rng: np.random.Generator) -> "OcclusionGrid":
        """Fill a grid of ``resolution`` voxels along the longest side of the scene's bounds (over
        all motion keys) from area-weighted surface samples at random shutter times. Degenerate and
        non-finite triangles are ignored; an empty scene gives an empty grid."""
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
        verts = _corners_at(scene, tri, t)
        r1, r2 = rng.random(n), rng.random(n)
        s = np.sqrt(r1)
        w = np.stack([1 - s, s * (1 - r2), s * r2], 1)
        p = np.einsum("nc,nci->ni", w, verts)
        nrm = np.cross(verts[:, 1] - verts[:, 0], verts[:, 2] - verts[:, 0])
        length = np.linalg.norm(nrm, axis=1)
        good = np.isfinite(length) & (length > 0) & np.all(np.isfinite(p), axis=1)
        p, nrm = p[good], nrm[good] / length[good, None]
        ijk = np.floor((p - lo) / cell).astype(np.int64)
        inside = np.all((ijk >= 0) & (ijk < shape), axis=1)
        ijk, nrm = ijk[inside], nrm[inside]
        flat = (ijk[:, 0] * shape[1] + ijk[:, 1]) * shape[2] + ijk[:, 2]
        cells, inverse, hits = np.unique(flat, return_inverse=True, return_counts=True)
        outer = nrm[:, :, None] * nrm[:, None, :]
        cov = np.stack([np.bincount(inverse, outer[:, i, j], cells.size) for i in range(3) for j in range(3)], -1)
        cov = (cov / hits[:, None]).reshape(-1, 3, 3)
        index = np.full(int(np.prod(shape)), -1, np.int32)
        index[cells] = np.arange(cells.size, dtype=np.int32)
        return cls(lo, cell, shape, index.reshape(tuple(shape)), cov, hits)

    def voxel(self, p: np.ndarray) -> np.ndarray:
        """(N, 3) int64 voxel coordinates of world points p (N, 3) (may lie outside the grid)."""
        q = np.floor((np.asarray(p, np.float64) - self.origin) / self.cell)
        return np.clip(np.nan_to_num(q, nan=-2, posinf=2**40, neginf=-2**40), -2**40, 2**40).astype(np.int64)

    def march(self, a: np.ndarray, b: np.ndarray):
        """Sum the normal covariances met along segments a -> b (N, 3) world, sampled every STEP
        voxels, skipping voxels within END_SKIP (Chebyshev) of either end's voxel.
        Returns (N_cov (N, 3, 3) float64 sum of E[n n^T] over the voxel samples, s (N,) float64 in
        [0, 1]: the mean position along the segment of those samples, 0.5 where none)."""
        a = np.asarray(a, np.float64)
        b = np.asarray(b, np.float64)
        n = a.shape[0]
        total = np.zeros((n, 9))
        pos = np.zeros(n)
        weight = np.zeros(n)
        if self.occupied == 0 or n == 0:
            return total.reshape(n, 3, 3), np.full(n, 0.5)
        bad = ~(np.all(np.isfinite(a), axis=1) & np.all(np.isfinite(b), axis=1))
        a = np.where(bad[:, None], 0.0, a)
        b = np.where(bad[:, None], a, b)      # non-finite segments meet nothing
        va, vb = self.voxel(a), self.voxel(b)
        a, b, tmin, tmax = self._clip_to_grid(a, b)
        length = np.linalg.norm(b - a, axis=1)
        steps = np.where(np.isfinite(length), np.ceil(length / (STEP * self.cell)), 0).astype(np.int64)
        steps = np.minimum(steps, int(4 * self.shape.sum() / STEP))
        cum = np.cumsum(steps)
        start = 0
        while start < n:
            base = cum[start - 1] if start else 0
            stop = int(np.searchsorted(cum, base + POINTS_PER_CHUNK, side="right"))
            stop = max(stop, start + 1)
            self._march_chunk(np.arange(start, min(stop, n)), a, b, tmin, tmax, steps, va, vb, total, pos, weight)
            start = stop
        s = np.where(weight > 0, pos / np.maximum(weight, 1e-300), 0.5)
        return total.reshape(n, 3, 3), s

    def _clip_to_grid(self, a, b):
        """Clip segments to the grid's box (slab test): (a', b', tmin, tmax) with a' = a + tmin (b - a)
        and b' = a + tmax (b - a); segments missing the box collapse onto a (tmin = tmax = 0)."""
        lo = self.origin
        hi = self.origin + self.shape * self.cell
        d = b - a
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = np.where(d != 0, 1.0 / d, np.inf)
            t0 = (lo - a) * inv
            t1 = (hi - a) * inv
        tmin = np.nanmax(np.where(d != 0, np.minimum(t0, t1), -np.inf), axis=1)
        tmax = np.nanmin(np.where(d != 0, np.maximum(t0, t1), np.inf), axis=1)
        tmin = np.clip(tmin, 0.0, 1.0)
        tmax = np.clip(tmax, 0.0, 1.0)
        miss = (tmax < tmin) | ~np.isfinite(tmin) | ~np.isfinite(tmax)
        tmin = np.where(miss, 0.0, tmin)
        tmax = np.where(miss, 0.0, tmax)
        return a + tmin[:, None] * d, a + tmax[:, None] * d, tmin, tmax

    def _march_chunk(self, rows, a, b, tmin, tmax, steps, va, vb, total, pos, weight):
        cnt = steps[rows]
        k = int(cnt.sum())
        if k == 0:
            return
        rep = np.repeat(rows, cnt)
        first = np.cumsum(cnt) - cnt
        local = np.arange(k) - np.repeat(first, cnt)
        f = (local + 0.5) / np.repeat(cnt, cnt)
        p = a[rep] + f[:, None] * (b[rep] - a[rep])
        v = self.voxel(p)
        inside = np.all((v >= 0) & (v < self.shape), axis=1)
        near = (np.abs(v - va[rep]).max(1) <= END_SKIP) | (np.abs(v - vb[rep]).max(1) <= END_SKIP)
        keep = inside & ~near
        v, rep, f = v[keep], rep[keep], f[keep]
        row = self.index[v[:, 0], v[:, 1], v[:, 2]]
        hit = row >= 0
        row, rep, f = row[hit], rep[hit], f[hit]
        if row.size == 0:
            return
        c = self.cov[row].reshape(-1, 9)
        n = total.shape[0]
        for j in range(9):
            total[:, j] += np.bincount(rep, c[:, j], n)
        g = tmin[rep] + f * (tmax[rep] - tmin[rep])   # position on the original segment
        wgt = c[:, 0] + c[:, 4] + c[:, 8]
        pos += np.bincount(rep, wgt * g, n)
        weight += np.bincount(rep, wgt, n)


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


def _corners_at(scene, tri, t):
    """(n, 3, 3) world corners of triangles ``tri`` (n,) at shutter times ``t`` (n,)."""
    m = scene.motion_keys
    vid = scene.tri_vertices[tri].astype(np.int64)
    pos = scene.positions
    if m == 1:
        local = pos[0][vid].astype(np.float64)
    else:
        x = t * (m - 1)
        seg = np.minimum(np.floor(x).astype(np.int64), m - 2)
        fr = (x - seg)[:, None, None]
        local = pos[seg[:, None], vid].astype(np.float64) * (1 - fr) + pos[seg[:, None] + 1, vid] * fr
    obj = scene.tri_object[tri].astype(np.int64)
    a, b = MotionKeys(scene.object_xform).at(t, obj)
    return np.einsum("nij,ncj->nci", a, local) + b[:, None, :]

"""Transforms over the shutter and surface points at ray hits.

Motion keys are interpolated as Cycles does (``transform_motion_array_interpolate``): each 4x4 key
is decomposed as translation T, rotation R (a unit quaternion, polar decomposition) and the rest
S = R^-1 L of its linear part L; between keys T and S are interpolated linearly and R by slerp
(linear interpolation of the quaternion when the keys are within ~1.8 degrees), consecutive
quaternions taken on the same hemisphere. Key k sits at shutter time k / (M - 1). S equal at
every key up to ``REST_SNAP`` (float32 rounding of exported keys) is taken as key 0's S.
"""
from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

# relative size of the self-intersection offset: many float32 ulps (1.2e-7) of the magnitudes
OFFSET_REL = 1e-5
OFFSET_MIN = 1e-9  # metres, floor for points at the origin
# keys whose S (scale and shear) differ by at most this fraction of their largest entry share key
# 0's S: about 16 float32 ulps, the rounding of exported matrices, far below any visible motion
REST_SNAP = 1e-6
MOTION_H = 1e-3     # shutter units: half step of the central differences that give velocities
TURN_BLOCK = 16384  # rows per 3 x 3 product of MotionKeys._turned_back (OpenBLAS threads above ~29k)


class MotionKeys:
    """Decomposed motion keys of K transforms: ``keys`` (K, M, 4, 4) or (M, 4, 4) float64
    (object-to-world per key). ``static`` (K,) bool: every key equals key 0."""

    def __init__(self, keys):
        keys = np.asarray(keys, np.float64)
        if keys.ndim == 3:
            keys = keys[None]
        self.keys = keys
        self.k, self.m = keys.shape[:2]
        self.static = np.all(keys == keys[:, :1], axis=(1, 2, 3))
        lin = keys[..., :3, :3]
        self.trans = keys[..., :3, 3].copy()
        rot = _polar_rotation(lin.reshape(-1, 3, 3)).reshape(lin.shape)
        self.rest = np.swapaxes(rot, -1, -2) @ lin           # S = R^T L
        q = _matrix_to_quat(rot.reshape(-1, 3, 3)).reshape(self.k, self.m, 4)
        for j in range(1, self.m):  # loop over keys: keep consecutive quaternions on one hemisphere
            flip = np.sum(q[:, j] * q[:, j - 1], axis=-1) < 0
            q[flip, j] *= -1
        self.quat = q
        # S equal at every key up to the rounding of float32 keys (Blender's matrices) and of the
        # polar decomposition: snapped to key 0's, so rays move by one S^-1 (no per-ray inverse)
        size = np.max(np.abs(self.rest[:, :1]), axis=(1, 2, 3), keepdims=True)
        self.rest_static = np.all(np.abs(self.rest - self.rest[:, :1]) <= REST_SNAP * size, axis=(1, 2, 3))
        self.rest[self.rest_static] = self.rest[self.rest_static, :1]
        self.rest_inv = _inv3(self.rest.reshape(-1, 3, 3)).reshape(self.rest.shape)
        self.trans_static = np.all(self.trans == self.trans[:, :1], axis=(1, 2))
        self.lin0 = keys[:, 0, :3, :3].copy()
        self.inv0 = _inv3(self.lin0)
        # the linear part is the same at every key: the motion is a pure translation
        self.lin_static = np.all(lin == lin[:, :1], axis=(1, 2, 3))
        if self.m > 1:  # per key segment: slerp angle and the unit quaternion orthogonal to q0
            q0, q1 = q[:, :-1], q[:, 1:]
            c = np.clip(np.sum(q0 * q1, axis=-1), -1.0, 1.0)
            self.seg_theta = np.arccos(c)
            perp = q1 - q0 * c[..., None]
            self.seg_perp = perp / np.maximum(np.linalg.norm(perp, axis=-1, keepdims=True), 1e-300)
            self.seg_lerp = c > 0.9995
            # slerp turns about a fixed world axis at a constant rate: q(f) q0* = (cos th f, sin th f a)
            # with a = vec(perp q0*); angular velocity 2 th a per key segment, times (M - 1) per
            # shutter unit (used by ``rates``; the linear-interpolation segments are not slerp)
            w0, v0 = q0[..., :1], q0[..., 1:]
            pw, pv = self.seg_perp[..., :1], self.seg_perp[..., 1:]
            axis = w0 * pv - pw * v0 - np.cross(pv, v0)
            self.seg_omega = (2.0 * (self.m - 1)) * self.seg_theta[..., None] * axis
            self._turn = _turn_maps(axis, rot[:, :-1], self.rest_inv[:, 0])

    def segment(self, time):
        """Key segment (N,) int64 in [0, m - 2] and fraction (N,) in [0, 1] of shutter times
        ``time`` (N,)."""
        return _segment(time, self.m)

    def _prepare(self, time, index):
        time = np.asarray(time, np.float64).reshape(-1)
        if index is None:
            index = np.zeros(time.shape, np.int64)
        else:
            index = np.broadcast_to(np.asarray(index, np.int64).reshape(-1), time.shape)
        moving = np.flatnonzero(~self.static[index]) if self.m > 1 else np.zeros(0, np.int64)
        return time, index, moving

    def _quat(self, seg, f, index):
        """(n, 4) interpolated unit quaternions, as Cycles' quat_interpolate, of transforms
        ``index`` (n,) or one int in key segments ``seg`` (n,) at fractions ``f`` (n,)."""
        q0 = _at_keys(self.quat, index, seg)
        th = _at_keys(self.seg_theta, index, seg) * f
        q = q0 * np.cos(th)[:, None] + _at_keys(self.seg_perp, index, seg) * np.sin(th)[:, None]
        lerp = np.flatnonzero(_at_keys(self.seg_lerp, index, seg))
        if lerp.size:
            fl = f[lerp, None]
            il = index if np.ndim(index) == 0 else index[lerp]
            ql = (1.0 - fl) * q0[lerp] + fl * _at_keys(self.quat, il, seg[lerp] + 1)
            q[lerp] = ql / np.linalg.norm(ql, axis=1, keepdims=True)
        return q

    def _split(self, moving, index):
        """Moving rows (n,) split into (rotating or scaling rows, purely translating rows)."""
        if moving.size == 0:
            return moving, moving
        shift = self.lin_static[index[moving]]
        return moving[~shift], moving[shift]

    def _translation(self, time, index, seg=None, f=None):
        """(n, 3) translation at ``time`` (n,) of transforms ``index`` (n,) or one int,
        interpolated linearly between keys (key segment ``seg`` and fraction ``f`` if known)."""
        if seg is None:
            seg, f = _segment(time, self.m)
        b0 = _at_keys(self.trans, index, seg)
        return b0 + f[:, None] * (_at_keys(self.trans, index, seg + 1) - b0)

    def _interp(self, time, index):
        """Rotation (n, 3, 3), key segment (n,), fraction (n,) and translation (n, 3) of moving rows."""
        seg, f = _segment(time, self.m)
        rot = _quat_to_matrix(self._quat(seg, f, index))
        return rot, seg, f, self._translation(time, index, seg, f)

    def to_local(self, time, index: int, points, vectors):
        """Points (n, 3) and vectors (n, 3) from world into the local space of transform
        ``index`` at times ``time`` (n,): x_local = A(t)^-1 (x - b(t)) = S(t)^-1 R(t)^T (x - b(t)).
        One matrix for a still transform or a pure translation; otherwise the quaternion rotates
        the rows directly (no per-row rotation matrices), followed by one S^-1 when S is the same
        at every key, else by the per-row closed-form inverse of the interpolated S."""
        time = np.asarray(time, np.float64).reshape(-1)
        if self.m == 1 or self.static[index]:
            inv = self.inv0[index]
            return transform_rows(points - self.trans[index, 0], inv), transform_rows(vectors, inv)
        if self.lin_static[index]:
            inv = self.inv0[index]
            return transform_rows(points - self._translation(time, index), inv), transform_rows(vectors, inv)
        seg, f = _segment(time, self.m)
        if self.rest_static[index] and not self.seg_lerp[index].any():
            # (a translation the same at every key needs no interpolation)
            b = self.trans[index, 0] if self.trans_static[index] else self._translation(time, index, seg, f)
            return self._turned_back(index, seg, f, points - b, vectors)
        b = self._translation(time, index, seg, f)
        q = self._quat(seg, f, index)
        lp, lv = _rotate_inv(q, points - b), _rotate_inv(q, vectors)
        if self.rest_static[index]:
            sinv = self.rest_inv[index, 0]
            return transform_rows(lp, sinv), transform_rows(lv, sinv)
        sinv = _inv3(self._rest(index, seg, f))
        return np.einsum("nij,nj->ni", sinv, lp), np.einsum("nij,nj->ni", sinv, lv)

    def _turned_back(self, index, seg, f, *rows):
        """``to_local`` of the (n, 3) ``rows`` (points less the translation, vectors) of transform
        ``index`` (one S at every key, slerp in every key segment) in key segments ``seg`` (n,)
        at fractions ``f`` (n,): in a segment R(f) = R_a(phi) R0 with a fixed world axis a and
        phi = 2 theta f, so S^-1 R(f)^T x = (S^-1 R0^T Q^T) R_z(-phi) Q x, Q the segment's basis
        with a as its third row: two 3 x 3 products per row and one planar rotation, the same
        map as the quaternion's to round-off (``_turn_maps``). The products go in blocks of
        TURN_BLOCK rows: longer ones start OpenBLAS's threads (from about 29k rows), whose
        spinning costs more CPU time than the products and takes the other workers' core.
        Returns (n, 3) arrays (column-major)."""
        out = [np.empty((3, seg.size)) for _ in rows]
        for a in range(0, seg.size, TURN_BLOCK):   # loop over blocks of rows
            b = a + TURN_BLOCK
            self._turn_block(index, seg[a:b], f[a:b], [x[a:b] for x in rows], [o[:, a:b] for o in out])
        return tuple(o.T for o in out)

    def _turn_block(self, index, seg, f, rows, out):
        """One block of ``_turned_back``: writes each of ``rows`` (n, 3) mapped into ``out``
        (3, n) views."""
        basis, back, _ = self._turn
        phi = 2.0 * np.take(self.seg_theta[index], seg) * f
        c, s = np.cos(phi), np.sin(phi)
        one = seg.min() == seg.max()
        parts = [(int(seg[0]), None)] if one else [(j, np.flatnonzero(seg == j)) for j in range(self.m - 1)]
        for j, at in parts:       # key segments (one where every row lies in the same)
            cj, sj = (c, s) if at is None else (c[at], s[at])
            for x, o in zip(rows, out):
                y = basis[index, j] @ (x.T if at is None else np.take(x, at, axis=0).T)   # (3, n) on Q
                y0 = cj * y[0] + sj * y[1]
                y[1] = cj * y[1] - sj * y[0]
                y[0] = y0
                if at is None:
                    o[...] = back[index, j] @ y
                else:
                    o[:, at] = back[index, j] @ y

    def turned(self, index, seg, f, rows):
        """R(t) x of each of ``rows`` (n, 3): the rotation of transforms ``index`` (n,), each one
        S at every key and slerp in every key segment (a ``TriangleTable`` _TURNING object's), in
        key segments ``seg`` (n,) at fractions ``f`` (n,). The inverse of ``_turned_back``'s
        rotation: R(f) = Q^T R_z(phi) (Q R0), per (transform, segment) two 3 x 3 products and one
        planar rotation, the quaternion's map to round-off. Returns (n, 3) arrays (column-major)."""
        basis, _, fwd = self._turn
        code = np.asarray(index, np.int64) * (self.m - 1) + seg
        phi = 2.0 * np.take(self.seg_theta.reshape(-1), code) * f
        c, s = np.cos(phi), np.sin(phi)
        basis, fwd = basis.reshape(-1, 3, 3), fwd.reshape(-1, 3, 3)
        out = [np.empty((3, seg.size)) for _ in rows]
        if code.size and code.min() == code.max():
            groups = [(int(code[0]), None)]
        else:
            groups = [(g, np.flatnonzero(code == g)) for g in np.unique(code).tolist()]
        for g, at in groups:      # (transform, key segment) pairs: a few per scene
            whole = at is None
            for a in range(0, seg.size if whole else at.size, TURN_BLOCK):   # blocks, as _turned_back's
                sl = slice(a, a + TURN_BLOCK) if whole else at[a:a + TURN_BLOCK]
                cg, sg = c[sl], s[sl]
                for x, o in zip(rows, out):
                    y = fwd[g] @ (x[sl] if whole else np.take(x, sl, axis=0)).T    # (3, n) on Q
                    y0 = cg * y[0] - sg * y[1]
                    y[1] = sg * y[0] + cg * y[1]
                    y[0] = y0
                    o[:, sl] = basis[g].T @ y
        return tuple(o.T for o in out)

    def _rest(self, index, seg, f):
        """(n, 3, 3) S interpolated linearly inside key segments ``seg`` (n,) at fractions ``f``
        (n,) for transforms ``index`` (n,) or one int."""
        r0 = _at_keys(self.rest, index, seg)
        return r0 + f[:, None, None] * (_at_keys(self.rest, index, seg + 1) - r0)

    def at(self, time, index=None):
        """Interpolated transforms: time (N,) shutter time in [0, 1]; index (N,) int in [0, K)
        (default 0). Returns (A (N, 3, 3), b (N, 3)) float64 with world = A @ x + b. Only rows
        of moving transforms are interpolated."""
        a, b, _ = self._evaluate(time, index)
        return a, b

    def inverse_at(self, time, index=None):
        """Inverse of ``at``: (Ainv (N, 3, 3), binv (N, 3)) with local = Ainv @ x + binv
        (A^-1 = S^-1 R^T, with S^-1 precomputed when S is the same at every key)."""
        _, b, ainv = self._evaluate(time, index, linear=False, inverse=True)
        return ainv, -np.einsum("nij,nj->ni", ainv, b)

    def at_and_inverse(self, time, index=None):
        """``at`` and the linear part of ``inverse_at`` from one interpolation:
        (A (N, 3, 3), b (N, 3), Ainv (N, 3, 3))."""
        return self._evaluate(time, index, inverse=True)

    def rates(self, time, index=None, a=None):
        """Time derivatives (dA/dt (N, 3, 3), db/dt (N, 3)) per shutter unit of ``at`` inside
        each time's key segment (one-sided at keys): the translation's exactly; the linear
        part's exactly as w x A for a slerp segment with the same S at both keys (w its constant
        angular velocity), else by a central difference (zero for still and purely translating
        transforms). ``a``: ``at(time, index)[0]`` if already computed."""
        time, index, moving = self._prepare(time, index)
        da = np.zeros((time.size, 3, 3))
        db = np.zeros((time.size, 3))
        if moving.size == 0:
            return da, db
        i = index[moving]
        seg, _ = _segment(time[moving], self.m)
        db[moving] = (self.trans[i, seg + 1] - self.trans[i, seg]) * (self.m - 1)
        turning = moving[~self.lin_static[i]]
        if turning.size:
            it = index[turning]
            ts, _ = _segment(time[turning], self.m)
            spin = self.rest_static[it] & ~_at_keys(self.seg_lerp, it, ts)
            if spin.any():
                rows = turning[spin]
                w = _at_keys(self.seg_omega, it[spin], ts[spin])         # (n, 3)
                ar = np.take(a, rows, axis=0) if a is not None else self._evaluate(time[rows], index[rows])[0]
                da[rows] = np.stack([_cross(w, ar[:, :, j]) for j in range(3)], axis=2)  # loop over columns
                turning = turning[~spin]
        if turning.size:
            tr, it = time[turning], index[turning]
            lo, hi = _segment_bounds(tr, self.m)
            h = np.minimum(1e-5, 0.5 * (hi - lo))
            t_minus, t_plus = np.clip(tr - h, lo, hi), np.clip(tr + h, lo, hi)
            a_plus, _, _ = self._evaluate(t_plus, it)
            a_minus, _, _ = self._evaluate(t_minus, it)
            da[turning] = (a_plus - a_minus) / (t_plus - t_minus)[:, None, None]
        return da, db

    def _evaluate(self, time, index, linear=True, inverse=False):
        """(A or None, b, Ainv or None) at ``time`` for transforms ``index``."""
        time, index, moving = self._prepare(time, index)
        a = np.take(self.lin0, index, axis=0) if linear else None
        ainv = np.take(self.inv0, index, axis=0) if inverse else None
        b = np.take(self.trans[:, 0], index, axis=0)
        moving, shifted = self._split(moving, index)
        if shifted.size:
            b[shifted] = self._translation(time[shifted], index[shifted])
        if moving.size:
            i = index[moving]
            rot, seg, f, b[moving] = self._interp(time[moving], i)
            rest = self._rest(i, seg, f) if linear or not self.rest_static[i].all() else None
            if linear:
                a[moving] = rot @ rest
            if inverse:
                fixed = self.rest_static[i]
                sinv = np.take(self.rest_inv[:, 0], i, axis=0)
                if not fixed.all():
                    v = np.flatnonzero(~fixed)
                    sinv[v] = _inv3(rest[v])
                ainv[moving] = sinv @ np.swapaxes(rot, -1, -2)
        return a, b, ainv


def _turn_maps(axis, rot0, sinv):
    """Per transform and key segment (K, M - 1, 3, 3) the bases Q (rows e1, e2, a: the segment's
    unit turning axis a last), the maps S^-1 R0^T Q^T of ``MotionKeys._turned_back`` and Q R0 of
    ``MotionKeys.turned``, from the axes (K, M - 1, 3) (zero where a segment does not turn: then
    any basis), the rotations at the segments' first keys rot0 (K, M - 1, 3, 3) and S^-1 (K, 3, 3)."""
    n = np.linalg.norm(axis, axis=-1, keepdims=True)
    a = np.where(n > 0, axis / np.where(n > 0, n, 1.0), [0.0, 0.0, 1.0])
    helper = np.where(np.abs(a[..., :1]) < 0.9, [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    e1 = np.cross(a, helper)
    e1 /= np.linalg.norm(e1, axis=-1, keepdims=True)
    basis = np.stack([e1, np.cross(a, e1), a], axis=-2)
    back = sinv[:, None] @ np.swapaxes(rot0, -1, -2) @ np.swapaxes(basis, -1, -2)
    return basis, back, basis @ rot0


def _at_keys(table, index, seg) -> np.ndarray:
    """``table[index, seg]`` of a per-transform, per-key table (K, S, ...) for rows ``index``
    (n,) or one int and ``seg`` (n,), as one np.take (much faster than 2-D fancy indexing)."""
    k, s = table.shape[:2]
    return np.take(table.reshape((k * s,) + table.shape[2:]), np.asarray(index) * s + seg, axis=0)


def _c_rows(a) -> bool:
    """``a`` is a C-ordered 2-D array (rows contiguous) rather than a column-major one."""
    return a.flags.c_contiguous or not a.flags.f_contiguous


_DOT_BLOCK = 16384  # rows per block of dot_rows' C-ordered products (384 KiB of float64)


def dot_rows(a, b) -> np.ndarray:
    """Row-wise dot products (N,) of (N, 3) arrays, either of which may be one (3,) vector, by
    column arithmetic: no BLAS call, whose own threads would compete with the renderer's
    (``a @ v`` on long arrays runs multi-threaded in OpenBLAS), and faster than einsum. Either
    memory layout (C or column-major, as ``rows_like`` makes); the same sums in the same order."""
    if a.ndim == 1:
        a, b = b, a
    if b.ndim == 1:  # (in place with one temporary: fresh (N,) arrays cost more than the products)
        out = a[:, 0] * b[0]
        tmp = a[:, 1] * b[1]
        out += tmp
        out += np.multiply(a[:, 2], b[2], out=tmp)
        return out
    if _c_rows(a) and _c_rows(b) and a.shape != b.shape:  # (broadcasting rows)
        prod = a * b
        out = prod[:, 0] + prod[:, 1]
        out += prod[:, 2]
        return out
    if _c_rows(a) and _c_rows(b):
        # a contiguous product, then two strided sums (same order as column products), by blocks
        # of _DOT_BLOCK rows whose product stays in cache for the sums (a quarter less time on
        # 65536 rows than one product of the whole arrays)
        n = a.shape[0]
        out = np.empty(n, np.result_type(a, b))
        prod = np.empty((min(n, _DOT_BLOCK), 3), out.dtype)
        for start in range(0, n, _DOT_BLOCK):  # loop over blocks of rows
            stop = min(start + _DOT_BLOCK, n)
            pr, o = prod[:stop - start], out[start:stop]
            np.multiply(a[start:stop], b[start:stop], out=pr)
            np.add(pr[:, 0], pr[:, 1], out=o)
            o += pr[:, 2]
        return out
    out = a[:, 0] * b[:, 0]  # a column-major operand: contiguous column products
    tmp = a[:, 1] * b[:, 1]
    out += tmp
    out += np.multiply(a[:, 2], b[:, 2], out=tmp)
    return out


def rows_like(n: int, k: int = 3, dtype=np.float64) -> np.ndarray:
    """An uninitialised (n, k) array stored column by column (Fortran order): the layout of the
    shading arrays, whose column-by-column arithmetic then runs over contiguous memory (an
    (N, 3) float64 array of a 65536-sample chunk does not fit a core's L2 cache, and strided
    column reads touch all of it)."""
    return np.empty((n, k), dtype, order="F")


def take_rows(a, rows) -> np.ndarray:
    """``a[rows]`` for an (N, ...) array ``a`` (rows (M,) int), in ``a``'s memory layout: np.take
    along the contiguous axis (several times faster than 2-D fancy indexing; a column-major
    ``a`` gathered through its transpose stays column-major, without the C-ordered copy np.take
    would make of it)."""
    if a.ndim >= 2 and not _c_rows(a):
        return np.take(a.T, rows, axis=a.ndim - 1).T
    return np.take(a, rows, axis=0)


def scale_rows(a, s, out=None) -> np.ndarray:
    """(N, k) rows of ``a`` (N, k) times ``s`` (N,), column by column (into ``out`` if given, which
    may be ``a``; else in ``a``'s memory layout): twice as fast as the broadcast
    ``a * s[:, None]`` on C-ordered rows, whose inner loop runs over only k elements."""
    if out is None:
        out = np.empty(a.shape, np.result_type(a, s), order="C" if _c_rows(a) else "F")
    for c in range(a.shape[1]):  # loop over the k columns
        np.multiply(a[:, c], s, out=out[:, c])
    return out


def put_rows(out, rows, values) -> None:
    """``out[rows] = values`` for (N, k) ``out`` and (len(rows), k) ``values``, column by column:
    NumPy's scatter of 2-D rows is several times slower than k 1-D scatters."""
    for c in range(out.shape[1]):  # loop over the k columns
        out[:, c][rows] = values[:, c]


def add_rows(out, rows, values) -> None:
    """``out[rows] += values`` (distinct ``rows``) column by column, as ``put_rows``."""
    for c in range(out.shape[1]):  # loop over the k columns
        col = out[:, c]
        col[rows] += values[:, c]


def transform_rows(x, a, b=None) -> np.ndarray:
    """(N, 3) ``x @ a.T + b`` for points or vectors x (N, 3) under one matrix a (3, 3) and
    offset b (3,) (None: vectors), by column arithmetic (no multi-threaded BLAS, see
    ``dot_rows``)."""
    out = np.empty((x.shape[0], 3))
    x0, x1, x2 = x[:, 0], x[:, 1], x[:, 2]
    col, tmp = np.empty(x.shape[0]), np.empty(x.shape[0])  # (reused: fresh arrays cost more)
    for i in range(3):  # loop over the three output columns
        np.multiply(x0, a[i, 0], out=col)
        col += np.multiply(x1, a[i, 1], out=tmp)
        col += np.multiply(x2, a[i, 2], out=tmp)
        if b is not None:
            col += b[i]
        out[:, i] = col
    return out


def apply(a, b, x) -> np.ndarray:
    """Affine map of points: a (N, 3, 3) or (3, 3), b (N, 3) or (3,), x (N, 3) -> (N, 3)."""
    return np.einsum("...ij,...j->...i", a, x) + b


def ray_offset(p, extent=None) -> np.ndarray:
    """(N,) distance in metres to push a ray start off the surface at ``p`` (N, 3) world space
    against self-intersection: OFFSET_REL times the largest coordinate magnitude of ``p`` or of
    ``extent`` (N,) (e.g. the hit triangle's largest vertex coordinate), at least OFFSET_MIN.
    Relative, so it works from millimetre to kilometre scenes."""
    a = np.asarray(p, np.float64).reshape(-1, 3)
    mag, tmp = np.abs(a[:, 0]), np.abs(a[:, 1])  # (column ops, no axis reduction, one temporary)
    np.maximum(mag, tmp, out=mag)
    np.maximum(mag, np.abs(a[:, 2], out=tmp), out=mag)
    if extent is not None:
        np.maximum(mag, np.asarray(extent, np.float64).reshape(-1), out=mag)
    mag *= OFFSET_REL
    return np.maximum(mag, OFFSET_MIN, out=mag).reshape(np.shape(p)[:-1])


@dataclass
class Surface:
    """Surface points at N hits (world space, rows of misses are zero with valid False).

    p (N, 3) position at the ray's time; ng (N, 3) unit geometric normal facing against the ray;
    ns (N, 3) unit interpolated shading normal on ng's side; uv (N, 2); material (N,) int32
    (-1 on misses); obj (N,) int32 (-1 on misses); tri (N,) int64 (-1 on misses);
    velocity (N, 3) dp/dt in metres per shutter unit; front (N,) bool: the ray hit the side the
    object-space winding (counter-clockwise) faces, also under mirroring transforms; offset (N,) ray_offset for new rays leaving p (along ng);
    t (N,) hit distance; valid (N,) bool. ``hit_surface`` builds the (N, k) arrays column-major
    (``rows_like``); the row helpers of this module take either layout."""

    p: np.ndarray
    ng: np.ndarray
    ns: np.ndarray
    uv: np.ndarray
    material: np.ndarray
    obj: np.ndarray
    tri: np.ndarray
    velocity: np.ndarray
    front: np.ndarray
    offset: np.ndarray
    t: np.ndarray
    valid: np.ndarray

    def spawn(self, direction) -> np.ndarray:
        """(N, 3) origins for rays leaving the surface towards ``direction`` (N, 3): p pushed by
        ``offset`` along ng on the side ``direction`` points to."""
        return self.spawn_rows(np.arange(self.p.shape[0]), direction)

    def spawn_rows(self, r, direction, p=None) -> np.ndarray:
        """``spawn`` for rows ``r`` only (sorted distinct row indices, as ``np.flatnonzero``
        gives): (len(r), 3) origins towards ``direction`` (len(r), 3); ``p`` is ``self.p[r]``
        when the caller has already gathered it."""
        every = r.size == self.p.shape[0]  # sorted distinct rows: all of them
        ng = self.ng if every else take_rows(self.ng, r)
        side = (dot_rows(ng, direction) >= 0) * 2.0 - 1.0  # +-1 (a sign product: no branches)
        if p is None:
            p = self.p if every else take_rows(self.p, r)
        side *= self.offset if every else self.offset[r]
        out = np.empty((r.size, 3))  # C-ordered: ray origins for Accel
        for c in range(3):  # loop over the three columns
            col = out[:, c]
            np.multiply(ng[:, c], side, out=col)
            col += p[:, c]
        return out

    def rows(self, idx) -> "Surface":
        """The Surface of rows ``idx``: sorted distinct row indices (as ``np.flatnonzero`` gives);
        ``self``, uncopied, when they are every row."""
        if idx.size == self.p.shape[0]:
            return self
        return Surface(**{f.name: take_rows(getattr(self, f.name), idx) for f in fields(self)})


_STILL, _RIGID, _DEFORMING, _SHIFTED, _TURNING = 0, 1, 2, 3, 4  # kinds of hits in ``surface``


class TriangleTable:
    """Surface data of the scene's still triangles (object transform and vertices the same at
    every key), of the triangles that only translate (still vertices, a transform whose linear
    part is the same at every key) and of those that turn rigidly (still vertices, a transform
    with the same S at every key and slerp in every key segment: ``MotionKeys.turned``), built
    once per scene (``Accel.triangles``; ``Accel.intersect`` hands it to ``surface`` in
    ``Hits.triangles``), so a hit on them is a gather and a barycentric blend (plus, for a
    translating one, the translation since key 0; for a turning one, the rotation and the
    translation at the ray's time).

    still (T,) bool; for still and translating triangles world space at key 0, for turning ones
    the space S x (S of the transform's polar decomposition, before its rotation and
    translation), zero elsewhere: p0 (T, 3) float64 first corner, e1, e2 (T, 3) float64 edges to
    the other corners, ng (T, 3) float64 unit geometric normal (the object-space winding's side,
    kept under mirroring transforms), normals (T, 3, 3) float32 corner shading normals with the
    inverse transpose of the transform applied (not normalised), all stored column-major
    (Fortran order); extent (T,) float64 bound of the world vertex coordinates (as ``surface``
    computes it for ``ray_offset``; turning triangles: ``surface`` adds |b(t)| to reach), reach
    (T,) its part beyond the translation (|A|_inf * max |local|; turning: max |S x| over the
    corners, a bound at any rotation);
    uvs (T, 3, 2) float32 every triangle's corner UVs (``Scene.corner_uvs``, column-major).
    deforming (T,) bool: some vertex of the triangle moves between keys (else hits on a moving
    triangle skip the vertex interpolation). kind (T,) int8: _STILL, _SHIFTED (translating),
    _TURNING, _DEFORMING or _RIGID (other moving transforms, still vertices).
    motion: MotionKeys(scene.object_xform) if already built."""

    _BLOCK = 1 << 18  # triangles per construction block (bounded temporaries)

    def __init__(self, scene, motion: "MotionKeys | None" = None):
        pos = scene.positions
        n_t = int(scene.n_triangles)
        tv = np.asarray(scene.tri_vertices, np.int64)
        obj = np.asarray(scene.tri_object, np.int64)
        self.still = np.zeros(n_t, bool)
        self.deforming = _vary_vertex(scene)[tv].any(axis=1) if n_t else np.zeros(0, bool)
        # column-major (rows_like's layout): hits gather columns and blend them column by column
        self.p0, self.e1, self.e2, self.ng = (np.zeros((n_t, 3), order="F") for _ in range(4))
        self.normals = np.zeros((n_t, 3, 3), np.float32, order="F")
        self.extent, self.reach = np.zeros(n_t), np.zeros(n_t)
        self.kind = np.where(self.deforming, _DEFORMING, _RIGID).astype(np.int8)
        self.uvs = np.asfortranarray(scene.corner_uvs)
        if n_t == 0 or scene.object_xform.shape[0] == 0:
            return
        motion = motion if motion is not None else MotionKeys(scene.object_xform)
        finite = np.isfinite(pos[0]).all(axis=1)
        rigid = ~self.deforming & finite[tv].all(axis=1)
        self.still = motion.static[obj] & rigid
        self.kind[self.still] = _STILL
        moving = ~self.still & rigid
        self.kind[moving & motion.lin_static[obj]] = _SHIFTED
        if motion.m > 1:
            slerp = motion.rest_static & ~motion.seg_lerp.any(axis=1)
            self.kind[moving & ~motion.lin_static[obj] & slerp[obj]] = _TURNING
        ids_all = np.flatnonzero(self.still | (self.kind == _SHIFTED) | (self.kind == _TURNING))
        for i in range(0, ids_all.size, self._BLOCK):  # loop over blocks of triangles, not rays
            ids = ids_all[i:i + self._BLOCK]
            o = obj[ids]
            turning = self.kind[ids] == _TURNING
            a = np.where(turning[:, None, None], motion.rest[o, 0], motion.lin0[o])
            ainv = np.where(turning[:, None, None], motion.rest_inv[o, 0], motion.inv0[o])
            b = np.where(turning[:, None], 0.0, motion.trans[o, 0])
            local = pos[0][tv[ids]].astype(np.float64)                 # (k, 3, 3)
            self.p0[ids] = apply(a, b, local[:, 0])
            self.e1[ids] = e1 = np.einsum("nij,nj->ni", a, local[:, 1] - local[:, 0])
            self.e2[ids] = e2 = np.einsum("nij,nj->ni", a, local[:, 2] - local[:, 0])
            self.ng[ids] = _normalize(_cross(e1, e2) * _mirror_sign(a)[:, None])
            self.normals[ids] = np.einsum("nji,ncj->nci", ainv, scene.corner_normals[ids].astype(np.float64))
            self.extent[ids] = _extent(a, b, local)
            self.reach[ids] = _extent(a, np.zeros_like(b), local)
            if turning.any():  # |R S x|_inf <= |S x|, whatever the rotation
                rest = np.einsum("nij,ncj->nci", a[turning], local[turning])
                self.reach[ids[turning]] = np.sqrt(np.einsum("nci,nci->nc", rest, rest)).max(axis=1)


def surface(scene, hits, time, dir, motion: "MotionKeys | None" = None) -> Surface:
    """Surface points for ``hits`` (``accel.Hits``) of rays with directions ``dir`` (N, 3) at
    shutter times ``time`` (N,). Positions, normals and velocities are evaluated at each ray's
    time from the scene's keys (vertex keys interpolated linearly, transforms as ``MotionKeys``).
    ``motion``: MotionKeys(scene.object_xform) if already built (``Accel.motion``). Hits on
    still triangles are read from ``hits.triangles`` (a TriangleTable) when it is set."""
    idx, h = hit_surface(scene, hits, time, dir, motion)
    return h if idx.size == hits.t.shape[0] else expand_surface(h, idx, hits)


def hit_surface(scene, hits, time, dir, motion: "MotionKeys | None" = None):
    """``surface`` of the rays that hit only: (idx (H,) int64 sorted rows of ``hits`` with a hit,
    Surface (H rows) of those rows); ``expand_surface`` gives ``surface``'s N rows."""
    n = hits.t.shape[0]
    time = np.broadcast_to(np.asarray(time, np.float64), (n,))
    dir = np.asarray(dir, np.float64)
    idx = np.flatnonzero(hits.tri >= 0)
    return idx, _hit_rows(scene, hits, idx if idx.size < n else slice(None), time, dir, motion)


def expand_surface(h, idx, hits) -> Surface:
    """The N-row Surface of ``hits`` from ``hit_surface``'s (idx, h): misses zero and not valid."""
    n = hits.t.shape[0]
    valid = hits.tri >= 0
    out = Surface(p=np.zeros((n, 3)), ng=np.zeros((n, 3)), ns=np.zeros((n, 3)), uv=np.zeros((n, 2)),
                  material=np.full(n, -1, np.int32), obj=np.full(n, -1, np.int32),
                  tri=np.full(n, -1, np.int64), velocity=np.zeros((n, 3)), front=np.zeros(n, bool),
                  offset=np.zeros(n), t=np.where(valid, hits.t, np.inf), valid=valid)
    if idx.size:
        for f in fields(Surface):  # loop over the fields
            if f.name not in ("t", "valid"):
                a = getattr(out, f.name)
                if a.ndim == 2:
                    put_rows(a, idx, getattr(h, f.name))
                else:
                    a[idx] = getattr(h, f.name)
    return out


def _hit_rows(scene, hits, idx, time, dir, motion):
    """The Surface of hit rows ``idx`` (sorted indices of hits, or slice(None) when every ray
    hit) of ``surface``'s arguments, with one row per element of ``idx``."""
    tri = hits.tri[idx]
    n = tri.shape[0]
    u, v = hits.u[idx], hits.v[idx]
    table = getattr(hits, "triangles", None)
    if table is None:  # every hit evaluated from the keys
        kind = np.full(n, _DEFORMING, np.int8)
    else:
        kind = np.take(table.kind, tri)
    present = np.flatnonzero(np.bincount(kind, minlength=5)).tolist()
    vel = np.zeros((n, 3), order="F")
    if any(k in present for k in (_STILL, _SHIFTED, _TURNING)):
        # rows in the table (it holds zeros for the others): every row at once
        p, ng, nrm, extent = _still_rows(table, tri, u, v)
        for moved, fn in ((_SHIFTED, _shift_rows), (_TURNING, _turn_rows)):
            if moved in present:
                motion = motion if motion is not None else MotionKeys(scene.object_xform)
                rows = np.flatnonzero(kind == moved)
                t_rows = time[idx][rows] if isinstance(idx, np.ndarray) else time[rows]
                fn(motion, np.take(scene.tri_object, tri[rows]).astype(np.int64), t_rows, rows,
                   (p, ng, nrm), vel, extent, np.take(table.reach, tri[rows]))
    else:
        p, ng, nrm, extent = rows_like(n), rows_like(n), rows_like(n), np.empty(n)
    keyed = [k for k in present if k in (_RIGID, _DEFORMING)]
    if keyed:  # the hits evaluated from the keys, both kinds in one batch (vertex keys
        # interpolated for all of them: exact for still vertices, whose rate is then zero)
        rows = np.flatnonzero(kind == keyed[0]) if len(keyed) == 1 else np.flatnonzero((kind == _RIGID) | (kind == _DEFORMING))
        tr, ur, vr = tri[rows], u[rows], v[rows]
        w = np.stack([1.0 - ur - vr, ur, vr], axis=1)               # (n, 3) corner weights
        motion = motion if motion is not None else MotionKeys(scene.object_xform)
        t_rows = time[idx][rows] if isinstance(idx, np.ndarray) else time[rows]
        mp, mng, mnrm, extent[rows], mvel = _moving_rows(scene, motion, tr, t_rows, w, rigid=keyed == [_RIGID])
        for a, b in ((p, mp), (ng, mng), (nrm, mnrm), (vel, mvel)):  # loop over four fields
            put_rows(a, rows, b)
    d = dir if not isinstance(idx, np.ndarray) else take_rows(dir, idx)
    # (sign products and a masked fallback: broadcast np.where on (n, 3) is slow)
    front = dot_rows(ng, d) < 0
    ng = scale_rows(ng, front * 2.0 - 1.0, out=ng)  # (in place: ng and nrm are this call's own arrays)
    ns_len = np.sqrt(dot_rows(nrm, nrm))
    ns = scale_rows(nrm, 1.0 / np.maximum(ns_len, 1e-300), out=nrm)
    flat = np.flatnonzero(~(ns_len > 1e-12))
    if flat.size:  # no usable shading normal: the geometric one
        ns[flat] = ng[flat]
    scale_rows(ns, 1.0 - (dot_rows(ns, ng) < 0) * 2.0, out=ns)
    if table is None:
        uvs = np.take(scene.corner_uvs, tri, axis=0).T                  # (2, 3, n) float32: [axis, corner]
    else:
        uvs = np.take(table.uvs.T, tri, axis=2)
    uv = rows_like(n, 2)
    w0 = 1.0 - u - v
    for i in range(2):  # loop over the two columns
        col = uv[:, i]
        np.multiply(w0, uvs[i, 0], out=col)
        col += u * uvs[i, 1]
        col += v * uvs[i, 2]
    return Surface(p=p, ng=ng, ns=ns, uv=uv, material=np.take(scene.tri_material, tri).astype(np.int32, copy=False),
                   obj=np.take(scene.tri_object, tri).astype(np.int32, copy=False), tri=tri, velocity=vel, front=front,
                   offset=ray_offset(p, extent), t=hits.t[idx], valid=np.ones(n, bool))


def _still_rows(table, tri, u, v):
    """Position, unit geometric normal (winding side), world shading normal (not normalised)
    and extent (n, 3) / (n,) of hits on triangles ``tri`` (n,) at barycentrics u, v (n,), from
    the TriangleTable (zeros for triangles that are not still); (n, 3) arrays column-major."""
    p = take_rows(table.p0, tri)
    e = take_rows(table.e1, tri)
    for c in range(3):  # loop over the three columns: p += u e1, then p += v e2
        col = e[:, c]
        col *= u
        p[:, c] += col
    e = take_rows(table.e2, tri)
    for c in range(3):  # loop over the three columns
        col = e[:, c]
        col *= v
        p[:, c] += col
    c = np.take(table.normals.T, tri, axis=2)                        # (3, 3, n) float32: [axis, corner]
    nrm = rows_like(tri.shape[0])
    w0 = 1.0 - u - v
    for i in range(3):  # loop over the three columns
        col = nrm[:, i]
        np.multiply(w0, c[i, 0], out=col)
        col += u * c[i, 1]
        col += v * c[i, 2]
    return p, take_rows(table.ng, tri), nrm, np.take(table.extent, tri)


def _shift_rows(motion, obj, t, rows, fields, vel, extent, reach) -> None:
    """Move the key-0 table rows ``rows`` (n,) of the position ``fields[0]`` (N, 3) (fields: the
    position, geometric and shading normals of ``_still_rows``) by the translation of their
    objects ``obj`` (n,) from key 0 to times ``t`` (n,) (a transform whose linear part never
    changes); their velocity (rows of ``vel``) is the translation's rate in the key segment, their
    ``extent`` |b(t)|_inf + ``reach`` (n,)."""
    b, step = _translation_rows(motion, obj, *_segment(t, motion.m))
    add_rows(fields[0], rows, b - np.take(motion.trans[:, 0], obj, axis=0))
    put_rows(vel, rows, step)
    extent[rows] = _inf_norm(b) + reach


def _turn_rows(motion, obj, t, rows, fields, vel, extent, reach) -> None:
    """Turn the table rows ``rows`` (n,) of ``fields`` (the position, geometric and shading
    normals (N, 3) of ``_still_rows``, in the space S x of their objects ``obj`` (n,), each one S
    at every key and slerp in every key segment) by their rotations at times ``t`` (n,)
    (``MotionKeys.turned``) and move the positions by the translation; their velocity (rows of
    ``vel``) is w x R(t) S x + db/dt, w the segment's angular velocity (``MotionKeys.rates``), their
    ``extent`` |b(t)|_inf + ``reach`` (n,)."""
    seg, f = _segment(t, motion.m)
    b, step = _translation_rows(motion, obj, seg, f)
    p, ng, nrm = motion.turned(obj, seg, f, [take_rows(a, rows) for a in fields])
    v = _cross(_at_keys(motion.seg_omega, obj, seg), p)
    v += step
    put_rows(vel, rows, v)
    p += b
    for a, x in zip(fields, (p, ng, nrm)):  # loop over the three fields
        put_rows(a, rows, x)
    extent[rows] = _inf_norm(b) + reach


def _translation_rows(motion, obj, seg, f):
    """(translation b (n, 3), its rate db/dt (n, 3) per shutter unit) of transforms ``obj`` (n,)
    in key segments ``seg`` (n,) at fractions ``f`` (n,) (``_segment``), linear in each segment."""
    b0 = _at_keys(motion.trans, obj, seg)
    step = _at_keys(motion.trans, obj, seg + 1) - b0
    b = b0 + f[:, None] * step
    step *= motion.m - 1
    return b, step


def _inf_norm(a) -> np.ndarray:
    """(n,) max |a_i| of the rows of (n, 3) ``a``."""
    ab = np.abs(a)
    return np.maximum(np.maximum(ab[:, 0], ab[:, 1]), ab[:, 2])


def _moving_rows(scene, motion, tri, t, w, rigid=False):
    """Position, unit geometric normal (winding side), world shading normal (not normalised),
    extent and velocity (dp/dt, metres per shutter unit) of hits on triangles ``tri`` (n,) with
    corner weights ``w`` (n, 3), evaluated at their times ``t`` (n,). rigid: the triangles'
    vertices are the same at every key (only the transform moves)."""
    obj = scene.tri_object[tri]
    corners = np.take(scene.tri_vertices, tri, axis=0)               # (n, 3)
    if rigid:
        local, rate = np.take(scene.positions[0], corners, axis=0).astype(np.float64), None
    else:
        local, rate = _local_corners(scene, corners, t)              # (n, 3, 3)
    a, b, ainv = motion.at_and_inverse(t, obj)
    x = np.einsum("nc,nci->ni", w, local)                           # object-space point
    p = apply(a, b, x)
    e1 = np.einsum("nij,nj->ni", a, local[:, 1] - local[:, 0])
    e2 = np.einsum("nij,nj->ni", a, local[:, 2] - local[:, 0])
    ng = _normalize(_cross(e1, e2) * _mirror_sign(a)[:, None])      # mirrors keep the outside
    # dp/dt = A' x + A x' + b' inside the key segment (one-sided at keys)
    da, db = motion.rates(t, obj, a)
    vel = apply(da, db, x)
    if rate is not None:
        vel += np.einsum("nij,nj->ni", a, np.einsum("nc,nci->ni", w, rate))
    n_obj = np.einsum("nc,nci->ni", w, np.take(scene.corner_normals, tri, axis=0).astype(np.float64))
    nrm = np.einsum("nji,nj->ni", ainv, n_obj)                      # inverse transpose
    return p, ng, nrm, _extent(a, b, local), vel


def _vary_vertex(scene) -> np.ndarray:
    """(V,) bool: the vertex's position differs between keys."""
    pos = scene.positions
    return np.any(pos != pos[:1], axis=(0, 2))


def _mirror_sign(a) -> np.ndarray:
    """(n,) -1 where the linear maps a (n, 3, 3) mirror (negative determinant), else 1."""
    det = dot_rows(a[:, :, 0], _cross(a[:, :, 1], a[:, :, 2]))
    return np.where(det < 0, -1.0, 1.0)


def _extent(a, b, local) -> np.ndarray:
    """(n,) bound of the world vertex coordinates of triangles ``local`` (n, 3, 3) under x -> a x
    + b: |b| + |A|_inf * max |local|."""
    a, b, local = np.abs(a), np.abs(b), np.abs(local).reshape(-1, 9)
    row = a[:, :, 0] + a[:, :, 1] + a[:, :, 2]                      # (n, 3) row sums of |A|
    return (np.maximum(np.maximum(b[:, 0], b[:, 1]), b[:, 2])
            + np.maximum(np.maximum(row[:, 0], row[:, 1]), row[:, 2]) * local.max(axis=1))


def world_corners(scene, motion, tri, t) -> np.ndarray:
    """(n, 3, 3) float64 world-space corners of triangles ``tri`` (n,) at shutter times ``t`` (n,):
    vertex keys interpolated linearly, object transforms by ``motion`` (a MotionKeys of
    ``scene.object_xform``; None only for a scene without objects)."""
    local, _ = _local_corners(scene, np.take(scene.tri_vertices, tri, axis=0).astype(np.int64), t)
    if motion is None:
        return local
    a, b = motion.at(t, np.take(scene.tri_object, tri))
    return np.einsum("nij,ncj->nci", a, local) + b[:, None, :]


def _local_corners(scene, corners, t):
    """(n, 3, 3) object-space corners of triangles with vertex ids ``corners`` (n, 3) at times t,
    and their time derivative (n, 3, 3) per shutter unit inside the key segment."""
    pos = scene.positions
    m = scene.motion_keys
    if m == 1:
        local = np.take(pos[0], corners, axis=0).astype(np.float64)
        return local, np.zeros_like(local)
    seg, f = _segment(t, m)
    flat = pos.reshape(-1, 3)                                       # (M * V, 3)
    at = seg[:, None] * pos.shape[1] + corners                      # (n, 3) rows of key seg
    p0 = np.take(flat, at, axis=0).astype(np.float64)
    step = np.take(flat, at + pos.shape[1], axis=0).astype(np.float64) - p0
    return p0 + f[:, None, None] * step, step * (m - 1)


def _segment(time, m):
    """Key segment index (N,) in [0, m-2] and fraction (N,) in [0, 1] of shutter times."""
    x = np.clip(np.asarray(time, np.float64), 0.0, 1.0) * (m - 1)
    seg = np.minimum(np.floor(x).astype(np.int64), m - 2)
    return seg, x - seg


def _segment_bounds(time, m):
    """Shutter times (N,), (N,) of the keys bounding each time's segment (0, 0 when m == 1)."""
    if m == 1:
        z = np.zeros_like(np.asarray(time, np.float64))
        return z, z
    seg, _ = _segment(time, m)
    return seg / (m - 1), (seg + 1) / (m - 1)


def _normalize(v) -> np.ndarray:
    """Unit rows of (n, 3) ``v`` (zero rows stay zero)."""
    n = np.sqrt(dot_rows(v, v))
    return v / np.maximum(n, 1e-300)[:, None]


def _inv3(a) -> np.ndarray:
    """Batched inverse of (N, 3, 3) float64 by the adjugate (closed form, no LAPACK call per
    batch); matrices with |det| <= 1e-300 (zero scale) get the pseudo-inverse."""
    a = np.asarray(a, np.float64)
    c0 = _cross(a[:, 1], a[:, 2])        # cofactor rows: adj(a)[:, :, k] = c_k
    c1 = _cross(a[:, 2], a[:, 0])
    c2 = _cross(a[:, 0], a[:, 1])
    det = a[:, 0, 0] * c0[:, 0] + a[:, 0, 1] * c0[:, 1] + a[:, 0, 2] * c0[:, 2]
    ok = np.abs(det) > 1e-300
    inv_det = 1.0 / np.where(ok, det, 1.0)
    out = np.empty_like(a)
    out[:, :, 0] = c0 * inv_det[:, None]
    out[:, :, 1] = c1 * inv_det[:, None]
    out[:, :, 2] = c2 * inv_det[:, None]
    bad = np.flatnonzero(~ok)
    if bad.size:
        out[bad] = np.linalg.pinv(a[bad])
    return out


def _polar_rotation(lin) -> np.ndarray:
    """(N, 3, 3) rotation of the polar decomposition of (N, 3, 3) (negated for mirrors, as
    Cycles does, so it stays a proper rotation)."""
    u, _, vt = np.linalg.svd(lin)
    r = u @ vt
    neg = np.linalg.det(r) < 0
    r[neg] *= -1.0
    return r


def _matrix_to_quat(r) -> np.ndarray:
    """(N, 4) unit quaternions (w, x, y, z) of (N, 3, 3) rotations (Shepperd's method)."""
    m = r
    tr = m[:, 0, 0] + m[:, 1, 1] + m[:, 2, 2]
    cand = np.stack([tr, m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]], axis=1)
    k = np.argmax(cand, axis=1)
    q = np.empty((r.shape[0], 4))
    s = np.sqrt(np.maximum(1.0 + 2.0 * cand[np.arange(len(k)), k] - tr, 1e-300)) * 2.0  # 4 * |q_k|
    w_ = np.stack([0.25 * s,
                   (m[:, 2, 1] - m[:, 1, 2]) / s, (m[:, 0, 2] - m[:, 2, 0]) / s, (m[:, 1, 0] - m[:, 0, 1]) / s], 1)
    x_ = np.stack([(m[:, 2, 1] - m[:, 1, 2]) / s, 0.25 * s,
                   (m[:, 0, 1] + m[:, 1, 0]) / s, (m[:, 0, 2] + m[:, 2, 0]) / s], 1)
    y_ = np.stack([(m[:, 0, 2] - m[:, 2, 0]) / s, (m[:, 0, 1] + m[:, 1, 0]) / s,
                   0.25 * s, (m[:, 1, 2] + m[:, 2, 1]) / s], 1)
    z_ = np.stack([(m[:, 1, 0] - m[:, 0, 1]) / s, (m[:, 0, 2] + m[:, 2, 0]) / s,
                   (m[:, 1, 2] + m[:, 2, 1]) / s, 0.25 * s], 1)
    for j, cand_q in enumerate((w_, x_, y_, z_)):
        q[k == j] = cand_q[k == j]
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _quat_to_matrix(q) -> np.ndarray:
    """(N, 3, 3) rotations of (N, 4) quaternions (w, x, y, z), normalised first."""
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], axis=1)


def _rotate_inv(q, v) -> np.ndarray:
    """(n, 3): vectors v (n, 3) rotated by the inverse of unit quaternions q (n, 4) (w, x, y, z)."""
    w = q[:, :1]
    u = -q[:, 1:]
    return v + 2.0 * _cross(u, _cross(u, v) + w * v)


def _cross(a, b) -> np.ndarray:
    """Row-wise cross products of (n, 3) arrays (faster than np.cross for long arrays)."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape), order="C" if _c_rows(a) and _c_rows(b) else "F")
    out[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    out[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    out[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return out

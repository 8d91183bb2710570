"""Per-triangle curvature from the mesh's shading normals (corner normal differences).

For a triangle with corners p0, p1, p2 and unit corner normals n0, n1, n2, the shape operator K
(dn = K dp on the tangent plane) is fitted to the two edges: K (p_i - p0) = n_i - n0 (tangential
parts), then symmetrised. A convex sphere of radius R with outward normals gives K = (I - n n^T)/R;
flat shading gives 0. This is the ``shape_op`` of ``covariance_chain.reflect``.
"""
from __future__ import annotations

import numpy as np

DEGENERATE_AREA = 1e-12   # relative |e1 x e2| / |e|^2 below which a triangle gets no curvature


def shape_operators(scene) -> np.ndarray:
    """(T, 3, 3) float64 symmetric object-space shape operators (1/m) of every triangle, from
    key-0 positions and corner normals; degenerate or non-finite triangles get 0."""
    p = np.asarray(scene.positions[0], np.float64)[scene.tri_vertices.astype(np.int64)]   # (T,3,3)
    n = np.asarray(scene.corner_normals, np.float64)
    n = n / np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-300)
    e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    nf = np.cross(e1, e2)
    area2 = np.linalg.norm(nf, axis=1)
    scale2 = np.maximum(np.sum(e1 * e1, 1), np.sum(e2 * e2, 1))
    ok = np.isfinite(area2) & (area2 > DEGENERATE_AREA * scale2) & np.all(np.isfinite(n), axis=(1, 2))
    safe = np.where(ok, area2, 1.0)
    nf = nf / safe[:, None]
    t1 = e1 / np.maximum(np.linalg.norm(e1, axis=1, keepdims=True), 1e-300)
    t2 = np.cross(nf, t1)
    T = np.stack([t1, t2], axis=1)                                  # (T, 2, 3)
    E = T @ np.stack([e1, e2], axis=-1)                             # (T, 2, 2) columns: edges
    D = T @ np.stack([n[:, 1] - n[:, 0], n[:, 2] - n[:, 0]], axis=-1)
    det = E[:, 0, 0] * E[:, 1, 1] - E[:, 0, 1] * E[:, 1, 0]
    det = np.where(ok & (np.abs(det) > 0), det, 1.0)
    Einv = np.stack([np.stack([E[:, 1, 1], -E[:, 0, 1]], -1), np.stack([-E[:, 1, 0], E[:, 0, 0]], -1)], 1)
    K2 = D @ (Einv / det[:, None, None])
    K2 = 0.5 * (K2 + np.swapaxes(K2, 1, 2))
    K3 = np.swapaxes(T, 1, 2) @ K2 @ T
    K3 = np.where((ok & np.all(np.isfinite(K3), axis=(1, 2)))[:, None, None], K3, 0.0)
    return K3


def to_world(K_obj: np.ndarray, linear: np.ndarray) -> np.ndarray:
    """World shape operators (N, 3, 3) from object-space ones (N, 3, 3) under object-to-world
    linear parts ``linear`` (N, 3, 3): K R^T-rotated and divided by the uniform scale
    s = |det|^(1/3) (exact for rotations with uniform scale, an approximation otherwise)."""
    A = np.asarray(linear, np.float64)
    s = np.cbrt(np.abs(np.linalg.det(A)))
    s = np.where(np.isfinite(s) & (s > 0), s, 1.0)
    R = A / s[:, None, None]
    return R @ np.asarray(K_obj, np.float64) @ np.swapaxes(R, 1, 2) / s[:, None, None]

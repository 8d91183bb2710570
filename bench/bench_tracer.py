"""Ray-casting limit of covblur's embreex tracer: primary and shadow rays per second.

Scene: about 100k triangles (a subdivided ground, five still spheres, a rigidly moving sphere, a
spinning box and a deforming sphere), a thin-lens camera with depth of field, a 3-key shutter,
320x180 pixels. Primary rays: ``Accel.intersect`` of the camera rays of ``--spp`` stratified
samples per pixel; shadow rays: ``Accel.occluded`` from every hit towards points on an area
light. Camera-ray generation and surface evaluation are timed apart from the ray casting.

    .venv/bin/python bench/bench_tracer.py [--spp 4] [--threads 0] [--repeat 3]
"""
from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from core.accel import Accel, _bvh  # noqa: E402
from core.build import (SceneBuilder, box_mesh, look_at, rotate, sphere_mesh,  # noqa: E402
                        translate)
from core.camera import Camera  # noqa: E402
from core.geometry import MotionKeys, surface  # noqa: E402
from core.sampling import stratified_samples  # noqa: E402


def grid_mesh(size: float, n: int):
    """An n x n quad grid in z = 0 (2 n^2 triangles)."""
    x = np.linspace(-size / 2, size / 2, n + 1)
    gx, gy = np.meshgrid(x, x, indexing="ij")
    v = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], 1)
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    a = (i * (n + 1) + j).ravel()
    b, c, d = a + n + 1, a + n + 2, a + 1
    return v, np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])


def bench_scene(width=320, height=180):
    keys = 3
    b = SceneBuilder(width, height, keys)
    grey = b.material(diffuse=(0.6, 0.6, 0.6))
    red = b.material(diffuse=(0.8, 0.2, 0.1), specular_weight=0.3, roughness=0.3)
    gv, gf = grid_mesh(20.0, 100)                                   # 20k
    b.mesh(gv, gf, grey, name="ground")
    sv, sf, suv = sphere_mesh(0.6, 112, 56)                         # ~12.3k each
    for k in range(5):
        b.mesh(sv, sf, grey, xform=translate(-3 + 1.5 * k, 1.5, 0.6), uvs=suv, normals=sv, name=f"still{k}")
    mv, mf, muv = sphere_mesh(0.7, 128, 64)                         # ~16k, rigid motion
    b.mesh(mv, mf, red, xform=[translate(-1.0 + 0.6 * k, -0.5, 0.7) for k in range(keys)], uvs=muv,
           normals=mv, name="mover")
    bv, bf, _ = box_mesh(0.8, 0.8, 0.8)
    b.mesh(bv, bf, red, xform=[translate(2.0, -0.8, 0.5) @ rotate((0, 0, 1), 0.5 * k) for k in range(keys)],
           name="spinner")
    dv, df, duv = sphere_mesh(0.5, 64, 32)                          # ~4k, deforming
    squash = [dv * [1.0, 1.0, 1.0 - 0.25 * k] for k in range(keys)]
    b.mesh(dv, df, grey, xform=translate(0.5, 0.8, 0.5), vertex_keys=squash, name="squash")
    b.rect_light((30, 30, 30), 2.0, 2.0, translate(0, 0, 6))
    b.set_camera(look_at((0, -8, 3), (0, 0, 0.6)), lens_mm=40, fstop=2.0, focus_distance=8.0)
    return b.build()


def acc_world_t0(scene):
    """(T, 3, 3) float32 world-space triangles of ``scene`` at shutter time 0."""
    keys = MotionKeys(scene.object_xform)
    obj = scene.tri_object
    a, b = keys.at(np.zeros(len(obj)), obj)
    local = scene.positions[0][scene.tri_vertices].astype(np.float64)
    return (np.einsum("nij,ncj->nci", a, local) + b[:, None]).astype(np.float32)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--spp", type=int, default=4)
    ap.add_argument("--threads", type=int, default=0)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)

    t0 = time.perf_counter()
    scene = bench_scene()
    acc = Accel(scene, threads=args.threads)
    t_build = time.perf_counter() - t0
    cam = Camera(scene)
    w, h = (int(v) for v in scene.resolution)
    rng = np.random.default_rng(0)
    smp = stratified_samples(np.full(w * h, args.spp), np.arange(w * h), w, rng, scene.active_dims(),
                             scene.shutter_curve)
    n = len(smp)
    best = dict(camera=np.inf, primary=np.inf, surface=np.inf, shadow=np.inf)
    for _ in range(args.repeat):
        t = time.perf_counter()
        org, d = cam.rays(smp.px, smp.lens, smp.time)
        best["camera"] = min(best["camera"], time.perf_counter() - t)
        t = time.perf_counter()
        hits = acc.intersect(org, d, smp.time, cam.clip_tmax(smp.px))
        best["primary"] = min(best["primary"], time.perf_counter() - t)
        t = time.perf_counter()
        srf = surface(scene, hits, smp.time, d, acc.motion)
        best["surface"] = min(best["surface"], time.perf_counter() - t)
        idx = np.flatnonzero(srf.valid)
        target = np.array([0.0, 0.0, 6.0]) + np.column_stack([rng.uniform(-1, 1, (idx.size, 2)), np.zeros(idx.size)])
        to = target - srf.p[idx]
        dist = np.linalg.norm(to, axis=1)
        wi = to / dist[:, None]
        wi_all = np.zeros_like(srf.p)
        wi_all[idx] = wi
        start = srf.spawn(wi_all)[idx]
        t = time.perf_counter()
        blocked = acc.occluded(start, wi, smp.time[idx], dist * (1 - 1e-6))
        best["shadow"] = min(best["shadow"], time.perf_counter() - t)
    # reference: the same rays against one plain embree BVH of all triangles frozen at time 0
    raw = _bvh(acc_world_t0(scene))
    o32, d32 = org.astype(np.float32), d.astype(np.float32)
    t_raw = np.inf
    for _ in range(args.repeat):
        t = time.perf_counter()
        raw.run(o32, d32, dists=cam.clip_tmax(smp.px).astype(np.float32), output=1)
        t_raw = min(t_raw, time.perf_counter() - t)
    acc.close()
    kinds = {}
    for g in acc.groups:
        kinds[g.kind] = kinds.get(g.kind, 0) + len(g.tri_map)
    print(f"scene: {scene.n_triangles} triangles ({', '.join(f'{k} {v}' for k, v in kinds.items())}), "
          f"{w}x{h}, {args.spp} spp, {acc.threads} threads, build {t_build:.2f} s")
    print(f"primary rays:  {n} rays, {hits.hit.mean():.0%} hit, {n / best['primary'] / 1e6:.2f} M rays/s "
          f"(camera rays {n / best['camera'] / 1e6:.2f} M/s, surface {n / best['surface'] / 1e6:.2f} M/s)")
    print(f"reference:     plain embree, one thread, no motion: {n / t_raw / 1e6:.2f} M rays/s")
    print(f"shadow rays:   {idx.size} rays, {blocked.mean():.0%} blocked, {idx.size / best['shadow'] / 1e6:.2f} M rays/s")
    return best


if __name__ == "__main__":
    main()

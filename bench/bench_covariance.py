"""Benchmark of the covariance algebra: a full light -> surface -> lens chain on batched paths.

    .venv/bin/python bench/bench_covariance.py [--paths 1000000] [--chunk 65536] [--threads 2]
    .venv/bin/python bench/bench_covariance.py --scenes /tmp/covblur_bench_adaptive/snooker_0.5.npz \
        /tmp/covblur_bench_adaptive/helicopter_0.5.npz [--repeat 5] [--cov-paths 16] [--tile 2]

With --scenes (exported core.scene.Scene files, e.g. bench/bench_adaptive.py's cache): the
adaptive renderer's covariance pass alone, built as core.adaptive builds it (TraceContext with one
ray-tracing thread per worker, OcclusionGrid.build, CovarianceTracer) and traced over every
pixel: the CPU time of the setup and of CovarianceTracer.trace with one worker, and the wall
time of the trace with two workers, each the best of --repeat runs taken back to back.

Chain per path (core.covariance_chain, as the adaptive renderer calls it): rect light leaving
obliquely, travel, occlusion, glossy reflection on a curved, textured, moving surface (rotate,
project, moving frame, curvature, symmetry, cosine, texture, Woodbury BRDF, curvature, rotate,
unproject, moving frame back), travel to the lens, thin lens into (px, py, u, v, t), then eq. 21
accumulation per pixel and the density/filter of the pixels. Chunks run on a thread pool (NumPy
releases the GIL in its kernels). Prints paths per second and microseconds per path.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
from core import covariance as cv            # noqa: E402
from core import covariance_chain as ch      # noqa: E402
from core import density as dn               # noqa: E402


def make_inputs(n, rng):
    """Random but plausible per-path geometry (world space, metres, shutter units)."""
    def unit(a):
        return a / np.linalg.norm(a, axis=1, keepdims=True)
    n_surf = unit(rng.normal(size=(n, 3)) * [0.3, 0.3, 1.0] + [0, 0, 1])
    d_in = unit(rng.normal(size=(n, 3)) * [0.5, 0.5, 0.2] - [0, 0, 1])
    n_light = unit(-d_in + rng.normal(size=(n, 3)) * 0.3)
    lx, ly = ch.any_frame(n_light)
    d_out = unit(rng.normal(size=(n, 3)) * [0.4, 0.4, 0.2] + [0, 0, 1])
    K = np.zeros((n, 3, 3))
    K[:, 0, 0], K[:, 1, 1] = 0.5, 2.0
    tex = np.zeros((n, 3, 3))
    tex[:, 0, 0] = tex[:, 1, 1] = 40.0
    return dict(n_light=n_light, lx=lx, ly=ly, d_in=d_in, n_surf=n_surf, d_out=d_out, K=K,
                tex=tex, vel=rng.normal(size=(n, 3)) * 0.5, spin=rng.normal(size=(n, 3)) * 0.2,
                sizes=rng.uniform(0.1, 1.0, (n, 2)), d1=rng.uniform(1, 5, n),
                d2=rng.uniform(2, 10, n), rough=rng.uniform(0.1, 0.8, n))


def chain(g, cam_rot):
    """The light -> surface -> lens chain; returns S over (px, py, u, v, t), (n, 5, 5)."""
    pc = ch.PathCov.area_light(cv.light_rect(g["sizes"][:, 0], g["sizes"][:, 1]),
                               g["lx"], g["ly"], g["n_light"], g["d_in"])
    pc.travel(g["d1"]).occlude(np.eye(3) / 3.0, 0.1)
    pc.reflect(g["n_surf"], g["d_out"], cv.brdf_ggx(g["rough"]), shape_op=g["K"],
               texture=g["tex"], velocity=g["vel"], spin=g["spin"])
    return pc.travel(g["d2"]).lens(cam_rot, 4.0, 0.02, 1000.0)


def bench_pass(paths, repeat, k, tile):
    """Setup and trace times of the covariance pass on exported scenes (module docstring)."""
    from core.covariance_pass import CovarianceTracer
    from core.occlusion_grid import OcclusionGrid
    from core.scene import Scene
    from core.settings import RenderSettings
    from core.uniform import TraceContext

    for path in paths:
        scene = Scene.load(path)
        settings = RenderSettings(covariance_paths=k, covariance_tile=tile)
        w, h = (int(v) for v in scene.resolution)
        pixels = np.arange(w * h)
        setup, cpu, wall = [], [], []
        for r in range(repeat):
            for workers in (1, 2):
                rng = np.random.default_rng(np.random.SeedSequence([1, 0xC0B]))
                c0 = time.process_time()
                ctx = TraceContext(scene, settings, threads=1)
                tracer = CovarianceTracer(ctx, OcclusionGrid.build(scene, settings.grid_resolution, rng))
                if workers == 1:
                    setup.append(time.process_time() - c0)
                t0, c0 = time.perf_counter(), time.process_time()
                field = tracer.trace(pixels, k, rng, tile=tile, workers=workers)
                if workers == 1:
                    cpu.append(time.process_time() - c0)
                else:
                    wall.append(time.perf_counter() - t0)
                ctx.accel.close()
        print(f"{os.path.basename(path)}: {w}x{h}, {field.paths} paths: setup {min(setup):.3f} s CPU, "
              f"trace {min(cpu):.3f} s CPU (1 worker), {min(wall):.3f} s wall (2 workers); "
              f"best of {repeat}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--paths", type=int, default=1_000_000)
    ap.add_argument("--chunk", type=int, default=8192)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--scenes", nargs="*", default=None, help="exported scenes: time the covariance pass")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--cov-paths", type=int, default=16)
    ap.add_argument("--tile", type=int, default=2)
    args = ap.parse_args(argv)
    if args.scenes:
        bench_pass(args.scenes, args.repeat, args.cov_paths, args.tile)
        return
    rng = np.random.default_rng(0)
    cam_rot = np.eye(3)
    chunks = [(min(args.chunk, args.paths - i)) for i in range(0, args.paths, args.chunk)]
    inputs = [make_inputs(c, np.random.default_rng(k)) for k, c in enumerate(chunks)]
    chain(make_inputs(1024, rng), cam_rot)                         # warm-up
    t0, c0 = time.perf_counter(), time.process_time()
    with ThreadPoolExecutor(args.threads) as pool:
        outs = list(pool.map(lambda g: chain(g, cam_rot), inputs))
    t_chain, c_chain = time.perf_counter() - t0, time.process_time() - c0
    S = np.concatenate(outs)
    assert np.isfinite(S).all()
    n_pix = max(1, args.paths // 16)
    t0 = time.perf_counter()
    Sp, _ = cv.accumulate(S, rng.uniform(0.1, 1.0, args.paths), rng.integers(0, n_pix, args.paths),
                          n_pix)
    dens, filt = dn.density_and_filter(Sp, dn.active_mask(True, True))
    t_pix = time.perf_counter() - t0
    print(f"chain light->surface->lens: {args.paths} paths in {t_chain:.3f} s on "
          f"{args.threads} threads: {args.paths / t_chain:,.0f} paths/s, "
          f"{1e6 * t_chain / args.paths:.2f} us/path wall, {1e6 * c_chain / args.paths:.2f} us/path "
          f"CPU (all threads; the wall figure depends on what else the machine runs)")
    print(f"accumulate (eq. 21) + density/filter of {n_pix} pixels: {t_pix:.3f} s "
          f"({1e6 * t_pix / args.paths:.2f} us/path); median density {np.median(dens):.2f} spp, "
          f"median filter std {np.median(np.sqrt(np.linalg.eigvalsh(filt)[:, 1])):.2f} px")


if __name__ == "__main__":
    main()

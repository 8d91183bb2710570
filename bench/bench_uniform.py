"""Uniform renderer throughput against the ray-casting limit measured in the same run.

Scene: bench_tracer's (about 100k triangles, a rigidly moving sphere, a spinning box, a deforming
sphere, depth of field, a 3-key shutter, 320x180), optionally also a .blend exported through the
extension (``--blend sample_blends/snooker.blend``, needs bpy). For each repeat:

1. ``render_uniform`` (``--spp`` samples per pixel, passes included) with every ``Accel.intersect``
   and ``Accel.occluded`` call recorded (origins, directions, times, limits): radiance samples per
   second and the rays actually cast per sample;
   the process CPU seconds over the wall seconds of set-up and render are printed beside ("cores
   busy": on a shared machine it shows whether the render had both cores);
2. the recorded calls replayed on the same ``Accel``, in the same batches, each split over all
   ``--threads`` (0 = one per core): the ray-casting limit (motion-aware: per-ray transforms
   into object space, culling and slicing included), and the time inside ``Accel._run``
   (float32 conversion and embreex's ``run``: the plain embree limit);
3. ratio = replay seconds / render seconds = samples/s / (samples/s the ray casting alone allows).

Then ``--cpu-repeat`` renders with one thread (``threads=1``: one chunk at a time, embree on the
calling thread) measure the process CPU seconds per render (set-up excluded, best of the repeats;
wall clock on a shared machine is noisy, CPU time much less) and, inside them, the thread CPU
seconds of the Accel queries and of embreex's ``run``: the rest is the NumPy part the ratio is
about. Last, one sequential pass of ``uniform.radiance`` over the same image under cProfile prints
the cumulative seconds of the renderer's stages. Target (issue 4): ratio >= 0.5.

    .venv/bin/python bench/bench_uniform.py [--spp 4] [--repeat 3] [--threads 0] [--light-samples 1]
                                            [--cpu-repeat 3] [--samples-per-chunk 65536]
                                            [--blend sample_blends/snooker.blend]
"""
from __future__ import annotations

import argparse
import cProfile
import os
import pstats
import sys
import tempfile
import time

import numpy as np

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from bench_tracer import bench_scene  # noqa: E402

from core import accel, camera, geometry, lights, materials, sampling, uniform  # noqa: E402
from core.settings import RenderSettings  # noqa: E402

STAGES = [  # (label, module or class, function name): cumulative seconds under cProfile
    ("camera samples", sampling, "stratified_samples"),
    ("camera rays", camera.Camera, "rays"),
    ("closest-hit queries", accel.Accel, "intersect"),
    ("occlusion queries", accel.Accel, "occluded"),
    ("  embreex run (both)", accel.Accel, "_run"),
    ("surface points", geometry, "hit_surface"),
    ("shading set-up", materials, "prepare"),
    ("light sampling", lights, "sample"),
    ("BSDF evaluation", materials, "eval_shading"),
    ("BSDF sampling", materials, "sample_shading"),
    ("lights hit by BSDF rays", lights, "hit_emission"),
    ("direct lighting (all)", uniform, "_direct"),
    ("radiance (all)", uniform, "_trace_shading"),
]


class RayLog:
    """Records every Accel.intersect / Accel.occluded call while active (thread-safe appends)."""

    def __init__(self):
        self.calls = []  # (accel, kind, org, dir, time, tmax)

    def __enter__(self):
        self._orig = accel.Accel.intersect, accel.Accel.occluded
        log = self.calls
        intersect, occluded = self._orig

        def rec_intersect(acc, org, dir, time, tmax=None):
            log.append((acc, "intersect", org, dir, time, tmax))
            return intersect(acc, org, dir, time, tmax)

        def rec_occluded(acc, org, dir, time, tmax):
            log.append((acc, "occluded", org, dir, time, tmax))
            return occluded(acc, org, dir, time, tmax)

        accel.Accel.intersect, accel.Accel.occluded = rec_intersect, rec_occluded
        return self

    def __exit__(self, *exc):
        accel.Accel.intersect, accel.Accel.occluded = self._orig

    def rays(self, kind=None) -> int:
        return sum(np.asarray(c[2]).reshape(-1, 3).shape[0] for c in self.calls if kind in (None, c[1]))

    def replay(self, threads):
        """Cast the recorded calls again, in order, each query split over ``threads`` threads
        (the render may have traced two chunks at once with fewer threads per query; batches of
        a few thousand rays are split too); returns (seconds, seconds inside Accel._run)."""
        run, min_chunk = accel.Accel._run, accel._MIN_CHUNK
        accel._MIN_CHUNK = min(min_chunk, 2048)
        spent = [0.0]
        accels = {id(c[0]): c[0] for c in self.calls}
        kept = {k: a.threads for k, a in accels.items()}
        for a in accels.values():
            a.threads = threads

        def timed_run(acc, *a):
            t = time.perf_counter()
            out = run(acc, *a)
            spent[0] += time.perf_counter() - t
            return out

        accel.Accel._run = timed_run
        try:
            t = time.perf_counter()
            for acc, kind, org, dir, tm, tmax in self.calls:
                getattr(acc, kind)(org, dir, tm, tmax)
            return time.perf_counter() - t, spent[0]
        finally:
            accel.Accel._run, accel._MIN_CHUNK = run, min_chunk
            for k, a in accels.items():
                a.threads = kept[k]
                a.close()


def measure(scene, settings, repeat):
    """Interleaved render / replay runs; returns a list of per-repeat dicts."""
    out = []
    for _ in range(repeat):
        with RayLog() as log:
            cpu, wall = os.times(), time.perf_counter()
            res = uniform.render_uniform(scene, settings, None, None)
            cpu, wall = [b - a for a, b in zip(cpu, os.times())], time.perf_counter() - wall
        t_render = res.stats["render"]
        threads = settings.threads if settings.threads > 0 else (os.cpu_count() or 1)
        t_cast, t_embree = log.replay(threads)
        n = res.stats["samples"]
        out.append(dict(samples=n, render=t_render, setup=res.stats["setup"], cast=t_cast, embree=t_embree,
                        cpu=cpu[0] + cpu[1], wall=wall,
                        rays=log.rays(), primary=log.rays("intersect"), occl=log.rays("occluded"),
                        calls=len(log.calls), image=res.image))
        del log
    return out


def one_thread_cpu(scene, settings, repeat):
    """Best-of-``repeat`` CPU seconds of one-thread renders: (render, Accel queries, embreex run),
    the render's set-up (TraceContext: BVH builds) excluded."""
    spent = {"setup": 0.0, "query": 0.0, "run": 0.0}
    orig = uniform.TraceContext, accel.Accel.intersect, accel.Accel.occluded, accel.Accel._run

    def timed(name, fn):
        def wrapper(*a, **k):
            t = time.thread_time()
            try:
                return fn(*a, **k)
            finally:
                spent[name] += time.thread_time() - t
        return wrapper

    class TimedContext(orig[0]):
        def __init__(self, *a, **k):
            t = time.process_time()
            super().__init__(*a, **k)
            spent["setup"] += time.process_time() - t

    one = RenderSettings(**{**vars(settings), "threads": 1})
    best = None
    uniform.TraceContext = TimedContext
    accel.Accel.intersect, accel.Accel.occluded = timed("query", orig[1]), timed("query", orig[2])
    accel.Accel._run = timed("run", orig[3])
    try:
        for _ in range(repeat):
            spent.update(setup=0.0, query=0.0, run=0.0)
            t = time.process_time()
            uniform.render_uniform(scene, one, None, None)
            cpu = (time.process_time() - t - spent["setup"], spent["query"], spent["run"])
            best = cpu if best is None or cpu[0] < best[0] else best
    finally:
        uniform.TraceContext = orig[0]
        accel.Accel.intersect, accel.Accel.occluded, accel.Accel._run = orig[1:]
    return best


def stage_profile(scene, settings):
    """cProfile of one sequential ``uniform.radiance`` pass over the image (uniform's chunking)."""
    ctx = uniform.TraceContext(scene, settings)
    w, h = (int(v) for v in scene.resolution)
    prof = cProfile.Profile()
    t = time.perf_counter()
    for ci, (pix, spp) in enumerate(uniform.chunk_pixels(np.arange(w * h), int(settings.spp), ctx.light_samples)):
        rng = np.random.default_rng([int(settings.seed), ci])
        prof.enable()
        smp = sampling.stratified_samples(np.full(pix.size, spp), pix, w, rng, scene.active_dims(),
                                          scene.shutter_curve, ctx.light_samples)
        uniform.radiance(ctx, smp.px, smp.lens, smp.time, rng, smp.light, smp.bsdf)
        prof.disable()
    wall = time.perf_counter() - t
    ctx.accel.close()
    st = pstats.Stats(prof)
    cum = {}
    for (file, _, name), (_, _, tt, ct, _) in st.stats.items():
        cum.setdefault((os.path.basename(file), name), [0.0, 0.0])
        cum[(os.path.basename(file), name)][0] += ct
        cum[(os.path.basename(file), name)][1] += tt
    total = sum(v[1] for v in cum.values())
    print(f"stage profile (one sequential pass of samples + radiance, cProfile, {total:.2f} s profiled, "
          f"{wall:.2f} s wall):")
    for label, owner, fname in STAGES:
        mod = owner.__module__ if isinstance(owner, type) else owner.__name__
        key = (mod.rsplit(".", 1)[-1] + ".py", fname)
        ct = cum.get(key, [0.0])[0]
        print(f"  {label:26s} {ct:7.3f} s  {ct / total:6.1%}")
    top = sorted(cum.items(), key=lambda kv: -kv[1][1])[:10]
    print("  top functions by own time: " + ", ".join(f"{f}:{n} {v[1]:.3f}" for (f, n), v in top))


def report(name, scene, settings, runs):
    w, h = (int(v) for v in scene.resolution)
    print(f"scene {name}: {scene.n_triangles} triangles, {w}x{h}, {settings.spp} spp, "
          f"light_samples {settings.light_samples}, motion {bool(scene.has_motion)}, "
          f"depth of field {bool(scene.has_lens)}")
    for r in runs:
        n = r["samples"]
        print(f"  render {r['render']:.3f} s ({r['cpu'] / r['wall']:.2f} cores busy over set-up and render): "
              f"{n / r['render'] / 1e6:.3f} M samples/s; "
              f"{r['rays'] / n:.3f} rays/sample ({r['primary'] / n:.3f} closest-hit, {r['occl'] / n:.3f} "
              f"occlusion, {r['calls']} calls); ray casting alone {r['cast']:.3f} s "
              f"({n / r['cast'] / 1e6:.3f} M samples/s, embreex run {r['embree']:.3f} s); "
              f"ratio {r['cast'] / r['render']:.2f} (vs embreex run alone {r['embree'] / r['render']:.2f})")
    ratios = np.array([r["cast"] / r["render"] for r in runs])
    best = min(runs, key=lambda r: r["render"])
    print(f"  => {best['samples'] / best['render'] / 1e6:.3f} M radiance samples/s (best), "
          f"ratio to the ray-casting limit: median {np.median(ratios):.2f} "
          f"(min {ratios.min():.2f}, max {ratios.max():.2f}), target >= 0.5")


def blend_scene(path, width, height):
    """Export a .blend through the extension (bpy) and load it back as this tree's core.Scene."""
    os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="covblur-blender-user-"))
    import importlib

    import bpy
    from scripts.blender_dev import MODULE, enable_from_source

    from core.scene import Scene
    enable_from_source()
    bpy.ops.wm.open_mainfile(filepath=os.path.abspath(path), load_ui=False)
    enable_from_source()
    bpy.context.scene.frame_set(1)
    export = importlib.import_module(f"{MODULE}.covblur_addon.export")
    scene, _ = export.export_scene(bpy.context.evaluated_depsgraph_get(), size=(width, height))
    with tempfile.TemporaryDirectory() as tmp:  # the extension's own Scene class -> this tree's
        f = os.path.join(tmp, "scene.npz")
        scene.save(f)
        return Scene.load(f)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--spp", type=int, default=4)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--threads", type=int, default=0)
    ap.add_argument("--light-samples", type=int, default=1)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--blend", action="append", default=[], help=".blend to export and measure too")
    ap.add_argument("--cpu-repeat", type=int, default=3, help="one-thread renders for the CPU seconds (0: none)")
    ap.add_argument("--samples-per-chunk", type=int, default=0,
                    help="override uniform.SAMPLES_PER_CHUNK (0: the module's)")
    ap.add_argument("--no-profile", action="store_true")
    args = ap.parse_args(argv)
    if args.samples_per_chunk > 0:
        uniform.SAMPLES_PER_CHUNK = args.samples_per_chunk
    settings = RenderSettings(mode="uniform", spp=args.spp, seed=args.seed, threads=args.threads,
                              light_samples=args.light_samples)
    scenes = [("bench_tracer", bench_scene())]
    scenes += [(os.path.basename(p), blend_scene(p, 320, 180)) for p in args.blend]
    results = {}
    for name, scene in scenes:
        runs = measure(scene, settings, args.repeat)
        report(name, scene, settings, runs)
        if args.cpu_repeat > 0:
            cpu, query, run = one_thread_cpu(scene, settings, args.cpu_repeat)
            n = runs[0]["samples"]
            print(f"  one thread (best of {args.cpu_repeat}): {cpu:.3f} CPU s per render "
                  f"({n / cpu / 1e6:.3f} M samples per CPU second); Accel queries {query:.3f} s "
                  f"(embreex run {run:.3f} s), the rest (NumPy) {cpu - query:.3f} s; "
                  f"queries / total {query / cpu:.2f}")
        if not args.no_profile:
            stage_profile(scene, settings)
        results[name] = runs
    return results


if __name__ == "__main__":
    main()

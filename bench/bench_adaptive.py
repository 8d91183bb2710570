"""Adaptive renderer benchmark: time of each stage and equal-time relMSE, adaptive vs uniform.

Usage:
    .venv/bin/python bench/bench_adaptive.py [--scenes snooker helicopter] [--scale 0.25]
        [--spp 32] [--paths 16] [--tile T] [--ref-spp 256] [--repeat 1] [--seeds 1]
        [--out /tmp/covblur_bench_adaptive]

Per scene: export the sample .blend through the extension (cached as <out>/<scene>.npz), render a
converged uniform reference (two renders at ``--ref-spp`` with their own seeds, cached in <out>;
``reference.Reference``: every relMSE below has the reference's own noise taken out), one adaptive render at ``--spp`` mean
samples per pixel and ``--paths`` covariance paths per pixel (per ``--tile`` tile) (stage times from Result.stats), then
uniform renders at budgets found by secant steps on their time until one takes within 3% of the
adaptive render's wall time; the uniform relMSE at equal time is interpolated log-log between the
two renders bracketing that time (``equal_time_uniform``, ``at_equal_time``). Also renders the
same scene as a pinhole still (aperture 0, first motion key only) to show the cost falling with
the active dims. relMSE = mean((x - ref)^2 / (ref^2 + 1e-2)) over pixels and channels, less the
reference's own (its "floor", in the table).
``--repeat N`` renders every timed configuration N times and keeps the fastest run (renders are
deterministic for a seed, so only the times differ: use it on a shared machine); then the
adaptive render and the uniform ones the result reads (and the equal-spp one) are timed again, N
rounds in turn (``interleaved``), and those times are the ones reported. Besides the ratio at
equal time, the table gives the ratio to the best uniform render within the adaptive time: the
equal-spp one counts when it is faster, since uniform's error per sample is not monotone in its
count. Prints a table and writes <out>/results.md.
"""
from __future__ import annotations

import argparse
import os
import pathlib
import sys
import tempfile
import time

os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="covblur-blender-user-"))
ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

import numpy as np  # noqa: E402

import core  # noqa: E402
from core.scene import Scene  # noqa: E402
from core.settings import RenderSettings  # noqa: E402
from reference import reference  # noqa: E402

STAGES = ("setup", "covariance", "density", "sampling", "reconstruction")


def exported(name: str, scale: float, out: pathlib.Path) -> Scene:
    """The sample scene ``name`` as a core Scene, exported once through the extension (bpy)."""
    path = out / f"{name}_{scale:g}.npz"
    if not path.exists():
        import importlib

        import bpy
        from scripts.blender_dev import MODULE, enable_from_source

        enable_from_source()
        bpy.ops.wm.open_mainfile(filepath=str(ROOT / "sample_blends" / f"{name}.blend"), load_ui=False)
        enable_from_source()
        bscene = bpy.context.scene
        bscene.render.resolution_percentage = max(1, round(100 * scale))
        bscene.frame_set(1)
        export = importlib.import_module(f"{MODULE}.covblur_addon.export")
        depsgraph = bpy.context.evaluated_depsgraph_get()
        depsgraph.update()
        scene, _ = export.export_scene(depsgraph)
        scene.save(path)
    return Scene.load(path)


def pinhole_still(scene: Scene) -> Scene:
    """The scene with a pinhole camera and only its first motion key (no lens, no time dims)."""
    return scene.replace(cam_aperture_radius=0.0, positions=scene.positions[:1],
                         object_xform=scene.object_xform[:, :1], light_xform=scene.light_xform[:, :1],
                         cam_xform=scene.cam_xform[:1])


def timed(scene, repeat=1, **kw):
    """(Result, seconds) of the fastest of ``repeat`` renders with RenderSettings(**kw)."""
    best = None
    for _ in range(max(1, int(repeat))):
        t = time.perf_counter()
        r = core.render(scene, RenderSettings(**kw))
        t = time.perf_counter() - t
        if best is None or t < best[1]:
            best = (r, t)
    return best


def equal_time_uniform(scene, ref, t_ada, spp, repeat, seeds=(1,), tol=0.03, tries=5):
    """The uniform renders around the adaptive render's wall time ``t_ada``: a list of (spp,
    seconds, relMSE). Budgets: spp / 8 and spp / 2 first, then secant steps on time until a
    render is within ``tol`` of ``t_ada``: a linear fit of two low budgets alone misjudged the
    time of the equal-time render by up to 40%. The search renders seeds[0]; the budgets
    ``at_equal_time`` uses then take the mean relMSE over ``seeds`` (the others rendered once,
    untimed)."""
    runs = []                                         # (spp, seconds, relMSE)
    results = {}

    def run(n):
        r, t = timed(scene, mode="uniform", spp=n, seed=seeds[0], repeat=repeat)
        results[n] = r
        runs.append((n, t, ref.relmse(r.image[..., :3])))

    for n in sorted({max(1, spp // 8), max(2, spp // 2)}):
        run(n)
    for _ in range(tries):
        near = sorted(runs, key=lambda x: abs(x[1] - t_ada))
        if abs(near[0][1] - t_ada) <= tol * t_ada:
            break
        (n0, t0, _), (n1, t1, _) = near[0], near[1]
        b = (t1 - t0) / (n1 - n0)
        if not b > 0.2 * t0 / n0:          # timing noise: fall back to time proportional to spp
            b = t0 / n0
        n = int(np.clip(round(n0 + (t_ada - t0) / b), 1, 4 * max(x[0] for x in runs)))
        if n in {x[0] for x in runs}:
            break
        run(n)
    if len(seeds) > 1:
        used = set(_used(runs, t_ada))
        runs = [(n, t, mean_relmse(scene, ref, seeds, results[n], mode="uniform", spp=n) if n in used else e)
                for n, t, e in runs]
    return runs


def _used(runs, t):
    """The budgets ``at_equal_time`` reads at time ``t``: the two bracketing it, or the closest."""
    best, below, above = _around(runs, t)
    return [below[-1][0], above[0][0]] if below and above else [best[0]]


def at_equal_time(runs, t_ada):
    """(relMSE, spp, seconds) of uniform at time ``t_ada`` from ``runs`` (spp, seconds, relMSE):
    the run closest in time, its relMSE interpolated log-log in time between the two runs that
    bracket ``t_ada`` (or scaled as 1 / time from the closest one when none brackets it)."""
    best, below, above = _around(runs, t_ada)
    if below and above:
        (_, ta, ea), (_, tb, eb) = below[-1], above[0]
        f = np.log(t_ada / ta) / np.log(tb / ta)
        e = float(np.exp(np.log(ea) + f * (np.log(eb) - np.log(ea))))
    else:
        e = best[2] * best[1] / t_ada
    return e, best[0], best[1]


def interleaved(jobs, rounds):
    """(Result, seconds) of the fastest of ``rounds`` renders of each (scene, RenderSettings
    kwargs) of ``jobs``, rendered in turn round by round: a slow spell of the machine then
    slows every job alike instead of the ones it happens to fall on (with each configuration's
    renders back to back, the equal-time ratio of the same code moved by up to 20% between
    runs)."""
    best = [None] * len(jobs)
    for _ in range(max(1, int(rounds))):
        for i, (scene, kw) in enumerate(jobs):
            got = timed(scene, **kw)
            if best[i] is None or got[1] < best[i][1]:
                best[i] = got
    return best


def _around(runs, t):
    """(the run closest to time ``t``, the runs up to ``t``, the runs after it), runs by time."""
    runs = sorted(runs, key=lambda x: x[1])
    return (min(runs, key=lambda x: abs(x[1] - t)), [x for x in runs if x[1] <= t],
            [x for x in runs if x[1] > t])


def mean_relmse(scene, ref, seeds, first, **kw):
    """Mean relMSE over ``seeds`` of renders with RenderSettings(**kw): ``first`` is the Result of
    seeds[0], the others are rendered here."""
    errs = [ref.relmse(first.image[..., :3])]
    errs += [ref.relmse(core.render(scene, RenderSettings(seed=s, **kw)).image[..., :3]) for s in seeds[1:]]
    return float(np.mean(errs))


def bench(name, args, out):
    scene = exported(name, args.scale, out)
    w, h = (int(v) for v in scene.resolution)
    print(f"[{name}] {w}x{h}, active dims {scene.active_dims().astype(int).tolist()}", file=sys.stderr)
    t_ref = time.perf_counter()
    ref = reference(scene, args.ref_spp, out / f"{name}_{args.scale:g}_ref{args.ref_spp}")
    print(f"  reference 2 x {args.ref_spp} spp: {time.perf_counter() - t_ref:.1f} s (or cached), "
          f"its own relMSE {ref.floor:.3g}", file=sys.stderr)
    tile = {} if args.tile is None else dict(covariance_tile=args.tile)
    rep = dict(repeat=args.repeat)
    seeds = tuple(range(1, max(1, args.seeds) + 1))
    ada_kw = dict(spp=args.spp, covariance_paths=args.paths, seed=1, **tile)
    ada, t_ada = timed(scene, **ada_kw, **rep)
    e_ada = mean_relmse(scene, ref, seeds, ada, spp=args.spp, covariance_paths=args.paths, **tile)
    runs = equal_time_uniform(scene, ref, t_ada, args.spp, args.repeat, seeds)
    uni_same, t_same = timed(scene, mode="uniform", spp=args.spp, seed=1)   # (timed again below if repeated)
    if args.repeat > 1:   # the adaptive render and the uniform ones read, timed again in turn
        used = [n for n in _used(runs, t_ada) if n != args.spp] + [args.spp]
        timed_again = interleaved([(scene, ada_kw)] + [(scene, dict(mode="uniform", spp=n, seed=1)) for n in used],
                                  args.repeat)
        ada, t_ada = timed_again[0]
        again = dict(zip(used, (t for _, t in timed_again[1:])))
        runs = [(n, again.get(n, t), e) for n, t, e in runs]
        t_same = again[args.spp]
    e_uni, spp_eq, t_uni = at_equal_time(runs, t_ada)
    e_same = mean_relmse(scene, ref, seeds, uni_same, mode="uniform", spp=args.spp)
    # uniform's error per sample is not monotone in its count (helicopter 320x180: relMSE x spp
    # 1.54e-2 at 64, 1.57e-2 to 1.78e-2 at 68-73): the best uniform render within the adaptive
    # time is the fairer bar
    e_best = min(e_uni, e_same) if t_same <= t_ada else e_uni
    still = pinhole_still(scene)
    ada_still, t_still = timed(still, spp=args.spp, covariance_paths=args.paths, seed=1, **rep, **tile)
    st = ada.stats
    total = st["total"]
    row = dict(scene=name, res=f"{w}x{h}", spp=args.spp, paths=f"{args.paths}/{ada.stats['covariance_tile']}", total=total,
               **{k: st[k] for k in STAGES}, cov_share=st["covariance"] / total,
               rec_share=st["reconstruction"] / total, e_ada=e_ada, spp_eq=spp_eq, t_uni=t_uni,
               e_uni=e_uni, ratio=e_ada / e_uni, ratio_best=e_ada / e_best, e_same=e_same,
               ratio_same=e_ada / e_same, floor=ref.floor,
               still_cov=ada_still.stats["covariance"], still_samp=ada_still.stats["sampling"],
               still_total=ada_still.stats["total"], confluence=st["confluence_pixels"])
    for k, v in row.items():
        print(f"  {k}: {v:.4g}" if isinstance(v, float) else f"  {k}: {v}", file=sys.stderr)
    return row


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", nargs="+", default=["snooker", "helicopter"])
    ap.add_argument("--scale", type=float, default=0.25)
    ap.add_argument("--spp", type=int, default=32)
    ap.add_argument("--paths", type=int, default=16)
    ap.add_argument("--tile", type=int, default=None, help="covariance_tile (default: the setting's)")
    ap.add_argument("--ref-spp", type=int, default=256)
    ap.add_argument("--repeat", type=int, default=1, help="renders per timed configuration, fastest kept")
    ap.add_argument("--seeds", type=int, default=1, help="errors averaged over seeds 1..N")
    ap.add_argument("--out", default=str(pathlib.Path(tempfile.gettempdir()) / "covblur_bench_adaptive"))
    args = ap.parse_args(argv)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = [bench(n, args, out) for n in args.scenes]
    head = ("scene | res | spp | K / tile | total s | setup | covariance | density | sampling | reconstruction "
            "| cov % | rec % | reference's own relMSE | relMSE adaptive | uniform spp nearest equal time (s) | relMSE uniform at equal time | ratio "
            "| ratio to the best uniform within that time | ratio at equal spp "
            f"| pinhole-still cov s / sampling s / total s (errors: mean of {args.seeds} seed(s))")
    lines = ["| " + head + " |", "|" + "---|" * (head.count("|") + 1)]
    for r in rows:
        lines.append(
            f"| {r['scene']} | {r['res']} | {r['spp']} | {r['paths']} | {r['total']:.2f} | {r['setup']:.2f} "
            f"| {r['covariance']:.2f} | {r['density']:.2f} | {r['sampling']:.2f} | {r['reconstruction']:.2f} "
            f"| {100 * r['cov_share']:.1f} | {100 * r['rec_share']:.1f} | {r['floor']:.3g} | {r['e_ada']:.4g} "
            f"| {r['spp_eq']} ({r['t_uni']:.2f}) | {r['e_uni']:.4g} | {r['ratio']:.3f} | {r['ratio_best']:.3f} "
            f"| {r['ratio_same']:.3f} "
            f"| {r['still_cov']:.2f} / {r['still_samp']:.2f} / {r['still_total']:.2f} |")
    text = "\n".join(lines)
    print(text)
    (out / "results.md").write_text(text + "\n")


if __name__ == "__main__":
    main()

"""Speed against error: covblur (adaptive and uniform) and Cycles (direct lighting, without and
with OpenImageDenoise) on the sample scenes, all timed in one run on one machine.

Usage:
    .venv/bin/python bench/run.py [--scenes NAME ...] [--scale 0.5] [--budgets 2 4 8 16 32 64]
        [--cycles-budgets 1 2 4 ... 256] [--ref-spp 512] [--cycles-ref-spp 2048] [--out bench/out]

For each scene: open the .blend, export it through the extension (enabled from this source tree),
render a converged covblur reference (uniform mode, ``--ref-spp``, its own seed), then covblur
adaptive and uniform at each budget (samples per pixel; the adaptive mode's mean budget), then
Cycles at each of ``--cycles-budgets`` without and with OIDN, against Cycles' own converged
reference (``--cycles-ref-spp``, its own seed, no denoiser). covblur's wall time is export (once
per scene) + ``core.render``; Cycles' is ``bpy.ops.render.render`` (sync, render, denoise and a
small EXR write), after one warm-up render per process. Errors (linear RGB):
relMSE = mean((x - ref)^2 / (ref^2 + 1e-2)) over pixels and channels, RMSE, and SSIM (NumPy,
Gaussian window sigma 1.5 px on display luminance).

``--reanalyse DIR`` rewrites a finished run's tables and plots from its results.csv and run.json
without rendering (for changes to the analysis only).

Writes to ``--out``: run.json (set-up and per-scene facts), results.csv (every render),
equal_time.csv, time_to_quality.csv,
results.md (all tables), <scene>.png (log-log relMSE against seconds), summary.png (all of
them) and <scene>_{covblur,cycles}_ref.png (the references, clipped sRGB).
"""
from __future__ import annotations

import argparse
import csv
import importlib
import json
import math
import os
import pathlib
import platform
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass

os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="covblur-blender-user-"))
ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import bpy  # noqa: E402
import numpy as np  # noqa: E402
import OpenEXR  # noqa: E402

from scripts import cycles_direct  # noqa: E402
from scripts.blender_dev import MODULE, enable_from_source  # noqa: E402

# bench scene name -> (sample .blend stem, camera object to render through, None: the scene's)
SCENES = {
    "snooker": ("snooker", None),
    "helicopter": ("helicopter", None),
    "spheres": ("spheres", None),
    "moving_planes": ("moving_planes", None),
    "apertures": ("apertures", None),
    "apertures_wide": ("apertures", "CameraWide"),
    "occluder_shadow": ("occluder_shadow", None),
    "still_pinhole": ("still_pinhole", None),
}
RENDERERS = ("covblur-adaptive", "covblur-uniform", "cycles", "cycles-oidn")
THRESHOLDS = (1e-2, 1e-3)
REF_SEED = 7919          # references use their own seed: their noise is independent of the ladders'
LUMA = np.array([0.2126, 0.7152, 0.0722])


# ---- error metrics ----------------------------------------------------------------------------
def rel_mse(x: np.ndarray, ref: np.ndarray) -> float:
    """mean((x - ref)^2 / (ref^2 + 1e-2)) over pixels and channels; x, ref (H, W, 3) linear."""
    x, ref = np.asarray(x, np.float64), np.asarray(ref, np.float64)
    return float(np.mean((x - ref) ** 2 / (ref ** 2 + 1e-2)))


def rmse(x: np.ndarray, ref: np.ndarray) -> float:
    """Root mean squared difference over pixels and channels (linear radiance units)."""
    return float(np.sqrt(np.mean((np.asarray(x, np.float64) - np.asarray(ref, np.float64)) ** 2)))


def _display_luma(rgb: np.ndarray) -> np.ndarray:
    """(H, W) display luminance in [0, 1]: linear luminance clipped to [0, 1], sRGB encoded."""
    y = np.clip(np.asarray(rgb, np.float64) @ LUMA, 0.0, 1.0)
    return np.where(y <= 0.0031308, 12.92 * y, 1.055 * y ** (1 / 2.4) - 0.055)


def _gauss_blur(img: np.ndarray, sigma: float = 1.5, radius: int = 5) -> np.ndarray:
    """Separable Gaussian blur of an (H, W) array, edges reflected (a loop over taps, not pixels)."""
    taps = np.arange(-radius, radius + 1)
    k = np.exp(-0.5 * (taps / sigma) ** 2)
    k /= k.sum()
    h, w = img.shape
    out = img
    for axis, n in ((0, h), (1, w)):
        pad = [(0, 0), (0, 0)]
        pad[axis] = (radius, radius)
        p = np.pad(out, pad, mode="reflect" if n > radius else "edge")
        acc = np.zeros_like(out)
        for i, wt in enumerate(k):
            acc += wt * (p[i:i + n] if axis == 0 else p[:, i:i + n])
        out = acc
    return out


def ssim(x: np.ndarray, ref: np.ndarray) -> float:
    """Mean SSIM (Wang et al. 2004: C1 = 0.01^2, C2 = 0.03^2, Gaussian window sigma 1.5 px) of the
    display luminance of two (H, W, 3) linear images; 1 = identical."""
    a, b = _display_luma(x), _display_luma(ref)
    mu_a, mu_b = _gauss_blur(a), _gauss_blur(b)
    var_a = _gauss_blur(a * a) - mu_a ** 2
    var_b = _gauss_blur(b * b) - mu_b ** 2
    cov = _gauss_blur(a * b) - mu_a * mu_b
    c1, c2 = 0.01 ** 2, 0.03 ** 2
    s = ((2 * mu_a * mu_b + c1) * (2 * cov + c2)) / ((mu_a ** 2 + mu_b ** 2 + c1) * (var_a + var_b + c2))
    return float(np.mean(s))


# ---- log-log curves -----------------------------------------------------------------------------
def interp_loglog(t: float, times, errors) -> float:
    """Error at time ``t`` by linear interpolation of log(error) against log(time) through the
    points sorted by time; NaN outside the measured time range (no extrapolation)."""
    times, errors = np.asarray(times, float), np.asarray(errors, float)
    ok = np.isfinite(times) & np.isfinite(errors) & (times > 0) & (errors > 0)
    times, errors = times[ok], errors[ok]
    if times.size == 0 or not times.min() <= t <= times.max():
        return math.nan
    order = np.argsort(times)
    return float(np.exp(np.interp(np.log(t), np.log(times[order]), np.log(errors[order]))))


def time_to_error(target: float, times, errors) -> float:
    """First time the curve (points in budget order) reaches ``target``: log-log interpolation
    between the last point above and the first point at or below it; the first point's time if it
    is already below; NaN if never reached."""
    times, errors = np.asarray(times, float), np.asarray(errors, float)
    below = np.flatnonzero(errors <= target)
    if below.size == 0:
        return math.nan
    i = int(below[0])
    if i == 0:
        return float(times[0])
    t0, t1, e0, e1 = times[i - 1], times[i], errors[i - 1], errors[i]
    if not (t0 > 0 and t1 > 0 and e0 > e1 > 0):
        return float(t1)
    f = (math.log(target) - math.log(e0)) / (math.log(e1) - math.log(e0))
    return float(math.exp(math.log(t0) + f * (math.log(t1) - math.log(t0))))


# ---- rows -----------------------------------------------------------------------------------------
@dataclass
class Row:
    """One render: scene, renderer, budget (spp asked), mean spp used, wall seconds, errors and
    the reference they are measured against; ``error`` holds the message when the render failed."""
    scene: str
    renderer: str
    budget: int
    spp_used: float
    seconds: float
    relmse: float
    rmse: float
    ssim: float
    reference: str
    error: str = ""
    stages: str = ""  # covblur: "stage=seconds;..." from Result.stats


def _measure(scene, renderer, budget, spp_used, seconds, image, ref, ref_name) -> Row:
    if not np.all(np.isfinite(image)):
        bad = int(np.count_nonzero(~np.isfinite(image)))
        return Row(scene, renderer, budget, spp_used, seconds, math.nan, math.nan, math.nan, ref_name,
                   f"{bad} non-finite values in the image")
    return Row(scene, renderer, budget, spp_used, seconds, rel_mse(image, ref), rmse(image, ref),
               ssim(image, ref), ref_name)


def _failed(scene, renderer, budget, ref_name, exc) -> Row:
    print(f"  {renderer} {budget}: FAILED: {exc}", file=sys.stderr)
    return Row(scene, renderer, budget, math.nan, math.nan, math.nan, math.nan, math.nan, ref_name,
               f"{type(exc).__name__}: {exc}".replace("\n", " ")[:200])


# ---- Blender side ---------------------------------------------------------------------------------
def open_scene(name: str, scale: float):
    """Open the sample for bench scene ``name`` with its camera, at ``scale`` x its resolution."""
    stem, camera = SCENES[name]
    enable_from_source()
    bpy.ops.wm.open_mainfile(filepath=str(ROOT / "sample_blends" / f"{stem}.blend"), load_ui=False)
    enable_from_source()
    scene = bpy.context.scene
    if camera:
        scene.camera = bpy.data.objects[camera]
    scene.render.resolution_percentage = max(1, round(100 * scale))
    scene.frame_set(1)
    return scene


def setup_cycles(scene, threads: int) -> None:
    """Cycles direct lighting only, box filter, fixed seedable sampling, single-part 32-bit EXR."""
    cycles_direct.configure(scene)
    r, c = scene.render, scene.cycles
    r.threads_mode = "FIXED"
    r.threads = threads
    c.use_animated_seed = False
    im = r.image_settings
    im.media_type = "IMAGE"
    im.file_format = "OPEN_EXR"
    im.color_depth = "32"
    im.exr_codec = "ZIP"
    r.use_file_extension = False
    r.use_compositing = False
    r.use_sequencer = False


def read_exr_rgb(path) -> np.ndarray:
    """(H, W, 3) float64 linear RGB of a single-part EXR, row 0 = top."""
    with OpenEXR.File(str(path)) as f:
        ch = f.parts[0].channels
        if "RGBA" in ch:
            return ch["RGBA"].pixels[..., :3].astype(np.float64)
        if "RGB" in ch:
            return ch["RGB"].pixels.astype(np.float64)
        return np.stack([ch[k].pixels for k in ("R", "G", "B")], -1).astype(np.float64)


def cycles_render(scene, spp: int, denoise: bool, seed: int, path) -> tuple[np.ndarray, float]:
    """Render with Cycles at ``spp``; returns ((H, W, 3) linear image, wall seconds)."""
    c = scene.cycles
    c.samples = spp
    c.seed = seed
    c.use_denoising = denoise
    if denoise:
        c.denoiser = "OPENIMAGEDENOISE"
        c.denoising_input_passes = "RGB_ALBEDO_NORMAL"
        c.denoising_prefilter = "ACCURATE"
    scene.render.filepath = str(path)
    t0 = time.perf_counter()
    bpy.ops.render.render(write_still=True)
    seconds = time.perf_counter() - t0
    return read_exr_rgb(path), seconds


def covblur_modules():
    """The extension's own ``core`` and ``covblur_addon.export`` packages (one copy of the core)."""
    base = MODULE
    return importlib.import_module(f"{base}.core"), importlib.import_module(f"{base}.covblur_addon.export")


def covblur_export(bscene):
    """Export the open scene; returns (core.Scene, seconds, warnings)."""
    _, export = covblur_modules()
    depsgraph = bpy.context.evaluated_depsgraph_get()
    depsgraph.update()
    t0 = time.perf_counter()
    scene, warnings = export.export_scene(depsgraph)
    return scene, time.perf_counter() - t0, list(warnings)


STAGES = ("setup", "covariance", "density", "sampling", "reconstruction", "render")


def covblur_render(scene, mode: str, spp: int, seed: int) -> tuple[np.ndarray, float, float, str]:
    """Render with covblur's core; returns ((H, W, 3) image, seconds, mean samples per pixel,
    "stage=seconds;..." of the stages the result reports)."""
    core, _ = covblur_modules()
    settings = core.RenderSettings(mode=mode, spp=spp, seed=seed)
    t0 = time.perf_counter()
    result = core.render(scene, settings)
    seconds = time.perf_counter() - t0
    h, w = result.image.shape[:2]
    samples = result.stats.get("samples")
    spp_used = float(samples) / (h * w) if samples is not None else float(spp)
    stages = ";".join(f"{k}={float(result.stats[k]):.3g}" for k in STAGES if k in result.stats)
    return np.asarray(result.image[..., :3], np.float64), seconds, spp_used, stages


# ---- one scene ------------------------------------------------------------------------------------
def bench_scene(name, args, work: pathlib.Path) -> tuple[list[Row], dict]:
    """All renders of one scene; returns (rows, facts) with facts for the report."""
    rows: list[Row] = []
    bscene = open_scene(name, args.scale)
    facts = dict(scene=name, resolution=f"{bscene.render.resolution_x * bscene.render.resolution_percentage // 100}"
                 f"x{bscene.render.resolution_y * bscene.render.resolution_percentage // 100}")
    wanted = set(args.renderers)
    print(f"[{name}] {facts['resolution']}", file=sys.stderr)

    if wanted & {"covblur-adaptive", "covblur-uniform"}:
        try:
            scene, export_s, warnings = covblur_export(bscene)
            facts["export_seconds"] = export_s
            facts["export_warnings"] = warnings
            ref, ref_s, _, _ = covblur_render(scene, "uniform", args.ref_spp, REF_SEED)
            ref_name = f"covblur uniform {args.ref_spp} spp"
            rows.append(Row(name, "covblur-reference", args.ref_spp, args.ref_spp, export_s + ref_s,
                            math.nan, math.nan, math.nan, "(is the reference)"))
            facts["covblur_reference"] = ref
            facts[f"covblur reference {args.ref_spp} spp"] = ref
            print(f"  covblur reference {args.ref_spp} spp: {ref_s:.1f} s (export {export_s:.2f} s)",
                  file=sys.stderr)
        except Exception as exc:  # the whole covblur side is unavailable: say so in the table
            for r in ("covblur-adaptive", "covblur-uniform"):
                if r in wanted:
                    rows.append(_failed(name, r, 0, "covblur reference", exc))
            ref = None
        if ref is not None:
            for budget in args.budgets:
                for renderer, mode in (("covblur-adaptive", "adaptive"), ("covblur-uniform", "uniform")):
                    if renderer not in wanted:
                        continue
                    try:
                        img, s, used, stages = covblur_render(scene, mode, budget, 0)
                        row = _measure(name, renderer, budget, used, export_s + s, img, ref, ref_name)
                        row.stages = stages
                        rows.append(row)
                        if budget == args.preview_budget:
                            facts[f"{renderer} {budget} spp, {row.seconds:.2g} s"] = img
                        print(f"  {renderer} {budget}: {row.seconds:.2f} s relMSE {row.relmse:.3g}",
                              file=sys.stderr)
                    except Exception as exc:
                        rows.append(_failed(name, renderer, budget, ref_name, exc))

    if wanted & {"cycles", "cycles-oidn"}:
        setup_cycles(bscene, args.threads)
        cref, cref_s = cycles_render(bscene, args.cycles_ref_spp, False, REF_SEED, work / f"{name}_cref.exr")
        cref_name = f"cycles {args.cycles_ref_spp} spp"
        rows.append(Row(name, "cycles-reference", args.cycles_ref_spp, args.cycles_ref_spp, cref_s,
                        math.nan, math.nan, math.nan, "(is the reference)"))
        facts["cycles_reference"] = cref
        facts[f"Cycles reference {args.cycles_ref_spp} spp"] = cref
        print(f"  cycles reference {args.cycles_ref_spp} spp: {cref_s:.1f} s", file=sys.stderr)
        for budget in args.cycles_budgets:
            for renderer, denoise in (("cycles", False), ("cycles-oidn", True)):
                if renderer not in wanted:
                    continue
                try:
                    img, s = cycles_render(bscene, budget, denoise, 0, work / f"{name}_{renderer}_{budget}.exr")
                    row = _measure(name, renderer, budget, budget, s, img, cref, cref_name)
                    rows.append(row)
                    print(f"  {renderer} {budget}: {s:.2f} s relMSE {row.relmse:.3g}", file=sys.stderr)
                except Exception as exc:
                    rows.append(_failed(name, renderer, budget, cref_name, exc))
    return rows, facts


# ---- comparisons --------------------------------------------------------------------------------
def _curve(rows, scene, renderer):
    pts = [r for r in rows if r.scene == scene and r.renderer == renderer and not r.error]
    pts.sort(key=lambda r: r.budget)
    return [r.seconds for r in pts], [r.relmse for r in pts], pts


def equal_time_ratio(t: float, e: float, times, errors) -> tuple[float, str]:
    """relMSE ratio e / other(t) at wall time ``t``, and its kind: "=" inside the other's measured
    time range (log-log interpolation); outside it, a bound that assumes the other's error does
    not grow with time: after its last render the other's error is at most its last one, so the
    ratio is ">=" e / e_last; before its first render at least its first one, so "<=" e / e_first.
    ("", NaN) when the other has no measurement."""
    times, errors = np.asarray(times, float), np.asarray(errors, float)
    ok = np.isfinite(times) & np.isfinite(errors) & (times > 0) & (errors > 0)
    times, errors = times[ok], errors[ok]
    if times.size == 0 or not e > 0:
        return math.nan, ""
    if t > times.max():
        return e / float(errors[np.argmax(times)]), ">="
    if t < times.min():
        return e / float(errors[np.argmin(times)]), "<="
    return e / interp_loglog(t, times, errors), "="


def equal_time(rows, scene) -> list[dict]:
    """At each adaptive render's wall time: relMSE(adaptive) / relMSE(other) for the uniform mode,
    Cycles and Cycles + OIDN, with the kind of each ratio ("=", ">=", "<=": see equal_time_ratio)."""
    out = []
    _, _, pts = _curve(rows, scene, "covblur-adaptive")
    others = {k: _curve(rows, scene, k)[:2] for k in ("covblur-uniform", "cycles", "cycles-oidn")}
    for p in pts:
        rec = dict(scene=scene, budget=p.budget, seconds=p.seconds, relmse_adaptive=p.relmse)
        for k, (ts, es) in others.items():
            rec[f"ratio_vs_{k}"], rec[f"kind_vs_{k}"] = equal_time_ratio(p.seconds, p.relmse, ts, es)
        out.append(rec)
    return out


def time_to_quality(rows, scene) -> list[dict]:
    """Seconds for each renderer to reach each relMSE threshold, and the adaptive mode's speed-ups
    (other's time / adaptive's time) with their kind: "=" both reached it; "<" only the other did
    (the adaptive mode needs more than its slowest render's time); ">" only the adaptive mode did."""
    out = []
    curves = {k: _curve(rows, scene, k)[:2] for k in RENDERERS}
    for thr in THRESHOLDS:
        rec = dict(scene=scene, relmse=thr)
        for k, (ts, es) in curves.items():
            rec[f"t_{k}"] = time_to_error(thr, ts, es) if ts else math.nan
        ta = rec["t_covblur-adaptive"]
        ta_max = max(curves["covblur-adaptive"][0], default=math.nan)
        for k in ("covblur-uniform", "cycles", "cycles-oidn"):
            to, to_max = rec[f"t_{k}"], max(curves[k][0], default=math.nan)
            if math.isfinite(ta) and math.isfinite(to):
                rec[f"speedup_vs_{k}"], rec[f"speedup_kind_vs_{k}"] = to / ta, "="
            elif math.isfinite(to) and math.isfinite(ta_max):
                rec[f"speedup_vs_{k}"], rec[f"speedup_kind_vs_{k}"] = to / ta_max, "<"
            elif math.isfinite(ta) and math.isfinite(to_max):
                rec[f"speedup_vs_{k}"], rec[f"speedup_kind_vs_{k}"] = to_max / ta, ">"
            else:
                rec[f"speedup_vs_{k}"], rec[f"speedup_kind_vs_{k}"] = math.nan, ""
        out.append(rec)
    return out


# ---- outputs --------------------------------------------------------------------------------------
def _plot_curves(ax, rows, scene, legend_size=6) -> None:
    """Draw every renderer's log-log relMSE against wall seconds for ``scene`` into ``ax``."""
    import matplotlib.ticker

    styles = {"covblur-adaptive": ("C3", "o", "-"), "covblur-uniform": ("C0", "s", "-"),
              "cycles": ("C2", "^", "--"), "cycles-oidn": ("C4", "v", ":")}
    for k in RENDERERS:
        ts, es, pts = _curve(rows, scene, k)
        good = [(t, e) for t, e in zip(ts, es) if t > 0 and e > 0 and math.isfinite(e)]
        if not good:
            continue
        color, marker, ls = styles[k]
        ax.plot(*zip(*good), color=color, marker=marker, ls=ls, ms=4, label=f"{k} (vs {pts[0].reference})")
    for thr in THRESHOLDS:
        ax.axhline(thr, color="0.6", lw=0.8, ls="--")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    ax.set_xlabel("wall seconds")
    ax.set_ylabel("relMSE")
    ax.set_title(scene)
    ax.grid(True, which="both", lw=0.3)
    ax.legend(fontsize=legend_size)


def plot_scene(rows, scene, path) -> None:
    """Log-log relMSE against wall seconds for every renderer of ``scene``, as a PNG."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.2, 3.6))
    _plot_curves(ax, rows, scene)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def plot_summary(rows, scenes, path) -> None:
    """All scenes' curves in one grid (two columns), as a PNG."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(scenes)
    rows_n = (n + 1) // 2
    fig, axes = plt.subplots(rows_n, 2, figsize=(10, 3.2 * rows_n), squeeze=False)
    for ax, scene in zip(axes.ravel(), scenes):
        _plot_curves(ax, rows, scene, legend_size=5)
    for ax in axes.ravel()[n:]:
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=72)
    plt.close(fig)


def _fmt(x, digits=3) -> str:
    if isinstance(x, str):
        return x
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "n/a"
    if isinstance(x, (int, np.integer)):
        return str(x)
    return f"{x:.{digits}g}"


def _table(headers, lines) -> str:
    out = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    out += ["| " + " | ".join(_fmt(v) for v in line) + " |" for line in lines]
    return "\n".join(out)


def _ratio(ratio: float, kind: str) -> str:
    if not math.isfinite(ratio):
        return "n/a"
    return {"=": "", ">=": ">= ", "<=": "<= "}[kind] + f"{ratio:.3g}"


def _verdict(ratio: float, kind: str) -> str:
    """Who wins at equal time, given the ratio and its kind (a bound decides only one way)."""
    if not math.isfinite(ratio):
        return "n/a"
    if kind == "=":
        return "covblur wins" if ratio < 1 else "covblur LOSES"
    if kind == ">=":
        return "covblur LOSES" if ratio > 1 else "undecided"
    return "covblur wins" if ratio < 1 else "undecided"


def _t(rec, k):
    t = rec[f"t_{k}"]
    return f"{t:.3g}" if math.isfinite(t) else "not reached"


def _speed(q, k):
    x, kind = q[f"speedup_vs_{k}"], q[f"speedup_kind_vs_{k}"]
    if not math.isfinite(x):
        return "n/a"
    text = {"=": "", "<": "< ", ">": "> "}[kind] + f"{x:.2f}x"
    if kind == "<" and x < 1 or kind == "=" and x < 1:
        text += " (covblur LOSES)"
    return text


def reference_floor(rows, scene, renderer, ref_spp) -> float:
    """Estimated relMSE of a reference itself: the unbiased ladder's error at its largest budget n,
    times n / ref_spp (variance falls as 1 / spp). Measured errors near it are reference noise."""
    _, _, pts = _curve(rows, scene, renderer)
    return pts[-1].relmse * pts[-1].budget / ref_spp if pts else math.nan


def write_markdown(path, rows, eq, ttq, facts, meta) -> None:
    """results.md: set-up, every render, equal-time ratios and time to quality."""
    lines = ["# covblur speed against error", "",
             f"Command: `{meta['command']}` (at commit {meta.get('commit', 'unknown')})", "",
             f"Machine: {meta['machine']}; run {meta['date']}.", "",
             f"Scale {meta['scale']} of each scene's resolution; covblur budgets (spp) {meta['budgets']}, "
             f"reference covblur uniform {meta['ref_spp']} spp; Cycles budgets {meta['cycles_budgets']}, "
             f"reference Cycles {meta['cycles_ref_spp']} spp (no denoiser). Errors of covblur's two modes "
             "are against the covblur reference, errors of Cycles (with or without OIDN) against the "
             "Cycles reference. covblur seconds include the export (once per scene). A ratio below 1 "
             "means covblur adaptive has the lower error at the same wall time.", ""]
    scenes = [f["scene"] for f in facts]
    lines += ["Estimated relMSE of the references themselves (errors near these are reference noise), and "
              "the two references against each other:", ""]
    lines.append(_table(["scene", "resolution", "covblur reference", "Cycles reference",
                         "relMSE(covblur ref, Cycles ref)"],
                        [(f["scene"], f["resolution"],
                          reference_floor(rows, f["scene"], "covblur-uniform", meta["ref_spp"]),
                          reference_floor(rows, f["scene"], "cycles", meta["cycles_ref_spp"]),
                          f.get("cross_relmse", math.nan)) for f in facts]))
    lines += ["", "The last column compares the two converged images (exporter and shading agreement "
              "with Cycles, not noise).", ""]
    lines += ["", "Plots: " + ", ".join(f"`{s}.png`" for s in scenes) + ".", ""]
    lines += ["## Every render", ""]
    lines.append(_table(["scene", "renderer", "budget spp", "mean spp used", "seconds", "relMSE", "RMSE",
                         "SSIM", "against", "error"],
                        [(r.scene, r.renderer, r.budget, r.spp_used, r.seconds, r.relmse, r.rmse, r.ssim,
                          r.reference, r.error) for r in rows]))
    lines += ["", "## Equal time: relMSE(covblur adaptive) / relMSE(other) at the adaptive render's time",
              "", "Inside the other renderer's measured time range the ratio is log-log interpolated. "
              "Outside it, it is a bound that assumes more time never raises an error: \">= x\" where the "
              "other renderer's slowest render was faster than covblur's (it would be at least as good "
              "given covblur's time), \"<= x\" where its fastest render was slower. A bound decides only "
              "one way; otherwise \"undecided\".", ""]
    lines.append(_table(["scene", "adaptive spp", "seconds", "relMSE adaptive", "/ uniform", "", "/ Cycles", "",
                         "/ Cycles+OIDN", ""],
                        [[e["scene"], e["budget"], e["seconds"], e["relmse_adaptive"]]
                         + [f(e[f"ratio_vs_{k}"], e[f"kind_vs_{k}"])
                            for k in ("covblur-uniform", "cycles", "cycles-oidn") for f in (_ratio, _verdict)]
                         for e in eq]))
    lines += ["", "## Time to reach a relMSE, and covblur adaptive's speed-up at equal quality", "",
              "Speed-up = other's time / adaptive's time (above 1: covblur adaptive is faster). "
              "\"< x\": only the other renderer reached the error, so the adaptive mode needs more than "
              "its slowest render's time and the speed-up is below x; \"> x\": only the adaptive mode "
              "reached it.", ""]
    lines.append(_table(["scene", "relMSE", "t adaptive s", "t uniform s", "t Cycles s", "t Cycles+OIDN s",
                         "speed-up vs uniform", "vs Cycles", "vs Cycles+OIDN"],
                        [(q["scene"], q["relmse"], _t(q, "covblur-adaptive"), _t(q, "covblur-uniform"),
                          _t(q, "cycles"), _t(q, "cycles-oidn"), _speed(q, "covblur-uniform"),
                          _speed(q, "cycles"), _speed(q, "cycles-oidn")) for q in ttq]))
    staged = [r for r in rows if r.renderer == "covblur-adaptive" and r.stages]
    if staged:
        lines += ["", "## covblur adaptive: seconds per stage (from Result.stats)", ""]
        names = [k for k in STAGES if any(f"{k}=" in r.stages for r in staged)]
        table = []
        for r in staged:
            d = dict(kv.split("=") for kv in r.stages.split(";"))
            table.append([r.scene, r.budget] + [float(d[k]) if k in d else math.nan for k in names])
        lines.append(_table(["scene", "budget spp"] + names, table))
    warn = [(f["scene"], w) for f in facts for w in f.get("export_warnings", [])]
    if warn:
        lines += ["", "## Exporter warnings", ""] + [f"- {s}: {w}" for s, w in warn]
    pathlib.Path(path).write_text("\n".join(lines) + "\n")


def _write_csv(path, records) -> None:
    records = list(records)
    if not records:
        pathlib.Path(path).write_text("")
        return
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(records[0]))
        w.writeheader()
        w.writerows(records)


def _machine() -> str:
    cpu = platform.processor() or "unknown CPU"
    try:
        for line in pathlib.Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return (f"{cpu}, {os.cpu_count()} cores, {platform.system()} {platform.release()}, "
            f"Python {platform.python_version()}, bpy {bpy.app.version_string}, numpy {np.__version__}")


def _save_preview(path, rgb) -> None:
    """An 8-bit sRGB PNG of a linear (H, W, 3) image (clipped), for the docs."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.image as mpimg
    x = np.clip(rgb, 0.0, 1.0)
    x = np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055)
    mpimg.imsave(path, (x * 255 + 0.5).astype(np.uint8))


def _save_strip(path, panels: dict) -> None:
    """A row of titled previews {title: (H, W, 3) linear image}, as one PNG."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(panels)
    h, w = next(iter(panels.values())).shape[:2]
    fig, axes = plt.subplots(1, n, figsize=(2.6 * n, 2.6 * h / w + 0.4), squeeze=False)
    for ax, (title, rgb) in zip(axes[0], panels.items()):
        x = np.clip(rgb, 0.0, 1.0)
        ax.imshow(np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055), interpolation="nearest")
        ax.set_title(title, fontsize=7)
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="covblur speed-against-error benchmark")
    ap.add_argument("--scenes", nargs="+", default=list(SCENES), choices=list(SCENES))
    ap.add_argument("--renderers", nargs="+", default=list(RENDERERS), choices=list(RENDERERS))
    ap.add_argument("--scale", type=float, default=0.5, help="fraction of each scene's resolution")
    ap.add_argument("--budgets", nargs="+", type=int, default=[2, 4, 8, 16, 32, 64])
    ap.add_argument("--cycles-budgets", nargs="+", type=int, default=[1, 2, 4, 8, 16, 32, 64, 128, 256])
    ap.add_argument("--ref-spp", type=int, default=512)
    ap.add_argument("--cycles-ref-spp", type=int, default=2048)
    ap.add_argument("--preview-budget", type=int, default=8,
                    help="covblur budget whose images go into <scene>_strip.png")
    ap.add_argument("--threads", type=int, default=os.cpu_count() or 2, help="Cycles threads")
    ap.add_argument("--out", default=str(ROOT / "bench" / "out"))
    ap.add_argument("--reanalyse", metavar="DIR",
                    help="only rewrite DIR's tables and plots from its results.csv and run.json")
    args = ap.parse_args(argv)
    if args.reanalyse:
        return reanalyse(args.reanalyse)
    if not 0 < args.scale <= 4:
        ap.error("--scale must lie in (0, 4]")
    if min(args.budgets + args.cycles_budgets + [args.ref_spp, args.cycles_ref_spp]) < 1:
        ap.error("budgets and reference sample counts must be at least 1")
    args.budgets, args.cycles_budgets = sorted(set(args.budgets)), sorted(set(args.cycles_budgets))
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    command = "bench/run.py " + " ".join(argv if argv is not None else sys.argv[1:])

    meta = dict(command=command, machine=_machine(), date=time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
                commit=_commit(), scale=args.scale, budgets=args.budgets, ref_spp=args.ref_spp,
                cycles_budgets=args.cycles_budgets, cycles_ref_spp=args.cycles_ref_spp)
    rows, facts = [], []
    with tempfile.TemporaryDirectory(prefix="covblur-bench-") as tmp:
        work = pathlib.Path(tmp)
        if {"cycles", "cycles-oidn"} & set(args.renderers):  # warm up Cycles once (kernel loading)
            setup_cycles(open_scene(args.scenes[0], min(args.scale, 0.1)), args.threads)
            for denoise in (False, True):
                cycles_render(bpy.context.scene, 1, denoise, 0, work / "warmup.exr")
        for name in args.scenes:
            scene_rows, scene_facts = bench_scene(name, args, work)
            rows += scene_rows
            if "covblur_reference" in scene_facts and "cycles_reference" in scene_facts:
                scene_facts["cross_relmse"] = rel_mse(scene_facts["covblur_reference"],
                                                      scene_facts["cycles_reference"])
            for key in ("covblur_reference", "cycles_reference"):
                if key in scene_facts:
                    _save_preview(out / f"{name}_{key.split('_')[0]}_ref.png", scene_facts.pop(key))
            panels = {k: scene_facts.pop(k) for k in list(scene_facts) if "spp" in k}
            if panels:
                _save_strip(out / f"{name}_strip.png", panels)
            facts.append(scene_facts)
            # rewrite the outputs after every scene, so an interrupted run still leaves results
            write_outputs(out, rows, facts, meta)
    print(f"wrote {out / 'results.md'}", file=sys.stderr)
    return 0


def write_outputs(out: pathlib.Path, rows, facts, meta) -> None:
    """Every output of a run from its rows: run.json (meta and per-scene facts), the CSVs,
    results.md and the plots."""
    scenes = [f["scene"] for f in facts]
    eq = [e for name in scenes for e in equal_time(rows, name)]
    ttq = [q for name in scenes for q in time_to_quality(rows, name)]
    (out / "run.json").write_text(json.dumps(dict(meta=meta, facts=facts), indent=1))
    _write_csv(out / "results.csv", (asdict(r) for r in rows))
    _write_csv(out / "equal_time.csv", eq)
    _write_csv(out / "time_to_quality.csv", ttq)
    write_markdown(out / "results.md", rows, eq, ttq, facts, meta)
    for name in scenes:
        plot_scene(rows, name, out / f"{name}.png")
    plot_summary(rows, scenes, out / "summary.png")


def reanalyse(directory) -> int:
    """Rewrite the tables and plots of a finished run from its results.csv and run.json (no
    rendering): for changes to the analysis, never to the measurements."""
    directory = pathlib.Path(directory)
    data = json.loads((directory / "run.json").read_text())
    rows = []
    with open(directory / "results.csv", newline="") as f:
        for rec in csv.DictReader(f):
            rows.append(Row(rec["scene"], rec["renderer"], int(rec["budget"]), float(rec["spp_used"]),
                            float(rec["seconds"]), float(rec["relmse"]), float(rec["rmse"]),
                            float(rec["ssim"]), rec["reference"], rec["error"], rec.get("stages", "")))
    write_outputs(directory, rows, data["facts"], data["meta"])
    print(f"rewrote {directory / 'results.md'}", file=sys.stderr)
    return 0


def _commit() -> str:
    try:
        return subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, timeout=10).stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


if __name__ == "__main__":
    sys.exit(main())

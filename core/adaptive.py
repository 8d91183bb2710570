"""The adaptive renderer (paper Fig. 1): predict, sample, reconstruct.

Stages (names passed to ``progress``):
  "setup"          camera, BVHs, lights (uniform.TraceContext), occlusion voxel grid
  "covariance"     K covariance paths per pixel, or per covariance_tile^2 pixel tile
                   (covariance_pass), eq. 21 averages
  "density"        eq. 23 densities and eq. 24 filters in the scene's active subspace, the max
                   filter on determinants over each footprint (section 6.4), the confluence mask
  "sampling"       stratified radiance samples per pixel in rounds: the first by the plan's
                   weights (allocate), every later one above what each pixel has (allocate.top_up)
                   by the samples' variance (allocate.variance_weights) once every pixel has two;
                   a plain budget keeps its last VARIANCE_SHARE for such a round (unless the
                   rest is under two samples a pixel: one round then), so does a time
                   budget of what it can afford after its pilot round; an error target decides the
                   total round by round
  "reconstruction" reconstruct.reconstruct: Gaussian gather with each pixel's filter at several
                   widths, the widest unbiased one kept; above FILTER_REFERENCE_SPP samples per
                   pixel on average, every filter narrowed by (mean / FILTER_REFERENCE_SPP)^(-1/6)
                   in std (``budget_filters``)
Which pixels are filtered, and how wide, is prediction.plan's (see there). The variance round goes
beyond the paper, whose counts come from the prediction alone: the covariance sees frequency
content, not the variance of the light sampling (soft-shadow and glossy noise), which the first
round's samples measure. Equal-spp relMSE ratio adaptive/uniform (160x90, 32 spp, seeds 1-6,
against 1024-spp references, as bench/bench_quality.py measures), VARIANCE_SHARE 0 -> 0.4:
snooker 0.310 -> 0.256, helicopter 0.477 -> 0.392, defocus-and-motion test scene (48x32, 16 spp)
0.518 -> 0.517; 0.3: 0.261 / 0.383 / 0.537, 0.5: 0.254 / 0.398 / 0.578 (splitting a pixel's
samples into two stratified sets costs on the test scene: the same allocation in two rounds
measured 0.612 there, 0.315 / 0.513 on the sample scenes); the filter area A in sqrt(r / A)
ignored: 0.320 / 0.361 / 0.621; a 2-spp pilot instead of the first round: 0.322 / 0.415 / 0.520.
The mirror pixels (prediction.plan's "sharp") join the variance round instead of staying at the
mean budget: snooker 0.265 -> 0.232, every seed better (the other two scenes have none).

The covariance pass and the sampling stage trace two chunks at once on threads (settings.threads
> 1; each ray query with half the ray-tracing threads), as core.uniform does: chunks are seeded
by their index and summed in chunk order, so the image does not depend on the thread count; both
run under workers.switch_interval (the workers hand the GIL back and forth quickly). The
covariance, density and reconstruction stages and the image's and passes' assembly run without
transparent huge pages (heap.small_pages: their short-lived arrays stalled on the kernel's
compaction at 640x360; the passes' 0.4 s there). A cancel
request is honoured before each chunk is started (well under a second each), between the max
filter's offsets and between the reconstruction's parts and bands (reconstruct's ``cancel``); the
partial image then uses box-filtered samples (none before the first sample).
"""
from __future__ import annotations

import os
import time as _time

import numpy as np

from .allocate import allocate, budget_for_error, budget_for_time, estimated_relmse, top_up, variance_weights
from .covariance_pass import CovarianceTracer
from .heap import small_pages
from .occlusion_grid import OcclusionGrid
from .prediction import plan
from .reconstruct import Cancelled, SampleGrid, clamp_filter, filter_params, reconstruct
from .result import Result
from .uniform import PassSums, TraceContext, ascending_runs, finite32, sample_moments, trace_chunk
from .workers import in_order, switch_interval

SAMPLES_PER_CHUNK = 65536      # radiance samples per chunk at 1 light sample, scaled by 2 / (1 + k)
#                                for k (cancel / progress / deadline granularity; larger chunks keep
#                                two threads busier outside the GIL: sampling stage at 160x90, 32
#                                spp, 2 threads, best of 4: snooker 0.755 -> 0.723 s, helicopter
#                                0.839 -> 0.803 s against 32768, as core.uniform's)
VARIANCE_SHARE = 0.4           # share of a plain budget spent last, placed by the samples'
#                                variance (allocate.variance_weights; module docstring)
FILTER_REFERENCE_SPP = 32      # mean samples per pixel up to which the eq. 24 filters are used as
#                                they are (``budget_filters``)
TIME_RESERVE = 0.1             # share of a time budget kept for reconstruction and bookkeeping
STAGE_SPAN = {"setup": (0.0, 0.05), "covariance": (0.05, 0.25), "density": (0.25, 0.3),
              "sampling": (0.3, 0.95), "reconstruction": (0.95, 1.0)}


def render_adaptive(scene, settings, progress, cancel) -> Result:
    """Render ``scene`` adaptively (module docstring). progress(stage, fraction of the whole render),
    cancel() -> bool. Returns a Result with the image (H, W, 4) and the passes SampleDensity,
    Filter, Covariance, Confluence, Depth, Vector, Albedo, Normal; stats hold seconds per stage
    and counters."""
    t0 = _time.perf_counter()
    progress = progress or (lambda stage, fraction: None)
    cancel = cancel or (lambda: False)
    deadline = None if settings.time_budget is None else t0 + float(settings.time_budget)
    stats: dict = {}
    w, h = (int(v) for v in scene.resolution)
    npx = w * h
    pixels = _region_pixels(scene, settings.region)
    rng = np.random.default_rng(np.random.SeedSequence([int(settings.seed), 0xC0B]))

    def report(stage, f):
        a, b = STAGE_SPAN[stage]
        progress(stage, a + (b - a) * float(np.clip(f, 0.0, 1.0)))

    report("setup", 0.0)
    threads = int(settings.threads) if settings.threads and settings.threads > 0 else (os.cpu_count() or 1)
    workers = min(2, threads)  # chunks traced at once, each query with its share of the threads
    ctx = TraceContext(scene, settings, threads=max(1, threads // workers))
    grid = OcclusionGrid.build(scene, settings.grid_resolution, rng)
    tracer = CovarianceTracer(ctx, grid)
    stats["setup"] = _time.perf_counter() - t0
    warnings = list(ctx.warnings)

    # ---- 1. covariance pass -------------------------------------------------------------------
    t = _time.perf_counter()
    tile = settings.tile_for(scene.resolution)
    with small_pages():
        field = tracer.trace(pixels, int(settings.covariance_paths), rng,
                             progress=lambda f: report("covariance", f), cancel=cancel,
                             tile=tile, workers=workers)
    stats["covariance"] = _time.perf_counter() - t
    stats["covariance_paths"] = field.paths
    stats["covariance_tile"] = tile
    if not field.done.all():
        ctx.accel.close()
        return _cancelled_empty(w, h, stats, warnings)

    # ---- 2. density, filters, max filter, confluence ----------------------------------------------
    t = _time.perf_counter()
    report("density", 0.0)
    window = float(settings.filter_window)
    try:
        with small_pages():
            pl = plan(field, pixels, scene.active_dims(), scene.resolution, window, cancel)
    except Cancelled:
        ctx.accel.close()
        return _cancelled_empty(w, h, stats, warnings)
    del field             # (its per-pixel S, 200 bytes a pixel: the plan keeps the Covariance pass)
    stats["density"] = _time.perf_counter() - t

    # ---- 3. adaptive sampling -----------------------------------------------------------------
    t = _time.perf_counter()
    acc, passes, spent, cancelled = _sample(ctx, settings, pixels, pl, (w, h), cancel, deadline,
                                            lambda f: report("sampling", f), workers, stats)
    stats["sampling"] = _time.perf_counter() - t
    stats["samples"] = int(spent.sum())

    # ---- 4. reconstruction, then the image and the passes ---------------------------------------
    with small_pages():
        t = _time.perf_counter()
        report("reconstruction", 0.0)
        F = budget_filters(pl.F, spent.sum() / max(pixels.size, 1), window)
        if cancelled or cancel():
            cancelled = True
            rgb = None
        else:
            sgrid = acc.grid(w, h)
            albedo, albedo_var = (x.reshape(h, w, 3) for x in passes.albedo_moments())
            normal = (passes.normal / np.maximum(passes.count, 1.0)[:, None]).reshape(h, w, 3)
            try:
                with switch_interval():
                    rgb = reconstruct(sgrid, F.reshape(h, w, 2, 2), window, albedo=albedo, normal=normal,
                                      albedo_var=albedo_var,
                                      workers=workers, cancel=cancel, first=acc.first(),
                                      albedo_first=acc.first_albedo,
                                      progress=lambda f: report("reconstruction", f))
            except Cancelled:          # (the samples box-filtered, as above)
                cancelled = True
                rgb = None
        stats["reconstruction"] = _time.perf_counter() - t
        report("reconstruction", 1.0)
        ctx.accel.close()

        done = np.zeros(npx, bool)
        done[pixels] = spent > 0
        image = np.zeros((h, w, 4), np.float32)
        if rgb is None:                # cancelled: each pixel's own mean
            image[..., :3] = finite32(acc.sum, np.where(done, 1.0 / np.maximum(acc.n, 1), 0.0)).reshape(h, w, 3)
        else:
            image[..., :3] = finite32(rgb, done).reshape(h, w, 3)
        image[..., 3] = done.reshape(h, w)
        out = passes.result(w, h, done)
        out["SampleDensity"] = _predicted_counts(pl, pixels, int(spent.sum()), settings, npx).reshape(h, w, 1)
        out["Filter"] = filter_params(F).reshape(h, w, 3)
        out["Covariance"] = pl.covariance.reshape(h, w, 15)
        out["Confluence"] = pl.confluence.reshape(h, w, 1).astype(np.float32)
        stats["total"] = _time.perf_counter() - t0
        stats["confluence_pixels"] = int(pl.confluence.sum())
        stats["mirror_pixels"] = int(pl.sharp.sum())
    return Result(image=image, passes=out, stats=stats, cancelled=cancelled, warnings=warnings)


def budget_filters(F, mean_spp, window) -> np.ndarray:
    """The plan's filters F (..., 2, 2) px^2 for a render of ``mean_spp`` samples per pixel on
    average: unchanged up to FILTER_REFERENCE_SPP, above it scaled by
    s^2 = (mean_spp / FILTER_REFERENCE_SPP)^(-1/3) (std by the -1/6 power) and clamped again
    (reconstruct.clamp_filter, the filter_window setting ``window``). A Gaussian gather of std
    sigma over n samples per pixel has squared bias ~ sigma^4 and variance ~ 1 / (n sigma^2) in 2D,
    least in sum at sigma ~ n^(-1/6); eq. 24's filter does not depend on n, and the bias left
    in the reconstruction grew with the budget (docs/math.md section 3). Measured: equal-spp
    relMSE ratio adaptive/uniform, 160x90, seeds 1-3, 4096-spp references, snooker / helicopter,
    every filter's std times a fixed 1 / 0.8 / 0.65 / 1.25:
      32 spp:  0.219 / 0.393, 0.222 / 0.399, 0.251 / 0.457, 0.246 / 0.446
      64 spp:  0.241 / 0.433, 0.234 / 0.422, 0.256 / 0.459
      128 spp: 0.293 / 0.447, 0.265 / 0.420, 0.273 / 0.430, 0.333 / 0.526
    (n^(-1/6) from 32 spp: 0.89 at 64, 0.79 at 128). Scaling by each pixel's own count
    (n_p / 32)^(-1/6) instead: 0.226 / 0.388, 0.254 / 0.420, 0.289 / 0.425."""
    ratio = float(mean_spp) / FILTER_REFERENCE_SPP
    if ratio <= 1.0:
        return F
    return clamp_filter(np.asarray(F) * ratio ** (-1.0 / 3.0), window)


def _sample(ctx, settings, pixels, pl, size, cancel, deadline, tick, workers, stats):
    """The sampling stage (module docstring) for ``pixels`` (P,) with the Plan ``pl`` of an image
    of ``size`` (W, H): rounds until the budget, the time budget or the error target is met.
    tick(fraction of the stage); stats gets "rounds" (and "estimated_relmse" with an error
    target). Returns (_SampleStore, PassSums, samples per pixel (P,), cancelled)."""
    w, h = size
    npx = w * h
    lo, hi = int(settings.min_samples), int(settings.max_samples)
    p = pixels.size
    budget_spp = float(settings.spp) * p
    plain = settings.time_budget is None and settings.error_target is None
    split = plain and budget_spp * (1.0 - VARIANCE_SHARE) >= 2 * p   # (else one round)
    if settings.time_budget is not None:      # a pilot round measures the cost per sample
        total = float(max(lo, 1) * p)
    else:                                     # a plain budget keeps its variance share last
        total = budget_spp * (1.0 - VARIANCE_SHARE) if split else budget_spp
    first = 1.0 - VARIANCE_SHARE if split else 1.0
    t0 = _time.perf_counter()
    area = 4.0 * np.pi * np.sqrt(np.maximum(pl.F[:, 0, 0] * pl.F[:, 1, 1] - pl.F[:, 0, 1] ** 2, 0.0))
    # mirror pixels: plain stratified sampling at the mean budget in the rounds by the prediction
    # (which cannot see what a mirror reflects); the samples' variance decides for them too
    fixed = np.full(p, -1, np.int64)
    acc = _SampleStore(npx)
    passes = PassSums(npx, albedo_squares=True)
    spent = np.zeros(p, np.int64)
    rounds = 0
    cancelled = False
    while True:
        fixed[pl.sharp[pixels]] = min(int(round(total / p)), hi)
        if rounds == 0:   # by the prediction, two samples each if affordable (the variance needs them)
            lo1 = max(lo, min(2, hi)) if total >= 2 * p else lo
            extra = allocate(pl.weight[pixels], total, lo1, hi, fixed)
        elif spent.min() >= 2:   # by the samples' variance, the mirror pixels' too
            mean, var = acc.moments(np.arange(npx))
            weight = variance_weights(mean, var, acc.n, area, w, h)[pixels]
            extra = _top_up_round(weight, spent, total, hi, np.full(p, -1, np.int64))
        else:
            extra = _top_up_round(pl.weight[pixels], spent, total, hi, fixed)
        if extra.sum() == 0:
            break
        t_round = _time.perf_counter()
        if deadline is not None:                        # progress by time under a time budget
            frac = lambda f: (_time.perf_counter() - t0) / max(deadline - t0, 1e-9)  # noqa: E731
        elif settings.error_target is None:             # the plain budget's one or two rounds
            frac = (lambda f, r=rounds: first * f if r == 0 else first + (1.0 - first) * f)
        else:                                           # round r over [1 - 2^-r, 1 - 2^-(r+1)]
            frac = (lambda f, r=rounds: 1.0 - 0.5 ** r + 0.5 ** (r + 1) * f)
        got, cancelled = _sample_round(ctx, settings, pixels, extra, acc, passes, cancel, deadline, rounds,
                                       lambda f: tick(frac(f)), workers)
        spent += got
        rounds += 1
        if rounds == 1:
            acc.first_albedo = passes.albedo.copy()
        if cancelled or got.sum() < extra.sum():
            break
        nxt = budget_spp if plain and rounds == 1 else None      # the variance round, if left
        if deadline is not None and got.sum() > 0:
            seconds_per_sample = (_time.perf_counter() - t_round) / got.sum()
            left = deadline - _time.perf_counter() - TIME_RESERVE * float(settings.time_budget)
            afford = budget_for_time(left, seconds_per_sample)
            # after the pilot: the prediction's round, leaving the variance share for the next
            nxt = spent.sum() + afford * ((1.0 - VARIANCE_SHARE) if rounds == 1 else 1.0)
        if settings.error_target is not None:
            mean, var = acc.moments(pixels)
            err = estimated_relmse(mean, var, spent)
            stats["estimated_relmse"] = err
            if err <= settings.error_target:
                break
            by_err = budget_for_error(spent.sum(), err, settings.error_target)
            nxt = by_err if nxt is None else min(nxt, by_err)
        if nxt is None or nxt <= 1.02 * spent.sum() or spent.sum() >= hi * p:
            break
        total = min(nxt, float(hi * p))
    stats["rounds"] = rounds
    return acc, passes, spent, cancelled


def _predicted_counts(pl, pixels, total, settings, npx) -> np.ndarray:
    """(NPX,) float32 SampleDensity pass: the prediction's allocation of ``total`` samples over
    ``pixels`` (the variance round moves up to VARIANCE_SHARE of them elsewhere)."""
    out = np.zeros(npx, np.float32)
    if total:
        lo, hi = int(settings.min_samples), int(settings.max_samples)
        fixed = np.where(pl.sharp[pixels], min(int(round(total / pixels.size)), hi), -1)
        out[pixels] = allocate(pl.weight[pixels], total, lo, hi, fixed)
    return out


def _top_up_round(weight, spent, total, hi, fixed):
    """Extra samples (P,) of a round after the first: the ``fixed`` pixels (count, -1 = free) up
    to their count, the free ones by ``allocate.top_up`` with ``weight`` (P,) and what is left of
    ``total``, so that the round brings the samples to ``total`` without taking any back."""
    free = fixed < 0
    extra = np.zeros(spent.size, np.int64)
    extra[~free] = np.maximum(fixed[~free] - spent[~free], 0)
    rest = total - spent[~free].sum() - extra[~free].sum()
    extra[free] = top_up(weight[free], spent[free], rest, hi)
    return extra


def _sample_round(ctx, settings, pixels, extra, acc, passes, cancel, deadline, rnd, tick, workers):
    """Trace ``extra`` (P,) more samples for ``pixels`` (P,) in chunks of whole pixels on
    ``workers`` threads (workers.in_order); chunk ci of round ``rnd`` is seeded by
    (seed, 1 + rnd, ci) and accumulated in chunk order, so the samples do not depend on the
    scheduling. ``cancel()`` and the deadline are checked before each chunk is queued.
    Returns (samples done per pixel (P,), cancelled)."""
    got = np.zeros(pixels.size, np.int64)
    todo = np.flatnonzero(extra > 0)
    if todo.size == 0:
        return got, False
    cum = np.cumsum(extra[todo])
    per = max(1, int(SAMPLES_PER_CHUNK * 2 / (1 + ctx.light_samples)))   # rays per chunk as uniform's
    bounds = np.searchsorted(cum, np.arange(per, cum[-1] + per, per), side="right")
    bounds = np.unique(np.concatenate([[0], np.minimum(np.maximum(bounds, 1), todo.size), [todo.size]]))
    n_chunks = len(bounds) - 1
    seed = int(settings.seed)
    why = []                               # "cancel" or "deadline", once sampling stops early

    def stop():
        if not why and cancel():
            why.append("cancel")
        elif not why and deadline is not None and _time.perf_counter() >= deadline:
            why.append("deadline")
        return bool(why)

    jobs = ((sel, (lambda ci=ci, sel=sel: trace_chunk(ctx, (seed, 1 + rnd, ci), extra[sel], pixels[sel])))
            for ci, sel in enumerate(todo[bounds[i]:bounds[i + 1]] for i in range(n_chunks)))
    consumed = 0
    for sel, c in in_order(jobs, workers, stop, "covblur-adaptive"):
        acc.add(c.est, c.pixel, first=rnd == 0)
        passes.add(c)
        got[sel] = extra[sel]
        consumed += 1
        tick(consumed / n_chunks)
    return got, "cancel" in why


class _SampleStore:
    """Per-pixel sums of the radiance samples of all rounds (rgb, rgb^2, count) and of the first
    round's (rgb, count), and the Albedo pass's sums after the first round (``first_albedo``,
    (NPX, 3), set by ``_sample``; None before): all the reconstruction and the error estimate
    read, so the samples themselves are not kept."""

    def __init__(self, npx):
        self.npx = npx
        self.sum = np.zeros((npx, 3))
        self.sq = np.zeros((npx, 3))
        self.n = np.zeros(npx, np.int64)
        self.first_sum = np.zeros((npx, 3))
        self.first_n = np.zeros(npx, np.int64)
        self.first_albedo = None

    def add(self, rgb, pixel, first: bool = False):
        """Add samples ``rgb`` (N, 3) of pixels ``pixel`` (N,), of the first round if ``first``.
        Samples grouped by pixel in ascending order (a chunk of ``stratified_samples``) are summed
        run by run, others binned over the chunk's span of pixels: the same sums, in sample order.
        (cProfile, helicopter 320x180, 64 spp, on the thread that also feeds the tracing workers:
        bins over the whole image per chunk 0.38 s, over the span 0.22 s, by runs 0.15 s.)"""
        n = pixel.size
        if n == 0:
            return
        runs = ascending_runs(pixel)
        if runs is not None:
            px, starts = runs
            sums = np.add.reduceat(rgb, starts, axis=0)
            count = np.diff(np.append(starts, n))
            self.sq[px] += np.add.reduceat(rgb * rgb, starts, axis=0)
        else:
            lo = int(pixel.min())
            size = int(pixel.max()) + 1 - lo
            px, p = slice(lo, lo + size), pixel - lo
            sums = np.stack([np.bincount(p, rgb[:, c], size) for c in range(3)], 1)
            count = np.bincount(p, None, size).astype(np.int64)
            self.sq[px] += np.stack([np.bincount(p, rgb[:, c] ** 2, size) for c in range(3)], 1)
        self.sum[px] += sums
        self.n[px] += count
        if first:
            self.first_sum[px] += sums
            self.first_n[px] += count

    def moments(self, pixels):
        """Per-pixel mean and per-sample variance (P, 3) of the listed pixels."""
        return sample_moments(self.sum[pixels], self.sq[pixels], self.n[pixels])

    def grid(self, w, h) -> SampleGrid:
        return SampleGrid.from_moments(self.n, self.sum, self.sq, w, h)

    def first(self):
        """The first round's (counts (NPX,), sums (NPX, 3)): reconstruct's ``first``."""
        return self.first_n, self.first_sum


def _region_pixels(scene, region) -> np.ndarray:
    """(P,) int64 flat indices of the pixels to render (settings.region or the whole image)."""
    w, h = (int(v) for v in scene.resolution)
    x0, y0, x1, y1 = (0, 0, w, h) if region is None else (int(v) for v in region)
    x0, x1 = max(0, min(x0, w)), max(0, min(x1, w))
    y0, y1 = max(0, min(y0, h)), max(0, min(y1, h))
    if x1 <= x0 or y1 <= y0:
        raise ValueError(f"settings.region {tuple(region)} holds no pixel of the {w}x{h} image")
    ys, xs = np.mgrid[y0:y1, x0:x1]
    return (ys * w + xs).reshape(-1).astype(np.int64)


def _cancelled_empty(w, h, stats, warnings) -> Result:
    """Result of a render cancelled before any radiance sample: black, transparent, no passes."""
    return Result(image=np.zeros((h, w, 4), np.float32), passes={}, stats=stats, cancelled=True,
                  warnings=warnings)

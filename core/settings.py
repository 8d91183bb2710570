"""Render settings shared by the uniform and adaptive modes (one dataclass, plain values)."""
from __future__ import annotations

from dataclasses import dataclass

MODES = ("adaptive", "uniform")


@dataclass
class RenderSettings:
    """How to render a ``Scene``.

    mode: "adaptive" (covariance tracing, the default) or "uniform" (stratified path tracer).
    spp: samples per pixel in uniform mode; the adaptive mode's mean budget when no time budget.
    covariance_paths: covariance light paths per pixel (K, paper section 5.1), or per tile.
    covariance_tile: side in pixels of the square tiles the covariance pass works on: K paths
        per tile, spread over it, and every pixel of a tile takes the tile's covariance (the field
        is smooth away from edges, and the max filter and the silhouette caps guard the edges).
        1 = per pixel, as in the paper; larger tiles divide the pass's cost by tile^2. 0 (the
        default) = ``auto_tile``: the tile grows with the image, as the filters do, and for small
        sample budgets, which cannot carry the pass's fixed cost.
    min_samples, max_samples: clamps of the per-pixel sample count in adaptive mode. Keep
        max_samples far above spp: a few pixels (highlights, mirrors, fast-moving edges) draw many
        times the mean. At 256 it bound from 64 spp on (equal-spp relMSE ratio adaptive/uniform,
        160x90, seeds 1-3, 4096-spp references, bench/bench_quality.py --settings, snooker /
        helicopter, cap 256 -> 1024 -> 4096: 32 spp 0.212 / 0.405 -> 0.217 / 0.398 -> 0.217 /
        0.389; 64 spp 0.267 / 0.446 -> 0.255 / 0.429 -> 0.250 / 0.419; 128 spp 0.377 / 0.497 ->
        0.282 / 0.450 -> 0.306 / 0.439).
    time_budget: seconds for the whole render (adaptive: the sample budget is distributed by the
        predicted densities), or None.
    error_target: stop adding samples once the estimated relMSE falls below it, or None.
    light_samples: light-sampling rays per radiance sample (each MIS-combined with one BSDF ray).
    grid_resolution: occlusion voxel grid cells along the scene's longest side.
    filter_window: spatial window of the reconstruction filter, in pixels (standard deviation cap).
    seed: seed of every random stream; the same seed gives the same image.
    region: (x0, y0, x1, y1) pixel window to render (row 0 = top, exclusive ends), or None.
    threads: ray-tracing threads (0 = one per core).
    """

    mode: str = "adaptive"
    spp: int = 16
    covariance_paths: int = 16
    covariance_tile: int = 0
    min_samples: int = 1
    max_samples: int = 4096
    time_budget: float | None = None
    error_target: float | None = None
    light_samples: int = 1
    grid_resolution: int = 64
    filter_window: float = 8.0
    seed: int = 0
    region: tuple | None = None
    threads: int = 0

    def __post_init__(self):
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {self.mode!r}")
        if int(self.covariance_tile) < 0:
            raise ValueError(f"covariance_tile must be 0 (automatic) or more, got {self.covariance_tile}")
        for name in ("spp", "covariance_paths", "min_samples", "max_samples", "light_samples",
                     "grid_resolution"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be at least 1, got {getattr(self, name)}")
        if self.min_samples > self.max_samples:
            raise ValueError(f"min_samples ({self.min_samples}) exceeds max_samples ({self.max_samples})")
        if self.filter_window <= 0:
            raise ValueError(f"filter_window must be positive, got {self.filter_window}")
        if self.time_budget is not None and self.time_budget <= 0:
            raise ValueError(f"time_budget must be positive, got {self.time_budget}")

    def tile_for(self, resolution) -> int:
        """The covariance tile side (pixels) for an image of ``resolution`` (W, H)."""
        if self.covariance_tile:
            return int(self.covariance_tile)
        spp = None if self.time_budget is not None else int(self.spp)   # (a time budget's is not known yet)
        return auto_tile(resolution, int(self.covariance_paths), spp)


AUTO_TILE_PIXELS = 45      # auto_tile: the image's shorter side over this, ...
AUTO_TILE_RANGE = (2, 8)   # ... clamped to this range
AUTO_TILE_SAMPLES_PER_PATH = 12  # ... or larger, for at least this many radiance samples per covariance path


def auto_tile(resolution, paths: int = 0, spp: int | None = None) -> int:
    """Covariance tile side for an image of ``resolution`` (W, H) pixels: its shorter side / 45,
    rounded, or, given the covariance ``paths`` per tile and the mean ``spp`` (the budget without
    a time budget), the smallest tile with spp at least AUTO_TILE_SAMPLES_PER_PATH times the
    paths per pixel (paths / tile^2), whichever is larger, in [2, 8]. The eq. 24 filters, in
    pixels, grow with the image, and the field they come from is as smooth at any size in scene
    terms; and the pass is a fixed cost that a small budget cannot carry (160x90: 2 at 64 spp and
    more, 3 at 32, 4 at 16; 320x180: 4 from 16 spp on).

    Measured (bench/bench_quality.py --ref-spp 4096 --seeds 1 2 3 --settings covariance_tile=T,
    equal-spp relMSE ratio adaptive/uniform, snooker / helicopter): 320x180 at 64 spp, tile 2 / 3
    / 4 / 6 / 8: 0.180 / 0.175 / 0.176 / 0.177 / 0.177 and 0.291 / 0.293 / 0.290 / 0.291 / 0.301,
    the pass 4.5% of a render at tile 4 against 11-15% at 2; 160x90 at 32 spp, tile 1 / 2 / 3 /
    4: 0.229 / 0.219 / 0.223 / 0.224 and 0.385 / 0.397 / 0.414 / 0.392. With the sixth session's
    reconstruction: 320x180 tile 4 / 6 0.162 / 0.163 and 0.251 / 0.255; 160x90 (32 spp, seeds
    1-6, with the test scene) tile 2 / 3 0.207 / 0.210, 0.374 / 0.394, 0.570 / 0.570. Equal time
    at 160x90 (bench/bench_adaptive.py --scale 0.5 --repeat 3 --seeds 3 --tile T, ratio
    adaptive/uniform): 32 spp tile 2 / 3: 0.422 / 0.433-0.453 and 0.662 / 0.524-0.595 (the pass
    14-22% -> 11-14% of the render); 16 spp tile 2 / 4: 0.541 / 0.463 and 1.017 / 0.863 (22-29%
    -> 9-12%), for 3-6% more error per sample."""
    lo, hi = AUTO_TILE_RANGE
    tile = round(min(int(v) for v in resolution) / AUTO_TILE_PIXELS)
    if paths > 0 and spp:
        by_budget = 1
        while by_budget < hi and paths * AUTO_TILE_SAMPLES_PER_PATH > spp * by_budget * by_budget:
            by_budget += 1
        tile = max(tile, by_budget)
    return max(lo, min(hi, tile))

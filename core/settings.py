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
        1 = per pixel, as in the paper; larger tiles divide the pass's cost by tile^2.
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
    covariance_tile: int = 2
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
        for name in ("spp", "covariance_paths", "covariance_tile", "min_samples", "max_samples", "light_samples",
                     "grid_resolution"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be at least 1, got {getattr(self, name)}")
        if self.min_samples > self.max_samples:
            raise ValueError(f"min_samples ({self.min_samples}) exceeds max_samples ({self.max_samples})")
        if self.filter_window <= 0:
            raise ValueError(f"filter_window must be positive, got {self.filter_window}")
        if self.time_budget is not None and self.time_budget <= 0:
            raise ValueError(f"time_budget must be positive, got {self.time_budget}")

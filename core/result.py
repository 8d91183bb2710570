"""What a render returns: the image, named passes and per-stage statistics."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Result:
    """image: (H, W, 4) float32 linear RGBA, row 0 = top. passes: name -> (H, W, C) float32
    (e.g. "Depth" (H, W, 1) camera-space depth in metres, "Vector" (H, W, 4) motion in pixels,
    "SampleDensity" (H, W, 1) the prediction's samples per pixel, "Filter" (H, W, 3) major/minor
    std (px) and angle (rad), "Covariance" (H, W, 15) upper triangle of the 5x5 matrix,
    "Confluence" (H, W, 1)).
    stats: stage name -> seconds, plus counters (e.g. "samples"). cancelled: the render stopped
    early and the image holds what was done."""

    image: np.ndarray
    passes: dict = field(default_factory=dict)
    stats: dict = field(default_factory=dict)
    cancelled: bool = False
    warnings: list = field(default_factory=list)

"""The benchmarks' converged reference: two independent uniform renders, and relMSE with the
reference's own noise taken out.

A reference of finite spp is noisy itself: for an image x independent of it,
E[relMSE(x, ref)] = relMSE(x, truth) + relMSE(ref, truth). At 320x180 the second term of a
4096-spp uniform helicopter reference is 3.6e-6, 6% of a 64-spp adaptive render's measured error
(6.0e-5) and under 2% of uniform's (2.2e-4), so it pulled the ratio adaptive / uniform towards 1
(relMSE between two such references with their own seeds: 7.2e-6; docs/math.md section 3,
"Thirteenth session"). Two renders r1, r2 at ``spp`` with seeds REFERENCE_SEEDS give the
reference (r1 + r2) / 2, and ((r1 - r2) / 2)^2 estimates its per-pixel noise without bias,
whatever the renderer's convergence rate (stratified sampling converges faster than 1 / spp at
edges, so scaling a render's error by spp would overstate it). ``Reference.relmse`` subtracts
that estimate's mean: an unbiased estimate of the error against the truth.

relMSE = mean((x - ref)^2 / (ref^2 + 1e-2)) over pixels and channels (``relmse``, per pixel
``relmse_map``).
"""
from __future__ import annotations

import pathlib
from dataclasses import dataclass

import numpy as np

import core
from core.settings import RenderSettings

REFERENCE_SEEDS = (12345, 54321)   # the first is the single reference's of earlier sessions (cached as before)


def relmse_map(x, ref) -> np.ndarray:
    """(...) per-pixel relMSE of image ``x`` against ``ref`` (..., 3), the channels' mean of
    (x - ref)^2 / (ref^2 + 1e-2)."""
    return np.mean((x - ref) ** 2 / (ref ** 2 + 1e-2), axis=-1)


def relmse(x, ref) -> float:
    """relMSE of image ``x`` against ``ref`` (..., 3): ``relmse_map``'s mean."""
    return float(relmse_map(x, ref).mean())


@dataclass
class Reference:
    """image (H, W, 3) float64: the mean of two independent renders r1, r2; floor_map (H, W): the
    per-pixel estimate of the image's own relMSE, ((r1 - r2) / 2)^2 / (image^2 + 1e-2), channels'
    mean (unbiased, noisy pixel by pixel); floor: its mean over the image."""

    image: np.ndarray
    floor_map: np.ndarray

    @classmethod
    def from_pair(cls, r1, r2) -> "Reference":
        r1, r2 = np.asarray(r1, np.float64), np.asarray(r2, np.float64)
        image = 0.5 * (r1 + r2)
        floor_map = np.mean(0.25 * (r1 - r2) ** 2 / (image ** 2 + 1e-2), axis=-1)
        return cls(image, floor_map)

    @property
    def floor(self) -> float:
        return float(self.floor_map.mean())

    def error_map(self, x) -> np.ndarray:
        """(H, W) per-pixel relMSE of ``x`` (H, W, 3) against the truth: against ``image``, less
        ``floor_map`` (unbiased; sums over many pixels are what it is for)."""
        return relmse_map(x, self.image) - self.floor_map

    def relmse(self, x) -> float:
        """relMSE of ``x`` against the truth: ``error_map``'s mean (unbiased)."""
        return float(self.error_map(x).mean())


def reference(scene, spp: int, cache: pathlib.Path | None = None, seeds=REFERENCE_SEEDS, **settings) -> Reference:
    """The Reference of ``scene``: uniform renders at ``spp`` with each of ``seeds`` (two), cached
    as ``cache`` + ".npy" for the first seed and ``cache`` + "_s<seed>.npy" for the second
    (``cache`` None: not cached); ``settings``: more RenderSettings fields."""
    images = []
    for i, seed in enumerate(seeds):
        path = None if cache is None else cache.with_name(cache.name + (".npy" if i == 0 else f"_s{seed}.npy"))
        if path is not None and path.exists():
            images.append(np.load(path))
            continue
        img = core.render(scene, RenderSettings(mode="uniform", spp=spp, seed=seed, **settings)).image[..., :3]
        images.append(img.astype(np.float64))
        if path is not None:
            np.save(path, images[-1])
    return Reference.from_pair(*images)

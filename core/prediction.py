"""From the covariance field to the sampling and reconstruction plan (paper sections 6.1-6.4).

Per pixel: eq. 23's density in the scene's active subspace, eq. 24's filter, the max filter on
determinants over each footprint (section 6.4), and the pixels that are not filtered:
  - confluence pixels (occlusion, defocus and motion all present: paper section 8) keep the
    budget share of their density, stratified, with a small isotropic filter of SHARP_FILTER_STD
    instead of a wide one (sampling them at the mean budget instead measured worse: equal-spp
    ratio, seeds 1-6: snooker 0.331 against 0.304, helicopter 0.520 against 0.481, test scene
    0.548 against 0.549); pixels seeing mostly perfect mirrors, whose one-bounce covariance cannot
    see what they reflect, get plain stratified sampling at the mean budget ("sharp"; in the
    renderer's rounds by the prediction: its variance round places their samples too). The
    confluence filter: reconstruct's per-pixel level choice keeps or narrows
    it from the samples, and it measured better than the narrowest filter (equal-spp relMSE
    ratio adaptive/uniform at 160x90, 32 spp, seeds 1-3: helicopter 0.773 -> 0.720, snooker
    0.505 -> 0.445; 1 px and wider lost on the helicopter's rotor). Mirror pixels keep their
    eq. 24 filter: since reconstruct's radiance and normal guides stop it at what the mirror
    shows, that beat the SHARP_FILTER_STD one (snooker, seeds 1-6: 0.361 -> 0.350, better on 5
    of 6 seeds; the other scenes have no mirror pixels; taking them out of the sharp pixels,
    budget by density too, gave 0.343 but won only 3 of 6 seeds);
  - at silhouettes (the pixel's covariance paths hit different objects) the filter is capped by
    the lens and motion blur of the edge, which the per-surface covariances do not see.
The budget is shared in proportion to density^DENSITY_EXPONENT rather than to eq. 23's density
itself: at budgets far below the predicted Nyquist rates, proportional shares starve the smooth
regions (measured: relMSE 0.0031 -> 0.0023 on the helicopter and 0.026 -> 0.021 on the
defocus-and-motion test scene at 16 spp; exponents 0 / 0.25 / 0.75 lost to 0.5 on the sample
scenes). With reconstruct's radiance guide, 0.42 beat 0.5 on all three scenes (equal-spp ratio,
seeds 1-6 back to back: helicopter 0.556 -> 0.520, snooker 0.350 -> 0.331, test scene 0.557 ->
0.548; 0.35: 0.490 / 0.363 / 0.526, lost on the snooker scene in 5 of 6 seeds).
Silhouette pixels get SILHOUETTE_WEIGHT times that share: their per-surface covariance does not
see the edge, and reconstruct's normal guide keeps their filter from borrowing across it, so
their own samples count more (equal-spp ratio adaptive/uniform at 160x90, 32 spp, seeds 1-6,
back to back: helicopter 0.654 -> 0.620, snooker 0.437 -> 0.369; defocus-and-motion test scene
(48x32, 16 spp) 0.583 -> 0.558; 1.5 / 3 / 4 did less well on seeds 1-3, 0.5 worse everywhere;
with the radiance guide and exponent 0.42, 1.5 against 2: helicopter 0.504 / 0.520, snooker
0.357 / 0.331, test scene 0.524 / 0.548, seeds 1-6, kept at 2).
No pixel's share falls below WEIGHT_FLOOR times the mean share: where the prediction sees little
to sample (a defocused texture's smooth spectrum, a plain surface far from edges) the samples'
own variance may still be high and the reconstruction keep a narrow level (the helicopter's
defocused back wall: its albedo has pixel-scale detail, and at 40 samples against uniform's 64
its error was 1.5 x uniform's; docs/math.md section 3, "Fifth session"). Equal-spp ratio
adaptive/uniform (bench/bench_quality.py, 4096-spp references, 160x90), floor 0 / 0.65 / 0.8 / 1:
32 spp seeds 1-6 snooker 0.219 / 0.221 / 0.217 / 0.223, helicopter 0.392 / 0.375 / 0.375 / 0.381,
test scene 0.549 / 0.559 / 0.538 / 0.541; 64 spp seeds 1-6 snooker 0.244 / 0.249 / 0.241 / 0.248,
helicopter 0.439 / 0.418 / 0.414 / 0.429; 128 spp seeds 1-3, 0 / 0.8: 0.265 / 0.260 and 0.434 /
0.411; at 320x180, 64 spp, seeds 1-3, 0 / 0.5 / 0.8: snooker 0.172 / 0.176 / 0.180 (worse: its
low-density pixels are smooth table, where the wide filters already do the work), helicopter
0.315 / 0.325 / 0.291.
The floor rises to TEXTURED_WEIGHT_FLOOR with the share of the pixel's covariance paths that hit a
textured material (CovarianceField.textured): the demodulated albedo is reconstructed by its own
level choice, which keeps pixel-scale texture detail at narrow levels, so those pixels' error
depends on their own samples more than eq. 23's density (which assumes the eq. 24 filter) says;
an untextured surface's smooth radiance is the wide filters' to average (the snooker's table).
On the helicopter at 320x180, 64 spp, the pixels of uniform's least error (60% of them, the
textured floor and back wall) got 30-39 samples, and there the albedo's error alone was 1.0-1.2
x uniform's whole error (docs/math.md section 3, fifteenth session). Equal-spp ratio adaptive /
uniform (bench/bench_quality.py, the reference pair), textured floor 0.8 (= WEIGHT_FLOOR) / 1.0
/ 1.2 / 1.4 at 320x180, 64 spp, seeds 1-6: helicopter 0.232 / 0.231 / 0.221 / 0.221 (0.8 / 1.2
at 16 / 96 / 128 spp: 0.201 / 0.194, 0.234 / 0.229, 0.249 / 0.254, the last worse on 5 seeds of
6); at 640x360 (seeds 1-2) 0.137 -> 0.134 at 1.2; at 160x90 (1024-spp references, seeds 1-12)
32 spp 0.365 -> 0.373, 64 spp (seeds 1-6) 0.379 -> 0.375; the defocus-and-motion test scene
(48x32, 16 spp, seeds 1-12) 0.500 -> 0.495; the snooker has no texture (unchanged). A threshold
on the share instead (0.25 / 0.5 / 0.75, floor 1.2): 0.222 / 0.225 / 0.220.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import density as dn
from .reconstruct import clamp_filter, max_filter
from .uniform import FINITE32_CHUNK, finite32

CONFLUENCE_PIXELS = 1.0        # px: defocus radius and motion length that count as "present"
CONFLUENCE_OCCLUDED = 0.25     # fraction of a pixel's covariance paths that met an occluder
EDGE_COC_STD = 0.5             # filter std cap at silhouettes per px of circle-of-confusion radius
EDGE_MOTION_STD = 0.29         # ... per px of motion length (std of a box: 1 / sqrt(12))
SHARP_FILTER_STD = 0.7        # px: the filter of the confluence pixels
MIRROR_SHARE = 0.5             # fraction of paths on perfect mirrors above which a pixel is not filtered
DENSITY_EXPONENT = 0.42        # budget shares follow density^0.42 (module docstring)
WEIGHT_FLOOR = 0.8             # budget shares at least this times the mean share (module docstring), ...
TEXTURED_WEIGHT_FLOOR = 1.2    # ... rising to this with the share of the pixel's paths on a texture
SILHOUETTE_WEIGHT = 2.0        # budget share multiplier of silhouette pixels (module docstring)
DENSITY_FLOOR = 1e-6           # unclamped density floor (relative allocation needs positives)
DENSITY_CEIL = 1e12


@dataclass
class Plan:
    """Per-pixel plan over the whole image (row-major pixel index y * W + x; outside the region:
    zero covariance). covariance (NPX, 15) float32 the Covariance pass: the upper triangles, row
    by row, of the field's 5 x 5 covariance S[source] (``_upper_triangles``; the plan keeps it
    instead of S, 200 bytes a pixel, through sampling and reconstruction); source (NPX,) int64
    the pixel whose covariance the max filter gives each pixel; density (NPX,) eq. 23 samples per
    pixel (unclamped); weight (NPX,) budget shares for allocate; F (NPX, 2, 2) px^2 filters;
    confluence (NPX,) bool: filtered with SHARP_FILTER_STD; sharp (NPX,) bool: mirror pixels,
    sampled at the mean budget."""
    covariance: np.ndarray
    source: np.ndarray
    density: np.ndarray
    weight: np.ndarray
    F: np.ndarray
    confluence: np.ndarray
    sharp: np.ndarray


def _density_and_filter(S, row, mask, window):
    """eq. 23's density (npx,) and the clamped eq. 24 filter (npx, 2, 2) of every pixel: those of
    the rows of S (Q, 5, 5) that ``row`` (npx,) gives the pixels (None: row p for pixel p), each
    row analysed once (a tiled field's tiles, a region's zero row outside it; both are per-row
    functions of S; snooker 320x180 at tile 4, with density._input_block's faster gather, the
    whole plan 0.43 -> 0.055 s under cProfile)."""
    key, F = dn.density_and_filter(S, mask, DENSITY_FLOOR, DENSITY_CEIL, window)
    F = clamp_filter(F, window)
    if row is None:
        return key, F
    return key[row], np.take(F, row, axis=0)


def plan(field, pixels: np.ndarray, mask: np.ndarray, resolution, window: float, cancel=None) -> Plan:
    """The Plan for ``field`` (covariance_pass.CovarianceField of ``pixels`` (P,) int), the active
    dims ``mask`` (5,) bool, resolution (W, H) and the filter_window setting (px std). ``cancel``
    (() -> bool): asked during the max filter, which raises reconstruct.Cancelled once it is True."""
    w, h = (int(v) for v in resolution)
    npx = w * h
    whole = pixels.size == npx and np.array_equal(pixels, np.arange(npx))
    S = np.asarray(field.S, np.float64).reshape(-1, 5, 5)         # (no copy)
    row = None if field.block is None else np.asarray(field.block)   # each pixel's row of S (None: its own)
    if not whole:                 # the pixels outside the region: a zero row
        inside = np.arange(pixels.size) if row is None else row
        S = np.concatenate([S, np.zeros((1, 5, 5))])
        row = np.full(npx, S.shape[0] - 1)
        row[pixels] = inside
    key, F = _density_and_filter(S, row, mask, window)
    # each pixel takes the covariance of the max filter's pick; density and filter are per-row
    # functions of it, so they are gathered rather than analysed again
    src = max_filter(key.reshape(h, w), F.reshape(h, w, 2, 2), cancel)
    dens, F = key[src], np.take(F, src, axis=0)
    conf = np.zeros(npx, bool)
    if mask[2] and mask[4]:
        conf[pixels] = ((field.occluded >= CONFLUENCE_OCCLUDED) & (field.defocus >= CONFLUENCE_PIXELS)
                        & (field.motion >= CONFLUENCE_PIXELS))
    edge = np.zeros(npx, bool)
    edge[pixels] = field.silhouette
    cap = np.full(npx, window)
    cap[pixels] = np.maximum(field.defocus * EDGE_COC_STD, field.motion * EDGE_MOTION_STD)
    F[edge] = clamp_filter(F[edge], np.minimum(cap[edge], window))
    F[conf] = clamp_filter(np.eye(2) * SHARP_FILTER_STD ** 2, window)
    sharp = np.zeros(npx, bool)
    sharp[pixels] = field.mirror >= MIRROR_SHARE
    weight = dens ** DENSITY_EXPONENT * np.where(edge, SILHOUETTE_WEIGHT, 1.0)
    floor = np.full(npx, WEIGHT_FLOOR)
    floor[pixels] += (TEXTURED_WEIGHT_FLOOR - WEIGHT_FLOOR) * field.textured
    weight = np.maximum(weight, floor * np.mean(weight[pixels]))
    return Plan(covariance=_upper_triangles(S, src if row is None else row[src]), source=src, density=dens,
                weight=weight, F=F, confluence=conf, sharp=sharp)


def _upper_triangles(S, source) -> np.ndarray:
    """(P, 15) float32 (``finite32``): the upper triangles, row by row, of the 5 x 5 covariances
    S[source] (S (Q, 5, 5), source (P,) int), gathered FINITE32_CHUNK // 15 matrices at a time
    (no whole-image float64 copy)."""
    iu = np.ravel_multi_index(np.triu_indices(5), (5, 5))
    rows = S.reshape(-1, 25)
    out = np.empty((source.size, 15), np.float32)
    step = max(1, FINITE32_CHUNK // 15)
    for a in range(0, source.size, step):
        out[a:a + step] = finite32(np.take(rows, source[a:a + step], axis=0)[:, iu])
    return out

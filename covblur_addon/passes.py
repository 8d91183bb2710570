"""Render passes: which of core's ``Result.passes`` become Blender passes, their names, channels
and the toggle that enables each, and writing a ``Result`` into Blender's render result.

core pass      Blender pass                        channels   enabled by
Depth          Depth                               Z          view layer "Z" (use_pass_z)
Vector         Vector                              XYZW       view layer "Vector" (use_pass_vector)
Normal         Normal                              XYZ        view layer "Normal" (use_pass_normal)
Albedo         DiffCol                             RGB        view layer "Diffuse Color"
SampleDensity  SampleDensity                       X          view_layer.covblur (adaptive mode)
Filter         Filter                              XYZ        view_layer.covblur (adaptive mode)
Covariance     Covariance0..3 (15 entries, 4/4/4/3) XYZW      view_layer.covblur (adaptive mode)
Confluence     Confluence                          X          view_layer.covblur (adaptive mode)

Blender's pass rows run bottom to top while core's run top to bottom: rows are flipped.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .groups import peek


@dataclass(frozen=True)
class PassSpec:
    core: str           # name in core's Result.passes
    blender: str        # Blender pass name (one per chunk of at most 4 channels: see ``chunks``)
    chanid: str         # Blender channel ids, one letter per channel of the core pass
    kind: str           # 'VALUE' | 'VECTOR' | 'COLOR'
    toggle: tuple       # ("view_layer", attr) or ("covblur", attr)
    adaptive_only: bool = False

    def chunks(self):
        """(blender name, first channel, channel ids) per Blender pass (at most 4 channels each)."""
        if len(self.chanid) <= 4:
            return [(self.blender, 0, self.chanid)]
        return [(f"{self.blender}{i}", 4 * i, self.chanid[4 * i:4 * i + 4])
                for i in range((len(self.chanid) + 3) // 4)]


COVARIANCE_IDS = "ABCDEFGHIJKLMNO"  # upper triangle of the 5x5 matrix, row by row
PASSES = (
    PassSpec("Depth", "Depth", "Z", "VALUE", ("view_layer", "use_pass_z")),
    PassSpec("Vector", "Vector", "XYZW", "VECTOR", ("view_layer", "use_pass_vector")),
    PassSpec("Normal", "Normal", "XYZ", "VECTOR", ("view_layer", "use_pass_normal")),
    PassSpec("Albedo", "DiffCol", "RGB", "COLOR", ("view_layer", "use_pass_diffuse_color")),
    PassSpec("SampleDensity", "SampleDensity", "X", "VALUE", ("covblur", "use_pass_sample_density"), True),
    PassSpec("Filter", "Filter", "XYZ", "VECTOR", ("covblur", "use_pass_filter"), True),
    PassSpec("Covariance", "Covariance", COVARIANCE_IDS, "VECTOR", ("covblur", "use_pass_covariance"), True),
    PassSpec("Confluence", "Confluence", "X", "VALUE", ("covblur", "use_pass_confluence"), True),
)


def enabled_passes(scene, view_layer) -> list[PassSpec]:
    """The passes ``view_layer`` asks for under ``scene``'s covblur mode."""
    adaptive = peek(scene, "covblur").mode == "ADAPTIVE"
    layer_settings = peek(view_layer, "covblur")
    out = []
    for spec in PASSES:
        owner = view_layer if spec.toggle[0] == "view_layer" else layer_settings
        if getattr(owner, spec.toggle[1], False) and (adaptive or not spec.adaptive_only):
            out.append(spec)
    return out


def register_passes(engine, scene, view_layer) -> None:
    """``RenderEngine.update_render_passes`` body: Combined plus every enabled pass."""
    engine.register_pass(scene, view_layer, "Combined", 4, "RGBA", "COLOR")
    for spec in enabled_passes(scene, view_layer):
        for name, _, ids in spec.chunks():
            engine.register_pass(scene, view_layer, name, len(ids), ids, spec.kind)


def to_blender_rows(image: np.ndarray) -> np.ndarray:
    """(H, W, C) rows top-to-bottom -> (H*W, C) float32 rows bottom-to-top (Blender's rect)."""
    return np.ascontiguousarray(image[::-1].reshape(-1, image.shape[-1]), np.float32)


def filter_view(filters: np.ndarray, window: float) -> np.ndarray:
    """(H, W, 4) RGBA false colour of the Filter pass: major / window, minor / window, angle / pi."""
    rgb = np.stack([filters[..., 0] / window, filters[..., 1] / window,
                    np.mod(filters[..., 2], np.pi) / np.pi], axis=-1)
    rgb = np.clip(np.nan_to_num(rgb), 0.0, 1.0)
    return np.concatenate([rgb, np.ones(rgb.shape[:2] + (1,))], axis=-1).astype(np.float32)


def write_layer(layer, image: np.ndarray, result_passes: dict, specs, warn) -> None:
    """Fill a Blender ``RenderLayer``: Combined from ``image`` (H, W, 4) and each spec'd pass from
    ``result_passes`` (core names -> (H, W, C)); a pass core did not produce is left at zero with a
    ``warn`` message."""
    h, w = image.shape[:2]
    layer.passes["Combined"].rect = to_blender_rows(image)
    for spec in specs:
        data = result_passes.get(spec.core)
        if data is None:
            warn(f"the core produced no '{spec.core}' pass; it is left empty")
            continue
        data = np.asarray(data, np.float32).reshape(h, w, -1)
        for name, first, ids in spec.chunks():
            bpass = layer.passes.get(name)
            if bpass is None:
                continue
            chunk = np.zeros((h, w, len(ids)), np.float32)
            have = data[..., first:first + len(ids)]
            chunk[..., :have.shape[-1]] = have
            bpass.rect = to_blender_rows(chunk)

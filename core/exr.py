"""Multilayer EXR files through the OpenEXR 3.5 Python API, named as Blender names them.

``write`` produces one scanline part, float32, ZIP compressed: the image as R, G, B, A and each
pass as "<Pass>.<C>" (e.g. "Depth.Z", "Vector.X".."Vector.W", "Normal.X", "Albedo.R"), or
"<layer>.Combined.R" and "<layer>.<Pass>.<C>" with ``layer`` set, as Blender's multilayer
output. ``read`` reads those files and Blender's multi-part ones (Blender 5 writes one part per
pass, channels "ViewLayer.<Pass>.<C>"): layer prefixes are dropped and "Combined" is the image.
"""
from __future__ import annotations

import os

import numpy as np
import OpenEXR

_ORDER = "RGBAXYZWUV"
_VECTOR_PASSES = {"Normal", "Position", "Vector", "Velocity", "UV", "Filter"}


def channel_letters(name: str, count: int) -> list[str]:
    """Blender's component letters for a pass with ``count`` channels: Depth -> Z, vector-like
    passes (Normal, Vector, ...) -> X, Y, Z, W; colour passes -> R, G, B, A; single values -> X;
    more than four channels -> 0, 1, 2, ..."""
    if count > 4:
        return [str(i) for i in range(count)]
    if count == 1:
        return ["Z"] if name == "Depth" else ["X"]
    if count == 2 or name in _VECTOR_PASSES:
        return list("XYZW"[:count])
    return list("RGBA"[:count])


def write(path, image, passes=None, layer: str | None = None) -> None:
    """Write ``image`` (H, W, 4) or (H, W, 3) linear RGBA (row 0 = top) and ``passes``
    {name: (H, W) or (H, W, C)} to a multilayer EXR at ``path``, all float32."""
    image = np.asarray(image, np.float32)
    if image.ndim != 3 or image.shape[2] not in (3, 4):
        raise ValueError(f"image must be (H, W, 3) or (H, W, 4), got shape {image.shape}")
    h, w = image.shape[:2]
    if image.shape[2] == 3:
        image = np.concatenate([image, np.ones((h, w, 1), np.float32)], axis=2)
    prefix = "" if layer is None else f"{layer}."
    combined = "" if layer is None else f"{layer}.Combined."
    channels = {f"{combined}{c}": np.ascontiguousarray(image[:, :, i]) for i, c in enumerate("RGBA")}
    for name, arr in (passes or {}).items():
        arr = np.asarray(arr, np.float32)
        arr = arr[:, :, None] if arr.ndim == 2 else arr
        if arr.ndim != 3 or arr.shape[:2] != (h, w):
            raise ValueError(f"pass '{name}': expected shape ({h}, {w}, C), got {arr.shape}")
        if "." in name:
            raise ValueError(f"pass '{name}': names must not contain '.'")
        for i, c in enumerate(channel_letters(name, arr.shape[2])):
            channels[f"{prefix}{name}.{c}"] = np.ascontiguousarray(arr[:, :, i])
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with OpenEXR.File(header, channels) as f:
        f.write(os.fspath(path))


def read(path):
    """Read a multilayer EXR (single- or multi-part). Returns (image, passes): image (H, W, 4)
    float32 from R, G, B, A or a "Combined" pass (alpha 1 when absent), None when the file has
    neither; passes {name: (H, W, C) float32} with components in R, G, B, A / X, Y, Z, W order."""
    groups: dict[str, dict[str, np.ndarray]] = {}
    with OpenEXR.File(os.fspath(path), separate_channels=True) as f:
        for part in f.parts:
            for full, ch in part.channels.items():
                pass_name, comp = _split(full)
                groups.setdefault(pass_name, {})[comp] = np.asarray(ch.pixels, np.float32)
    image = None
    for key in ("", "Combined"):
        comps = groups.pop(key, None)
        if comps and image is None and {"R", "G", "B"} <= comps.keys():
            h, w = comps["R"].shape
            alpha = comps.get("A", np.ones((h, w), np.float32))
            image = np.stack([comps["R"], comps["G"], comps["B"], alpha], axis=2)
        elif comps:
            groups[key or "Image"] = comps
    passes = {name: np.stack([comps[c] for c in sorted(comps, key=_comp_key)], axis=2)
              for name, comps in groups.items()}
    return image, passes


def _split(full: str):
    """Channel name -> (pass name without any layer prefix, component)."""
    parts = full.split(".")
    if len(parts) == 1:
        return "", parts[0]
    return parts[-2], parts[-1]


def _comp_key(c: str):
    if c in _ORDER:
        return (0, _ORDER.index(c), c)
    if c.isdigit():
        return (1, int(c), c)
    return (2, 0, c)

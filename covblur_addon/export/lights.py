"""Lights in the Scene's units, following Cycles (see ../shared notes, cycles-conventions):

- area (rect/disk): radiance = colour * power * 2^exposure / (pi * A), A the world-space area
  (size times object scale; with ``normalize`` off, A = 1 m^2);
- point and spot: intensity = colour * power * 2^exposure / (4 pi) W/sr, radius ``shadow_soft_size``;
- sun: irradiance = colour * strength * 2^exposure W/m^2, angular diameter ``angle``.
Object scale is baked into the area size and removed from the light's transform.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ...core.scene import LIGHT_DISK, LIGHT_POINT, LIGHT_RECT, LIGHT_SPOT, LIGHT_SUN
from .mesh import cycles_flag, instance_key


@dataclass
class LightRows:
    """Exported lights at the current frame, plus what motion sampling needs."""
    kind: np.ndarray    # (L,) int32 LIGHT_*
    xform: np.ndarray   # (L, 4, 4) float64 light-to-world, orthonormal
    color: np.ndarray   # (L, 3) float32 radiance / intensity / irradiance
    size: np.ndarray    # (L, 2) float32
    spot: np.ndarray    # (L, 2) float32 (half-angle rad, blend)
    keys: list = field(default_factory=list)    # instance keys (mesh.instance_key)
    moves: list = field(default_factory=list)   # per light: honour its motion


def light_color(light) -> np.ndarray:
    """Light colour (3,) float64 times the blackbody colour when 'use temperature' is on."""
    color = np.array(light.color, np.float64)
    if getattr(light, "use_temperature", False):
        color = color * np.array(light.temperature_color, np.float64)
    return color


def light_row(ctx, ob, matrix) -> tuple:
    """(kind, orthonormal xform (4,4), colour (3,), size (2,), spot (2,)) for one light instance."""
    light = ob.data
    m = np.array(matrix, np.float64)
    scale = np.linalg.norm(m[:3, :3], axis=0)
    xform = m.copy()
    xform[:3, :3] /= np.where(scale > 0, scale, 1.0)
    gain = light_color(light) * 2.0 ** float(getattr(light, "exposure", 0.0))
    spot = (0.0, 0.0)
    if light.type == "SUN":
        return LIGHT_SUN, xform, gain * light.energy, (float(light.angle), 0.0), spot
    if light.type in ("POINT", "SPOT"):
        intensity = gain * light.energy / (4.0 * math.pi)
        radius = float(light.shadow_soft_size)
        if light.type == "SPOT":
            return LIGHT_SPOT, xform, intensity, (radius, 0.0), (light.spot_size / 2, light.spot_blend)
        return LIGHT_POINT, xform, intensity, (radius, 0.0), spot
    # AREA
    sx = float(light.size) * scale[0]
    sy = float(light.size_y if light.shape in ("RECTANGLE", "ELLIPSE") else light.size) * scale[1]
    kind = LIGHT_DISK if light.shape in ("DISK", "ELLIPSE") else LIGHT_RECT
    area = sx * sy * (math.pi / 4 if kind == LIGHT_DISK else 1.0)
    if getattr(light, "normalize", True) is False:
        area = 1.0
    if area <= 0:
        ctx.warn(f"light '{ob.name}': zero area, skipped")
        return None
    spread = getattr(light, "spread", math.pi)
    if spread < math.pi - 1e-6:
        ctx.warn(f"light '{ob.name}': area light spread below 180 degrees is not supported, "
                 "rendered with 180 degrees")
    return kind, xform, gain * light.energy / (math.pi * area), (sx, sy), spot


def export_lights(ctx) -> LightRows:
    """Every visible light instance of ``ctx.depsgraph`` at the current frame."""
    rows, keys, moves = [], [], []
    for inst in ctx.depsgraph.object_instances:
        ob = inst.object
        if ob.type != "LIGHT" or not inst.show_self:
            continue
        row = light_row(ctx, ob, inst.matrix_world)
        if row is None:
            continue
        rows.append(row)
        keys.append(instance_key(inst))
        moves.append(bool(cycles_flag(ob, "use_motion_blur", True)))
    n = len(rows)
    return LightRows(
        kind=np.array([r[0] for r in rows], np.int32).reshape(n),
        xform=np.array([r[1] for r in rows], np.float64).reshape(n, 4, 4),
        color=np.array([r[2] for r in rows], np.float32).reshape(n, 3),
        size=np.array([r[3] for r in rows], np.float32).reshape(n, 2),
        spot=np.array([r[4] for r in rows], np.float32).reshape(n, 2),
        keys=keys, moves=moves)

"""The world: a constant background colour (Background node Color * Strength) and optionally an
equirectangular Environment Texture on the Background's colour (its pixels times Strength)."""
from __future__ import annotations

import numpy as np

from .materials import image_texture, linked_node, output_node


def export_world(ctx, world) -> dict:
    """The Scene's ``world_color`` (3,) float32 radiance and ``world_tex`` (int, -1: none)."""
    black = dict(world_color=np.zeros(3, np.float32), world_tex=-1)
    if world is None:
        return black
    tree = world.node_tree
    if tree is None:
        return dict(world_color=np.array(world.color[:3], np.float32), world_tex=-1)
    out = output_node(tree, "ShaderNodeOutputWorld")
    if out is None:
        return black
    vol = out.inputs.get("Volume")
    if vol is not None and vol.is_linked:
        ctx.warn(f"world '{world.name}': volume is not supported, skipped")
    node, _ = linked_node(out.inputs["Surface"])
    if node is None:
        return black
    if node.bl_idname != "ShaderNodeBackground":
        ctx.warn(f"world '{world.name}': node '{node.name}' ({node.bl_idname}) is not supported, "
                 "black world used")
        return black
    strength_sock = node.inputs["Strength"]
    if strength_sock.is_linked:
        ctx.warn(f"world '{world.name}': a linked Strength is not supported, its value is used")
    strength = float(strength_sock.default_value)
    color_node, _ = linked_node(node.inputs["Color"])
    if color_node is None:
        color = np.array(node.inputs["Color"].default_value[:3], np.float64)
        return dict(world_color=(color * strength).astype(np.float32), world_tex=-1)
    if color_node.bl_idname == "ShaderNodeTexEnvironment":
        tex = image_texture(ctx, world.name, color_node, what="world")
        if tex >= 0:
            if getattr(color_node, "projection", "EQUIRECTANGULAR") != "EQUIRECTANGULAR":
                ctx.warn(f"world '{world.name}': mirror-ball projection is not supported, "
                         "read as equirectangular")
            return dict(world_color=np.full(3, strength, np.float32), world_tex=tex)
        return dict(world_color=np.full(3, 0.5 * strength, np.float32), world_tex=-1)
    ctx.warn(f"world '{world.name}': node '{color_node.name}' ({color_node.bl_idname}) on the "
             "background colour is not supported, grey used")
    return dict(world_color=np.full(3, 0.5 * strength, np.float32), world_tex=-1)

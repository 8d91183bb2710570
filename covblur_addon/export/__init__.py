"""Export Blender's evaluated depsgraph to a ``core.scene.Scene`` (plain NumPy arrays).

``export_scene`` is the entry point; one module per entity does the translation (mesh, camera,
lights, materials, world, motion) and ``ExportContext`` carries what they share: the depsgraph,
the material and texture tables, and the list of warnings for the render report.
"""
from __future__ import annotations

import numpy as np

from ... import core
from ...core.scene import empty_scene
from . import camera, lights, materials, mesh, motion, world


class ExportError(RuntimeError):
    """The scene cannot be exported at all (e.g. no camera); the message says why."""


class ExportContext:
    """State shared by the entity exporters during one export.

    warnings: ordered, de-duplicated messages for the render report.
    materials: the ``materials.MaterialTable`` (Blender material -> row of the Scene's tables).
    textures: list of (H, W, 3) float32 linear images, row 0 = top; ``texture_cache`` maps a key
        (image name, checker parameters) to its index.
    """

    def __init__(self, depsgraph):
        self.depsgraph = depsgraph
        self.scene = depsgraph.scene
        self._warnings: dict[str, None] = {}
        self.textures: list[np.ndarray] = []
        self.texture_cache: dict = {}
        self.materials = materials.MaterialTable(self)

    def warn(self, message: str) -> None:
        """Record a warning once (repeats are dropped)."""
        self._warnings.setdefault(message, None)

    @property
    def warnings(self) -> list[str]:
        return list(self._warnings)

    def add_texture(self, key, pixels: np.ndarray) -> int:
        """Store an (H, W, 3) float32 linear image (row 0 = top) under ``key``; returns its index."""
        if key in self.texture_cache:
            return self.texture_cache[key]
        self.textures.append(np.ascontiguousarray(pixels, np.float32))
        self.texture_cache[key] = len(self.textures) - 1
        return self.texture_cache[key]


def resolution(scene) -> tuple[int, int]:
    """Rendered image size in pixels (width, height), the resolution percentage applied."""
    r = scene.render
    return (max(1, r.resolution_x * r.resolution_percentage // 100),
            max(1, r.resolution_y * r.resolution_percentage // 100))


def export_scene(depsgraph, engine=None, size: tuple[int, int] | None = None):
    """Translate the evaluated ``depsgraph`` into a validated ``core.Scene``.

    engine: the running ``RenderEngine`` (its ``frame_set`` steps sub-frames for motion blur), or
    None to step with ``Scene.frame_set`` (scripts, tests). size: (width, height) in pixels, default
    the scene's resolution with its percentage. The scene's current frame and sub-frame are
    restored exactly afterwards. Returns ``(scene, warnings)``; raises ``ExportError`` when there is
    nothing to render from (no camera).
    """
    ctx = ExportContext(depsgraph)
    bscene = depsgraph.scene
    if bscene.camera is None:
        raise ExportError("the scene has no active camera")
    width, height = size or resolution(bscene)
    plan = motion.plan(bscene)

    geo = mesh.export_geometry(ctx)                 # at the current frame: topology, keys later
    light_rows = lights.export_lights(ctx)
    cam = camera.export_camera(ctx, bscene.camera)
    world_fields = world.export_world(ctx, bscene.world)

    if plan.keys > 1:
        tracks = motion.sample_keys(ctx, plan, engine, geo, light_rows)
        if tracks.is_static():  # motion blur on but nothing moves: a still scene costs nothing
            tracks = tracks.first_key()
    else:
        tracks = motion.Tracks(geo.xform[:, None], geo.positions[None], light_rows.xform[:, None],
                               cam.xform[None])
    m = tracks.positions.shape[0]
    object_xform, positions = tracks.object_xform, tracks.positions
    light_xform, cam_xform = tracks.light_xform, tracks.cam_xform

    mats = ctx.materials.arrays()
    tex = _texture_arrays(ctx.textures)
    base = empty_scene(width, height, m)
    result = base.replace(
        positions=np.ascontiguousarray(positions, np.float32),
        tri_vertices=geo.tri_vertices, corner_normals=geo.corner_normals,
        corner_uvs=geo.corner_uvs, tri_material=geo.tri_material, tri_object=geo.tri_object,
        object_xform=np.ascontiguousarray(object_xform, np.float64),
        object_names=np.array(geo.names, dtype=str) if geo.names else base.object_names,
        **mats, **tex,
        light_type=light_rows.kind, light_xform=np.ascontiguousarray(light_xform, np.float64),
        light_color=light_rows.color, light_size=light_rows.size, light_spot=light_rows.spot,
        **world_fields,
        cam_xform=np.ascontiguousarray(cam_xform, np.float64), **cam.fields,
        shutter_curve=plan.curve if m > 1 else np.ones(2),
        pixel_aspect=float(bscene.render.pixel_aspect_x / bscene.render.pixel_aspect_y),
    )
    result.warnings = ctx.warnings
    core.scene.validate(result)
    return result, result.warnings


def _texture_arrays(textures: list[np.ndarray]) -> dict:
    """Concatenate (H, W, 3) images into the Scene's tex_pixels / tex_offset / tex_shape fields."""
    if not textures:
        return dict(tex_pixels=np.zeros((0, 3), np.float32), tex_offset=np.zeros(0, np.int64),
                    tex_shape=np.zeros((0, 2), np.int64))
    shapes = np.array([t.shape[:2] for t in textures], np.int64)
    sizes = shapes[:, 0] * shapes[:, 1]
    offsets = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
    pixels = np.concatenate([t.reshape(-1, 3) for t in textures]).astype(np.float32)
    return dict(tex_pixels=pixels, tex_offset=offsets, tex_shape=shapes)

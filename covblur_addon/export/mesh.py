"""Meshes and their instances from the evaluated depsgraph, read with ``foreach_get``.

Every visible mesh-like object instance (mesh, curve, surface, text, metaball; modifiers applied)
becomes one Scene object with its own vertex range. Vertex positions stay in object space; the
instance's object-to-world matrix goes to ``object_xform``. Corner normals (split/custom normals
included) and the active UV map are read per triangle corner.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..groups import peek

MESH_TYPES = {"MESH", "CURVE", "SURFACE", "FONT", "META"}
SKIPPED_TYPES = {"VOLUME": "volume", "CURVES": "hair curves", "POINTCLOUD": "point cloud",
                 "GREASEPENCIL": "grease pencil", "GPENCIL": "grease pencil"}


def geometry_key(ob) -> tuple:
    """Names the geometry of an evaluated object: instances of one object share it, while
    geometry-nodes instances (temporary objects named after their owner) differ by their data."""
    data = ob.data
    return (ob.name, data.session_uid if data is not None else 0)


def instance_key(inst) -> tuple:
    """A key naming one object instance that stays the same across sub-frames."""
    if inst.is_instance:
        parent = inst.parent.name if inst.parent else ""
        return (inst.object.name, parent, tuple(inst.persistent_id))
    return (inst.object.name, "", ())


@dataclass
class ObjectRecord:
    """What motion sampling needs to know about one exported object instance."""
    key: tuple
    start: int          # first vertex in the Scene's vertex array
    count: int          # number of vertices
    moves: bool         # honour object motion (Cycles' per-object "use_motion_blur")
    deforms: bool       # may deform across the shutter (modifiers, shape keys, non-mesh types)


@dataclass
class Geometry:
    """All exported meshes at the current frame. Arrays as in ``core.scene.Scene`` (one key)."""
    positions: np.ndarray       # (V, 3) float32 object space
    tri_vertices: np.ndarray    # (T, 3) int32
    corner_normals: np.ndarray  # (T, 3, 3) float32 object space
    corner_uvs: np.ndarray      # (T, 3, 2) float32
    tri_material: np.ndarray    # (T,) int32
    tri_object: np.ndarray      # (T,) int32
    xform: np.ndarray           # (O, 4, 4) float64 object-to-world
    names: list = field(default_factory=list)
    records: list = field(default_factory=list)


def cycles_flag(ob, name: str, default):
    """Cycles' per-object setting ``name`` (``ob.cycles.<name>``) if Cycles is there, else default
    (read without creating the settings: see ``groups.peek``)."""
    settings = peek(ob, "cycles")
    return getattr(settings, name, default) if settings is not None else default


def _get(collection, attr: str, n: int, dtype) -> np.ndarray:
    out = np.empty(n, dtype)
    collection.foreach_get(attr, out)
    return out


def positions_of(me) -> np.ndarray:
    """(V, 3) float32 vertex positions of a mesh (the raw "position" attribute: fast path)."""
    return _get(me.attributes["position"].data, "vector", len(me.vertices) * 3, np.float32).reshape(-1, 3)


def triangle_loops(me, tri_poly: np.ndarray) -> np.ndarray:
    """(T, 3) int32 corner (loop) indices of the mesh's loop triangles. Triangles and quads are
    split as Blender does ((0, 1, 2), (0, 2, 3): a fan), computed from the polygons' loop starts;
    meshes with n-gons read Blender's triangulation (slower per-item access)."""
    n_poly = len(me.polygons)
    per_poly = np.bincount(tri_poly, minlength=n_poly)
    if per_poly.size and per_poly.max() > 2:
        return _get(me.loop_triangles, "loops", len(tri_poly) * 3, np.int32).reshape(-1, 3)
    starts = _get(me.polygons, "loop_start", n_poly, np.int32)
    first = np.concatenate([[0], np.cumsum(per_poly)[:-1]])
    j = np.arange(len(tri_poly)) - first[tri_poly]
    s = starts[tri_poly]
    return np.stack([s, s + j + 1, s + j + 2], axis=1).astype(np.int32)


def read_mesh(me):
    """Arrays of an evaluated ``bpy.types.Mesh``: (co (V,3) f32, tri (T,3) i32, loops (T,3) i32,
    material (T,) i32, corner normals (T,3,3) f32, corner uvs (T,3,2) f32). Only raw-array
    ``foreach_get`` paths (attributes) are used where Blender offers them."""
    me.calc_loop_triangles()
    nt, nl = len(me.loop_triangles), len(me.loops)
    co = positions_of(me)
    tri_poly = _get(me.loop_triangle_polygons, "value", nt, np.int32)
    loops = triangle_loops(me, tri_poly)
    corner_vert = me.attributes.get(".corner_vert")
    if corner_vert is not None:
        corner_vert = _get(corner_vert.data, "value", nl, np.int32)
    else:
        corner_vert = _get(me.loops, "vertex_index", nl, np.int32)
    tri = corner_vert[loops]
    material = me.attributes.get("material_index")
    if material is not None and material.domain == "FACE":
        mat = _get(material.data, "value", len(me.polygons), np.int32)[tri_poly]
    else:
        mat = np.zeros(nt, np.int32)
    normals = _get(me.corner_normals, "vector", nl * 3, np.float32).reshape(-1, 3)
    corner_n = normals[loops]
    uv_layer = me.uv_layers.active
    if uv_layer is not None and nl:
        corner_uv = _get(uv_layer.uv, "vector", nl * 2, np.float32).reshape(-1, 2)[loops]
    else:
        corner_uv = np.zeros((nt, 3, 2), np.float32)
    return co, tri, loops, mat, corner_n, corner_uv


def read_positions(ob_eval) -> np.ndarray | None:
    """Vertex positions (V, 3) float32 of an evaluated object's mesh, or None if it has none."""
    me = ob_eval.to_mesh()
    try:
        return None if me is None else positions_of(me)
    finally:
        ob_eval.to_mesh_clear()


def _may_deform(ob) -> bool:
    if ob.type != "MESH":
        return True
    shape_keys = getattr(ob.data, "shape_keys", None)
    return bool(len(ob.modifiers) or (shape_keys is not None and len(shape_keys.key_blocks) > 1))


def _warn_unsupported(ctx, ob) -> None:
    kind = SKIPPED_TYPES.get(ob.type)
    if kind:
        ctx.warn(f"'{ob.name}': {kind} objects are not supported, skipped")
    for psys in getattr(ob, "particle_systems", ()):
        if psys.settings.type == "HAIR" and psys.settings.render_type == "PATH":
            ctx.warn(f"'{ob.name}': hair particle system '{psys.name}' is not supported, skipped")


def export_geometry(ctx) -> Geometry:
    """Export every visible mesh-like object instance of ``ctx.depsgraph`` at its current frame."""
    depsgraph = ctx.depsgraph
    cache: dict[str, tuple] = {}    # evaluated mesh arrays shared by instances of one object
    parts, records, names, xforms = [], [], [], []
    seen_unsupported = set()
    v_start = 0
    for inst in depsgraph.object_instances:
        ob = inst.object
        if ob.name not in seen_unsupported:
            seen_unsupported.add(ob.name)
            _warn_unsupported(ctx, ob)
        if ob.type not in MESH_TYPES or not inst.show_self:
            continue
        key = geometry_key(ob)
        if key not in cache:
            cache[key] = _object_arrays(ctx, ob)
        data = cache[key]
        if data is None:
            continue
        co, tri, mat, corner_n, corner_uv = data
        parts.append((co, tri + v_start, mat, corner_n, corner_uv))
        records.append(ObjectRecord(key=instance_key(inst), start=v_start, count=len(co),
                                    moves=bool(cycles_flag(ob, "use_motion_blur", True)),
                                    deforms=bool(cycles_flag(ob, "use_deform_motion", True))
                                    and _may_deform(ob.original)))
        if inst.is_instance:
            parent = inst.parent.name if inst.parent else ""
            names.append(f"{ob.name}@{parent}#{len(names)}")
        else:
            names.append(ob.name)
        xforms.append(np.array(inst.matrix_world, np.float64))
        v_start += len(co)
    if not parts:
        return Geometry(np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int32),
                        np.zeros((0, 3, 3), np.float32), np.zeros((0, 3, 2), np.float32),
                        np.zeros(0, np.int32), np.zeros(0, np.int32), np.zeros((0, 4, 4)))
    counts = np.array([len(p[1]) for p in parts])
    return Geometry(
        positions=np.concatenate([p[0] for p in parts]),
        tri_vertices=np.concatenate([p[1] for p in parts]).astype(np.int32, copy=False),
        corner_normals=np.concatenate([p[3] for p in parts]),
        corner_uvs=np.concatenate([p[4] for p in parts]),
        tri_material=np.concatenate([p[2] for p in parts]).astype(np.int32, copy=False),
        tri_object=np.repeat(np.arange(len(parts), dtype=np.int32), counts),
        xform=np.array(xforms).reshape(-1, 4, 4),
        names=names, records=records)


def _object_arrays(ctx, ob):
    """(co, tri, global material (T,), corner normals, corner uvs) of one evaluated object, or None
    when it has no triangles."""
    me = ob.to_mesh()
    try:
        if me is None or len(me.polygons) == 0:
            return None
        co, tri, _, mat_index, corner_n, corner_uv = read_mesh(me)
        if len(tri) == 0:
            return None
        slots = [slot.material for slot in ob.material_slots] or list(me.materials)
        table = np.array([ctx.materials.index(m) for m in slots] or [ctx.materials.index(None)],
                         np.int32)
        gmat = table[np.clip(mat_index, 0, len(table) - 1)]
        return co, tri, gmat, corner_n, corner_uv
    finally:
        ob.to_mesh_clear()

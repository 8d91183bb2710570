"""Build every covblur sample scene from scratch with bpy and save ``<out>/<name>.blend``.

Usage: ``.venv/bin/python sample_blends/make_samples.py [--out DIR] [--only NAME ...]``
(default DIR: this folder). Each scene is built in an empty file from Python data only (meshes
from bmesh primitives, textures computed here and packed as small PNGs, linear keyframes through
Blender 5's action channelbags), so running the script again rebuilds the same scenes.

Every file is saved with the Cycles engine, configured for direct lighting only with a box pixel
filter and no denoiser (../shared/notes/cycles-conventions.md), so it opens in any Blender 4.2+
with or without covblur installed; the covblur loaders (scripts/render_sample.py, bench/run.py)
switch ``render.engine`` to ``"COVBLUR"`` after opening. ``CLAIMS`` states each scene's camera and
motion set-up; tests/addon/test_sample_scenes.py checks the saved files against it.

Materials use only nodes the exporter supports: Diffuse, Glossy, Principled, Mix Shader, Emission,
Image Texture and Checker Texture (Checker Texture always fed by UV coordinates through a UV Map
node, so Cycles and covblur evaluate it on the same coordinates), plus the world's Background.
"""
from __future__ import annotations

import argparse
import math
import os
import pathlib
import sys
import tempfile

os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="covblur-blender-user-"))

import bpy  # noqa: E402  (first: bmesh, bpy_extras and mathutils come with it)
import bmesh  # noqa: E402
import numpy as np  # noqa: E402
from bpy_extras import anim_utils  # noqa: E402
from mathutils import Matrix, Vector  # noqa: E402

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))
from scripts import cycles_direct  # noqa: E402

HERE = pathlib.Path(__file__).resolve().parent
RESOLUTION = (320, 180)
SHUTTER = 0.5  # frames, centred on frame 1 (Blender's default position)
CYCLES_SAMPLES = 128

# What each scene is meant to exercise. dof: camera depth of field on (fstop of the scene camera);
# motion_blur: the render setting; moving: objects whose transform changes across the shutter
# (every other object is still); alt_camera: a second camera (name, fstop) for the same view.
CLAIMS = {
    "snooker": dict(dof=True, fstop=1.4, motion_blur=True, moving=["BallMoving"], world=True),
    "helicopter": dict(dof=True, fstop=1.4, motion_blur=True, moving=["Rotor", "TailRotor"], world=False),
    "spheres": dict(dof=True, fstop=4.0, motion_blur=False, moving=[], world=False),
    "moving_planes": dict(dof=False, fstop=None, motion_blur=True,
                          moving=["PlaneRight", "PlaneUp", "PlaneDiagonal"], world=False),
    "apertures": dict(dof=True, fstop=16.0, motion_blur=False, moving=[], world=False,
                      alt_camera=("CameraWide", 1.0)),
    "occluder_shadow": dict(dof=False, fstop=None, motion_blur=False, moving=[], world=False),
    "still_pinhole": dict(dof=False, fstop=None, motion_blur=False, moving=[], world=False),
}

# Shader node types the exporter reads (besides the output nodes and the UV Map that feeds
# checker textures); the sample-scene test asserts no other node type appears.
SUPPORTED_NODES = {
    "ShaderNodeBsdfDiffuse", "ShaderNodeBsdfGlossy", "ShaderNodeBsdfAnisotropic",
    "ShaderNodeBsdfPrincipled", "ShaderNodeMixShader", "ShaderNodeEmission", "ShaderNodeTexImage",
    "ShaderNodeTexChecker", "ShaderNodeUVMap", "ShaderNodeOutputMaterial",
}


# ---- file and render set-up -----------------------------------------------------------------
def new_file(name: str) -> bpy.types.Scene:
    """Start an empty file (factory settings, preferences untouched); returns its one scene."""
    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    scene = bpy.context.scene
    scene.name = name
    return scene


def setup_render(scene, claims: dict) -> None:
    """Resolution, frame, shutter and Cycles direct-lighting settings shared by all samples."""
    r = scene.render
    r.engine = "CYCLES"
    r.resolution_x, r.resolution_y = RESOLUTION
    r.resolution_percentage = 100
    r.pixel_aspect_x = r.pixel_aspect_y = 1.0
    r.use_motion_blur = claims["motion_blur"]
    r.motion_blur_shutter = SHUTTER
    r.motion_blur_position = "CENTER"
    r.film_transparent = False
    scene.frame_start, scene.frame_end = 1, 1
    scene.frame_set(1)
    scene.view_settings.view_transform = "Standard"
    cycles_direct.configure(scene, CYCLES_SAMPLES)
    scene.cycles.seed = 0
    scene["covblur_sample"] = scene.name


def set_world(scene, color, strength: float = 1.0) -> None:
    """A world of one Background colour (radiance = color * strength)."""
    world = bpy.data.worlds.new("World")
    scene.world = world
    world.color = color
    nt = world.node_tree
    nt.nodes.clear()
    bg = nt.nodes.new("ShaderNodeBackground")
    bg.inputs["Color"].default_value = (*color, 1.0)
    bg.inputs["Strength"].default_value = strength
    out = nt.nodes.new("ShaderNodeOutputWorld")
    nt.links.new(bg.outputs["Background"], out.inputs["Surface"])


# ---- materials --------------------------------------------------------------------------------
def _material(name: str):
    mat = bpy.data.materials.new(name)
    nt = mat.node_tree
    nt.nodes.clear()
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    return mat, nt, out


def _color_input(nt, socket, color) -> None:
    """Set ``socket`` to an RGB colour, or link a texture node (a bpy node) into it."""
    if isinstance(color, bpy.types.Node):
        nt.links.new(color.outputs["Color"], socket)
    else:
        socket.default_value = (*color, 1.0)


def _diffuse_node(nt, color):
    node = nt.nodes.new("ShaderNodeBsdfDiffuse")
    _color_input(nt, node.inputs["Color"], color)
    node.inputs["Roughness"].default_value = 0.0
    return node


def _glossy_node(nt, color, roughness: float):
    node = nt.nodes.new("ShaderNodeBsdfGlossy")
    node.distribution = "GGX"
    _color_input(nt, node.inputs["Color"], color)
    node.inputs["Roughness"].default_value = roughness
    return node


def diffuse(name: str, color=(0.8, 0.8, 0.8), texture=None):
    """A Lambert material; ``texture`` is a callable(node_tree) -> texture node or None."""
    mat, nt, out = _material(name)
    node = _diffuse_node(nt, texture(nt) if texture else color)
    nt.links.new(node.outputs["BSDF"], out.inputs["Surface"])
    return mat


def glossy(name: str, color, roughness: float):
    """A GGX Glossy BSDF (roughness 0: a mirror)."""
    mat, nt, out = _material(name)
    node = _glossy_node(nt, color, roughness)
    nt.links.new(node.outputs["BSDF"], out.inputs["Surface"])
    return mat


def mixed(name: str, diffuse_color, glossy_color, roughness: float, glossy_weight: float):
    """Mix Shader of a Diffuse and a Glossy BSDF, ``glossy_weight`` of the Glossy."""
    mat, nt, out = _material(name)
    mix = nt.nodes.new("ShaderNodeMixShader")
    mix.inputs["Fac"].default_value = glossy_weight
    nt.links.new(_diffuse_node(nt, diffuse_color).outputs["BSDF"], mix.inputs[1])
    nt.links.new(_glossy_node(nt, glossy_color, roughness).outputs["BSDF"], mix.inputs[2])
    nt.links.new(mix.outputs["Shader"], out.inputs["Surface"])
    return mat


def principled(name: str, base_color, roughness: float, metallic: float = 0.0):
    """A Principled BSDF with the given base colour, roughness and metallic."""
    mat, nt, out = _material(name)
    node = nt.nodes.new("ShaderNodeBsdfPrincipled")
    node.inputs["Base Color"].default_value = (*base_color, 1.0)
    node.inputs["Roughness"].default_value = roughness
    node.inputs["Metallic"].default_value = metallic
    nt.links.new(node.outputs["BSDF"], out.inputs["Surface"])
    return mat


def checker_texture(color1, color2, scale: float):
    """A texture factory: Checker Texture on the mesh's UVs (``scale`` squares per UV unit / 2)."""
    def make(nt):
        uv = nt.nodes.new("ShaderNodeUVMap")
        node = nt.nodes.new("ShaderNodeTexChecker")
        node.inputs["Color1"].default_value = (*color1, 1.0)
        node.inputs["Color2"].default_value = (*color2, 1.0)
        node.inputs["Scale"].default_value = scale
        nt.links.new(uv.outputs["UV"], node.inputs["Vector"])
        return node
    return make


def image_texture(image):
    """A texture factory: Image Texture (UV mapped, linear interpolation, repeat)."""
    def make(nt):
        node = nt.nodes.new("ShaderNodeTexImage")
        node.image = image
        node.interpolation = "Linear"
        node.extension = "REPEAT"
        return node
    return make


def packed_image(name: str, rgb: np.ndarray):
    """A packed 8-bit sRGB image from ``rgb`` (H, W, 3) floats in [0, 1], row 0 = top."""
    h, w, _ = rgb.shape
    img = bpy.data.images.new(name, w, h, alpha=False)
    rgba = np.concatenate([rgb, np.ones((h, w, 1))], axis=2)[::-1]  # Blender's row 0 is the bottom
    img.pixels.foreach_set(np.ascontiguousarray(rgba, np.float32).ravel())
    img.pack()
    return img


def tiles_rgb(n: int, squares: int, c1, c2, seed: int) -> np.ndarray:
    """An (n, n, 3) tile pattern: ``squares`` x ``squares`` checks of c1/c2 with a fixed jitter
    of brightness per check (seeded), so the texture has both edges and variation."""
    rng = np.random.default_rng(seed)
    k = np.arange(n) * squares // n
    check = (k[:, None] + k[None, :]) % 2
    jitter = 0.8 + 0.4 * rng.random((squares, squares))[k[:, None], k[None, :]]
    rgb = np.where(check[..., None] == 0, np.asarray(c1), np.asarray(c2)) * jitter[..., None]
    return np.clip(rgb, 0.0, 1.0)


# ---- geometry ---------------------------------------------------------------------------------
def _link(scene, name: str, data, location=(0, 0, 0), rotation=(0, 0, 0), scale=(1, 1, 1)):
    obj = bpy.data.objects.new(name, data)
    scene.collection.objects.link(obj)
    obj.location, obj.rotation_euler, obj.scale = location, rotation, scale
    return obj


def _mesh_from_bmesh(name: str, bm, material, smooth: bool):
    me = bpy.data.meshes.new(name)
    bm.to_mesh(me)
    bm.free()
    me.materials.append(material)
    if smooth:
        me.shade_smooth()
    else:
        me.shade_flat()
    return me


def _new_bmesh():
    """An empty bmesh with a UV layer (the primitives' ``calc_uvs`` fills the active one)."""
    bm = bmesh.new()
    bm.loops.layers.uv.new("UVMap")
    return bm


def sphere(scene, name, material, radius, location, segments=32, rings=16):
    """A smooth UV sphere object with UVs."""
    bm = _new_bmesh()
    bmesh.ops.create_uvsphere(bm, u_segments=segments, v_segments=rings, radius=radius, calc_uvs=True)
    return _link(scene, name, _mesh_from_bmesh(name, bm, material, True), location)


def boxes(scene, name, material, parts, location=(0, 0, 0), rotation=(0, 0, 0)):
    """One flat-shaded object made of axis-aligned boxes ``parts`` = [(centre, size), ...]
    (object space), with UVs."""
    bm = _new_bmesh()
    for centre, size in parts:
        m = Matrix.Translation(centre) @ Matrix.Diagonal((*size, 1.0))
        bmesh.ops.create_cube(bm, size=1.0, matrix=m, calc_uvs=True)
    return _link(scene, name, _mesh_from_bmesh(name, bm, material, False), location, rotation)


def plane(scene, name, material, size_x, size_y, location=(0, 0, 0), rotation=(0, 0, 0), uv_repeat=(1, 1)):
    """A flat plane facing +Z (before ``rotation``), UVs [0, uv_repeat] over its extent."""
    bm = _new_bmesh()
    bmesh.ops.create_grid(bm, x_segments=1, y_segments=1, size=0.5,
                          matrix=Matrix.Diagonal((size_x, size_y, 1.0, 1.0)), calc_uvs=True)
    uv_layer = bm.loops.layers.uv.active
    for face in bm.faces:
        for loop in face.loops:
            u, v = loop[uv_layer].uv
            loop[uv_layer].uv = (u * uv_repeat[0], v * uv_repeat[1])
    return _link(scene, name, _mesh_from_bmesh(name, bm, material, False), location, rotation)


def _aim(obj, location, target) -> None:
    """Place ``obj`` at ``location`` with its local -Z towards ``target`` and +Y up."""
    obj.location = location
    direction = Vector(target) - Vector(location)
    obj.rotation_euler = direction.to_track_quat("-Z", "Y").to_euler()


def camera(scene, name, location, target, lens=50.0, fstop=None, focus_distance=None):
    """A perspective camera aimed at ``target``; depth of field on when ``fstop`` is given, focused
    at ``focus_distance`` (default: the distance to ``target``)."""
    cam = bpy.data.cameras.new(name)
    cam.lens = lens
    cam.sensor_width = 36.0
    cam.sensor_fit = "AUTO"
    cam.clip_start, cam.clip_end = 0.01, 100.0
    cam.dof.use_dof = fstop is not None
    if fstop is not None:
        cam.dof.aperture_fstop = fstop
        cam.dof.aperture_blades = 0
        dist = (Vector(target) - Vector(location)).length
        cam.dof.focus_distance = focus_distance if focus_distance is not None else dist
    obj = _link(scene, name, cam)
    _aim(obj, location, target)
    return obj


def area_light(scene, name, power, size, location, target, size_y=None):
    """A square (or rectangular) area light of ``power`` watts aimed at ``target``."""
    light = bpy.data.lights.new(name, "AREA")
    light.energy = power
    light.color = (1.0, 1.0, 1.0)
    if size_y is None:
        light.shape = "SQUARE"
        light.size = size
    else:
        light.shape = "RECTANGLE"
        light.size, light.size_y = size, size_y
    obj = _link(scene, name, light)
    _aim(obj, location, target)
    return obj


def animate_linear(obj, path: str, keys: dict) -> None:
    """Keyframe ``obj.<path>`` at {frame: value} with linear interpolation and extrapolation,
    through the action's channelbag (Blender 5 keeps F-curves there, not in ``action.fcurves``)."""
    for frame, value in sorted(keys.items()):
        setattr(obj, path, value)
        obj.keyframe_insert(path, frame=frame)
    anim = obj.animation_data
    bag = anim_utils.action_get_channelbag_for_slot(anim.action, anim.action_slot)
    for fc in bag.fcurves:
        if fc.data_path != path:
            continue
        fc.extrapolation = "LINEAR"
        for kp in fc.keyframe_points:
            kp.interpolation = "LINEAR"
        fc.update()


# ---- the scenes -------------------------------------------------------------------------------
def build_snooker(scene):
    """Paper Fig. 17: a green diffuse table, glossy and mirror balls, one fast ball, sky light."""
    set_world(scene, (0.35, 0.45, 0.6))
    cloth = diffuse("Cloth", (0.03, 0.3, 0.06))
    plane(scene, "Table", cloth, 2.4, 1.3)
    hx, hy, w, h = 1.2, 0.65, 0.08, 0.06
    boxes(scene, "Cushions", diffuse("Cushion", (0.02, 0.17, 0.04)),
          [((0, hy + w / 2, h / 2), (2 * hx + 2 * w, w, h)), ((0, -hy - w / 2, h / 2), (2 * hx + 2 * w, w, h)),
           ((hx + w / 2, 0, h / 2), (w, 2 * hy, h)), ((-hx - w / 2, 0, h / 2), (w, 2 * hy, h))])
    boxes(scene, "Rail", principled("Wood", (0.25, 0.09, 0.03), 0.35),
          [((0, hy + w + 0.05, 0.04), (2 * hx + 2 * w + 0.2, 0.1, 0.08)),
           ((0, -hy - w - 0.05, 0.04), (2 * hx + 2 * w + 0.2, 0.1, 0.08)),
           ((hx + w + 0.05, 0, 0.04), (0.1, 2 * hy + 2 * w, 0.08)),
           ((-hx - w - 0.05, 0, 0.04), (0.1, 2 * hy + 2 * w, 0.08))])
    r = 0.05
    red = mixed("RedBall", (0.5, 0.02, 0.02), (1.0, 1.0, 1.0), 0.08, 0.15)
    for i, (x, y) in enumerate([(0.35, 0.25), (0.46, 0.19), (0.46, 0.31), (0.57, 0.13), (0.57, 0.37)]):
        sphere(scene, f"BallRed{i + 1}", red, r, (x, y, r))
    sphere(scene, "BallCue", principled("CueBall", (0.8, 0.8, 0.72), 0.12), r, (-0.05, -0.1, r))
    sphere(scene, "BallMirror", glossy("Chrome", (0.9, 0.9, 0.9), 0.0), r, (0.15, -0.3, r))
    sphere(scene, "BallBlack", principled("BlackBall", (0.02, 0.02, 0.02), 0.05), r, (0.8, 0.25, r))
    moving = sphere(scene, "BallMoving", mixed("YellowBall", (0.6, 0.45, 0.02), (1.0, 1.0, 1.0), 0.1, 0.2),
                    r, (0.0, 0.0, r))
    animate_linear(moving, "location", {0: (-0.5, 0.15, r), 2: (0.3, 0.15, r)})  # 0.4 m / frame
    area_light(scene, "TableLamp", 20.0, 1.0, (0.0, 0.0, 1.0), (0.0, 0.0, 0.0), size_y=0.3)
    cam = camera(scene, "Camera", (-0.45, -1.15, 0.32), (0.1, 0.05, 0.03), fstop=1.4)
    cam.data.dof.focus_distance = (Vector((-0.05, -0.1, r)) - cam.location).length  # the cue ball
    scene.camera = cam


def build_helicopter(scene):
    """Paper Fig. 21: a toy helicopter with spinning rotors, an out-of-focus checker backdrop and
    one square light."""
    set_world(scene, (0.0, 0.0, 0.0))
    paint = principled("Paint", (0.6, 0.05, 0.03), 0.3)
    body = sphere(scene, "Body", paint, 1.0, (0.0, 0.0, 0.12), segments=32, rings=16)
    body.scale = (0.12, 0.055, 0.06)
    sphere(scene, "Cockpit", glossy("Glass", (0.15, 0.2, 0.25), 0.05), 0.045, (0.07, 0.0, 0.14))
    grey = diffuse("Metal", (0.3, 0.3, 0.32))
    boxes(scene, "Tail", paint, [((-0.2, 0.0, 0.14), (0.18, 0.018, 0.022)),
                                 ((-0.285, 0.0, 0.17), (0.03, 0.008, 0.06))])
    boxes(scene, "Skids", grey, [((0.0, 0.05, 0.03), (0.24, 0.012, 0.008)),
                                 ((0.0, -0.05, 0.03), (0.24, 0.012, 0.008)),
                                 ((0.04, 0.035, 0.05), (0.008, 0.008, 0.04)),
                                 ((0.04, -0.035, 0.05), (0.008, 0.008, 0.04)),
                                 ((-0.04, 0.035, 0.05), (0.008, 0.008, 0.04)),
                                 ((-0.04, -0.035, 0.05), (0.008, 0.008, 0.04))])
    boxes(scene, "Mast", grey, [((0.0, 0.0, 0.19), (0.012, 0.012, 0.03))])
    blade = diffuse("Blade", (0.35, 0.35, 0.3))
    rotor = boxes(scene, "Rotor", blade, [((0.1, 0.0, 0.0), (0.2, 0.025, 0.003)),
                                          ((-0.1, 0.0, 0.0), (0.2, 0.025, 0.003)),
                                          ((0.0, 0.1, 0.0), (0.025, 0.2, 0.003)),
                                          ((0.0, -0.1, 0.0), (0.025, 0.2, 0.003))],
                  location=(0.0, 0.0, 0.205))
    animate_linear(rotor, "rotation_euler", {0: (0.0, 0.0, 0.0), 2: (0.0, 0.0, math.radians(120.0))})
    tail_rotor = boxes(scene, "TailRotor", blade, [((0.0, 0.0, 0.0), (0.07, 0.003, 0.008))],
                       location=(-0.285, 0.012, 0.19))
    animate_linear(tail_rotor, "rotation_euler", {0: (0.0, 0.0, 0.0), 2: (0.0, math.radians(300.0), 0.0)})
    backdrop = diffuse("Backdrop", texture=checker_texture((0.85, 0.85, 0.8), (0.15, 0.2, 0.35), 30.0))
    plane(scene, "Background", backdrop, 3.0, 1.5, (0.0, 1.2, 0.6), (math.radians(90.0), 0.0, 0.0))
    floor_img = packed_image("FloorTiles", tiles_rgb(64, 8, (0.7, 0.65, 0.55), (0.45, 0.4, 0.35), seed=1))
    plane(scene, "Floor", diffuse("Floor", texture=image_texture(floor_img)), 3.0, 2.0, (0.0, 0.4, 0.0),
          uv_repeat=(6, 4))
    area_light(scene, "SquareLight", 6.0, 0.3, (0.4, -0.6, 0.8), (0.0, 0.0, 0.1))
    scene.camera = camera(scene, "Camera", (0.35, -0.72, 0.42), (0.0, 0.0, 0.13), fstop=1.4)


def build_spheres(scene):
    """Paper Fig. 13: four spheres of different size and shininess under a square light (mild
    depth of field, focused on the second sphere)."""
    set_world(scene, (0.0, 0.0, 0.0))
    plane(scene, "Floor", diffuse("Floor", (0.6, 0.6, 0.6)), 6.0, 4.0)
    specs = [("SphereDiffuse", diffuse("Matte", (0.7, 0.7, 0.7)), 0.15, -0.9),
             ("SphereRough", mixed("Rough", (0.2, 0.35, 0.7), (0.9, 0.9, 0.9), 0.4, 0.5), 0.25, -0.35),
             ("SphereGlossy", principled("Satin", (0.7, 0.3, 0.1), 0.15), 0.35, 0.35),
             ("SphereShiny", glossy("Shiny", (0.85, 0.85, 0.85), 0.03), 0.5, 1.3)]
    for name, mat, radius, x in specs:
        sphere(scene, name, mat, radius, (x, 0.0, radius), segments=48, rings=24)
    area_light(scene, "SquareLight", 150.0, 0.8, (0.5, -1.5, 2.5), (0.0, 0.0, 0.0))
    cam = camera(scene, "Camera", (0.3, -5.0, 1.5), (0.3, 0.0, 0.35), fstop=4.0)
    cam.data.dof.focus_distance = (Vector((-0.35, 0.0, 0.25)) - cam.location).length
    scene.camera = cam


def build_moving_planes(scene):
    """Paper Fig. 14: textured planes moving in different directions in front of a still wall."""
    set_world(scene, (0.0, 0.0, 0.0))
    plane(scene, "Wall", diffuse("Wall", (0.5, 0.5, 0.5)), 6.0, 4.0, (0.0, 1.0, 0.0), (math.radians(90.0), 0, 0))
    up = (math.radians(90.0), 0.0, 0.0)
    img = packed_image("Tiles", tiles_rgb(64, 8, (0.9, 0.85, 0.2), (0.1, 0.3, 0.8), seed=2))
    img2 = packed_image("Tiles2", tiles_rgb(64, 6, (0.9, 0.3, 0.2), (0.9, 0.9, 0.9), seed=3))
    right = plane(scene, "PlaneRight", diffuse("TilesA", texture=image_texture(img)), 0.7, 0.7,
                  (-0.8, 0.0, 0.6), up)
    animate_linear(right, "location", {0: (-1.0, 0.0, 0.6), 2: (-0.6, 0.0, 0.6)})
    upward = plane(scene, "PlaneUp", diffuse("Checker", texture=checker_texture(
        (0.9, 0.9, 0.9), (0.1, 0.1, 0.1), 8.0)), 0.7, 0.7, (0.1, 0.2, 0.4), up)
    animate_linear(upward, "location", {0: (0.1, 0.2, 0.2), 2: (0.1, 0.2, 0.6)})
    diag = plane(scene, "PlaneDiagonal", diffuse("TilesB", texture=image_texture(img2)), 0.6, 0.6,
                 (0.95, -0.3, 0.7), up)
    animate_linear(diag, "location", {0: (0.8, -0.3, 0.85), 2: (1.1, -0.3, 0.55)})
    area_light(scene, "SquareLight", 60.0, 0.8, (0.0, -2.5, 1.5), (0.0, 0.0, 0.5))
    scene.camera = camera(scene, "Camera", (0.0, -4.0, 0.6), (0.0, 0.0, 0.6))


def build_apertures(scene):
    """Paper Fig. 15: the same view through a small (f/16, "Camera") and a large (f/1.0,
    "CameraWide") aperture, focused on the middle of a row of objects receding in depth."""
    set_world(scene, (0.0, 0.0, 0.0))
    floor = diffuse("Floor", texture=checker_texture((0.8, 0.8, 0.8), (0.25, 0.25, 0.25), 20.0))
    plane(scene, "Floor", floor, 3.0, 4.0, (0.0, 1.0, 0.0))
    mats = [diffuse("Red", (0.7, 0.1, 0.1)), mixed("Green", (0.1, 0.5, 0.15), (1, 1, 1), 0.2, 0.3),
            principled("Blue", (0.1, 0.2, 0.7), 0.25), diffuse("Yellow", (0.7, 0.6, 0.1)),
            glossy("Steel", (0.8, 0.8, 0.8), 0.1)]
    for i, mat in enumerate(mats):
        x, y = -0.3 + 0.12 * i, -0.4 + 0.55 * i
        sphere(scene, f"Sphere{i + 1}", mat, 0.08, (x, y, 0.08))
        boxes(scene, f"Post{i + 1}", mat, [((0.0, 0.0, 0.11), (0.03, 0.03, 0.22))], location=(x + 0.13, y, 0.0))
    area_light(scene, "SquareLight", 120.0, 1.0, (-0.8, -0.6, 1.8), (0.0, 0.8, 0.0))
    target = focus = (-0.06, 0.7, 0.08)  # the middle sphere
    cam = camera(scene, "Camera", (0.25, -1.5, 0.45), target, fstop=16.0)
    wide = camera(scene, "CameraWide", (0.25, -1.5, 0.45), target, fstop=1.0)
    for c in (cam, wide):
        c.data.dof.focus_distance = (Vector(focus) - c.location).length
    scene.camera = cam
    scene["covblur_alt_camera"] = "CameraWide"


def build_occluder_shadow(scene):
    """Paper Fig. 16: a lattice occluder casting a sharp shadow from a small square light onto a
    diffuse plane."""
    set_world(scene, (0.0, 0.0, 0.0))
    plane(scene, "Floor", diffuse("Floor", (0.75, 0.75, 0.75)), 4.0, 4.0)
    bars = []
    for i in range(7):
        o = -0.3 + 0.1 * i
        bars.append(((o, 0.0, 0.0), (0.012 + 0.004 * (i % 3), 0.7, 0.012)))
        bars.append(((0.0, o, 0.016), (0.7, 0.008 + 0.006 * (i % 2), 0.012)))
    bars += [((-0.15, -0.15, 0.03), (0.12, 0.12, 0.008)), ((0.2, 0.1, 0.03), (0.08, 0.16, 0.008)),
             ((0.05, 0.25, 0.03), (0.18, 0.05, 0.008))]
    occluder = boxes(scene, "Occluder", diffuse("Occluder", (0.6, 0.25, 0.1)), bars,
                     location=(0.0, 0.0, 0.35), rotation=(math.radians(8.0), 0.0, math.radians(25.0)))
    boxes(scene, "Stand", diffuse("Stand", (0.3, 0.3, 0.3)), [((0.0, 0.0, 0.16), (0.03, 0.03, 0.32))],
          location=(0.0, 0.0, 0.0))
    area_light(scene, "SquareLight", 30.0, 0.05, (0.3, -0.4, 1.6), (0.0, 0.0, 0.0))
    scene.camera = camera(scene, "Camera", (1.2, -1.8, 1.5), (0.05, 0.05, 0.05))


def build_still_pinhole(scene):
    """No depth of field, no motion: a cube and a glossy sphere on a tiled floor."""
    set_world(scene, (0.0, 0.0, 0.0))
    img = packed_image("FloorTiles", tiles_rgb(64, 8, (0.8, 0.8, 0.8), (0.35, 0.35, 0.4), seed=4))
    plane(scene, "Floor", diffuse("Floor", texture=image_texture(img)), 4.0, 4.0)
    boxes(scene, "Cube", diffuse("Orange", (0.8, 0.35, 0.05)), [((0.0, 0.0, 0.0), (0.5, 0.5, 0.5))],
          location=(-0.4, 0.1, 0.25), rotation=(0.0, 0.0, math.radians(30.0)))
    sphere(scene, "Sphere", principled("Glossy", (0.2, 0.3, 0.8), 0.2), 0.3, (0.45, -0.1, 0.3))
    area_light(scene, "SquareLight", 100.0, 0.7, (0.8, -1.2, 2.0), (0.0, 0.0, 0.0))
    scene.camera = camera(scene, "Camera", (0.0, -2.8, 1.4), (0.0, 0.0, 0.25))


BUILDERS = {
    "snooker": build_snooker,
    "helicopter": build_helicopter,
    "spheres": build_spheres,
    "moving_planes": build_moving_planes,
    "apertures": build_apertures,
    "occluder_shadow": build_occluder_shadow,
    "still_pinhole": build_still_pinhole,
}


def build(name: str) -> bpy.types.Scene:
    """Build sample scene ``name`` in a fresh file (the current file is discarded)."""
    scene = new_file(name)
    setup_render(scene, CLAIMS[name])
    BUILDERS[name](scene)
    scene.frame_set(1)
    return scene


def save(name: str, out_dir) -> pathlib.Path:
    """Build ``name`` and save it compressed as ``out_dir/<name>.blend``; returns the path."""
    out_dir = pathlib.Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    build(name)
    path = out_dir / f"{name}.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path), compress=True, check_existing=False)
    return path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="Build covblur's sample scenes as .blend files.")
    ap.add_argument("--out", default=str(HERE), help="output folder (default: sample_blends/)")
    ap.add_argument("--only", nargs="+", choices=sorted(BUILDERS), help="build only these scenes")
    args = ap.parse_args(argv)
    for name in args.only or BUILDERS:
        path = save(name, args.out)
        print(f"wrote {path} ({path.stat().st_size / 1024:.0f} KiB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

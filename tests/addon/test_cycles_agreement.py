"""covblur's uniform renderer against Cycles (the bpy wheel) on small scenes, one per feature.

Each scene is built once in bpy, rendered by Cycles in its direct-lighting configuration
(../shared/notes/cycles-conventions.md: max_bounces 0, box filter of width 1, no denoising, no
adaptive sampling) and exported with ``covblur_addon.export.export_scene`` (so the exporter is
tested too), then rendered by ``core.uniform`` with enough samples that both are near converged.
Converged images must agree: relMSE <= 2e-3 and means within 1%. Comparison images (covblur |
Cycles | 4x |difference|) are written to each test's tmp_path.
"""
import importlib
import math

import bpy
import mathutils
import numpy as np
import pytest

from core.build import look_at, plane_mesh, rotate, sphere_mesh, translate
from core.png import write_png
from core.settings import RenderSettings
from core.uniform import render_uniform
from scripts import cycles_direct

W, H = 64, 48
RELMSE_MAX = 2e-3
MEAN_TOL = 0.01


# ---- building bpy scenes ------------------------------------------------------------------------
def _matrix(m):
    return mathutils.Matrix(np.asarray(m, float).tolist())


def _clear(scene):
    for ob in list(bpy.data.objects):
        bpy.data.objects.remove(ob)
    world = scene.world or bpy.data.worlds.new("World")
    scene.world = world
    if world.node_tree is None:     # Blender < 5.0 (5.0 always gives a node tree)
        world.use_nodes = True
    bg = world.node_tree.nodes["Background"]
    bg.inputs["Color"].default_value = (0, 0, 0, 1)
    bg.inputs["Strength"].default_value = 1.0


def _image(name, pixels_top_row_first):
    """A float image from (h, w, 3) linear pixels given with row 0 at the top."""
    px = np.asarray(pixels_top_row_first, np.float32)
    h, w = px.shape[:2]
    img = bpy.data.images.new(name, w, h, float_buffer=True)
    rgba = np.concatenate([px[::-1], np.ones((h, w, 1), np.float32)], axis=2)
    img.pixels.foreach_set(rgba.reshape(-1))
    return img


def _material(name, kind="diffuse", color=(0.8, 0.8, 0.8), rough=0.3, weight=0.5, strength=1.0,
              image=None):
    m = bpy.data.materials.new(name)
    if m.node_tree is None:         # Blender < 5.0
        m.use_nodes = True
    nt = m.node_tree
    nt.nodes.clear()
    out = nt.nodes.new("ShaderNodeOutputMaterial")

    def diffuse():
        d = nt.nodes.new("ShaderNodeBsdfDiffuse")
        d.inputs["Color"].default_value = (*color, 1)
        if image is not None:
            t = nt.nodes.new("ShaderNodeTexImage")
            t.image = image
            t.interpolation = "Linear"
            nt.links.new(t.outputs["Color"], d.inputs["Color"])
        return d

    def glossy():
        g = nt.nodes.new("ShaderNodeBsdfAnisotropic")
        g.distribution = "GGX"
        g.inputs["Color"].default_value = (0.9, 0.9, 0.9, 1)
        g.inputs["Roughness"].default_value = rough
        return g

    if kind == "diffuse":
        s = diffuse()
    elif kind == "glossy":
        s = glossy()
    elif kind == "mix":
        s = nt.nodes.new("ShaderNodeMixShader")
        s.inputs["Fac"].default_value = weight
        nt.links.new(diffuse().outputs[0], s.inputs[1])
        nt.links.new(glossy().outputs[0], s.inputs[2])
    else:
        s = nt.nodes.new("ShaderNodeEmission")
        s.inputs["Color"].default_value = (*color, 1)
        s.inputs["Strength"].default_value = strength
    nt.links.new(s.outputs[0], out.inputs["Surface"])
    return m


def _mesh(scene, name, mesh, material, matrix=np.eye(4), smooth=False):
    v, f, uv = mesh
    me = bpy.data.meshes.new(name)
    me.from_pydata([tuple(map(float, x)) for x in v], [], [tuple(map(int, t)) for t in f])
    layer = me.uv_layers.new(name="UVMap")
    loops = np.array([lp.vertex_index for lp in me.loops])
    layer.data.foreach_set("uv", np.asarray(uv, np.float32)[loops].reshape(-1))
    for p in me.polygons:
        p.use_smooth = smooth
    me.materials.append(material)
    ob = bpy.data.objects.new(name, me)
    scene.collection.objects.link(ob)
    ob.matrix_world = _matrix(matrix)
    return ob


def _light(scene, name, kind, matrix, **props):
    data = bpy.data.lights.new(name, kind)
    for k, v in props.items():
        setattr(data, k, v)
    ob = bpy.data.objects.new(name, data)
    scene.collection.objects.link(ob)
    ob.matrix_world = _matrix(matrix)
    return ob


def _camera(scene, matrix, lens=50.0, fstop=None, focus=5.0):
    cam = bpy.data.cameras.new("Camera")
    cam.lens, cam.sensor_width, cam.sensor_fit = lens, 36.0, "AUTO"
    if fstop:
        cam.dof.use_dof = True
        cam.dof.aperture_fstop = fstop
        cam.dof.focus_distance = focus
    ob = bpy.data.objects.new("Camera", cam)
    scene.collection.objects.link(ob)
    ob.matrix_world = _matrix(matrix)
    scene.camera = ob


def _stage(scene, ball="diffuse", floor_image=None, **ball_kw):
    """Floor, a ball on it and the camera: the common set of most scenes."""
    _clear(scene)
    _mesh(scene, "Floor", plane_mesh(8, 8), _material("floor", color=(0.8, 0.8, 0.8), image=floor_image))
    _mesh(scene, "Ball", sphere_mesh(0.7, 32, 16),
          _material("ball", ball, color=(0.8, 0.3, 0.2), **ball_kw), translate(0, 0, 0.7), smooth=True)
    _camera(scene, look_at((0, -6, 2.5), (0, 0, 0.5)))


def _checker():
    px = np.zeros((8, 8, 3), np.float32)
    px[...] = (0.1, 0.1, 0.1)
    px[::2, ::2] = px[1::2, 1::2] = (0.9, 0.7, 0.2)
    px[0, :] = (0.2, 0.4, 0.9)  # top row blue: catches a flipped image
    return px


AREA = dict(energy=200.0, size=1.0)
AREA_AT = translate(1, -1, 3) @ rotate((1, 0, 0), 0.3)


def scene_rect_diffuse(s):
    _stage(s)
    _light(s, "Light", "AREA", AREA_AT, energy=150.0, shape="RECTANGLE", size=1.2, size_y=0.6)


def scene_disk_glossy(s):
    _stage(s, "glossy", rough=0.3)
    _light(s, "Light", "AREA", translate(-1, -1.5, 2.5) @ rotate((1, 0, 0), 0.5), energy=150.0,
           shape="DISK", size=1.0)


def scene_point_mix(s):
    _stage(s, "mix", rough=0.4, weight=0.5)
    _light(s, "Light", "POINT", translate(1, -1, 3), energy=300.0, shadow_soft_size=0.0)


def scene_sphere_texture(s):
    _stage(s, floor_image=_image("checker", _checker()))
    _light(s, "Light", "POINT", translate(1, -1, 3), energy=300.0, shadow_soft_size=0.4,
           use_soft_falloff=False)


def scene_spot_blend(s):
    _stage(s)
    _light(s, "Light", "SPOT", translate(0, -1, 4) @ rotate((1, 0, 0), 0.2), energy=500.0,
           shadow_soft_size=0.0, spot_size=math.radians(50), spot_blend=0.3)


def scene_spot_sphere(s):
    """A spot of radius 0.3 (the cone factor follows each ray) and a sphere light in the camera's
    view (lights are invisible to camera rays)."""
    _stage(s)
    _light(s, "Spot", "SPOT", translate(0, -1, 3.5) @ rotate((1, 0, 0), 0.3), energy=500.0,
           shadow_soft_size=0.3, spot_size=math.radians(40), spot_blend=0.5, use_soft_falloff=False)
    _light(s, "Point", "POINT", translate(-1.2, 0.5, 1.6), energy=50.0, shadow_soft_size=0.25,
           use_soft_falloff=False)


def scene_sun_glossy(s):
    _stage(s, "glossy", rough=0.25)
    _light(s, "Sun", "SUN", rotate((1, 0, 0), 0.5) @ rotate((0, 1, 0), 0.4), energy=3.0,
           angle=math.radians(10))


def scene_mirror_area(s):
    _clear(s)
    _mesh(s, "Mirror", plane_mesh(8, 8), _material("mirror", "glossy", rough=0.0))
    _mesh(s, "Ball", sphere_mesh(0.7, 32, 16), _material("ball", color=(0.3, 0.8, 0.2)),
          translate(0.8, 0, 0.7), smooth=True)
    _camera(s, look_at((0, -6, 2.5), (0, 0, 0.5)))
    _light(s, "Light", "AREA", translate(0, 2, 2), energy=100.0, size=1.5)  # seen in the mirror
    _light(s, "Point", "POINT", translate(-1, -1, 2), energy=200.0, shadow_soft_size=0.0)


def _envmap():
    h, w = 16, 32
    v = (np.arange(h)[:, None] + 0.5) / h
    u = (np.arange(w)[None, :] + 0.5) / w
    px = np.stack([0.2 + 0.6 * np.broadcast_to(u, (h, w)), 0.3 + 0.0 * u * v,
                   0.2 + 0.7 * np.broadcast_to(1 - v, (h, w))], axis=2)
    px[4:6, 20:23] = (20.0, 16.0, 10.0)  # a bright patch (a "sun") in one direction
    return px


def scene_world_envmap(s):
    _stage(s, "mix", rough=0.3, weight=0.5)
    world = s.world
    nt = world.node_tree
    env = nt.nodes.new("ShaderNodeTexEnvironment")
    env.image = _image("env", _envmap())
    env.interpolation = "Linear"
    nt.links.new(env.outputs["Color"], nt.nodes["Background"].inputs["Color"])
    s.camera.data.lens = 24.0  # wide: the camera sees much of the environment (orientation)


def scene_world_color(s):
    _stage(s, "glossy", rough=0.35)
    s.world.node_tree.nodes["Background"].inputs["Color"].default_value = (0.6, 0.8, 1.0, 1)


def scene_dof(s):
    _clear(s)
    _mesh(s, "Floor", plane_mesh(12, 12), _material("floor", image=_image("checker", _checker())))
    for i, (x, y) in enumerate(((-1.0, -2.5), (0.5, 0.0), (1.5, 3.0))):
        _mesh(s, f"Ball{i}", sphere_mesh(0.5, 24, 12), _material(f"b{i}", color=(0.8, 0.4, 0.2 + 0.3 * i)),
              translate(x, y, 0.5), smooth=True)
    _camera(s, look_at((0, -6, 1.5), (0, 0, 0.5)), fstop=1.0, focus=6.0)
    _light(s, "Light", "AREA", AREA_AT, energy=300.0, size=2.0)


def _linear_keys(ob):
    """Every keyframe of ``ob``'s action LINEAR (Python keys default to Bezier; Blender 5 keeps
    F-curves in the action's layers, strips and channelbags)."""
    for layer in ob.animation_data.action.layers:
        for strip in layer.strips:
            for bag in strip.channelbags:
                for fc in bag.fcurves:
                    for k in fc.keyframe_points:
                        k.interpolation = "LINEAR"


def _move(s, ob, start, end):
    """Linear motion of ``ob`` from ``start`` (frame 1) to ``end`` (frame 2); shutter = that frame."""
    s.frame_set(1)
    ob.location = start
    ob.keyframe_insert("location", frame=1)
    ob.location = end
    ob.keyframe_insert("location", frame=2)
    _linear_keys(ob)
    s.frame_set(1)
    s.render.use_motion_blur = True
    s.render.motion_blur_shutter = 1.0
    s.render.motion_blur_position = "START"


def scene_motion(s):
    _stage(s)
    _move(s, s.objects["Ball"], (-0.8, 0.0, 0.7), (0.8, 0.0, 0.7))
    _light(s, "Light", "AREA", AREA_AT, **AREA)


def scene_emission_mesh(s):
    _stage(s)
    _mesh(s, "Panel", plane_mesh(1.0, 0.6), _material("panel", "emission", color=(1.0, 0.8, 0.6), strength=6.0),
          translate(-0.8, -0.8, 2.2) @ rotate((1, 0, 0), math.pi - 0.4))


SCENES = {
    # name: (builder, Cycles spp, covblur spp)
    "rect_diffuse": (scene_rect_diffuse, 1024, 256),
    "disk_glossy": (scene_disk_glossy, 1024, 256),
    "point_mix": (scene_point_mix, 256, 64),
    "sphere_texture": (scene_sphere_texture, 1024, 192),
    "spot_blend": (scene_spot_blend, 256, 64),
    "spot_sphere": (scene_spot_sphere, 2048, 512),
    "sun_glossy": (scene_sun_glossy, 512, 128),
    "mirror_area": (scene_mirror_area, 512, 128),
    "world_envmap": (scene_world_envmap, 2048, 512),
    "world_color": (scene_world_color, 1024, 256),
    "dof": (scene_dof, 1024, 256),
    "motion": (scene_motion, 1024, 256),
    "emission_mesh": (scene_emission_mesh, 1024, 256),
}


# ---- rendering ----------------------------------------------------------------------------------
def _cycles(scene, spp, path):
    cycles_direct.configure(scene, spp)
    scene.cycles.seed = 7
    r = scene.render
    r.resolution_x, r.resolution_y, r.resolution_percentage = W, H, 100
    r.threads_mode, r.threads = "FIXED", 2
    scene.view_settings.view_transform = "Standard"
    r.image_settings.file_format = "OPEN_EXR"
    r.image_settings.color_depth = "32"
    r.filepath = str(path)
    bpy.context.evaluated_depsgraph_get().update()
    bpy.ops.render.render(write_still=True)
    img = bpy.data.images.load(str(path))
    px = np.empty(W * H * 4, np.float32)
    img.pixels.foreach_get(px)
    bpy.data.images.remove(img)
    return px.reshape(H, W, 4)[::-1, :, :3].astype(np.float64)


def _relmse(x, ref):
    return float(np.mean((x - ref) ** 2 / (ref ** 2 + 1e-2)))


@pytest.mark.parametrize("name", SCENES)
def test_uniform_agrees_with_cycles(name, factory_scene, covblur_enabled, tmp_path):
    build, cycles_spp, covblur_spp = SCENES[name]
    scene = factory_scene
    build(scene)
    ref = _cycles(scene, cycles_spp, tmp_path / f"{name}_cycles.exr")
    export = importlib.import_module(covblur_enabled + ".covblur_addon.export")
    depsgraph = bpy.context.evaluated_depsgraph_get()
    depsgraph.update()
    exported, warnings = export.export_scene(depsgraph)
    assert warnings == []
    res = render_uniform(exported, RenderSettings(mode="uniform", spp=covblur_spp, seed=11), None, None)
    img = res.image[..., :3].astype(np.float64)
    err = _relmse(img, ref)
    ratio = img.mean() / ref.mean()
    side = np.concatenate([img, ref, 4 * np.abs(img - ref)], axis=1)
    write_png(tmp_path / f"{name}.png", side)
    print(f"{name}: relMSE {err:.2e}, mean ratio {ratio:.4f} (covblur {img.mean():.4f}, Cycles {ref.mean():.4f})")
    assert ref.mean() > 0.02  # the scene is lit: the comparison means something
    assert err <= RELMSE_MAX, f"{name}: relMSE {err:.3e} (images in {tmp_path})"
    assert abs(ratio - 1) <= MEAN_TOL, f"{name}: mean ratio {ratio:.4f} (images in {tmp_path})"


# ---- where Cycles differs by design ---------------------------------------------------------------
def _export_and_render(covblur_enabled, spp):
    export = importlib.import_module(covblur_enabled + ".covblur_addon.export")
    depsgraph = bpy.context.evaluated_depsgraph_get()
    depsgraph.update()
    exported, _ = export.export_scene(depsgraph)
    res = render_uniform(exported, RenderSettings(mode="uniform", spp=spp, seed=11), None, None)
    return exported, res.image[..., :3].astype(np.float64)


def test_moving_lights_blur_in_covblur_but_not_in_cycles(factory_scene, covblur_enabled, tmp_path):
    """Cycles ignores light motion (a motion-blurred render equals the still at mid-shutter);
    covblur interpolates light keys at each sample's time, so its image is the shutter average
    of still images, which Cycles gives when rendered at sub-frames and averaged."""
    s = factory_scene
    _stage(s)
    light = _light(s, "Light", "AREA", translate(0, -1, 3), energy=200.0, size=1.0)
    _move(s, light, (-1.5, -1.0, 3.0), (1.5, -1.0, 3.0))
    blurred = _cycles(s, 256, tmp_path / "blurred.exr")
    exported, ours = _export_and_render(covblur_enabled, 256)
    assert exported.has_motion and np.ptp(exported.light_xform[0, :, 0, 3]) == pytest.approx(3.0)
    s.render.use_motion_blur = False
    steps = 8
    stills = []
    for i in range(steps):
        s.frame_set(1, subframe=(i + 0.5) / steps)
        stills.append(_cycles(s, 128, tmp_path / f"still{i}.exr"))
    s.frame_set(1, subframe=0.5)
    middle = _cycles(s, 256, tmp_path / "middle.exr")
    average = np.mean(stills, axis=0)
    write_png(tmp_path / "moving_light.png", np.concatenate([ours, average, blurred], axis=1))
    assert _relmse(blurred, middle) < 1e-3          # Cycles: the light stands still at mid-shutter
    assert _relmse(ours, average) <= RELMSE_MAX     # covblur: the shutter average
    assert abs(ours.mean() / average.mean() - 1) <= MEAN_TOL
    assert _relmse(ours, blurred) > 10 * RELMSE_MAX  # and the two differ visibly


def test_soft_falloff_point_lights_differ_from_covblurs_sphere(factory_scene, covblur_enabled, tmp_path):
    """Blender's default "Soft Falloff" point light is, in Cycles, a disk of radius r facing the
    shading point (radiance I / (pi r^2)), not the sphere covblur renders (Soft Falloff off, where
    the two agree: scene 'sphere_texture'). Straight below it at height d the disk's irradiance is
    the sphere's times d^2 / (d^2 + r^2)."""
    s = factory_scene
    _clear(s)
    _mesh(s, "Floor", plane_mesh(20, 20), _material("floor", color=(0.8, 0.8, 0.8)))
    d, r = 2.0, 1.0
    _light(s, "Light", "POINT", translate(0, 0, d), energy=500.0, shadow_soft_size=r, use_soft_falloff=True)
    _camera(s, look_at((0, 0, 6), (0, 0, 0), up=(0, 1, 0)), lens=200.0)  # sees ~0.5 m around the centre
    soft = _cycles(s, 256, tmp_path / "soft.exr")
    _, ours = _export_and_render(covblur_enabled, 64)
    ratio = soft.mean() / ours.mean()
    assert ratio == pytest.approx(d * d / (d * d + r * r), rel=0.02)


def test_vector_pass_follows_blenders_convention(factory_scene, covblur_enabled, tmp_path):
    """Cycles' Vector pass (motion blur off) holds (previous - current, current - next) screen
    positions in pixels, y up. covblur's Vector over a shutter spanning frames f-1..f+1 (CENTER,
    2 frames) measures the same motion, so the two agree where the ball covers a pixel during the
    whole shutter (covblur's Albedo there is the ball's)."""
    import OpenEXR

    s = factory_scene
    _stage(s)
    _light(s, "Light", "AREA", AREA_AT, **AREA)
    ball = s.objects["Ball"]
    _move(s, ball, (-0.2, 0.0, 0.7), (0.0, 0.0, 0.8))
    ball.location = (0.2, 0.0, 0.9)  # a third key: constant velocity through frame 2
    ball.keyframe_insert("location", frame=3)
    _linear_keys(ball)
    s.frame_set(2)
    s.render.use_motion_blur = False
    s.view_layers[0].use_pass_vector = True
    path = tmp_path / "vector.exr"
    _cycles(s, 4, tmp_path / "beauty.exr")
    s.render.image_settings.media_type = "MULTI_LAYER_IMAGE"
    s.render.filepath = str(path)
    bpy.ops.render.render(write_still=True)
    channels = {}
    for part in OpenEXR.File(str(path)).parts:
        channels.update({name: ch.pixels for name, ch in part.channels.items()})
    theirs = np.stack([channels[f"ViewLayer.Vector.{c}"] for c in "XYZW"], axis=-1)
    s.render.use_motion_blur = True
    s.render.motion_blur_shutter = 2.0
    s.render.motion_blur_position = "CENTER"
    export = importlib.import_module(covblur_enabled + ".covblur_addon.export")
    depsgraph = bpy.context.evaluated_depsgraph_get()
    depsgraph.update()
    exported, _ = export.export_scene(depsgraph)
    res = render_uniform(exported, RenderSettings(mode="uniform", spp=16), None, None)
    ours = res.passes["Vector"]
    on_ball = np.all(np.abs(res.passes["Albedo"] - [0.8, 0.3, 0.2]) < 1e-4, axis=-1)
    assert on_ball.sum() > 50
    mean_theirs, mean_ours = theirs[on_ball].mean(0), ours[on_ball].mean(0)
    assert mean_theirs[0] < -1 and mean_theirs[1] < -0.5  # moving right and up: previous - current < 0
    np.testing.assert_allclose(mean_ours, mean_theirs, rtol=0.1)

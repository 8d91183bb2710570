"""Export faithfulness: what ``export_scene`` writes equals what Blender reports for motion
(objects and vertices across the shutter), the camera, lights, meshes and materials; the current
frame is restored and the file is unchanged."""
import hashlib
import importlib
import math

import bpy
import numpy as np
import pytest
from mathutils import Matrix

from scripts.blender_dev import MODULE

LIGHT_RECT, LIGHT_DISK, LIGHT_POINT, LIGHT_SPOT, LIGHT_SUN = range(5)


def export():
    """Export the current file's evaluated depsgraph through the installed extension."""
    exp = importlib.import_module(MODULE + ".covblur_addon.export")
    depsgraph = bpy.context.evaluated_depsgraph_get()
    depsgraph.update()  # outside a render, Python edits reach the depsgraph only after update()
    return exp.export_scene(depsgraph)


def ortho(m):
    m = np.array(m, float)
    m[:3, :3] /= np.linalg.norm(m[:3, :3], axis=0)
    return m


def make_linear(id_data):
    """Set every keyframe of ``id_data``'s action to LINEAR (Python keys default to Bezier)."""
    from bpy_extras import anim_utils
    anim = id_data.animation_data
    bag = anim_utils.action_get_channelbag_for_slot(anim.action, anim.action_slot)
    for fc in bag.fcurves:
        for key in fc.keyframe_points:
            key.interpolation = "LINEAR"


def animated_scene(scene):
    """Cube: x from 0 (frame 1) to 2 (frame 3) and z-rotation 0 -> pi/2; a plane at y = 3 whose
    shape key lifts it by 1 m over the same frames."""
    cube = bpy.data.objects["Cube"]
    cube.location = (0, 0, 0)
    cube.rotation_euler = (0, 0, 0)
    cube.keyframe_insert("location", frame=1)
    cube.keyframe_insert("rotation_euler", frame=1)
    cube.location = (2, 0, 0)
    cube.rotation_euler = (0, 0, math.pi / 2)
    cube.keyframe_insert("location", frame=3)
    cube.keyframe_insert("rotation_euler", frame=3)
    bpy.ops.mesh.primitive_plane_add(location=(0, 3, 0))
    plane = bpy.context.active_object
    plane.shape_key_add(name="Basis")
    up = plane.shape_key_add(name="Up")
    for point in up.data:
        point.co.z += 1.0
    up.value = 0.0
    up.keyframe_insert("value", frame=1)
    up.value = 1.0
    up.keyframe_insert("value", frame=3)
    make_linear(cube)
    make_linear(plane.data.shape_keys)
    scene.render.use_motion_blur = True
    scene.render.motion_blur_shutter = 0.5
    scene.render.motion_blur_position = "START"
    return cube, plane


def blender_truth(scene, ob, frame_times):
    """Blender's own matrix_world and evaluated vertex positions of ``ob`` at each frame time."""
    mats, cos = [], []
    for t in frame_times:
        scene.frame_set(int(math.floor(t)), subframe=t - math.floor(t))
        ev = ob.evaluated_get(bpy.context.evaluated_depsgraph_get())
        mats.append(np.array(ev.matrix_world))
        me = ev.to_mesh()
        co = np.empty(len(me.vertices) * 3, np.float32)
        me.vertices.foreach_get("co", co)
        ev.to_mesh_clear()
        cos.append(co.reshape(-1, 3))
    return np.array(mats), np.array(cos)


def test_object_and_vertex_motion_match_blender_across_the_shutter(factory_scene):
    scene = factory_scene
    cube, plane = animated_scene(scene)
    scene.frame_set(2)
    s, _ = export()
    assert scene.frame_current == 2 and scene.frame_subframe == 0.0
    assert s.motion_keys == 3 and s.has_motion
    frames = [2.0, 2.25, 2.5]
    names = list(s.object_names)
    ci, pi = names.index("Cube"), names.index(plane.name)
    start = lambda i: int(s.tri_vertices[s.tri_object == i].min())  # noqa: E731
    mats, cos = blender_truth(scene, cube, frames)
    np.testing.assert_allclose(s.object_xform[ci], mats, atol=1e-6)
    np.testing.assert_allclose(s.object_xform[ci, :, 0, 3], [1.0, 1.25, 1.5], atol=1e-6)
    cstart = start(ci)
    np.testing.assert_allclose(s.positions[:, cstart:cstart + 8], cos, atol=1e-6)  # rigid: same
    mats, cos = blender_truth(scene, plane, frames)
    np.testing.assert_allclose(s.object_xform[pi], mats, atol=1e-6)
    pstart = start(pi)
    np.testing.assert_allclose(s.positions[:, pstart:pstart + 4], cos, atol=1e-6)
    np.testing.assert_allclose(s.positions[:, pstart:pstart + 4, 2].mean(axis=1), [0.5, 0.625, 0.75],
                               atol=1e-6)


def test_motion_steps_position_and_frame_restored(factory_scene):
    scene = factory_scene
    cube, _ = animated_scene(scene)
    cube.cycles.motion_steps = 2                     # Cycles: 2^steps + 1 = 5 keys
    scene.render.motion_blur_position = "CENTER"
    scene.render.motion_blur_shutter = 1.0
    scene.frame_set(2, subframe=0.5)
    s, _ = export()
    assert scene.frame_current == 2 and scene.frame_subframe == pytest.approx(0.5)
    assert s.motion_keys == 5
    ci = list(s.object_names).index("Cube")
    np.testing.assert_allclose(s.object_xform[ci, :, 0, 3], [1.0, 1.25, 1.5, 1.75, 2.0], atol=1e-5)
    cube.cycles.use_motion_blur = False              # per-object switch: the cube holds still
    s, _ = export()
    ci = list(s.object_names).index("Cube")
    np.testing.assert_allclose(s.object_xform[ci, :, 0, 3], 1.5, atol=1e-5)


def test_still_scene_with_motion_blur_is_one_key_and_file_unchanged(factory_scene, tmp_path):
    scene = factory_scene
    scene.render.use_motion_blur = True
    a, b = tmp_path / "a.blend", tmp_path / "b.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(a), copy=True, compress=False)
    s, warnings = export()
    bpy.ops.wm.save_as_mainfile(filepath=str(b), copy=True, compress=False)
    assert hashlib.sha256(a.read_bytes()).digest() == hashlib.sha256(b.read_bytes()).digest()
    assert s.motion_keys == 1 and not s.has_motion
    assert warnings == []


def test_camera_lens_settings_round_trip(factory_scene):
    scene = factory_scene
    cam_ob = scene.camera
    cam = cam_ob.data
    cam.lens, cam.sensor_width, cam.sensor_height, cam.sensor_fit = 35.0, 32.0, 18.0, "VERTICAL"
    cam.shift_x, cam.shift_y = 0.1, -0.05
    cam.clip_start, cam.clip_end = 0.2, 300.0
    cam.dof.use_dof = True
    cam.dof.aperture_fstop = 2.8
    cam.dof.aperture_blades, cam.dof.aperture_rotation, cam.dof.aperture_ratio = 6, 0.3, 1.5
    target = bpy.data.objects.new("Focus", None)
    scene.collection.objects.link(target)
    target.location = (1.0, -0.5, 0.7)
    cam.dof.focus_object = target
    cam_ob.scale = (2.0, 2.0, 2.0)                   # ignored by the camera, as in Cycles
    scene.render.resolution_x, scene.render.resolution_y, scene.render.resolution_percentage = 200, 100, 50
    bpy.context.view_layer.update()
    s, warnings = export()
    assert warnings == []
    world = np.array(cam_ob.matrix_world)
    np.testing.assert_allclose(s.cam_xform[0], ortho(world), atol=1e-6)
    local = cam_ob.matrix_world.inverted() @ target.matrix_world.translation
    assert s.cam_focus_distance == pytest.approx(-local.z * 2.0, rel=1e-5)  # scale 2 in the inverse
    assert s.cam_aperture_radius == pytest.approx(35e-3 / (2 * 2.8))
    assert s.cam_lens_mm == pytest.approx(35.0)
    np.testing.assert_allclose(s.cam_sensor_mm, [32.0, 18.0])
    assert s.cam_sensor_fit == 2
    np.testing.assert_allclose(s.cam_shift, [0.1, -0.05], atol=1e-7)
    np.testing.assert_allclose(s.cam_clip, [0.2, 300.0], atol=1e-6)
    assert (s.cam_blades, s.cam_blade_rotation, s.cam_aperture_ratio) == (6, pytest.approx(0.3), pytest.approx(1.5))
    np.testing.assert_array_equal(s.resolution, [100, 50])
    cam.dof.use_dof = False
    s, _ = export()
    assert s.cam_aperture_radius == 0.0 and not s.has_lens


def add_light(scene, kind, name, location=(0, 0, 3), **settings):
    light = bpy.data.lights.new(name, kind)
    for key, value in settings.items():
        setattr(light, key, value)
    ob = bpy.data.objects.new(name, light)
    ob.location = location
    scene.collection.objects.link(ob)
    return ob


def test_lights_round_trip_in_blender_units(factory_scene):
    scene = factory_scene
    bpy.data.objects.remove(bpy.data.objects["Light"])
    rect = add_light(scene, "AREA", "Rect", shape="RECTANGLE", size=0.5, size_y=0.2, energy=100.0,
                     color=(1.0, 0.5, 0.25), exposure=1.0)
    rect.scale = (2.0, 3.0, 1.0)
    rect.rotation_euler = (0.3, 0.0, 0.0)
    add_light(scene, "AREA", "Disk", shape="DISK", size=0.4, energy=50.0, location=(1, 0, 3))
    add_light(scene, "POINT", "Point", shadow_soft_size=0.1, energy=200.0, location=(0, 1, 2))
    spot = add_light(scene, "SPOT", "Spot", spot_size=math.radians(60), spot_blend=0.3, energy=300.0,
                     shadow_soft_size=0.0)
    add_light(scene, "SUN", "Sun", angle=math.radians(5), energy=3.0)
    bpy.context.view_layer.update()
    s, warnings = export()
    assert warnings == []
    by_type = {int(t): i for i, t in enumerate(s.light_type)}
    assert set(by_type) == {LIGHT_RECT, LIGHT_DISK, LIGHT_POINT, LIGHT_SPOT, LIGHT_SUN}
    i = by_type[LIGHT_RECT]
    area = (0.5 * 2.0) * (0.2 * 3.0)
    np.testing.assert_allclose(s.light_color[i], np.array([1.0, 0.5, 0.25]) * 100 * 2 / (math.pi * area),
                               rtol=1e-5)
    np.testing.assert_allclose(s.light_size[i], [1.0, 0.6], rtol=1e-6)
    np.testing.assert_allclose(s.light_xform[i, 0], ortho(rect.matrix_world), atol=1e-6)
    i = by_type[LIGHT_DISK]
    np.testing.assert_allclose(s.light_color[i], 50 / (math.pi * math.pi * 0.2 ** 2), rtol=1e-5)
    np.testing.assert_allclose(s.light_size[i], [0.4, 0.4], rtol=1e-6)
    i = by_type[LIGHT_POINT]
    np.testing.assert_allclose(s.light_color[i], 200 / (4 * math.pi), rtol=1e-6)
    np.testing.assert_allclose(s.light_size[i], [0.1, 0.0], rtol=1e-6)
    np.testing.assert_allclose(s.light_xform[i, 0, :3, 3], [0, 1, 2], atol=1e-6)
    i = by_type[LIGHT_SPOT]
    np.testing.assert_allclose(s.light_color[i], 300 / (4 * math.pi), rtol=1e-6)
    np.testing.assert_allclose(s.light_spot[i], [math.radians(30), 0.3], rtol=1e-5)
    np.testing.assert_allclose(s.light_xform[i, 0], np.array(spot.matrix_world), atol=1e-6)
    i = by_type[LIGHT_SUN]
    np.testing.assert_allclose(s.light_color[i], 3.0, rtol=1e-6)
    np.testing.assert_allclose(s.light_size[i], [math.radians(5), 0.0], rtol=1e-5)


def test_meshes_modifiers_normals_uvs_and_instances(factory_scene):
    scene = factory_scene
    cube = bpy.data.objects["Cube"]
    cube.modifiers.new("Subdivision", "SUBSURF").levels = 1   # modifiers applied: 6*4 quads
    bpy.ops.mesh.primitive_uv_sphere_add(segments=8, ring_count=4, location=(3, 0, 0))
    sphere = bpy.context.active_object
    bpy.ops.object.shade_smooth()
    coll = bpy.data.collections.new("Inst")
    scene.collection.children.link(coll)
    for owner in list(sphere.users_collection):
        owner.objects.unlink(sphere)
    coll.objects.link(sphere)
    for x in (5.0, 7.0):
        empty = bpy.data.objects.new(f"Empty{x}", None)
        empty.instance_type = "COLLECTION"
        empty.instance_collection = coll
        empty.location = (x, 0, 0)
        scene.collection.objects.link(empty)
    bpy.context.view_layer.update()
    s, _ = export()
    counts = np.bincount(s.tri_object, minlength=len(s.object_names))
    names = list(s.object_names)
    assert counts[names.index("Cube")] == 48
    sphere_rows = [i for i, n in enumerate(names) if n.startswith(sphere.name)]
    assert len(sphere_rows) == 3                       # the sphere itself and two instances
    np.testing.assert_allclose(sorted(s.object_xform[sphere_rows, 0, 0, 3]), [3.0, 8.0, 10.0], atol=1e-6)
    # corner normals and UVs of the smooth sphere against Blender's per-loop data
    me = sphere.evaluated_get(bpy.context.evaluated_depsgraph_get()).to_mesh()
    me.calc_loop_triangles()
    want_n = np.array([[me.corner_normals[l].vector[:] for l in lt.loops] for lt in me.loop_triangles])
    want_uv = np.array([[me.uv_layers.active.uv[l].vector[:] for l in lt.loops] for lt in me.loop_triangles])
    rows = s.tri_object == sphere_rows[0]
    np.testing.assert_allclose(s.corner_normals[rows], want_n, atol=1e-6)
    np.testing.assert_allclose(s.corner_uvs[rows], want_uv, atol=1e-6)
    assert not np.allclose(s.corner_normals[rows][:, 0], s.corner_normals[rows][:, 1])  # smooth


def node_material(name, build):
    mat = bpy.data.materials.new(name)
    if mat.node_tree is None:       # Blender < 5.0 (5.0 always gives a node tree)
        mat.use_nodes = True
    tree = mat.node_tree
    tree.nodes.clear()
    out = tree.nodes.new("ShaderNodeOutputMaterial")
    shader = build(tree)
    tree.links.new(shader.outputs[0], out.inputs["Surface"])
    return mat


def assign(mat):
    bpy.ops.mesh.primitive_plane_add()
    bpy.context.active_object.data.materials.append(mat)


def test_materials_from_node_trees(factory_scene):
    def diffuse(tree):
        n = tree.nodes.new("ShaderNodeBsdfDiffuse")
        n.inputs["Color"].default_value = (0.2, 0.4, 0.6, 1)
        return n

    def glossy(tree):
        n = tree.nodes.new("ShaderNodeBsdfGlossy")
        n.inputs["Color"].default_value = (0.9, 0.8, 0.7, 1)
        n.inputs["Roughness"].default_value = 0.3
        return n

    def mix(tree):
        m = tree.nodes.new("ShaderNodeMixShader")
        m.inputs["Fac"].default_value = 0.25
        tree.links.new(diffuse(tree).outputs[0], m.inputs[1])
        tree.links.new(glossy(tree).outputs[0], m.inputs[2])
        return m

    def emission(tree):
        n = tree.nodes.new("ShaderNodeEmission")
        n.inputs["Color"].default_value = (1.0, 0.5, 0.0, 1)
        n.inputs["Strength"].default_value = 3.0
        return n

    def principled(tree):
        n = tree.nodes.new("ShaderNodeBsdfPrincipled")
        n.inputs["Base Color"].default_value = (0.5, 0.25, 0.1, 1)
        n.inputs["Metallic"].default_value = 0.0
        n.inputs["Roughness"].default_value = 0.4
        n.inputs["IOR"].default_value = 1.5
        n.inputs["Specular IOR Level"].default_value = 0.5
        return n

    def metal(tree):
        n = principled(tree)
        n.inputs["Metallic"].default_value = 1.0
        return n

    image = bpy.data.images.new("Tex", 4, 2)
    texels = np.random.default_rng(1).random((2, 4, 4)).astype(np.float32)
    texels[..., 3] = 1
    image.pixels.foreach_set(texels.ravel())

    def textured(tree):
        n = diffuse(tree)
        t = tree.nodes.new("ShaderNodeTexImage")
        t.image = image
        tree.links.new(t.outputs["Color"], n.inputs["Color"])
        return n

    def checker(tree):
        n = diffuse(tree)
        t = tree.nodes.new("ShaderNodeTexChecker")
        t.inputs["Color1"].default_value = (1, 0, 0, 1)
        t.inputs["Color2"].default_value = (0, 0, 1, 1)
        t.inputs["Scale"].default_value = 4.0
        tree.links.new(t.outputs["Color"], n.inputs["Color"])
        return n

    builders = dict(diffuse=diffuse, glossy=glossy, mix=mix, emission=emission,
                    principled=principled, metal=metal, textured=textured, checker=checker)
    for name, build in builders.items():
        assign(node_material(name, build))
    s, warnings = export()
    assert warnings == []
    row = {str(n): i for i, n in enumerate(s.mat_names)}
    d = row["diffuse"]
    np.testing.assert_allclose(s.mat_diffuse[d], [0.2, 0.4, 0.6], rtol=1e-5)
    assert s.mat_specular_weight[d] == 0 and s.mat_diffuse_tex[d] == -1
    g = row["glossy"]
    assert s.mat_specular_weight[g] == 1 and s.mat_roughness[g] == pytest.approx(0.3)
    np.testing.assert_allclose(s.mat_specular[g], [0.9, 0.8, 0.7], rtol=1e-5)
    m = row["mix"]
    assert s.mat_specular_weight[m] == pytest.approx(0.25)
    np.testing.assert_allclose(s.mat_diffuse[m], [0.2, 0.4, 0.6], rtol=1e-5)
    np.testing.assert_allclose(s.mat_specular[m], [0.9, 0.8, 0.7], rtol=1e-5)
    e = row["emission"]
    np.testing.assert_allclose(s.mat_emission[e], [3.0, 1.5, 0.0], rtol=1e-6)
    p = row["principled"]
    assert s.mat_specular_weight[p] == pytest.approx(0.04, rel=1e-4)   # F0 of IOR 1.5
    np.testing.assert_allclose(s.mat_diffuse[p], [0.5, 0.25, 0.1], rtol=1e-5)
    np.testing.assert_allclose(s.mat_specular[p], 1.0, rtol=1e-5)
    assert s.mat_roughness[p] == pytest.approx(0.4)
    mt = row["metal"]
    assert s.mat_specular_weight[mt] == pytest.approx(1.0)
    np.testing.assert_allclose(s.mat_specular[mt], [0.5, 0.25, 0.1], rtol=1e-5)
    t = s.mat_diffuse_tex[row["textured"]]
    assert t >= 0
    srgb = np.round(texels[::-1, :, :3] * 255) / 255           # 8-bit storage; row 0 = bottom
    linear = np.where(srgb <= 0.04045, srgb / 12.92, ((srgb + 0.055) / 1.055) ** 2.4)
    np.testing.assert_allclose(s.texture(t), linear, atol=1e-5)
    c = s.texture(s.mat_diffuse_tex[row["checker"]])
    n = c.shape[0]
    # Blender's checker at uv (u, v): Color1 when floor(4u) and floor(4v) differ in parity
    assert np.allclose(c[n - 1, 0], [0, 0, 1]) and np.allclose(c[n - 1, n // 4 + 1], [1, 0, 0])
    assert {tuple(v) for v in c.reshape(-1, 3)} == {(1.0, 0.0, 0.0), (0.0, 0.0, 1.0)}


def test_triangulation_and_material_slots_match_blender(factory_scene):
    cube = bpy.data.objects["Cube"]
    red, blue = bpy.data.materials.new("Red"), bpy.data.materials.new("Blue")
    cube.data.materials.clear()
    cube.data.materials.append(red)
    cube.data.materials.append(blue)
    for poly in cube.data.polygons:
        poly.material_index = poly.index % 2
    bpy.ops.mesh.primitive_circle_add(vertices=7, fill_type="NGON", location=(3, 0, 0))
    ngon = bpy.context.active_object
    s, _ = export()
    names = list(s.object_names)
    for ob in (cube, ngon):
        me = ob.evaluated_get(bpy.context.evaluated_depsgraph_get()).to_mesh()
        me.calc_loop_triangles()
        want = np.array([lt.vertices[:] for lt in me.loop_triangles])
        rows = s.tri_object == names.index(ob.name)
        got = s.tri_vertices[rows]
        np.testing.assert_array_equal(got - got.min(), want)
        if ob is cube:
            want_mat = [(red, blue)[lt.material_index].name for lt in me.loop_triangles]
            assert [str(s.mat_names[m]) for m in s.tri_material[rows]] == want_mat


def test_camera_and_light_motion_match_blender(factory_scene):
    scene = factory_scene
    cam, light = scene.camera, bpy.data.objects["Light"]
    for ob, dx in ((cam, 1.0), (light, -2.0)):
        ob.keyframe_insert("location", frame=1)
        ob.location.x += dx
        ob.keyframe_insert("location", frame=2)
        make_linear(ob)
    scene.render.use_motion_blur = True
    scene.render.motion_blur_shutter = 1.0
    scene.frame_set(1)
    s, _ = export()
    frames = [0.5, 1.0, 1.5]                       # CENTER, shutter 1 frame
    cam_mats = []
    for t in frames:
        scene.frame_set(int(math.floor(t)), subframe=t - math.floor(t))
        cam_mats.append((ortho(cam.matrix_world), ortho(light.matrix_world)))
    scene.frame_set(1)
    np.testing.assert_allclose(s.cam_xform, [c for c, _ in cam_mats], atol=1e-6)
    np.testing.assert_allclose(s.light_xform[0], [lt for _, lt in cam_mats], atol=1e-6)
    assert s.cam_xform[0, 0, 3] != s.cam_xform[2, 0, 3]


def test_world_colour_and_environment_texture(factory_scene):
    world = factory_scene.world
    tree = world.node_tree
    background = next(n for n in tree.nodes if n.bl_idname == "ShaderNodeBackground")
    background.inputs["Color"].default_value = (0.1, 0.2, 0.3, 1)
    background.inputs["Strength"].default_value = 2.0
    s, _ = export()
    np.testing.assert_allclose(s.world_color, [0.2, 0.4, 0.6], rtol=1e-6)
    assert s.world_tex == -1
    image = bpy.data.images.new("Env", 8, 4, float_buffer=True)
    texels = np.random.default_rng(2).random((4, 8, 4)).astype(np.float32)
    image.pixels.foreach_set(texels.ravel())
    env = tree.nodes.new("ShaderNodeTexEnvironment")
    env.image = image
    tree.links.new(env.outputs["Color"], background.inputs["Color"])
    s, warnings = export()
    assert warnings == []
    np.testing.assert_allclose(s.world_color, 2.0)
    np.testing.assert_allclose(s.texture(s.world_tex), texels[::-1, :, :3], rtol=1e-6)  # float: linear


def test_shutter_curve_is_read_from_its_points(factory_scene):
    scene = factory_scene
    cube = bpy.data.objects["Cube"]
    cube.keyframe_insert("location", frame=1)
    cube.location.x += 1.0
    cube.keyframe_insert("location", frame=2)
    scene.render.use_motion_blur = True
    curve = scene.render.motion_blur_shutter_curve.curves[0]
    assert len(curve.points) == 3                  # Blender's default: (0, 1), (0.5, 1), (1, 1)
    curve.points[0].location = (0.0, 0.0)
    curve.points[1].location = (0.25, 1.0)
    curve.points[2].location = (1.0, 0.0)
    peak = curve.points[1]
    for p in curve.points:
        p.handle_type = "VECTOR"
    s, _ = export()
    t = np.linspace(0, 1, len(s.shutter_curve))
    np.testing.assert_allclose(s.shutter_curve, np.interp(t, [0, 0.25, 1], [0, 1, 0]), atol=1e-6)
    assert peak.location[0] == pytest.approx(0.25)

"""The committed sample scenes: regenerated identically in structure by make_samples.py, open
without warnings, use only supported shader nodes, and have the camera and motion set-up that
``make_samples.CLAIMS`` states."""
import importlib.util
import math
import subprocess
import sys
import warnings

import bpy
import pytest

from scripts.blender_dev import ROOT

SAMPLES = ROOT / "sample_blends"
_spec = importlib.util.spec_from_file_location("make_samples", SAMPLES / "make_samples.py")
make_samples = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(make_samples)
NAMES = sorted(make_samples.CLAIMS)


def _r(x):
    """Round floats (and float sequences) so structural comparison ignores float noise."""
    if isinstance(x, float):
        return round(x, 5)
    if hasattr(x, "__len__") and not isinstance(x, str):
        return tuple(_r(v) for v in x)
    return x


def _open(path):
    bpy.ops.wm.open_mainfile(filepath=str(path), load_ui=False)
    return bpy.context.scene


def _keyframes(obj):
    anim = obj.animation_data
    if anim is None or anim.action is None:
        return ()
    from bpy_extras import anim_utils
    bag = anim_utils.action_get_channelbag_for_slot(anim.action, anim.action_slot)
    return tuple((fc.data_path, fc.array_index, fc.extrapolation,
                  tuple((_r(tuple(k.co)), k.interpolation) for k in fc.keyframe_points))
                 for fc in bag.fcurves)


def _structure():
    """A comparable description of the open file: objects, meshes, materials, images, camera,
    world, render settings and custom properties."""
    scene = bpy.context.scene
    r, c = scene.render, scene.cycles
    objects = []
    for ob in sorted(bpy.data.objects, key=lambda o: o.name):
        entry = [ob.name, ob.type, _r(tuple(ob.matrix_world.col[3])), _r(tuple(ob.scale)),
                 tuple(s.material.name if s.material else None for s in ob.material_slots), _keyframes(ob)]
        if ob.type == "MESH":
            me = ob.data
            entry += [len(me.vertices), len(me.polygons), tuple(uv.name for uv in me.uv_layers)]
        elif ob.type == "CAMERA":
            cam = ob.data
            entry += [_r(cam.lens), cam.dof.use_dof, _r(cam.dof.aperture_fstop), _r(cam.dof.focus_distance)]
        elif ob.type == "LIGHT":
            lt = ob.data
            entry += [lt.type, _r(lt.energy), getattr(lt, "shape", None), _r(getattr(lt, "size", 0.0))]
        objects.append(tuple(entry))
    materials = []
    for mat in sorted(bpy.data.materials, key=lambda m: m.name):
        nt = mat.node_tree
        nodes = tuple(sorted(n.bl_idname for n in nt.nodes))
        links = tuple(sorted((lk.from_node.bl_idname, lk.from_socket.identifier,
                              lk.to_node.bl_idname, lk.to_socket.identifier) for lk in nt.links))
        materials.append((mat.name, nodes, links))
    images = tuple(sorted((im.name, tuple(im.size), im.packed_file is not None) for im in bpy.data.images))
    world = scene.world
    return dict(
        scene=scene.name, camera=scene.camera.name if scene.camera else None,
        objects=objects, materials=materials, images=images,
        world=(_r(tuple(world.color)), tuple(sorted(n.bl_idname for n in world.node_tree.nodes))) if world else None,
        render=(r.engine, r.resolution_x, r.resolution_y, r.resolution_percentage, r.use_motion_blur,
                _r(r.motion_blur_shutter), r.motion_blur_position, scene.frame_current,
                c.max_bounces, c.use_denoising, c.pixel_filter_type, _r(c.filter_width)),
        props=tuple(sorted((k, str(scene[k])) for k in scene.keys() if k.startswith("covblur"))),
    )


@pytest.fixture(scope="module")
def regenerated(tmp_path_factory):
    """The scenes rebuilt by running make_samples.py in a fresh process."""
    out = tmp_path_factory.mktemp("samples")
    subprocess.run([sys.executable, str(SAMPLES / "make_samples.py"), "--out", str(out)],
                   check=True, capture_output=True, timeout=120)
    _open(SAMPLES / "still_pinhole.blend")
    bpy.context.scene.cycles.samples  # initialise Cycles once, before any output is inspected
    return out


def test_committed_files_are_exactly_the_claimed_scenes():
    assert sorted(p.stem for p in SAMPLES.glob("*.blend")) == NAMES


@pytest.mark.parametrize("name", NAMES)
def test_regenerated_identically_in_structure(name, regenerated):
    _open(SAMPLES / f"{name}.blend")
    committed = _structure()
    _open(regenerated / f"{name}.blend")
    assert _structure() == committed


@pytest.mark.parametrize("name", NAMES)
def test_opens_without_warnings_and_is_small(name, regenerated, capfd):
    path = SAMPLES / f"{name}.blend"
    assert path.stat().st_size < 1024 * 1024
    capfd.readouterr()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        _open(path)
        _structure()
    out, err = capfd.readouterr()
    lines = [ln for ln in (out + err).splitlines() if ln.strip()]
    bad = [ln for ln in lines if any(w in ln.lower() for w in ("warning", "error", "not found", "missing"))]
    assert not bad, bad
    assert all(im.packed_file is not None for im in bpy.data.images)


@pytest.mark.parametrize("name", NAMES)
def test_materials_use_only_supported_nodes(name):
    _open(SAMPLES / f"{name}.blend")
    for mat in bpy.data.materials:
        kinds = {n.bl_idname for n in mat.node_tree.nodes}
        assert kinds <= make_samples.SUPPORTED_NODES, (mat.name, kinds - make_samples.SUPPORTED_NODES)
        out = [n for n in mat.node_tree.nodes if n.bl_idname == "ShaderNodeOutputMaterial"]
        assert len(out) == 1 and out[0].inputs["Surface"].is_linked, mat.name
    for ob in bpy.data.objects:
        if ob.type == "MESH":
            assert ob.material_slots and all(s.material for s in ob.material_slots), ob.name
    world = bpy.context.scene.world
    assert {n.bl_idname for n in world.node_tree.nodes} == {"ShaderNodeBackground", "ShaderNodeOutputWorld"}


def _matrices(scene, frame, subframe):
    scene.frame_set(frame, subframe=subframe)
    return {ob.name: [tuple(row) for row in ob.matrix_world] for ob in bpy.data.objects}


@pytest.mark.parametrize("name", NAMES)
def test_camera_and_motion_settings_as_claimed(name):
    claims = make_samples.CLAIMS[name]
    scene = _open(SAMPLES / f"{name}.blend")
    r = scene.render
    assert (r.resolution_x, r.resolution_y, r.resolution_percentage) == (*make_samples.RESOLUTION, 100)
    assert scene.frame_current == 1
    assert r.engine == "CYCLES"  # documented: the loaders switch to COVBLUR after opening
    assert scene.cycles.max_bounces == 0 and not scene.cycles.use_denoising
    assert r.use_motion_blur == claims["motion_blur"]
    assert math.isclose(r.motion_blur_shutter, make_samples.SHUTTER)
    cam = scene.camera.data
    assert cam.dof.use_dof == claims["dof"]
    if claims["dof"]:
        assert math.isclose(cam.dof.aperture_fstop, claims["fstop"], rel_tol=1e-6)
        assert cam.dof.focus_distance > 0
    alt = claims.get("alt_camera")
    assert scene.get("covblur_alt_camera") == (alt[0] if alt else None)
    if alt:
        other = bpy.data.objects[alt[0]]
        assert other.type == "CAMERA" and other.data.dof.use_dof
        assert math.isclose(other.data.dof.aperture_fstop, alt[1], rel_tol=1e-6)
        assert other.matrix_world == scene.camera.matrix_world
        assert math.isclose(other.data.dof.focus_distance, cam.dof.focus_distance)
    world = tuple(scene.world.color)
    assert (max(world) > 0) == claims["world"]
    # Shutter edges of frame 1 (centred, 0.5 frames): the moving objects move, the rest is still.
    opening = _matrices(scene, 0, 0.75)
    closing = _matrices(scene, 1, 0.25)
    moved = sorted(n for n in opening if opening[n] != closing[n])
    assert moved == sorted(claims["moving"])
    for n in claims["moving"]:
        for data_path, _, extrapolation, keys in _keyframes(bpy.data.objects[n]):
            assert extrapolation == "LINEAR" and all(interp == "LINEAR" for _, interp in keys), (n, data_path)


@pytest.mark.parametrize("name", NAMES)
def test_exports_without_warnings_with_the_claimed_dimensions(name, covblur_enabled):
    import importlib
    export = importlib.import_module(f"{covblur_enabled}.covblur_addon.export")
    _open(SAMPLES / f"{name}.blend")
    claims = make_samples.CLAIMS[name]
    cameras = [bpy.context.scene.camera.name] + ([claims["alt_camera"][0]] if claims.get("alt_camera") else [])
    for cam in cameras:
        bpy.context.scene.camera = bpy.data.objects[cam]
        scene, warnings_ = export.export_scene(bpy.context.evaluated_depsgraph_get())
        assert warnings_ == []
        assert scene.has_lens == claims["dof"] and scene.has_motion == bool(claims["moving"])
        assert tuple(scene.resolution) == make_samples.RESOLUTION
        assert scene.n_triangles > 0 and len(scene.light_type) + int(claims["world"]) >= 1

"""The engine through ``bpy.ops.render.render()``: a finite image and the passes, equal to what
``core`` computes for the exported scene; border renders, animation, error reports, and a render
leaves the frame and the .blend unchanged."""
import hashlib
import importlib
import math

import bpy
import numpy as np
import OpenEXR
import pytest

import core
from scripts.blender_dev import MODULE, write_multilayer_exr

W, H = 32, 18


def read_exr(path):
    """{'<Pass>.<channel>': (H, W) float32} of a Blender multilayer EXR (any number of parts);
    OpenEXR groups RGB(A) channels: 'Combined' (H, W, 4), colour passes '<Pass>' (H, W, 3)."""
    out = {}
    with OpenEXR.File(str(path)) as f:
        for part in f.parts:
            for name, ch in part.channels.items():
                out[name.split(".", 1)[1] if name.count(".") >= 1 else name] = np.array(ch.pixels)
    return out


def setup_render(scene, tmp_path, name="out", mode="UNIFORM"):
    scene.render.engine = "COVBLUR"
    scene.render.resolution_x, scene.render.resolution_y = W, H
    scene.render.resolution_percentage = 100
    scene.covblur.mode = mode
    scene.covblur.samples = 4
    scene.covblur.seed = 3
    vl = scene.view_layers[0]
    vl.use_pass_z = vl.use_pass_vector = vl.use_pass_normal = vl.use_pass_diffuse_color = True
    write_multilayer_exr(scene, tmp_path / name)
    return tmp_path / f"{name}.exr"


def core_reference(scene, region=None):
    """What core renders for the exported current scene, with the settings the engine uses."""
    addon = importlib.import_module(MODULE + ".covblur_addon")
    depsgraph = bpy.context.evaluated_depsgraph_get()
    depsgraph.update()
    exported, _ = addon.export.export_scene(depsgraph)
    s = addon.properties.render_settings(scene, region)
    settings = core.RenderSettings(**{f: getattr(s, f) for f in s.__dataclass_fields__})
    return core.render(exported, settings)


def test_f12_render_gives_the_core_image_and_passes(factory_scene, tmp_path):
    scene = factory_scene
    path = setup_render(scene, tmp_path)
    bpy.ops.render.render(write_still=True)
    exr = read_exr(path)
    image = exr["Combined"]
    assert image.shape == (H, W, 4) and np.all(np.isfinite(image))
    assert 0.01 < float(image[..., :3].mean()) < 10.0           # lit cube on black: plausible
    ref = core_reference(scene)
    np.testing.assert_allclose(image, ref.image, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(exr["Depth.Z"], ref.passes["Depth"][..., 0], rtol=1e-5)
    for letter, c in zip("XYZW", range(4)):
        np.testing.assert_allclose(exr[f"Vector.{letter}"], ref.passes["Vector"][..., c], atol=1e-5)
    for letter, c in zip("XYZ", range(3)):
        np.testing.assert_allclose(exr[f"Normal.{letter}"], ref.passes["Normal"][..., c], atol=1e-5)
    np.testing.assert_allclose(exr["DiffCol"], ref.passes["Albedo"], atol=1e-5)  # RGB: one array
    assert exr["Depth.Z"].min() < 20 < exr["Depth.Z"].max()       # the cube, and misses


@pytest.mark.parametrize("crop", [False, True])
def test_border_render_fills_only_the_region(factory_scene, tmp_path, crop):
    scene = factory_scene
    path = setup_render(scene, tmp_path)
    r = scene.render
    r.use_border, r.use_crop_to_border = True, crop
    # Blender truncates fraction * size: x 0.5 .. 24.6 -> 0 .. 24, y (from the bottom) 9.9 .. 17.8 -> 9 .. 17
    r.border_min_x, r.border_max_x, r.border_min_y, r.border_max_y = 0.016, 0.77, 0.55, 0.99
    bpy.ops.render.render(write_still=True)
    image = read_exr(path)["Combined"]
    x0, x1, y0, y1 = 0, 24, 1, 9                  # rows from the top
    ref = core_reference(scene, region=(x0, y0, x1, y1))
    if crop:
        np.testing.assert_allclose(image, ref.image[y0:y1, x0:x1], rtol=1e-5, atol=1e-6)
        return
    np.testing.assert_allclose(image[y0:y1, x0:x1], ref.image[y0:y1, x0:x1], rtol=1e-5, atol=1e-6)
    outside = np.ones((H, W), bool)
    outside[y0:y1, x0:x1] = False
    assert np.all(image[outside] == 0)
    assert image[y0:y1, x0:x1, 3].min() > 0


def test_animation_render_writes_every_frame(factory_scene, tmp_path):
    scene = factory_scene
    setup_render(scene, tmp_path, name="frame_####")
    scene.frame_start, scene.frame_end = 1, 2
    cube = bpy.data.objects["Cube"]
    cube.keyframe_insert("location", frame=1)
    cube.location.x += 1.0
    cube.keyframe_insert("location", frame=2)
    bpy.ops.render.render(animation=True)
    frames = [read_exr(tmp_path / f"frame_{i:04d}.exr")["Combined"] for i in (1, 2)]
    assert all(np.all(np.isfinite(f)) for f in frames)
    assert not np.allclose(frames[0], frames[1])                  # the cube moved


def test_render_leaves_frame_and_blend_unchanged(factory_scene, tmp_path):
    scene = factory_scene
    setup_render(scene, tmp_path)
    cube = bpy.data.objects["Cube"]
    cube.keyframe_insert("location", frame=1)
    cube.location.x += 1.0
    cube.keyframe_insert("location", frame=3)
    scene.render.use_motion_blur = True
    scene.frame_set(2, subframe=0.25)
    bpy.ops.render.render()                 # the first render creates the 'Render Result' image
    before, after = tmp_path / "before.blend", tmp_path / "after.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(before), copy=True, compress=False)
    bpy.ops.render.render()
    bpy.ops.wm.save_as_mainfile(filepath=str(after), copy=True, compress=False)
    assert (scene.frame_current, scene.frame_subframe) == (2, pytest.approx(0.25))
    assert hashlib.sha256(before.read_bytes()).digest() == hashlib.sha256(after.read_bytes()).digest()


def test_errors_fail_the_render_visibly(factory_scene, tmp_path, monkeypatch):
    scene = factory_scene
    setup_render(scene, tmp_path)
    engine = importlib.import_module(MODULE + ".covblur_addon.engine")

    def broken_export(*args, **kwargs):
        raise ValueError("exporter exploded")

    monkeypatch.setattr(engine, "export_scene", broken_export)
    with pytest.raises(RuntimeError, match="covblur: ValueError: exporter exploded"):
        bpy.ops.render.render(write_still=True)
    assert not (tmp_path / "out.exr").exists()          # no blank image passed off as a render


def test_a_missing_native_dependency_is_reported_by_name(factory_scene, tmp_path, monkeypatch):
    setup_render(factory_scene, tmp_path)
    engine = importlib.import_module(MODULE + ".covblur_addon.engine")

    def render_without_embreex(*args, **kwargs):
        raise ModuleNotFoundError("No module named 'embreex'", name="embreex")

    monkeypatch.setattr(engine, "core", type("core", (), {"render": staticmethod(render_without_embreex)}))
    with pytest.raises(RuntimeError, match="cannot load 'embreex': install the covblur zip"):
        bpy.ops.render.render(write_still=True)
    assert not (tmp_path / "out.exr").exists()


def test_motion_blur_render_is_finite_and_blurred(factory_scene, tmp_path):
    scene = factory_scene
    path = setup_render(scene, tmp_path)
    scene.world = None                                  # black background
    cube = bpy.data.objects["Cube"]
    cube.keyframe_insert("location", frame=1)
    cube.location.x += 2.0
    cube.keyframe_insert("location", frame=2)
    bpy.ops.render.render(write_still=True)
    sharp = read_exr(path)["Combined"]
    scene.render.use_motion_blur = True
    scene.render.motion_blur_shutter = 1.0
    bpy.ops.render.render(write_still=True)
    blurred = read_exr(path)["Combined"]
    assert np.all(np.isfinite(blurred))
    ref = core_reference(scene)
    np.testing.assert_allclose(blurred, ref.image, rtol=1e-5, atol=1e-6)
    # motion smears the cube over more pixels, each dimmer
    lit = lambda img: int(np.sum(img[..., :3].sum(axis=-1) > 1e-3))  # noqa: E731
    assert lit(blurred) > lit(sharp) * 1.2
    assert math.isclose(scene.frame_subframe, 0.0)


def test_adaptive_render_writes_the_covariance_passes(factory_scene, tmp_path):
    scene = factory_scene
    path = setup_render(scene, tmp_path, mode="ADAPTIVE")
    scene.camera.data.dof.use_dof = True
    scene.camera.data.dof.aperture_fstop = 0.5
    scene.view_layers[0].covblur.use_pass_covariance = True
    bpy.ops.render.render(write_still=True)
    exr = read_exr(path)
    ref = core_reference(scene)
    np.testing.assert_allclose(exr["Combined"], ref.image, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(exr["SampleDensity.X"], ref.passes["SampleDensity"][..., 0], rtol=1e-6)
    for letter, c in zip("XYZ", range(3)):
        np.testing.assert_allclose(exr[f"Filter.{letter}"], ref.passes["Filter"][..., c], rtol=1e-5)
    cov = np.stack([exr[f"Covariance{i // 4}.{'ABCDEFGHIJKLMNO'[i]}"] for i in range(15)], axis=-1)
    np.testing.assert_allclose(cov, ref.passes["Covariance"], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(exr["Confluence.X"], ref.passes["Confluence"][..., 0])
    assert np.all(np.isfinite(exr["Combined"])) and exr["SampleDensity.X"].min() >= 1

    scene.covblur.debug_show_filters = True          # Debug: the image shows the filters
    bpy.ops.render.render(write_still=True)
    shown = read_exr(path)["Combined"]
    window = scene.covblur.filter_window
    np.testing.assert_allclose(shown[..., 0], np.clip(ref.passes["Filter"][..., 0] / window, 0, 1), atol=1e-6)
    np.testing.assert_allclose(shown[..., 1], np.clip(ref.passes["Filter"][..., 1] / window, 0, 1), atol=1e-6)


def test_uniform_mode_registers_no_adaptive_passes(factory_scene, tmp_path):
    scene = factory_scene
    path = setup_render(scene, tmp_path, mode="UNIFORM")
    bpy.ops.render.render(write_still=True)
    names = {k.split(".")[0] for k in read_exr(path)}
    assert {"Combined", "Depth", "Vector", "Normal", "DiffCol"} <= names
    assert not names & {"SampleDensity", "Filter", "Confluence", "Covariance0"}


HEADLESS = """
import os, sys, tempfile
os.environ["BLENDER_USER_RESOURCES"] = tempfile.mkdtemp()
sys.path.insert(0, sys.argv[1])
import bpy
from scripts.blender_dev import enable_from_source
enable_from_source()
bpy.ops.wm.open_mainfile(filepath=sys.argv[2], load_ui=False)
enable_from_source()
bpy.context.scene.render.filepath = sys.argv[3]
bpy.ops.render.render(write_still=True)
"""


def test_a_python_script_in_another_process_renders_the_same_image(factory_scene, tmp_path):
    import subprocess
    import sys

    from scripts.blender_dev import ROOT
    scene = factory_scene
    path = setup_render(scene, tmp_path, name="here")
    blend = tmp_path / "scene.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend), copy=True)
    bpy.ops.render.render(write_still=True)
    run = subprocess.run([sys.executable, "-c", HEADLESS, str(ROOT), str(blend), str(tmp_path / "there")],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr[-2000:]
    np.testing.assert_array_equal(read_exr(tmp_path / "there.exr")["Combined"], read_exr(path)["Combined"])


def test_progress_cancel_and_a_cancelled_result_reach_blender(factory_scene, tmp_path, monkeypatch):
    from types import SimpleNamespace
    scene = factory_scene
    path = setup_render(scene, tmp_path)
    engine = importlib.import_module(MODULE + ".covblur_addon.engine")
    seen = {}

    def fake_render(exported, settings, progress, cancel):
        progress("sampling", 0.5)                        # update_progress / update_stats accept it
        seen["cancel"] = cancel()                        # test_break (False in background mode)
        image = np.zeros((H, W, 4), np.float32)
        image[: H // 2] = (1.0, 0.5, 0.25, 1.0)          # the half done before the stop
        return core.Result(image=image, passes={}, cancelled=True, warnings=["stopped early"])

    monkeypatch.setattr(engine, "core", SimpleNamespace(render=fake_render))
    bpy.ops.render.render(write_still=True)
    assert seen["cancel"] is False
    out = read_exr(path)["Combined"]
    np.testing.assert_array_equal(out[: H // 2], np.broadcast_to([1.0, 0.5, 0.25, 1.0], (H // 2, W, 4)))
    assert np.all(out[H // 2:] == 0)


def test_every_view_layer_is_rendered(factory_scene, tmp_path):
    scene = factory_scene
    path = setup_render(scene, tmp_path)
    second = scene.view_layers.new("Second")
    second.use_pass_z = True
    second.layer_collection.children["Collection"].exclude = True   # no cube on this layer
    bpy.ops.render.render(write_still=True)
    layers = {}
    with OpenEXR.File(str(path)) as f:
        for part in f.parts:
            for name, ch in part.channels.items():
                layers[name] = np.array(ch.pixels)
    first, other = layers["ViewLayer.Combined"], layers["Second.Combined"]
    assert np.all(np.isfinite(other)) and "Second.Depth.Z" in layers
    assert first[..., :3].max() > 0.1 and not np.allclose(first, other)
    assert layers["Second.Depth.Z"].min() > 20            # nothing hit on the second layer

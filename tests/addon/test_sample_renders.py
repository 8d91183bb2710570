"""Each committed sample scene renders through ``bpy.ops.render.render()`` with the engine at a
tiny resolution: a finite, plausible image whose passes are present and equal what ``core``
computes for the exported scene."""
import bpy
import numpy as np
import pytest

from scripts.blender_dev import ROOT, enable_from_source, write_multilayer_exr

from .test_engine import core_reference, read_exr

NAMES = sorted(p.stem for p in (ROOT / "sample_blends").glob("*.blend"))


def test_there_are_sample_scenes():
    assert len(NAMES) >= 5, NAMES


@pytest.mark.parametrize("mode", ["UNIFORM", "ADAPTIVE"])
@pytest.mark.parametrize("name", NAMES)
def test_sample_scene_renders_like_core(name, mode, covblur_enabled, tmp_path):
    bpy.ops.wm.open_mainfile(filepath=str(ROOT / "sample_blends" / f"{name}.blend"), load_ui=False)
    enable_from_source()
    scene = bpy.context.scene
    scene.render.engine = "COVBLUR"
    scene.render.resolution_percentage = 10
    scene.covblur.mode, scene.covblur.samples = mode, 2
    vl = bpy.context.view_layer
    vl.use_pass_z = vl.use_pass_vector = True
    write_multilayer_exr(scene, tmp_path / name)
    bpy.ops.render.render(write_still=True)
    exr = read_exr(tmp_path / f"{name}.exr")
    image = exr["Combined"]
    w = scene.render.resolution_x * scene.render.resolution_percentage // 100
    h = scene.render.resolution_y * scene.render.resolution_percentage // 100
    assert image.shape == (h, w, 4) and np.all(np.isfinite(image))
    assert image[..., :3].max() > 0.01 and image[..., :3].mean() < 100  # lit, not blown out
    assert {"Depth.Z", "Vector.X", "Vector.Y", "Vector.Z", "Vector.W"} <= set(exr)
    ref = core_reference(scene)
    np.testing.assert_allclose(image, ref.image, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(exr["Depth.Z"], ref.passes["Depth"][..., 0], rtol=1e-5)
    np.testing.assert_allclose(exr["Vector.X"], ref.passes["Vector"][..., 0], atol=1e-4)
    if mode == "ADAPTIVE":
        np.testing.assert_allclose(exr["SampleDensity.X"], ref.passes["SampleDensity"][..., 0])
        assert exr["SampleDensity.X"].min() >= 1 and {"Filter.X", "Confluence.X"} <= set(exr)

"""Unsupported content (a volume, hair curves, an unknown shader node, a missing image file)
gives a warning in the render report naming it, and the render still completes."""
import importlib

import bpy
import numpy as np
import pytest

from scripts.blender_dev import MODULE

from .test_engine import read_exr, setup_render


def material_with(name, build):
    mat = bpy.data.materials.new(name)
    if mat.node_tree is None:
        mat.use_nodes = True
    tree = mat.node_tree
    tree.nodes.clear()
    out = tree.nodes.new("ShaderNodeOutputMaterial")
    tree.links.new(build(tree).outputs[0], out.inputs["Surface"])
    return mat


def plane_with(mat, x):
    bpy.ops.mesh.primitive_plane_add(size=0.5, location=(x, 0, 1.2))
    bpy.context.active_object.data.materials.append(mat)


def unsupported_scene():
    """The factory scene plus one example of each unsupported thing; returns the expected
    (fragments of) warnings."""
    bpy.ops.object.volume_add(location=(0, 0, 2))
    volume = bpy.context.active_object
    hair = bpy.data.objects.new("Hair", bpy.data.hair_curves.new("HairData"))
    bpy.context.scene.collection.objects.link(hair)

    def toon(tree):
        node = tree.nodes.new("ShaderNodeBsdfToon")
        node.name = "MyToon"
        return node

    missing = bpy.data.images.new("Missing", 4, 4)
    missing.source = "FILE"
    missing.filepath = "//no/such/file.png"
    missing.reload()

    def textured(tree):
        diffuse = tree.nodes.new("ShaderNodeBsdfDiffuse")
        tex = tree.nodes.new("ShaderNodeTexImage")
        tex.image = missing
        tree.links.new(tex.outputs["Color"], diffuse.inputs["Color"])
        return diffuse

    plane_with(material_with("ToonMat", toon), -0.6)
    plane_with(material_with("MissingMat", textured), 0.6)
    return [f"'{volume.name}': volume", "'Hair': hair curves",
            "material 'ToonMat': node 'MyToon' (ShaderNodeBsdfToon) is not supported, grey used",
            "material 'MissingMat': image 'Missing'"]


def test_unsupported_content_warns_and_still_renders(factory_scene, tmp_path, capfd):
    scene = factory_scene
    path = setup_render(scene, tmp_path)
    expected = unsupported_scene()
    capfd.readouterr()
    bpy.ops.render.render(write_still=True)
    report = capfd.readouterr()
    text = report.out + report.err
    for fragment in expected:
        assert f"Warning: covblur: {fragment}" in text, fragment
    image = read_exr(path)["Combined"]
    assert np.all(np.isfinite(image)) and image[..., :3].max() > 0


def test_fallbacks_are_grey_in_the_exported_scene(factory_scene):
    unsupported_scene()
    exp = importlib.import_module(MODULE + ".covblur_addon.export")
    depsgraph = bpy.context.evaluated_depsgraph_get()
    depsgraph.update()
    s, warnings = exp.export_scene(depsgraph)
    names = list(s.mat_names)
    for name in ("ToonMat", "MissingMat"):
        i = names.index(name)
        np.testing.assert_allclose(s.mat_diffuse[i], 0.5)
        assert s.mat_diffuse_tex[i] == -1 and s.mat_specular_weight[i] == 0
    assert "Hair" not in s.object_names and len(warnings) == 4
    assert s.tex_shape.shape == (0, 2)           # the missing image added no texture


@pytest.mark.parametrize("node_type,socket", [("ShaderNodeMath", "Roughness"),
                                              ("ShaderNodeRGB", "Base Color")])
def test_linked_inputs_from_other_nodes_warn(factory_scene, node_type, socket):
    def principled(tree):
        node = tree.nodes.new("ShaderNodeBsdfPrincipled")
        src = tree.nodes.new(node_type)
        src.name = "Driver"
        tree.links.new(src.outputs[0], node.inputs[socket])
        return node

    plane_with(material_with("Linked", principled), 0.0)
    exp = importlib.import_module(MODULE + ".covblur_addon.export")
    depsgraph = bpy.context.evaluated_depsgraph_get()
    depsgraph.update()
    _, warnings = exp.export_scene(depsgraph)
    assert any(f"material 'Linked': node 'Driver' ({node_type})" in w and socket in w for w in warnings)


@pytest.mark.parametrize("mode", ["UNIFORM", "ADAPTIVE"])
def test_a_scene_with_nothing_but_a_camera_renders_the_world(factory_scene, tmp_path, mode):
    scene = factory_scene
    for name in ("Cube", "Light"):
        bpy.data.objects.remove(bpy.data.objects[name])
    path = setup_render(scene, tmp_path, mode=mode)
    scene.render.use_motion_blur = True
    bpy.ops.render.render(write_still=True)
    image = read_exr(path)["Combined"]
    world = np.array(scene.world.node_tree.nodes["Background"].inputs["Color"].default_value[:3])
    np.testing.assert_allclose(image[..., :3], np.broadcast_to(world, image[..., :3].shape), rtol=1e-4)

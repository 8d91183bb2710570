import bpy
import pytest


def test_engine_is_a_choice_of_render_engine(factory_scene):
    factory_scene.render.engine = "COVBLUR"
    assert factory_scene.render.engine == "COVBLUR"
    with pytest.raises(TypeError):  # the enum is checked: only registered engines are accepted
        factory_scene.render.engine = "NOT_AN_ENGINE"
    assert "COVBLUR" in {cls.bl_idname for cls in bpy.types.RenderEngine.__subclasses__()
                         if hasattr(cls, "bl_idname")}

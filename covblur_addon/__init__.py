"""Everything that imports bpy: the render engine, scene export, properties, UI and passes."""
import bpy

from . import engine, properties, ui


def register():
    properties.register()
    bpy.utils.register_class(engine.CovblurRenderEngine)
    ui.register()


def unregister():
    ui.unregister()
    bpy.utils.unregister_class(engine.CovblurRenderEngine)
    properties.unregister()

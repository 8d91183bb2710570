"""Everything that imports bpy: the render engine, scene export, properties, UI and passes."""
import bpy

from . import engine

_classes = (engine.CovblurRenderEngine,)


def register():
    for cls in _classes:
        bpy.utils.register_class(cls)


def unregister():
    for cls in reversed(_classes):
        bpy.utils.unregister_class(cls)

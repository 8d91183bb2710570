"""The bridge between Blender's RenderEngine API and ``core.render``."""
import bpy


class CovblurRenderEngine(bpy.types.RenderEngine):
    bl_idname = "COVBLUR"
    bl_label = "covblur"
    bl_use_postprocess = True

    def render(self, depsgraph):
        self.report({"ERROR"}, "covblur: rendering is not implemented yet")

"""covblur's panels (drawing only) and the Blender panels it reuses.

covblur's own panels live in Render Properties (Sampling, Light Paths, Occlusion, Filter, Motion
Blur, Debug), Object Properties (Cycles' per-object motion settings) and View Layer Properties
(Passes). Blender's camera (lens, depth of field), light,
world, material and colour-management panels are reused by adding "COVBLUR" to their
``COMPAT_ENGINES``; unregister takes it out again.
"""
from __future__ import annotations

import bpy

ENGINE = "COVBLUR"

# Blender panels that draw settings covblur honours (names present in 4.2 to 5.0; missing ones
# are skipped).
REUSED_PANELS = (
    "RENDER_PT_color_management", "RENDER_PT_color_management_curves",
    "RENDER_PT_color_management_working_space", "RENDER_PT_color_management_advanced",
    "RENDER_PT_color_management_white_balance",
    "DATA_PT_context_camera", "DATA_PT_lens", "DATA_PT_camera", "DATA_PT_camera_dof",
    "DATA_PT_camera_dof_aperture", "DATA_PT_camera_display", "DATA_PT_camera_safe_areas",
    "DATA_PT_camera_background_image",
    "DATA_PT_context_light", "DATA_PT_EEVEE_light", "DATA_PT_spot",
    "WORLD_PT_context_world", "EEVEE_WORLD_PT_surface",
    "EEVEE_MATERIAL_PT_context_material", "EEVEE_MATERIAL_PT_surface",
    "VIEWLAYER_PT_layer",
)


class CovblurPanel:
    """Mixin: the engine check every covblur panel shares."""
    bl_space_type = "PROPERTIES"
    bl_region_type = "WINDOW"
    bl_context = "render"
    COMPAT_ENGINES = {ENGINE}

    @classmethod
    def poll(cls, context):
        return context.engine in cls.COMPAT_ENGINES

    def split_layout(self):
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        return layout


class COVBLUR_RENDER_PT_sampling(CovblurPanel, bpy.types.Panel):
    bl_label = "Sampling"

    def draw(self, context):
        s = context.scene.covblur
        col = self.split_layout().column()
        col.prop(s, "mode")
        col.prop(s, "samples")
        sub = col.column(align=True)
        sub.active = s.mode == "ADAPTIVE"
        sub.prop(s, "covariance_paths")
        sub.prop(s, "covariance_tile")
        sub.prop(s, "min_samples")
        sub.prop(s, "max_samples")
        row = col.row(heading="Time Budget")
        row.active = s.mode == "ADAPTIVE"
        row.prop(s, "use_time_budget", text="")
        sub = row.row()
        sub.active = s.use_time_budget
        sub.prop(s, "time_budget", text="")
        row = col.row(heading="Error Target")
        row.active = s.mode == "ADAPTIVE"
        row.prop(s, "use_error_target", text="")
        sub = row.row()
        sub.active = s.use_error_target
        sub.prop(s, "error_target", text="")
        row = col.row(align=True)
        row.prop(s, "seed")
        row.prop(s, "use_animated_seed", text="", icon="TIME")


class COVBLUR_RENDER_PT_light_paths(CovblurPanel, bpy.types.Panel):
    bl_label = "Light Paths"

    def draw(self, context):
        self.split_layout().prop(context.scene.covblur, "light_samples")


class COVBLUR_RENDER_PT_occlusion(CovblurPanel, bpy.types.Panel):
    bl_label = "Occlusion"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        self.split_layout().prop(context.scene.covblur, "grid_resolution")


class COVBLUR_RENDER_PT_filter(CovblurPanel, bpy.types.Panel):
    bl_label = "Filter"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        self.split_layout().prop(context.scene.covblur, "filter_window")


class COVBLUR_RENDER_PT_motion_blur(CovblurPanel, bpy.types.Panel):
    """Blender's own scene motion-blur settings (the same properties Cycles uses)."""
    bl_label = "Motion Blur"
    bl_options = {"DEFAULT_CLOSED"}

    def draw_header(self, context):
        self.layout.prop(context.scene.render, "use_motion_blur", text="")

    def draw(self, context):
        rd = context.scene.render
        col = self.split_layout().column()
        col.active = rd.use_motion_blur
        col.prop(rd, "motion_blur_position", text="Position")
        col.prop(rd, "motion_blur_shutter")


class COVBLUR_RENDER_PT_motion_blur_curve(CovblurPanel, bpy.types.Panel):
    bl_label = "Shutter Curve"
    bl_parent_id = "COVBLUR_RENDER_PT_motion_blur"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        rd = context.scene.render
        layout = self.layout
        layout.active = rd.use_motion_blur
        layout.template_curve_mapping(rd, "motion_blur_shutter_curve")


class COVBLUR_RENDER_PT_debug(CovblurPanel, bpy.types.Panel):
    bl_label = "Debug"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        s = context.scene.covblur
        col = self.split_layout().column()
        col.active = s.mode == "ADAPTIVE"
        col.prop(s, "debug_show_filters")


class COVBLUR_OBJECT_PT_motion_blur(CovblurPanel, bpy.types.Panel):
    """Cycles' per-object motion settings, which covblur honours (shown when Cycles is enabled)."""
    bl_label = "Motion Blur"
    bl_context = "object"
    bl_options = {"DEFAULT_CLOSED"}

    @classmethod
    def poll(cls, context):
        ob = context.object
        return (context.engine in cls.COMPAT_ENGINES and ob is not None and hasattr(ob, "cycles")
                and (ob.type in {"MESH", "CURVE", "SURFACE", "FONT", "META", "CAMERA", "LIGHT"}
                     or (ob.instance_type == "COLLECTION" and ob.instance_collection is not None)))

    def draw_header(self, context):
        self.layout.active = context.scene.render.use_motion_blur
        self.layout.prop(context.object.cycles, "use_motion_blur", text="")

    def draw(self, context):
        ob = context.object
        col = self.split_layout().column()
        col.active = context.scene.render.use_motion_blur and ob.cycles.use_motion_blur
        col.prop(ob.cycles, "motion_steps", text="Steps")
        if ob.type != "CAMERA":
            col.prop(ob.cycles, "use_deform_motion", text="Deformation")


class COVBLUR_VIEWLAYER_PT_passes(CovblurPanel, bpy.types.Panel):
    bl_label = "covblur Passes"
    bl_context = "view_layer"

    def draw(self, context):
        vl = context.view_layer
        col = self.split_layout().column(heading="Include", align=True)
        col.prop(vl, "use_pass_z")
        col.prop(vl, "use_pass_vector")
        col.prop(vl, "use_pass_normal")
        col.prop(vl, "use_pass_diffuse_color", text="Albedo")
        col = self.layout.column(heading="Adaptive", align=True)
        col.active = context.scene.covblur.mode == "ADAPTIVE"
        for name in ("use_pass_sample_density", "use_pass_filter", "use_pass_covariance",
                     "use_pass_confluence"):
            col.prop(vl.covblur, name)


classes = (COVBLUR_RENDER_PT_sampling, COVBLUR_RENDER_PT_light_paths, COVBLUR_RENDER_PT_occlusion,
           COVBLUR_RENDER_PT_filter, COVBLUR_RENDER_PT_motion_blur,
           COVBLUR_RENDER_PT_motion_blur_curve, COVBLUR_RENDER_PT_debug,
           COVBLUR_OBJECT_PT_motion_blur, COVBLUR_VIEWLAYER_PT_passes)

_marked: list[str] = []  # reused panels we added ENGINE to (and must remove it from again)


def reused_panels():
    """The reused Blender panel classes present in this Blender that own their COMPAT_ENGINES
    (a set inherited from a base class is shared with its siblings: never extend that one)."""
    return [p for p in (getattr(bpy.types, name, None) for name in REUSED_PANELS)
            if p is not None and isinstance(p.__dict__.get("COMPAT_ENGINES"), set)]


def register():
    for cls in classes:
        bpy.utils.register_class(cls)
    for panel in reused_panels():
        if ENGINE not in panel.COMPAT_ENGINES:
            panel.COMPAT_ENGINES.add(ENGINE)
            _marked.append(panel.__name__)


def unregister():
    for name in _marked:
        panel = getattr(bpy.types, name, None)
        if panel is not None:
            panel.COMPAT_ENGINES.discard(ENGINE)
    _marked.clear()
    for cls in reversed(classes):
        bpy.utils.unregister_class(cls)

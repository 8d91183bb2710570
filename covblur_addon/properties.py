"""covblur's settings: one PropertyGroup per datablock type (``scene.covblur``,
``view_layer.covblur``), declarations only. ``render_settings`` turns them into a
``core.RenderSettings``. Camera depth of field and motion blur are Blender's own settings."""
from __future__ import annotations

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty, PointerProperty

from .. import core
from .groups import peek


class CovblurSceneSettings(bpy.types.PropertyGroup):
    mode: EnumProperty(
        name="Mode", default="ADAPTIVE",
        items=(("ADAPTIVE", "Adaptive", "Covariance tracing: adaptive sampling and filtering"),
               ("UNIFORM", "Uniform", "Stratified path tracing with a fixed sample count (reference)")))
    samples: IntProperty(name="Samples", default=16, min=1, soft_max=4096,
                         description="Samples per pixel in uniform mode; the mean budget in adaptive mode "
                                     "without a time budget")
    covariance_paths: IntProperty(name="Covariance Paths", default=16, min=1, soft_max=256,
                                  description="Covariance light paths per covariance tile")
    covariance_tile: IntProperty(name="Covariance Tile", default=0, min=0, soft_max=8, subtype="PIXEL",
                                 description="Side in pixels of the tiles that share one covariance "
                                             "estimate (1 = per pixel, as in the paper; 0 = automatic, "
                                             "growing with the resolution and for small sample budgets: "
                                             "2 at 160x90 and 64 samples, 4 at 320x180, at most 8)")
    min_samples: IntProperty(name="Min Samples", default=1, min=1, soft_max=256,
                             description="Fewest radiance samples a pixel gets in adaptive mode")
    max_samples: IntProperty(name="Max Samples", default=4096, min=1, soft_max=65536,
                             description="Most radiance samples a pixel gets in adaptive mode "
                                         "(keep it far above the samples per pixel)")
    use_time_budget: BoolProperty(name="Time Budget", default=False,
                                  description="Spread a time budget over the predicted sample densities")
    time_budget: FloatProperty(name="Seconds", default=60.0, min=0.01, soft_max=3600.0,
                               subtype="TIME_ABSOLUTE", unit="TIME_ABSOLUTE",
                               description="Seconds for the whole render")
    use_error_target: BoolProperty(name="Error Target", default=False,
                                   description="Stop adding samples when the estimated error is low enough")
    error_target: FloatProperty(name="relMSE", default=0.01, min=1e-6, max=1.0, precision=4,
                                description="Target relative mean squared error")
    seed: IntProperty(name="Seed", default=0, min=0, description="Seed of every random stream")
    use_animated_seed: BoolProperty(name="Animated Seed", default=False,
                                    description="Add the frame number to the seed (noise changes per frame)")
    light_samples: IntProperty(name="Light Samples", default=1, min=1, soft_max=64,
                               description="Light-sampling rays per radiance sample")
    grid_resolution: IntProperty(name="Grid Resolution", default=64, min=1, soft_max=512,
                                 description="Occlusion voxel grid cells along the scene's longest side")
    filter_window: FloatProperty(name="Filter Window", default=8.0, min=0.01, soft_max=64.0,
                                 subtype="PIXEL",
                                 description="Largest standard deviation of a reconstruction filter, in pixels")
    debug_show_filters: BoolProperty(
        name="Show Predicted Filters", default=False,
        description="Replace the image by the predicted filters: red = major, green = minor standard "
                    "deviation (divided by the filter window), blue = angle / pi")


class CovblurViewLayerSettings(bpy.types.PropertyGroup):
    use_pass_sample_density: BoolProperty(name="Sample Density", default=True,
                                          description="Radiance samples per pixel as the covariance prediction allocates them")
    use_pass_filter: BoolProperty(name="Filter", default=True,
                                  description="Reconstruction filter: major, minor std (px) and angle (rad)")
    use_pass_covariance: BoolProperty(name="Covariance", default=False,
                                      description="The 15 entries of the 5D covariance (4 passes)")
    use_pass_confluence: BoolProperty(name="Confluence", default=True,
                                      description="Mask of pixels where covariance paths meet occluders")


classes = (CovblurSceneSettings, CovblurViewLayerSettings)
OWNERS = ((bpy.types.Scene, CovblurSceneSettings), (bpy.types.ViewLayer, CovblurViewLayerSettings))


def register():
    for cls in classes:
        bpy.utils.register_class(cls)
    for owner, cls in OWNERS:
        owner.covblur = PointerProperty(type=cls, name="covblur")


def unregister():
    for owner, _ in OWNERS:
        del owner.covblur
    for cls in reversed(classes):
        bpy.utils.unregister_class(cls)


def render_settings(scene, region=None) -> "core.RenderSettings":
    """``core.RenderSettings`` from ``scene.covblur`` and Blender's thread setting; ``region`` is
    the (x0, y0, x1, y1) pixel window (row 0 = top) or None."""
    s = peek(scene, "covblur")
    seed = s.seed + (scene.frame_current if s.use_animated_seed else 0)
    threads = scene.render.threads if scene.render.threads_mode == "FIXED" else 0
    return core.RenderSettings(
        mode=s.mode.lower(), spp=s.samples, covariance_paths=s.covariance_paths,
        covariance_tile=s.covariance_tile,
        min_samples=min(s.min_samples, s.max_samples), max_samples=s.max_samples,
        time_budget=s.time_budget if s.use_time_budget else None,
        error_target=s.error_target if s.use_error_target else None,
        light_samples=s.light_samples, grid_resolution=s.grid_resolution,
        filter_window=s.filter_window, seed=seed, region=region, threads=threads)

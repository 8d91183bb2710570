"""The bridge between Blender's RenderEngine API and ``core.render``: export, render, write back.

Every exception inside ``render`` is caught and reported as an error (Blender would otherwise
write a blank image and call it a success); exporter and core warnings go to the render report.
"""
from __future__ import annotations

import time
import traceback

import bpy
import numpy as np

from .. import core
from . import passes, properties
from .export import export_scene
from .groups import peek


def border_region(render, width: int, height: int):
    """The render border as a core region (x0, y0, x1, y1), row 0 = top, exclusive ends, or None
    for the full frame. Blender's border is in [0, 1] fractions with y from the bottom; its pixel
    window truncates fraction * size (as Blender's own render does)."""
    if not render.use_border:
        return None
    x0, x1 = sorted(min(max(int(f * width), 0), width) for f in (render.border_min_x, render.border_max_x))
    yb0, yb1 = sorted(min(max(int(f * height), 0), height)
                      for f in (render.border_min_y, render.border_max_y))
    if x1 - x0 < 1 or yb1 - yb0 < 1 or (x0, yb0, x1, yb1) == (0, 0, width, height):
        return None
    return (x0, height - yb1, x1, height - yb0)


def crop(array: np.ndarray, region, width: int, height: int) -> np.ndarray:
    """The ``region`` window of a full-frame (H, W, C) array; arrays already of the region's size
    (a core that renders only the window) pass through."""
    if region is None:
        return array
    x0, y0, x1, y1 = region
    if array.shape[:2] == (height, width):
        return array[y0:y1, x0:x1]
    return array


class CovblurRenderEngine(bpy.types.RenderEngine):
    bl_idname = "COVBLUR"
    bl_label = "covblur"
    bl_use_postprocess = True
    bl_use_preview = False
    bl_use_shading_nodes_custom = False   # use Blender's shader nodes
    bl_use_eevee_viewport = True          # material preview / rendered viewport through EEVEE

    def update_render_passes(self, scene=None, renderlayer=None):
        passes.register_passes(self, scene, renderlayer)

    def render(self, depsgraph):
        try:
            self._render(depsgraph)
        except ImportError as exc:  # a native dependency (embreex, OpenEXR) did not install
            traceback.print_exc()
            self.report({"ERROR"}, f"covblur: cannot load '{exc.name or exc}': install the covblur "
                                   "zip built for this platform (it bundles embreex and OpenEXR)")
        except Exception as exc:  # noqa: BLE001 - a raw exception would give a blank image silently
            traceback.print_exc()
            self.report({"ERROR"}, f"covblur: {type(exc).__name__}: {exc}")

    def _stage(self, text: str) -> None:
        self.update_stats("covblur", text)

    def _render(self, depsgraph) -> None:
        scene = depsgraph.scene
        view_layer = depsgraph.view_layer
        width, height = int(self.resolution_x), int(self.resolution_y)
        region = border_region(scene.render, width, height)
        started = time.perf_counter()

        self._stage("Exporting scene")
        self.update_progress(0.0)
        exported, warnings = export_scene(depsgraph, engine=self, size=(width, height))
        for message in warnings:
            self.report({"WARNING"}, f"covblur: {message}")
        if self.test_break():
            return
        settings = properties.render_settings(scene, region)
        export_seconds = time.perf_counter() - started

        def progress(stage: str, fraction: float) -> None:
            self.update_progress(float(min(max(fraction, 0.0), 1.0)))
            self._stage(f"{stage} | {int(100 * fraction)}%")

        result = core.render(exported, settings, progress, self.test_break)
        for message in result.warnings:
            self.report({"WARNING"}, f"covblur: {message}")

        image = crop(np.asarray(result.image, np.float32), region, width, height)
        covblur = peek(scene, "covblur")
        if covblur.debug_show_filters and "Filter" in result.passes:
            image = passes.filter_view(crop(result.passes["Filter"], region, width, height),
                                       covblur.filter_window)
        h, w = image.shape[:2]
        region_passes = {name: crop(np.asarray(p), region, width, height)
                         for name, p in result.passes.items()}
        specs = passes.enabled_passes(scene, view_layer)
        # with a border, Blender's result covers only the border and begin_result's origin is
        # the border's bottom-left corner
        bresult = self.begin_result(0, 0, w, h, layer=view_layer.name)
        if bresult is None:
            raise RuntimeError(f"Blender gave no render result for the {w}x{h} image (border {region})")
        try:
            if len(bresult.layers[0].passes["Combined"].rect) != w * h:
                raise RuntimeError(f"Blender's render result does not match the {w}x{h} image "
                                   f"(border {region})")
            passes.write_layer(bresult.layers[0], image, region_passes, specs,
                               lambda m: self.report({"WARNING"}, f"covblur: {m}"))
        finally:
            self.end_result(bresult, cancel=False)
        seconds = time.perf_counter() - started
        self._stage(f"Done in {seconds:.2f} s (export {export_seconds:.2f} s)"
                    + (" - cancelled" if result.cancelled else ""))
        self.update_progress(1.0)

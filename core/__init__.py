"""covblur's core: scene model, covariance algebra, tracers and EXR output; never imports bpy.

Relative imports only, so the package works both as top-level ``core`` and inside the extension.
"""
from .render import render
from .result import Result
from .scene import Scene, SceneError
from .settings import RenderSettings

__all__ = ["render", "Result", "Scene", "SceneError", "RenderSettings"]

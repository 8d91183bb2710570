"""``render(scene, settings)``: the one entry point of the core, dispatching on the mode.

progress: called as ``progress(stage, fraction)`` with a stage name and the fraction in [0, 1] of
the whole render done; cancel: called now and then, returning True asks the render to stop; it
then returns within about a second with ``Result.cancelled`` set and the image done so far.
"""
from __future__ import annotations

from typing import Callable, Optional

from . import heap
from .result import Result
from .scene import Scene, validate
from .settings import RenderSettings

Progress = Optional[Callable[[str, float], None]]
Cancel = Optional[Callable[[], bool]]


def render(scene: Scene, settings: RenderSettings | None = None, progress: Progress = None,
           cancel: Cancel = None) -> Result:
    """Render ``scene`` with ``settings`` (default: adaptive mode) and return a ``Result``."""
    settings = settings or RenderSettings()
    validate(scene)
    progress = progress or (lambda stage, fraction: None)
    cancel = cancel or (lambda: False)
    with heap.kept_freed():
        if settings.mode == "uniform":
            from .uniform import render_uniform
            return render_uniform(scene, settings, progress, cancel)
        from .adaptive import render_adaptive
        return render_adaptive(scene, settings, progress, cancel)

"""Cycles in covblur's comparison configuration: direct lighting only (camera -> surface ->
light, as covblur renders), CPU, no adaptive sampling, no denoiser, no clamping, a 1-pixel box
filter (shared/notes/cycles-conventions.md). Used by the sample scenes, the benchmark and the
agreement tests, so the three compare against the same Cycles."""


def configure(scene, samples: int | None = None) -> None:
    """Set ``scene`` to render with Cycles in the direct-lighting configuration (``samples``: Cycles'
    sample count, left as it is when None)."""
    scene.render.engine = "CYCLES"
    c = scene.cycles
    c.device = "CPU"
    if samples is not None:
        c.samples = samples
    c.use_adaptive_sampling = False
    c.use_denoising = False
    c.max_bounces = c.diffuse_bounces = c.glossy_bounces = c.transmission_bounces = 0
    c.volume_bounces = c.transparent_max_bounces = c.min_light_bounces = 0
    c.sample_clamp_direct = c.sample_clamp_indirect = 0.0
    c.blur_glossy = 0.0
    c.light_sampling_threshold = 0.0
    c.pixel_filter_type = "BOX"
    c.filter_width = 1.0

"""scene.covblur maps onto every core.RenderSettings field the user can set."""
import dataclasses
import importlib

import core
from scripts.blender_dev import MODULE

# RenderSettings fields that come from elsewhere than scene.covblur
NOT_USER_SETTINGS = {"region", "threads"}


def test_every_setting_is_exposed_and_passed_through(factory_scene):
    props = importlib.import_module(MODULE + ".covblur_addon.properties")
    s = factory_scene.covblur
    s.mode, s.samples, s.covariance_paths, s.covariance_tile = "UNIFORM", 7, 5, 3
    s.min_samples, s.max_samples, s.light_samples, s.grid_resolution = 2, 9, 4, 17
    s.use_time_budget, s.time_budget, s.use_error_target, s.error_target = True, 12.5, True, 0.125
    s.filter_window, s.seed = 3.5, 11
    got = props.render_settings(factory_scene)
    default = core.RenderSettings()
    user_fields = {f.name for f in dataclasses.fields(core.RenderSettings)} - NOT_USER_SETTINGS
    unchanged = [name for name in user_fields if getattr(got, name) == getattr(default, name)]
    assert unchanged == []
    assert (got.mode, got.spp, got.covariance_paths, got.covariance_tile) == ("uniform", 7, 5, 3)
    assert (got.time_budget, got.error_target, got.seed) == (12.5, 0.125, 11)  # exact in float32


def test_fresh_scene_renders_with_the_core_defaults(factory_scene):
    # the add-on's defaults and core.RenderSettings' stay one set of numbers (max_samples once
    # differed between what was measured in the core and what F12 used); threads come from
    # Blender's own setting (auto: 0)
    props = importlib.import_module(MODULE + ".covblur_addon.properties")
    got = props.render_settings(factory_scene)
    default = core.RenderSettings()
    differ = [f.name for f in dataclasses.fields(core.RenderSettings)
              if f.name not in NOT_USER_SETTINGS and getattr(got, f.name) != getattr(default, f.name)]
    assert differ == []

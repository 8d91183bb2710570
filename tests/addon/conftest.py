"""Fixtures for tests that drive the real ``bpy`` module (from the PyPI wheel).

bpy is imported unconditionally: where it is missing the addon tests fail at collection, they
never skip. The extension is enabled from this source tree (scripts/blender_dev.py), as a
developer install would.
"""
import bpy  # noqa: F401  (a missing bpy is a test failure, by design)
import pytest

from scripts.blender_dev import MODULE, ROOT, enable_from_source  # noqa: F401


@pytest.fixture(scope="session")
def covblur_enabled():
    """Enable the extension from the source tree once per session; yields its module name."""
    _, repo = enable_from_source()
    yield MODULE
    bpy.ops.preferences.addon_disable(module=MODULE)
    bpy.context.preferences.extensions.repos.remove(repo)


@pytest.fixture
def factory_scene(covblur_enabled):
    """A factory-startup file (cube, camera, light) with the extension enabled; returns the scene."""
    bpy.ops.wm.read_homefile(use_factory_startup=True)
    enable_from_source()
    return bpy.context.scene

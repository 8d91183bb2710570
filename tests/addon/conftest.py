"""Fixtures for tests that drive the real ``bpy`` module (from the PyPI wheel).

bpy is imported unconditionally: where it is missing the addon tests fail at collection, they
never skip. The extension is enabled from this source tree through a "dev" extension repository
whose folder links ``covblur`` to the repository root, as a developer install would.
"""
import pathlib
import tempfile

import bpy  # noqa: F401  (a missing bpy is a test failure, by design)
import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]
MODULE = "bl_ext.dev.covblur"


@pytest.fixture(scope="session")
def covblur_enabled():
    """Enable the extension from the source tree once per session; yields its module name."""
    repo_dir = pathlib.Path(tempfile.mkdtemp(prefix="covblur-dev-repo-"))
    (repo_dir / "covblur").symlink_to(ROOT, target_is_directory=True)
    repos = bpy.context.preferences.extensions.repos
    repo = repos.new(name="dev", module="dev", custom_directory=str(repo_dir), source="USER")
    bpy.ops.preferences.addon_enable(module=MODULE)
    yield MODULE
    bpy.ops.preferences.addon_disable(module=MODULE)
    repos.remove(repo)


@pytest.fixture
def factory_scene(covblur_enabled):
    """A factory-startup file (cube, camera, light) with the extension enabled; returns the scene."""
    bpy.ops.wm.read_homefile(use_factory_startup=True)
    if MODULE not in bpy.context.preferences.addons:
        bpy.ops.preferences.addon_enable(module=MODULE)
    return bpy.context.scene

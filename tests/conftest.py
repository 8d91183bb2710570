"""Shared test set-up. Keeps Blender's user resources in a scratch folder (set before any test
imports bpy), so tests never touch ~/.config/blender."""
import os
import tempfile

os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="covblur-blender-user-"))

"""Enable the covblur extension in the ``bpy`` module straight from this source tree.

A throw-away "dev" extension repository whose folder links ``covblur`` to the repository root,
as a developer install would; Blender's user resources should already point at a scratch folder
(``BLENDER_USER_RESOURCES``) so ~/.config/blender is never touched.
"""
import pathlib
import tempfile

MODULE = "bl_ext.dev.covblur"
ROOT = pathlib.Path(__file__).resolve().parents[1]


def write_multilayer_exr(scene, stem) -> None:
    """Make ``scene``'s output a 32-bit multilayer EXR with every pass, at ``stem`` + ".exr"."""
    settings = scene.render.image_settings
    settings.media_type = "MULTI_LAYER_IMAGE"
    settings.file_format = "OPEN_EXR_MULTILAYER"
    settings.color_depth = "32"
    scene.render.filepath = str(stem)
    scene.render.use_file_extension = True


def enable_from_source():
    """Enable the extension (idempotent); returns the ``(module name, repo)`` pair."""
    import bpy

    repos = bpy.context.preferences.extensions.repos
    repo = next((r for r in repos if r.module == "dev"), None)
    if repo is None:
        repo_dir = pathlib.Path(tempfile.mkdtemp(prefix="covblur-dev-repo-"))
        (repo_dir / "covblur").symlink_to(ROOT, target_is_directory=True)
        repo = repos.new(name="dev", module="dev", custom_directory=str(repo_dir), source="USER")
    if MODULE not in bpy.context.preferences.addons:
        bpy.ops.preferences.addon_enable(module=MODULE)
    return MODULE, repo

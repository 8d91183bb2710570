"""Render a .blend with covblur through the bpy module and write <out>/<name>.exr (multilayer, with
every pass) and <out>/<name>.png. Usage: python scripts/render_sample.py [scene.blend] [--out DIR]
[--scale PERCENT] [--frame N] [--samples N]. The .blend file itself is never written."""
import argparse
import os
import pathlib
import sys
import tempfile

os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="covblur-blender-user-"))
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

import bpy  # noqa: E402

from blender_dev import ROOT, enable_from_source, write_multilayer_exr  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("blend", nargs="?", default=str(ROOT / "sample_blends" / "snooker.blend"))
    ap.add_argument("--out", default=str(ROOT / "out"))
    ap.add_argument("--scale", type=int, default=None, help="resolution percentage")
    ap.add_argument("--frame", type=int, default=None)
    ap.add_argument("--samples", type=int, default=None, help="mean samples per pixel")
    args = ap.parse_args(argv)
    blend = pathlib.Path(args.blend)
    if not blend.is_file():
        sys.exit(f"covblur: no such .blend file: {blend}")
    enable_from_source()
    bpy.ops.wm.open_mainfile(filepath=str(blend), load_ui=False)
    enable_from_source()
    scene = bpy.context.scene
    scene.render.engine = "COVBLUR"
    if args.scale:
        scene.render.resolution_percentage = args.scale
    if args.samples:
        scene.covblur.samples = args.samples
    if args.frame is not None:
        scene.frame_set(args.frame)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    write_multilayer_exr(scene, out / blend.stem)
    bpy.ops.render.render(write_still=True)
    settings = scene.render.image_settings
    settings.media_type = "IMAGE"
    settings.file_format = "PNG"
    settings.color_depth = "8"
    png = out / f"{blend.stem}.png"
    bpy.data.images["Render Result"].save_render(str(png), scene=scene)
    print(f"covblur: wrote {out / blend.stem}.exr and {png}")


if __name__ == "__main__":
    main()

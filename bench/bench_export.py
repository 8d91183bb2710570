"""Export speed of the Blender extension: seconds per million triangles exported.

    .venv/bin/python bench/bench_export.py [--triangles 2000000] [--repeat 3]

Scenes (bpy, extension enabled from the source tree): one smooth-shaded grid with UVs of about
``--triangles`` triangles, (a) still, (b) with motion blur and the grid moving (3 keys, rigid),
(c) with motion blur and a Wave modifier (3 keys, deforming: vertices re-read per key), and
(d) the same triangles split over 100 instances of a collection. Prints the best of
``--repeat`` runs per case. Goal: under 1 s per million triangles.
"""
import argparse
import importlib
import math
import os
import pathlib
import sys
import tempfile
import time

os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="covblur-blender-user-"))
ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import bpy  # noqa: E402

from scripts.blender_dev import MODULE, enable_from_source  # noqa: E402


def grid(name, triangles, location=(0, 0, 0)):
    n = max(2, int(math.sqrt(triangles / 2)))
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=n, y_subdivisions=n, size=4, location=location)
    ob = bpy.context.active_object
    ob.name = name
    bpy.ops.object.shade_smooth()
    return ob


def fresh():
    bpy.ops.wm.read_homefile(use_factory_startup=True)
    enable_from_source()
    bpy.data.objects.remove(bpy.data.objects["Cube"])
    return bpy.context.scene


def case_still(triangles):
    fresh()
    grid("Grid", triangles)


def case_rigid_motion(triangles):
    scene = fresh()
    ob = grid("Grid", triangles)
    ob.keyframe_insert("location", frame=1)
    ob.location.x += 1
    ob.keyframe_insert("location", frame=2)
    scene.render.use_motion_blur = True


def case_deforming(triangles):
    scene = fresh()
    ob = grid("Grid", triangles)
    ob.modifiers.new("Wave", "WAVE")
    scene.render.use_motion_blur = True


def case_instances(triangles):
    scene = fresh()
    src = grid("Piece", triangles / 100)
    coll = bpy.data.collections.new("Pieces")
    scene.collection.children.link(coll)
    for owner in list(src.users_collection):
        owner.objects.unlink(src)
    coll.objects.link(src)
    for i in range(100):
        empty = bpy.data.objects.new(f"I{i}", None)
        empty.instance_type, empty.instance_collection = "COLLECTION", coll
        empty.location = (5 * (i % 10), 5 * (i // 10), 0)
        scene.collection.objects.link(empty)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--triangles", type=float, default=2e6)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    enable_from_source()
    export = importlib.import_module(MODULE + ".covblur_addon.export")
    print(f"{'case':<28}{'triangles':>12}{'keys':>6}{'best s':>9}{'s / Mtri':>10}")
    for name, build in (("still", case_still), ("motion blur, rigid", case_rigid_motion),
                        ("motion blur, deforming", case_deforming),
                        ("100 instances", case_instances)):
        build(args.triangles)
        depsgraph = bpy.context.evaluated_depsgraph_get()
        depsgraph.update()
        best, scene = math.inf, None
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            scene, _ = export.export_scene(depsgraph)
            best = min(best, time.perf_counter() - t0)
        mtri = scene.n_triangles / 1e6
        print(f"{name:<28}{scene.n_triangles:>12,}{scene.motion_keys:>6}{best:>9.3f}{best / mtri:>10.3f}",
              flush=True)


if __name__ == "__main__":
    main()

"""Packaging: the built linux-x64 zip installs into a fresh user extension repository of a fresh
``bpy`` process, enables, registers the engine with its bundled wheels, renders, and disables
cleanly (no leftover classes, properties, handlers or COMPAT_ENGINES entries). The build uses the
network only for PyPI (pip download; pip's cache and ./wheels make reruns fast)."""
import json
import subprocess
import sys
import textwrap
import tomllib
import zipfile

import bpy

from scripts.blender_dev import ROOT

INSTALL_SCRIPT = textwrap.dedent(r'''
    import glob, json, os, sys
    os.environ["BLENDER_USER_RESOURCES"] = sys.argv[2]
    import bpy

    MODULE = "bl_ext.user_default.covblur"

    def snapshot():
        types = {n: getattr(bpy.types, n) for n in dir(bpy.types)}
        def engine_ok():
            try:
                bpy.context.scene.render.engine = "COVBLUR"
                return True
            except TypeError:
                return False
        return dict(
            classes=sorted(n for n in types if n.upper().startswith("COVBLUR")),
            compat=sorted(n for n, t in types.items() if "COVBLUR" in getattr(t, "COMPAT_ENGINES", ())),
            props=[hasattr(bpy.types.Scene, "covblur"), hasattr(bpy.types.ViewLayer, "covblur")],
            handlers={h: len(getattr(bpy.app.handlers, h)) for h in dir(bpy.app.handlers)
                      if isinstance(getattr(bpy.app.handlers, h), list)},
            engine=engine_ok())

    out = {"before": snapshot()}
    bpy.ops.extensions.package_install_files(filepath=sys.argv[1], repo="user_default",
                                             enable_on_install=True)
    out["enabled"] = MODULE in bpy.context.preferences.addons
    out["during"] = snapshot()
    site = bpy.utils.user_resource("EXTENSIONS", path=".local")
    out["bundled"] = sorted(os.path.basename(p) for p in glob.glob(site + "/lib/python*/site-packages/*"))
    scene = bpy.context.scene
    scene.render.engine = "COVBLUR"
    scene.render.resolution_x, scene.render.resolution_y = 16, 9
    scene.covblur.mode, scene.covblur.samples = "UNIFORM", 1
    scene.render.filepath = os.path.join(sys.argv[2], "frame.png")
    bpy.ops.render.render(write_still=True)
    out["rendered"] = os.path.getsize(scene.render.filepath) > 0
    scene.render.engine = "CYCLES"
    bpy.ops.preferences.addon_disable(module=MODULE)
    out["disabled"] = MODULE not in bpy.context.preferences.addons
    out["after"] = snapshot()
    print("RESULT" + json.dumps(out))
''')


def test_built_zip_installs_enables_renders_and_disables_cleanly(tmp_path):
    build = subprocess.run([sys.executable, str(ROOT / "scripts" / "build_extension.py"),
                            "--platform", "linux-x64", "--out", str(tmp_path / "dist")],
                           capture_output=True, text=True, timeout=300)
    assert build.returncode == 0, build.stdout + build.stderr
    version = tomllib.loads((ROOT / "blender_manifest.toml").read_text())["version"]
    zip_path = tmp_path / "dist" / f"covblur-{version}-linux_x64.zip"
    names = zipfile.ZipFile(zip_path).namelist()
    assert "blender_manifest.toml" in names and "covblur_addon/engine.py" in names
    assert "core/scene.py" in names
    assert not [n for n in names if n.split("/")[0] in ("tests", "sample_blends", "bench", "docs",
                                                        "scripts", ".ci", ".git", ".venv")]
    wheels = [n for n in names if n.startswith("wheels/")]
    for package in ("embreex", "openexr"):
        for tag in ("cp311", "cp313"):
            assert any(w.lower().startswith(f"wheels/{package}-") and f"-{tag}-" in w
                       and "x86_64" in w for w in wheels), (package, tag, wheels)
    assert not [w for w in wheels if "win" in w or "macosx" in w]

    script = tmp_path / "install.py"
    script.write_text(INSTALL_SCRIPT)
    run = subprocess.run([sys.executable, str(script), str(zip_path), str(tmp_path / "user")],
                         capture_output=True, text=True, timeout=240, cwd=tmp_path)
    lines = [ln for ln in run.stdout.splitlines() if ln.startswith("RESULT")]
    assert run.returncode == 0 and lines, run.stdout[-3000:] + run.stderr[-3000:]
    out = json.loads(lines[-1][len("RESULT"):])
    assert out["enabled"] and out["disabled"] and out["rendered"]
    during, before, after = out["during"], out["before"], out["after"]
    assert during["engine"] and during["props"] == [True, True]
    assert "COVBLUR_RENDER_PT_sampling" in during["classes"]
    assert {"DATA_PT_lens", "DATA_PT_camera_dof", "EEVEE_MATERIAL_PT_surface"} <= set(during["compat"])
    assert any(n.startswith("embreex") for n in out["bundled"]), out["bundled"]
    assert any(n.lower().startswith("openexr") for n in out["bundled"]), out["bundled"]
    assert after == before                        # nothing left behind
    assert not after["engine"] and after["props"] == [False, False] and after["compat"] == []


def test_source_manifest_has_no_wheels_and_four_platforms():
    manifest = tomllib.loads((ROOT / "blender_manifest.toml").read_text())
    assert "wheels" not in manifest               # enabling from the source tree needs no wheel files
    assert manifest["platforms"] == ["linux-x64", "windows-x64", "macos-arm64", "macos-x64"]
    assert manifest["blender_version_min"] == "4.2.0" and manifest["id"] == "covblur"
    assert bpy.app.version >= (4, 2, 0)


class RecordingLayout:
    """Stands in for ``UILayout`` (no UI in background mode): every ``prop`` must name a real
    property of its data; everything else returns another recording layout."""

    def __init__(self, seen):
        self.seen = seen

    def prop(self, data, name, **kwargs):
        assert name in data.bl_rna.properties, f"{type(data).__name__} has no property {name!r}"
        self.seen.append(name)

    def template_curve_mapping(self, data, name, **kwargs):
        assert name in data.bl_rna.properties
        self.seen.append(name)

    def __getattr__(self, attr):
        return lambda *args, **kwargs: RecordingLayout(self.seen)

    def __setattr__(self, attr, value):
        object.__setattr__(self, attr, value)


def test_panels_poll_for_the_engine_and_draw_real_properties(factory_scene):
    import importlib
    from types import SimpleNamespace

    from scripts.blender_dev import MODULE
    ui = importlib.import_module(MODULE + ".covblur_addon.ui")
    scene = factory_scene
    context = SimpleNamespace(engine="COVBLUR", scene=scene, view_layer=scene.view_layers[0],
                              object=scene.objects["Cube"])
    seen = []
    for cls in ui.classes:
        assert cls.poll(context)
        assert not cls.poll(SimpleNamespace(engine="CYCLES", object=context.object))
        panel = SimpleNamespace(layout=RecordingLayout(seen))
        panel.split_layout = lambda panel=panel: ui.CovblurPanel.split_layout(panel)
        for method in ("draw_header", "draw"):
            if hasattr(cls, method):
                getattr(cls, method)(panel, context)
    for name in ("mode", "samples", "covariance_paths", "min_samples", "max_samples", "time_budget",
                 "seed", "light_samples", "grid_resolution", "filter_window", "debug_show_filters",
                 "motion_blur_shutter", "motion_blur_shutter_curve", "use_pass_sample_density",
                 "motion_steps", "use_deform_motion"):
        assert name in seen, name
    reused = {p.__name__ for p in ui.reused_panels()}
    assert {"DATA_PT_lens", "DATA_PT_camera_dof", "DATA_PT_camera_dof_aperture", "DATA_PT_EEVEE_light",
            "EEVEE_WORLD_PT_surface", "EEVEE_MATERIAL_PT_surface"} <= reused
    assert all("COVBLUR" in p.COMPAT_ENGINES for p in ui.reused_panels())
    # shared base-class sets are never extended (they would pull in every sibling panel)
    assert "COVBLUR" not in bpy.types.Panel.__dict__.get("COMPAT_ENGINES", set())
    cycles_base = getattr(bpy.types, "CYCLES_RENDER_PT_sampling", None)
    assert cycles_base is None or "COVBLUR" not in cycles_base.COMPAT_ENGINES

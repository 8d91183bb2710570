"""Build the covblur extension zips, one per platform, with Blender's own extension builder.

    python scripts/build_extension.py [--platform linux-x64 ...] [--python 3.11 3.13]
                                      [--offline] [--out dist]

1. ``pip download`` the embreex and OpenEXR wheels (the versions installed in this environment)
   for each platform and Python version into ./wheels (git-ignored; pip's cache makes reruns cheap;
   ``--offline`` uses what is already there).
2. Stage a copy of the source tree with those wheels and a manifest that lists them (``wheels``)
   and the chosen ``platforms``; the source tree's manifest has no wheel list, so enabling the
   extension straight from the source tree keeps working without wheel files.
3. ``blender_ext.py build --split-platforms`` from the bpy wheel (no Blender binary), then
   ``blender_ext.py validate`` on each zip. Every (package, platform, Python) must have a wheel,
   or the build stops: a zip never ships without its native dependencies.
"""
from __future__ import annotations

import argparse
import importlib.metadata
import importlib.util
import pathlib
import re
import shutil
import subprocess
import sys
import tempfile
import tomllib

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGES = {"embreex": "4.4.0.post1", "OpenEXR": "3.5.3"}   # fallback pins; installed versions win
PYTHONS = ("3.11", "3.13")                                  # Blender 4.2-5.0 and 5.1+
# Blender platform -> pip --platform tags to accept, and the filename test of a matching wheel
PLATFORMS = {
    "linux-x64": (["manylinux_2_28_x86_64", "manylinux_2_27_x86_64", "manylinux_2_17_x86_64",
                   "manylinux2014_x86_64"], lambda n: "manylinux" in n and "x86_64" in n),
    "windows-x64": (["win_amd64"], lambda n: n.endswith("win_amd64.whl")),
    "macos-arm64": (["macosx_13_0_arm64"], lambda n: "macosx" in n and ("arm64" in n or "universal2" in n)),
    "macos-x64": (["macosx_13_0_x86_64"], lambda n: "macosx" in n and ("x86_64" in n or "universal2" in n)),
}
STAGE_IGNORE = shutil.ignore_patterns(".git", ".venv", "dist", "wheels", "out", "__pycache__",
                                      "*.egg-info", ".pytest_cache", ".hypothesis", "*.blend1")


def bpy_scripts_file(*parts: str) -> pathlib.Path:
    """A file inside the bpy wheel's scripts folder (bpy is located, not imported)."""
    spec = importlib.util.find_spec("bpy")
    if spec is None or not spec.submodule_search_locations:
        sys.exit("build_extension: the bpy module is not installed (pip install bpy==5.0.1)")
    base = pathlib.Path(list(spec.submodule_search_locations)[0])
    found = sorted(base.glob("*/scripts/" + "/".join(parts)))
    if not found:
        sys.exit(f"build_extension: {'/'.join(parts)} not found in {base}")
    return found[-1]


def version_of(package: str) -> str:
    try:
        return importlib.metadata.version(package)
    except importlib.metadata.PackageNotFoundError:
        return PACKAGES[package]


def wheel_matches(name: str, package: str, platform: str, python: str) -> bool:
    """True when wheel file ``name`` is ``package`` for ``platform`` and CPython ``python``."""
    dist = re.sub(r"[-_.]+", "_", package).lower()
    if not name.lower().startswith(dist + "-"):
        return False
    tag = "cp" + python.replace(".", "")
    return (f"-{tag}-" in name or "-abi3-" in name) and PLATFORMS[platform][1](name)


def download(wheel_dir: pathlib.Path, platforms, pythons) -> None:
    """pip-download every package's wheel for each platform and Python into ``wheel_dir``."""
    wheel_dir.mkdir(exist_ok=True)
    for platform in platforms:
        for python in pythons:
            cmd = [sys.executable, "-m", "pip", "download", "--quiet", "--no-deps",
                   "--only-binary=:all:", "--implementation", "cp", "--python-version", python,
                   "-d", str(wheel_dir)]
            for tag in PLATFORMS[platform][0]:
                cmd += ["--platform", tag]
            cmd += [f"{p}=={version_of(p)}" for p in PACKAGES]
            print(f"build_extension: wheels for {platform}, Python {python}", flush=True)
            subprocess.run(cmd, check=True)


def select_wheels(wheel_dir: pathlib.Path, platforms, pythons) -> list[pathlib.Path]:
    """The wheels in ``wheel_dir`` for the requested builds (newest-named match per slot)."""
    names = sorted(p.name for p in wheel_dir.glob("*.whl"))
    chosen, missing = set(), []
    for package in PACKAGES:
        want = version_of(package)
        for platform in platforms:
            for python in pythons:
                hits = [n for n in names if wheel_matches(n, package, platform, python)
                        and f"-{want}-" in n]
                if hits:
                    chosen.add(hits[-1])
                else:
                    missing.append(f"{package} {want} for {platform} / Python {python}")
    if missing:
        sys.exit("build_extension: no wheel for " + "; ".join(missing)
                 + f" in {wheel_dir} (run without --offline)")
    return [wheel_dir / n for n in sorted(chosen)]


def staged_manifest(text: str, platforms, wheels) -> str:
    """The manifest ``text`` with ``platforms`` replaced and a ``wheels`` list added (top level)."""
    plat = "platforms = [" + ", ".join(f'"{p}"' for p in platforms) + "]"
    text, n = re.subn(r"(?m)^platforms\s*=\s*\[[^\]]*\]", plat, text)
    if n == 0:
        text = text.replace("\n[build]", f"\n{plat}\n\n[build]", 1)
    wheel_lines = "wheels = [\n" + "".join(f'  "./wheels/{w.name}",\n' for w in wheels) + "]\n"
    text = text.replace("\n[build]", f"\n{wheel_lines}\n[build]", 1)
    manifest = tomllib.loads(text)
    assert manifest["platforms"] == list(platforms) and len(manifest["wheels"]) == len(wheels)
    return text


def build(platforms, pythons, out: pathlib.Path, offline: bool = False) -> list[pathlib.Path]:
    """Build and validate one zip per platform into ``out``; returns the zip paths."""
    wheel_dir = ROOT / "wheels"
    if not offline:
        download(wheel_dir, platforms, pythons)
    wheels = select_wheels(wheel_dir, platforms, pythons)
    blender_ext = bpy_scripts_file("addons_core", "bl_pkg", "cli", "blender_ext.py")
    tags = bpy_scripts_file("modules", "_bpy_internal", "extensions", "tags.py")
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="covblur-stage-") as tmp:
        stage = pathlib.Path(tmp) / "covblur"
        shutil.copytree(ROOT, stage, ignore=STAGE_IGNORE, symlinks=False)
        (stage / "wheels").mkdir()
        for w in wheels:
            shutil.copy2(w, stage / "wheels" / w.name)
        manifest = stage / "blender_manifest.toml"
        manifest.write_text(staged_manifest(manifest.read_text(), platforms, wheels))
        run = lambda *args: subprocess.run([sys.executable, str(blender_ext), *args], check=True)  # noqa: E731
        run("validate", "--valid-tags", str(tags), str(stage))
        before = set(out.glob("*.zip"))
        run("build", "--valid-tags", str(tags), "--source-dir", str(stage), "--output-dir", str(out),
            "--split-platforms")
    version = tomllib.loads((ROOT / "blender_manifest.toml").read_text())["version"]
    zips = [out / f"covblur-{version}-{p.replace('-', '_')}.zip" for p in platforms]
    for z in zips:
        if not z.is_file():
            sys.exit(f"build_extension: the builder did not write {z} (wrote {sorted(set(out.glob('*.zip')) - before)})")
        run("validate", str(z))
    return zips


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--platform", nargs="+", choices=sorted(PLATFORMS), default=list(PLATFORMS))
    ap.add_argument("--python", nargs="+", default=list(PYTHONS), help="Python versions of the wheels")
    ap.add_argument("--out", default=str(ROOT / "dist"))
    ap.add_argument("--offline", action="store_true", help="use the wheels already in ./wheels")
    args = ap.parse_args(argv)
    for z in build(args.platform, args.python, pathlib.Path(args.out), args.offline):
        print(f"build_extension: wrote {z}")


if __name__ == "__main__":
    main()

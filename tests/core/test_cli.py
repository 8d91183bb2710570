import os
import signal
import subprocess
import sys

import numpy as np
import pytest

from core import cli, exr
from core.build import SceneBuilder, look_at, plane_mesh, sphere_mesh, translate
from core.result import Result
from core.scene import _SPEC


def _tiny_scene(path, keys=2):
    b = SceneBuilder(12, 8, keys)
    m = b.material(diffuse=(0.7, 0.5, 0.3))
    v, f, uv = plane_mesh(6, 6)
    b.mesh(v, f, m, uvs=uv)
    sv, sf, _ = sphere_mesh(0.5, 12, 6)
    b.mesh(sv, sf, b.material(), xform=[translate(0.3 * k, 0, 0.5) for k in range(keys)])
    b.rect_light((20, 20, 20), 1, 1, translate(0, 0, 3))
    b.set_camera(look_at((0, -5, 2), (0, 0, 0.3)), fstop=2.8, focus_distance=5)
    scene = b.build()
    scene.save(path)
    return scene


def _run(args, capsys):
    code = cli.main(args)
    return code, capsys.readouterr().err


def test_missing_and_non_scene_files_exit_2_with_one_line(tmp_path, capsys):
    code, err = _run(["render", str(tmp_path / "nope.npz"), "-o", str(tmp_path / "o.exr")], capsys)
    assert code == 2 and "not found" in err and err.count("\n") == 1
    (tmp_path / "junk.npz").write_bytes(b"not a zip at all")
    code, err = _run(["render", str(tmp_path / "junk.npz"), "-o", str(tmp_path / "o.exr")], capsys)
    assert code == 2 and "not a covblur scene file" in err and err.count("\n") == 1
    code, err = _run(["render", str(tmp_path), "-o", str(tmp_path / "o.exr")], capsys)
    assert code == 2 and "folder" in err
    assert not (tmp_path / "o.exr").exists()


def test_invalid_field_is_named(tmp_path, capsys):
    scene = _tiny_scene(tmp_path / "ok.npz")
    arrays = {name: np.asarray(getattr(scene, name)) for name in _SPEC}
    arrays["cam_xform"] = arrays["cam_xform"].astype(np.float32)
    np.savez(tmp_path / "bad.npz", version=np.int64(1), **arrays)
    code, err = _run(["render", str(tmp_path / "bad.npz"), "-o", str(tmp_path / "o.exr")], capsys)
    assert code == 2 and "cam_xform" in err and err.startswith("error:")


def test_bad_arguments_exit_2(tmp_path, capsys):
    _tiny_scene(tmp_path / "s.npz")
    code, err = _run(["render", str(tmp_path / "s.npz"), "-o", str(tmp_path / "missing" / "o.exr")], capsys)
    assert code == 2 and "does not exist" in err
    code, err = _run(["render", str(tmp_path / "s.npz"), "-o", str(tmp_path / "o.exr"), "--spp", "0"], capsys)
    assert code == 2 and "spp" in err
    with pytest.raises(SystemExit) as exc:
        cli.main(["render", str(tmp_path / "s.npz"), "-o", "x.exr", "--mode", "fast"])
    assert exc.value.code == 2


def test_ctrl_c_cancels_and_still_writes(tmp_path, capsys, monkeypatch):
    _tiny_scene(tmp_path / "s.npz")
    seen = {}

    def fake_render(scene, settings, progress, cancel):
        progress("render", 0.25)
        os.kill(os.getpid(), signal.SIGINT)      # what Ctrl-C delivers
        for _ in range(1000):                    # the renderer polls cancel() between chunks
            if cancel():
                break
        seen["cancelled"] = cancel()
        h, w = (int(v) for v in scene.resolution[::-1])
        return Result(image=np.full((h, w, 4), 0.5, np.float32), cancelled=True)

    monkeypatch.setattr(cli, "render", fake_render)
    before = signal.getsignal(signal.SIGINT)   # (SIG_IGN where the test run was started in the background)
    code, err = _run(["render", str(tmp_path / "s.npz"), "-o", str(tmp_path / "o.exr")], capsys)
    assert seen["cancelled"] and code == 130
    assert "cancel" in err and "25.0%" in err
    img, _ = exr.read(tmp_path / "o.exr")
    assert img.shape == (8, 12, 4) and np.all(img == 0.5)
    assert signal.getsignal(signal.SIGINT) is before


def test_renders_a_tiny_scene_uniform(tmp_path, capsys):
    _tiny_scene(tmp_path / "s.npz")
    out, png = tmp_path / "o.exr", tmp_path / "o.png"
    code, err = _run(["render", str(tmp_path / "s.npz"), "-o", str(out), "--png", str(png),
                      "--mode", "uniform", "--spp", "4", "--seed", "3"], capsys)
    assert code == 0, err
    assert "100.0%" in err and "wrote" in err
    img, passes = exr.read(out)
    assert img.shape == (8, 12, 4) and np.all(np.isfinite(img)) and img[..., :3].mean() > 0
    assert "Depth" in passes and passes["Depth"].shape == (8, 12, 1)
    assert png.read_bytes()[:4] == b"\x89PNG"


def test_module_entry_point(tmp_path):
    _tiny_scene(tmp_path / "s.npz", keys=1)
    env = dict(os.environ, PYTHONPATH=os.getcwd())
    proc = subprocess.run([sys.executable, "-m", "core", "render", str(tmp_path / "s.npz"), "-o",
                           str(tmp_path / "o.exr"), "--mode", "uniform", "--spp", "1", "--quiet"],
                          capture_output=True, text=True, env=env, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "o.exr").exists()
    bad = subprocess.run([sys.executable, "-m", "core", "render", str(tmp_path / "none.npz"), "-o", "x.exr"],
                         capture_output=True, text=True, env=env, timeout=120)
    assert bad.returncode == 2 and bad.stderr.startswith("error:")


def test_ctrl_c_on_a_real_render_writes_the_partial_image(tmp_path):
    b = SceneBuilder(160, 90, 2)
    v, f, _ = plane_mesh(6, 6)
    b.mesh(v, f, b.material())
    b.rect_light((20, 20, 20), 1, 1, translate(0, 0, 3))
    b.set_camera(look_at((0, -5, 2), (0, 0, 0.3)), fstop=2.8, focus_distance=5)
    b.build().save(tmp_path / "s.npz")
    env = dict(os.environ, PYTHONPATH=os.getcwd())
    proc = subprocess.Popen([sys.executable, "-m", "core", "render", str(tmp_path / "s.npz"), "-o",
                             str(tmp_path / "o.exr"), "--mode", "uniform", "--spp", "4096"],
                            stderr=subprocess.PIPE, text=True, env=env)
    try:
        seen = ""
        while "%" not in seen:                      # the progress bar is up: rendering started
            ch = proc.stderr.read(1)
            assert ch, "render exited before showing progress"
            seen += ch
        proc.send_signal(signal.SIGINT)
        rest = proc.communicate(timeout=60)[1]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, rest
    assert "cancel" in rest
    img, _ = exr.read(tmp_path / "o.exr")
    assert img.shape == (90, 160, 4) and np.all(np.isfinite(img))


def test_progress_bar_redraws_on_a_terminal_and_prints_lines_otherwise():
    import io

    class Tty(io.StringIO):
        def isatty(self):
            return True

    tty, log = Tty(), io.StringIO()
    for stream in (tty, log):
        bar = cli.ProgressBar(stream, interval=0.0)
        for k in range(101):
            bar("render", k / 100)
        bar("render", float("nan"))
        bar.close()
    assert tty.getvalue().count("\r") == 102 and tty.getvalue().endswith("\n")
    lines = log.getvalue().splitlines()
    assert "\r" not in log.getvalue() and len(lines) == 12 and lines[-2].endswith("s") and "100.0%" in lines[-2]

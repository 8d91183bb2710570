"""Command line: ``python -m core render scene.npz -o out.exr [--spp N] [--mode uniform|adaptive]
[--png out.png] [--seed S] [--threads T]``.

Exit codes: 0 done; 1 the render or writing failed; 2 bad arguments or a bad scene file (one
line naming the problem); 130 cancelled by Ctrl-C, after writing what was rendered (a second
Ctrl-C aborts at once).
"""
from __future__ import annotations

import argparse
import os
import signal
import sys
import time

import numpy as np

from .render import render
from .scene import Scene, SceneError
from .settings import MODES, RenderSettings

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT, EXIT_CANCELLED = 0, 1, 2, 130


class ProgressBar:
    """A progress bar on ``stream``, used as the render's ``progress(stage, fraction)`` callback.
    On a terminal one line is redrawn (at most every ``interval`` seconds unless the stage
    changes); otherwise (logs, pipes) a line is printed per stage and per tenth of the render."""

    def __init__(self, stream=None, width: int = 30, interval: float = 0.1):
        self.stream = stream or sys.stderr
        self.width, self.interval = width, interval
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.stage, self.last, self.start, self.shown, self.tenth = None, 0.0, time.monotonic(), False, -1

    def __call__(self, stage: str, fraction: float) -> None:
        now = time.monotonic()
        fraction = min(max(float(fraction), 0.0), 1.0) if np.isfinite(fraction) else 0.0
        tenth = int(fraction * 10)
        if self.tty:
            if stage == self.stage and now - self.last < self.interval and fraction < 1.0:
                return
        elif stage == self.stage and tenth == self.tenth:
            return
        self.stage, self.last, self.tenth = stage, now, tenth
        filled = int(round(fraction * self.width))
        bar = "#" * filled + "-" * (self.width - filled)
        line = f"{stage[:16]:<16} [{bar}] {100 * fraction:5.1f}%  {now - self.start:6.1f}s"
        self.stream.write(f"\r{line}" if self.tty else f"{line}\n")
        self.stream.flush()
        self.shown = self.tty

    def close(self) -> None:
        if self.shown:
            self.stream.write("\n")
            self.stream.flush()
            self.shown = False


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m core", description="covblur's renderer without Blender.")
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("render", help="render a scene file (.npz written by core.scene.Scene.save)")
    r.add_argument("scene", help="scene file (.npz)")
    r.add_argument("-o", "--output", required=True, help="multilayer EXR to write")
    r.add_argument("--spp", type=int, default=None, help="samples per pixel (adaptive: mean budget)")
    r.add_argument("--mode", choices=MODES, default="adaptive", help="renderer (default: adaptive)")
    r.add_argument("--png", default=None, help="also write an 8-bit sRGB PNG of the image")
    r.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    r.add_argument("--threads", type=int, default=0, help="ray-tracing threads (0: one per core)")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.add_argument("--traceback", action="store_true", help="show the traceback of a failed render")
    return p


def _error(msg: str) -> None:
    sys.stderr.write(f"error: {msg}\n")


def main(argv=None) -> int:
    """Run the command line with ``argv`` (default sys.argv[1:]); returns the exit code."""
    args = _parser().parse_args(argv)
    return _render(args)


def _check_output(path, what):
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise SceneError(f"{what} folder '{folder}' does not exist")


def _render(args) -> int:
    try:
        if not os.path.exists(args.scene):
            raise SceneError(f"scene file '{args.scene}' not found")
        if os.path.isdir(args.scene):
            raise SceneError(f"'{args.scene}' is a folder, not a scene file")
        _check_output(args.output, "output")
        if args.png:
            _check_output(args.png, "PNG")
        scene = Scene.load(args.scene)
        extra = {} if args.spp is None else {"spp": args.spp}
        settings = RenderSettings(mode=args.mode, seed=args.seed, threads=args.threads, **extra)
    except (SceneError, ValueError) as exc:
        _error(str(exc))
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        _error("cancelled")
        return EXIT_CANCELLED
    for w in scene.warnings:
        sys.stderr.write(f"warning: {w}\n")

    interrupted = []

    def on_sigint(signum, frame):
        interrupted.append(True)
        signal.signal(signal.SIGINT, signal.default_int_handler)  # a second Ctrl-C aborts
        sys.stderr.write("\ncancelling (Ctrl-C again to abort)...\n")

    bar = ProgressBar() if not args.quiet else (lambda stage, fraction: None)
    previous = signal.signal(signal.SIGINT, on_sigint)
    try:
        result = render(scene, settings, progress=bar, cancel=lambda: bool(interrupted))
    except KeyboardInterrupt:
        _error("aborted, nothing written")
        return EXIT_CANCELLED
    except ImportError as exc:
        _error(f"mode '{args.mode}' is not available: {exc}")
        return EXIT_FAILED
    except Exception as exc:  # one line for users; --traceback for developers
        if args.traceback:
            raise
        _error(f"render failed: {type(exc).__name__}: {exc}")
        return EXIT_FAILED
    finally:
        signal.signal(signal.SIGINT, previous)
        if hasattr(bar, "close"):
            bar.close()
    for w in result.warnings:
        sys.stderr.write(f"warning: {w}\n")
    try:
        from . import exr
        exr.write(args.output, result.image, result.passes)
        if args.png:
            from .png import write_png
            write_png(args.png, result.image[..., :3])
    except Exception as exc:
        _error(f"could not write the output: {exc}")
        return EXIT_FAILED
    cancelled = bool(result.cancelled or interrupted)
    note = " (cancelled: partial image)" if cancelled else ""
    sys.stderr.write(f"wrote {args.output}{' and ' + args.png if args.png else ''}{note}\n")
    return EXIT_CANCELLED if cancelled else EXIT_OK

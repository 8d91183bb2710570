"""How soon an adaptive render returns after a cancel, stage by stage (issue 5: within a second).

Usage:
    .venv/bin/python bench/bench_cancel.py [--scene helicopter] [--size 1920 1080] [--spp 2]
        [--stages covariance density sampling reconstruction] [--out /tmp/covblur_bench_adaptive]

The sample scene (exported as bench_adaptive does, at scale 1) is rendered at ``--size`` pixels
(the sample scenes are 16:9: a 16:9 size keeps their view), and cancelled once the stage has reached 30% of its share
of the progress (the density stage, which reports only its start: 0.3 s after it starts). Prints,
per stage, the seconds from the first cancel() that returned True to the render's return, with
the Result's ``cancelled`` flag.
"""
from __future__ import annotations

import argparse
import pathlib
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

import numpy as np  # noqa: E402

import core  # noqa: E402
from bench_adaptive import exported  # noqa: E402
from core.adaptive import STAGE_SPAN  # noqa: E402
from core.settings import RenderSettings  # noqa: E402

DENSITY_DELAY = 0.3   # s after the density stage starts (it reports no progress within)


def latency(scene, stage: str, spp: int) -> tuple[float, bool]:
    """(seconds from the cancel to the return, Result.cancelled) of an adaptive render of
    ``scene`` cancelled in ``stage``; NaN if the stage was not reached."""
    a, b = STAGE_SPAN[stage]
    due, asked = [None], [None]

    def progress(st, f):
        if due[0] is None and st == stage and f >= a + (0.0 if stage == "density" else 0.3 * (b - a)):
            due[0] = time.perf_counter() + (DENSITY_DELAY if stage == "density" else 0.0)

    def cancel():
        if asked[0] is None and due[0] is not None and time.perf_counter() >= due[0]:
            asked[0] = time.perf_counter()
        return asked[0] is not None

    r = core.render(scene, RenderSettings(spp=spp, seed=1), progress=progress, cancel=cancel)
    end = time.perf_counter()
    return (end - asked[0], r.cancelled) if asked[0] is not None else (float("nan"), r.cancelled)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="helicopter")
    ap.add_argument("--size", nargs=2, type=int, default=[1920, 1080])
    ap.add_argument("--spp", type=int, default=2)
    ap.add_argument("--stages", nargs="+", default=["covariance", "density", "sampling", "reconstruction"])
    ap.add_argument("--out", default=str(pathlib.Path(tempfile.gettempdir()) / "covblur_bench_adaptive"))
    args = ap.parse_args(argv)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    scene = exported(args.scene, 1.0, out)
    scene.resolution = np.array(args.size)
    got = {}
    for stage in args.stages:
        got[stage] = latency(scene, stage, args.spp)
        print(f"{args.scene} {args.size[0]}x{args.size[1]} {args.spp} spp, cancel in {stage}: "
              f"returned {got[stage][0]:.2f} s after it (cancelled: {got[stage][1]})", flush=True)
    return got


if __name__ == "__main__":
    main()

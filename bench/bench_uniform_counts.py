"""Uniform's error per sample by sample count: relMSE x spp of uniform renders at each count.

The equal-time ratio compares the adaptive render with a uniform render of N samples per pixel.
It reads as the equal-spp ratio times N / 64 only if uniform's error falls as 1 / N. The
stratification grid (``sampling.grid_shape``) changes with the count, so this measures how far
that holds (docs/math.md section 3, "Eleventh session").

Usage:
    .venv/bin/python bench/bench_uniform_counts.py [--scenes helicopter] [--scale 1.0]
        [--counts 64 68 72 75 77 78 80 81 84 88 90 96 100] [--seeds 1 2 3] [--ref-spp 4096]
        [--out /tmp/covblur_bench_adaptive]

Per scene and count: uniform renders at that count, one per seed, and their relMSE against the
converged reference of bench_quality's ``scene_setup`` (cached in ``--out``; ``test``: the
defocus-and-motion test scene). Printed per count: the grid (columns x rows), the mean over the
seeds of relMSE x spp, each seed's, and the mean's deviation from the median over the counts.
"""
from __future__ import annotations

import argparse
import pathlib
import sys
import tempfile

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

import numpy as np  # noqa: E402

import core  # noqa: E402
from bench_quality import scene_setup  # noqa: E402
from core.sampling import grid_shape  # noqa: E402
from core.settings import RenderSettings  # noqa: E402

COUNTS = (64, 68, 72, 75, 77, 78, 80, 81, 84, 88, 90, 96, 100)


def per_sample_errors(scene, ref, counts, seeds) -> dict:
    """{count: (S,) relMSE x count of uniform renders of ``scene`` at that count, one per seed}."""
    return {n: np.array([ref.relmse(core.render(scene, RenderSettings(mode="uniform", spp=n, seed=s))
                                    .image[..., :3].astype(np.float64)) * n for s in seeds])
            for n in counts}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", nargs="+", default=["helicopter"])
    ap.add_argument("--counts", nargs="+", type=int, default=list(COUNTS))
    ap.add_argument("--seeds", nargs="+", type=int, default=[1, 2, 3])
    ap.add_argument("--scale", type=float, default=1.0)
    ap.add_argument("--ref-spp", type=int, default=4096)
    ap.add_argument("--out", default=str(pathlib.Path(tempfile.gettempdir()) / "covblur_bench_adaptive"))
    args = ap.parse_args(argv)
    args.spp, args.paths = 0, 16            # (scene_setup's other fields, unused here)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results = {}
    for name in args.scenes:
        scene, ref, _, _ = scene_setup(name, args, out)
        got = per_sample_errors(scene, ref, args.counts, args.seeds)
        median = float(np.median([e.mean() for e in got.values()]))
        print(f"{name}: count | grid | relMSE x spp (mean of {len(args.seeds)} seeds) | per seed | vs median")
        for n, e in got.items():
            m, k = (int(v[0]) for v in grid_shape(np.array([n])))
            print(f"  {n:5d} {m:3d} x {k:<4d} {e.mean():.4e}  " + " ".join(f"{x:.3e}" for x in e)
                  + f"  {e.mean() / median - 1:+.1%}", flush=True)
        results[name] = dict(errors=got, median=median)
    return results


if __name__ == "__main__":
    main()

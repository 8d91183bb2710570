"""Equal-spp error ratio adaptive / uniform over several seeds: the measurement behind the
adaptive renderer's tuning (prediction, allocation, reconstruction constants).

Usage:
    .venv/bin/python bench/bench_quality.py [--scenes snooker helicopter test] [--seeds 1 2 3 4 5 6]
        [--scale 0.5] [--spp 32] [--paths 16] [--ref-spp 1024] [--set core.adaptive.VARIANCE_SHARE=0.4 ...]
        [--settings max_samples=1024 ...] [--out /tmp/covblur_bench_adaptive]

Per scene and seed: one adaptive and one uniform render at ``--spp`` with that seed (sample scenes:
exported as bench_adaptive does, threads=1, ``--paths`` covariance paths per tile; ``test``: the defocus-and-motion
scene of tests/core/test_adaptive_render.py at 48x32, 16 spp, covariance_paths 8, as its
equal-budget test), relMSE against a converged uniform reference (``--ref-spp``, seed 12345 for the
sample scenes as bench_adaptive, a pair of renders with their own seeds whose noise is taken out
of every relMSE (``reference.Reference``; cached in ``--out``), a pair at 256 spp for ``test``). Prints the
ratio relMSE(adaptive) / relMSE(uniform) per seed and its mean: one seed's ratio varies by tens of
percent (a few highlight pixels), so only means over several seeds decide. ``--set module.NAME=value``
overrides a module constant before rendering (float or int), to compare variants back to back;
``--settings NAME=value`` sets a RenderSettings field of the adaptive renders. At budgets of 128
spp and up, use a reference of 4096 spp: the estimate of the reference's own noise that is taken
out is itself noisy, the less so the smaller that noise is.
"""
from __future__ import annotations

import argparse
import ast
import importlib
import pathlib
import sys
import tempfile

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))
sys.path.insert(0, str(ROOT / "tests" / "core"))

import numpy as np  # noqa: E402

import core  # noqa: E402
from bench_adaptive import exported  # noqa: E402
from core.settings import RenderSettings  # noqa: E402
from reference import reference  # noqa: E402


def scene_setup(name, args, out):
    """(scene, reference.Reference, spp, extra RenderSettings) of a bench scene."""
    if name == "test":
        from test_adaptive_render import defocus_motion_scene

        scene = defocus_motion_scene()
        return scene, reference(scene, 256, seeds=(7, 8)), 16, dict(covariance_paths=8)
    scene = exported(name, args.scale, out)
    ref = reference(scene, args.ref_spp, out / f"{name}_{args.scale:g}_ref{args.ref_spp}")
    return scene, ref, args.spp, dict(threads=1, covariance_paths=args.paths)


def _number(value: str):
    """``value`` as a Python literal: an int, a float or a tuple of them ("(0.6,0.4)")."""
    return ast.literal_eval(value)


def override(assignments):
    """Apply ``module.NAME=value`` overrides (value parsed as a literal: int, float, tuple)."""
    for a in assignments:
        target, value = a.split("=", 1)
        module, name = target.rsplit(".", 1)
        mod = importlib.import_module(module)
        if not hasattr(mod, name):
            raise SystemExit(f"{module} has no constant {name}")
        setattr(mod, name, _number(value))


def settings_overrides(assignments) -> dict:
    """RenderSettings fields from ``NAME=value`` strings (int, float, or None for "none")."""
    fields = set(RenderSettings.__dataclass_fields__)
    out = {}
    for a in assignments:
        name, value = a.split("=", 1)
        if name not in fields:
            raise SystemExit(f"RenderSettings has no field {name}")
        out[name] = None if value.lower() == "none" else _number(value)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", nargs="+", default=["snooker", "helicopter", "test"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[1, 2, 3, 4, 5, 6])
    ap.add_argument("--scale", type=float, default=0.5)
    ap.add_argument("--spp", type=int, default=32)
    ap.add_argument("--paths", type=int, default=16)
    ap.add_argument("--ref-spp", type=int, default=1024)
    ap.add_argument("--set", nargs="*", default=[], metavar="module.NAME=value")
    ap.add_argument("--settings", nargs="*", default=[], metavar="NAME=value")
    ap.add_argument("--out", default=str(pathlib.Path(tempfile.gettempdir()) / "covblur_bench_adaptive"))
    args = ap.parse_args(argv)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    override(args.set)
    extra = settings_overrides(args.settings)
    for name in args.scenes:
        scene, ref, spp, kw = scene_setup(name, args, out)
        kw.update(extra)
        ratios = []
        for seed in args.seeds:
            ada = core.render(scene, RenderSettings(spp=spp, seed=seed, **kw)).image[..., :3]
            uni = core.render(scene, RenderSettings(mode="uniform", spp=spp, seed=seed,
                                                    threads=kw.get("threads", 0))).image[..., :3]
            ratios.append(ref.relmse(ada) / ref.relmse(uni))
        print(f"{name:10s} {' '.join(f'{r:.3f}' for r in ratios)}  mean {np.mean(ratios):.3f}", flush=True)


if __name__ == "__main__":
    main()

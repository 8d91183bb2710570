"""Where the adaptive renderer's error is: its demodulated radiance against its albedo, by kind of
pixel (the measurement behind the ninth session's analysis in docs/math.md section 3).

Usage:
    .venv/bin/python bench/bench_error_parts.py [--scenes snooker helicopter] [--scale 1.0] [--spp 64]
        [--seeds 1 2 3] [--paths 16] [--ref-spp 4096] [--albedo-spp 1024] [--out /tmp/covblur_bench_adaptive]

The adaptive image is E x A, the reconstructed demodulated radiance times the reconstructed albedo
(``core.reconstruct.reconstruct_parts``). Per scene and seed: one adaptive render, whose
reconstruction is done by ``reconstruct_parts`` to keep E and A, and one uniform render at the
same spp and seed (scenes and references as bench_quality.py's ``scene_setup``: error maps with
the reference's own noise taken out, ``reference.Reference.error_map``). Exact factors:
A* is the Albedo pass of a uniform render at ``--albedo-spp`` (seed 4321, cached in ``--out``),
floored as the reconstruction floors it, and E* = reference / A*. Printed per scene: relMSE ratios
to uniform's (summed over the seeds, then divided) of the image, of E x A* (what is left with an
exact albedo) and of E* x A (with an exact demodulated radiance), over the whole image and over a
partition of its pixels: the confluence pixels (Confluence pass), the other pixels with a narrow
filter (Filter pass major std under NARROW_PX), the rest; each row with its share of the pixels
and of the adaptive error. Last line: the pixels whose adaptive error (mean over the seeds) is
above uniform's, their share of the pixels and of each renderer's error. A* has its own noise
(1/16 of a 64-spp render's at 1024 spp), which the exact-factor rows keep.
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
from core import adaptive  # noqa: E402
from core.reconstruct import ALBEDO_FLOOR, reconstruct_parts  # noqa: E402
from core.settings import RenderSettings  # noqa: E402

NARROW_PX = 1.0        # px: a filter whose major std is below this counts as narrow
ALBEDO_SEED = 4321


def adaptive_parts(scene, settings):
    """(Result, E, A) of an adaptive render whose reconstruction is done by ``reconstruct_parts``
    (the same image, E x A), keeping the demodulated radiance E and the albedo A (H, W, 3)."""
    kept = {}
    original = adaptive.reconstruct

    def parts(*args, **kw):
        kept["E"], kept["A"] = reconstruct_parts(*args, **kw)
        return kept["E"] * kept["A"]

    adaptive.reconstruct = parts
    try:
        result = core.render(scene, settings)
    finally:
        adaptive.reconstruct = original
    return result, kept["E"], kept["A"]


def exact_albedo(scene, name, args, out) -> np.ndarray:
    """(H, W, 3) the Albedo pass of a uniform render at ``args.albedo_spp``, floored at
    ALBEDO_FLOOR (cached for the sample scenes)."""
    path = out / f"{name}_{args.scale:g}_albedo{args.albedo_spp}.npy"
    if name != "test" and path.exists():
        albedo = np.load(path)
    else:
        r = core.render(scene, RenderSettings(mode="uniform", spp=args.albedo_spp, seed=ALBEDO_SEED))
        albedo = r.passes["Albedo"].astype(np.float64)
        if name != "test":
            np.save(path, albedo)
    return np.maximum(albedo, ALBEDO_FLOOR)


def parts(name, args, out) -> dict:
    """Summed error maps over the seeds ("image", "exact A", "exact E", "uniform": (H, W)) and
    the pixel masks ("confluence", "narrow", "rest": (H, W) bool) of scene ``name``."""
    scene, ref, spp, kw = scene_setup(name, args, out)
    a_exact = exact_albedo(scene, name, args, out)
    e_exact = ref.image / a_exact
    sums = dict.fromkeys(("image", "exact A", "exact E", "uniform"), 0.0)
    for seed in args.seeds:
        r, E, A = adaptive_parts(scene, RenderSettings(spp=spp, seed=seed, **kw))
        uni = core.render(scene, RenderSettings(mode="uniform", spp=spp, seed=seed)).image[..., :3]
        for key, x in (("image", r.image[..., :3]), ("exact A", E * a_exact), ("exact E", e_exact * A),
                       ("uniform", uni)):
            sums[key] = sums[key] + ref.error_map(x.astype(np.float64))
    confluence = r.passes["Confluence"][..., 0] > 0
    narrow = ~confluence & (r.passes["Filter"][..., 0] < NARROW_PX)
    return dict(sums, confluence=confluence, narrow=narrow, rest=~confluence & ~narrow)


def table(p) -> list:
    """Rows (label, share of pixels, share of adaptive error, ratios image / exact A / exact E to
    uniform) of ``parts``' output, the whole image first, then its partition."""
    rows = []
    total = p["image"].sum()
    for label in ("all", "confluence", "narrow", "rest"):
        m = np.ones(p["image"].shape, bool) if label == "all" else p[label]
        u = p["uniform"][m].sum()
        ratios = [p[k][m].sum() / u if u > 0 else float("nan") for k in ("image", "exact A", "exact E")]
        rows.append((label, m.mean(), p["image"][m].sum() / total, *ratios))
    return rows


def worse(p) -> tuple:
    """(share of pixels, of the adaptive error, of the uniform error) where adaptive's is above
    uniform's."""
    m = p["image"] > p["uniform"]
    return m.mean(), p["image"][m].sum() / p["image"].sum(), p["uniform"][m].sum() / p["uniform"].sum()


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", nargs="+", default=["snooker", "helicopter"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[1, 2, 3])
    ap.add_argument("--scale", type=float, default=1.0)
    ap.add_argument("--spp", type=int, default=64)
    ap.add_argument("--paths", type=int, default=16)
    ap.add_argument("--ref-spp", type=int, default=4096)
    ap.add_argument("--albedo-spp", type=int, default=1024)
    ap.add_argument("--out", default=str(pathlib.Path(tempfile.gettempdir()) / "covblur_bench_adaptive"))
    args = ap.parse_args(argv)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results = {}
    for name in args.scenes:
        p = parts(name, args, out)
        results[name] = dict(rows=table(p), worse=worse(p))
        print(f"{name}: pixels | share of pixels | share of adaptive error | adaptive / uniform | "
              f"E x exact A | exact E x A")
        for label, px, err, *ratios in results[name]["rows"]:
            print(f"  {label:10s} {px:6.3f} {err:6.3f}   " + "  ".join(f"{r:6.3f}" for r in ratios))
        px, e_ada, e_uni = results[name]["worse"]
        print(f"  worse than uniform: {px:.3f} of the pixels, {e_ada:.3f} of adaptive's error, "
              f"{e_uni:.3f} of uniform's", flush=True)
    return results


if __name__ == "__main__":
    main()

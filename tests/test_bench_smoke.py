"""The benchmark command at smoke size (one scene at 32x18, two budgets) writes its tables and plot
with finite numbers, and its metrics and log-log helpers behave as documented."""
import csv
import importlib.util
import math
import pathlib
import subprocess
import sys

import numpy as np
import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("bench_run", ROOT / "bench" / "run.py")
bench = importlib.util.module_from_spec(_spec)
sys.modules["bench_run"] = bench  # dataclasses look their module up by name
_spec.loader.exec_module(bench)


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench")
    cmd = [sys.executable, str(ROOT / "bench" / "run.py"), "--scenes", "snooker", "--scale", "0.1",
           "--budgets", "1", "4", "--cycles-budgets", "1", "4", "--ref-spp", "16", "--cycles-ref-spp", "32",
           "--out", str(out)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return out


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_every_renderer_and_budget_has_finite_errors(smoke_run):
    rows = _rows(smoke_run / "results.csv")
    measured = [r for r in rows if not r["renderer"].endswith("reference")]
    assert sorted((r["renderer"], int(r["budget"])) for r in measured) == sorted(
        (k, b) for k in bench.RENDERERS for b in (1, 4))
    for r in measured:
        assert r["error"] == "", r
        seconds, relmse, rmse, ssim = (float(r[k]) for k in ("seconds", "relmse", "rmse", "ssim"))
        assert math.isfinite(seconds) and seconds > 0
        assert math.isfinite(relmse) and relmse > 0 and math.isfinite(rmse) and rmse > 0
        assert -1.0 <= ssim <= 1.0
        against = "covblur uniform 16 spp" if r["renderer"].startswith("covblur") else "cycles 32 spp"
        assert r["reference"] == against
    refs = {r["renderer"] for r in rows if r["renderer"].endswith("reference")}
    assert refs == {"covblur-reference", "cycles-reference"}


def test_comparison_tables_markdown_and_plot_are_written(smoke_run):
    eq = _rows(smoke_run / "equal_time.csv")
    assert [int(e["budget"]) for e in eq] == [1, 4]
    assert all(math.isfinite(float(e["relmse_adaptive"])) for e in eq)
    ttq = _rows(smoke_run / "time_to_quality.csv")
    assert [float(q["relmse"]) for q in ttq] == list(bench.THRESHOLDS)
    md = (smoke_run / "results.md").read_text()
    for heading in ("## Every render", "## Equal time", "## Time to reach"):
        assert heading in md
    for renderer in bench.RENDERERS:
        assert f"| snooker | {renderer} |" in md
    png = (smoke_run / "snooker.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 5000


def test_metrics():
    rng = np.random.default_rng(3)
    ref = rng.random((24, 30, 3))
    assert bench.rel_mse(ref, ref) == 0.0 and bench.rmse(ref, ref) == 0.0
    assert bench.ssim(ref, ref) == pytest.approx(1.0)
    x = ref + 0.1
    assert bench.rel_mse(x, ref) == pytest.approx(np.mean(0.01 / (ref ** 2 + 1e-2)))
    assert bench.rmse(x, ref) == pytest.approx(0.1)
    noisy = ref + rng.normal(0, 0.2, ref.shape)
    noisier = ref + rng.normal(0, 0.4, ref.shape)
    assert bench.ssim(noisier, ref) < bench.ssim(noisy, ref) < 0.99


def test_loglog_interpolation_and_time_to_error():
    t = np.array([1.0, 2.0, 4.0, 8.0])
    e = 0.1 / t  # a power law is a straight line in log-log
    assert bench.interp_loglog(3.0, t, e) == pytest.approx(0.1 / 3.0)
    assert math.isnan(bench.interp_loglog(10.0, t, e))
    assert bench.time_to_error(0.03, t, e) == pytest.approx(0.1 / 0.03)
    assert bench.time_to_error(0.5, t, e) == 1.0
    assert math.isnan(bench.time_to_error(1e-3, t, e))


def test_reanalyse_rewrites_the_same_tables_without_rendering(smoke_run):
    before = (smoke_run / "equal_time.csv").read_text()
    (smoke_run / "equal_time.csv").unlink()
    (smoke_run / "results.md").unlink()
    proc = subprocess.run([sys.executable, str(ROOT / "bench" / "run.py"), "--reanalyse", str(smoke_run)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert (smoke_run / "equal_time.csv").read_text() == before
    assert "## Every render" in (smoke_run / "results.md").read_text()


def test_equal_time_bounds_outside_the_measured_range():
    t, e = [1.0, 2.0, 4.0], [0.1, 0.05, 0.025]
    assert bench.equal_time_ratio(2.0, 0.05, t, e) == (pytest.approx(1.0), "=")
    assert bench.equal_time_ratio(8.0, 0.05, t, e) == (pytest.approx(2.0), ">=")
    assert bench.equal_time_ratio(0.5, 0.05, t, e) == (pytest.approx(0.5), "<=")
    assert bench._verdict(2.0, ">=") == "covblur LOSES" and bench._verdict(0.5, ">=") == "undecided"
    assert bench._verdict(0.5, "<=") == "covblur wins" and bench._verdict(2.0, "<=") == "undecided"


def test_speedup_kinds_when_only_one_renderer_reaches_the_error():
    def row(renderer, budget, seconds, relmse):
        return bench.Row("s", renderer, budget, budget, seconds, relmse, 0.1, 0.9, "ref")
    rows = [row("covblur-adaptive", 2, 1.0, 0.05), row("covblur-adaptive", 4, 2.0, 0.02),
            row("covblur-uniform", 2, 0.5, 0.02), row("covblur-uniform", 4, 1.0, 0.005)]
    q = bench.time_to_quality(rows, "s")[0]  # relMSE 1e-2: uniform reaches it, adaptive does not
    assert math.isnan(q["t_covblur-adaptive"])
    assert q["speedup_kind_vs_covblur-uniform"] == "<"
    assert q["speedup_vs_covblur-uniform"] == pytest.approx(q["t_covblur-uniform"] / 2.0)
    assert "covblur LOSES" in bench._speed(q, "covblur-uniform")
    assert q["speedup_kind_vs_cycles"] == "" and bench._speed(q, "cycles") == "n/a"


def test_error_parts_partition_the_image_and_exact_factors_lower_the_error(tmp_path):
    """bench_error_parts on the defocus-and-motion test scene (48x32, 16 spp, two seeds): the
    kinds of pixels partition the image and its adaptive error, adaptive beats uniform at equal
    spp, and swapping either reconstructed factor for an exact one lowers the error."""
    spec = importlib.util.spec_from_file_location("bench_error_parts", ROOT / "bench" / "bench_error_parts.py")
    parts = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(parts)
    got = parts.main(["--scenes", "test", "--seeds", "1", "2", "--albedo-spp", "64", "--out", str(tmp_path)])
    rows = {label: rest for label, *rest in got["test"]["rows"]}
    assert list(rows) == ["all", "confluence", "narrow", "rest"]
    assert rows["all"][:2] == [1.0, 1.0]
    for i in (0, 1):
        assert sum(rows[k][i] for k in ("confluence", "narrow", "rest")) == pytest.approx(1.0)
    image, exact_a, exact_e = rows["all"][2:]
    assert 0 < image < 1.0
    assert 0 < exact_a < image and 0 < exact_e < image
    px, e_ada, e_uni = got["test"]["worse"]
    assert 0 < px < 1 and 0 < e_uni < e_ada < 1


def test_uniform_counts_measures_the_error_per_sample_of_each_count(tmp_path):
    """bench_uniform_counts on the defocus-and-motion test scene: one positive relMSE x spp per
    count and seed, their median among them, and more samples giving less error."""
    spec = importlib.util.spec_from_file_location("bench_uniform_counts", ROOT / "bench" / "bench_uniform_counts.py")
    counts = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(counts)
    got = counts.main(["--scenes", "test", "--counts", "2", "9", "--seeds", "1", "2", "--out", str(tmp_path)])["test"]
    errors = got["errors"]
    assert sorted(errors) == [2, 9] and all(e.shape == (2,) and np.all(e > 0) for e in errors.values())
    assert min(e.mean() for e in errors.values()) <= got["median"] <= max(e.mean() for e in errors.values())
    assert errors[9].mean() / 9 < errors[2].mean() / 2


def test_reference_pair_takes_its_own_noise_out_of_relmse():
    """An image and a reference pair, each the truth plus independent noise: relMSE against the
    pair's mean overstates the image's error by the reference's own; ``Reference.relmse`` takes
    it out (within the estimate's noise, far below the reference's share)."""
    sys.path.insert(0, str(ROOT))
    spec = importlib.util.spec_from_file_location("bench_reference", ROOT / "bench" / "reference.py")
    reference = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(reference)
    rng = np.random.default_rng(11)
    truth = rng.random((180, 320, 3))
    x = truth + rng.normal(0, 0.05, truth.shape)
    r1, r2 = (truth + rng.normal(0, 0.04, truth.shape) for _ in range(2))
    ref = reference.Reference.from_pair(r1, r2)
    exact = reference.relmse(x, truth)
    raw = reference.relmse(x, ref.image)
    own = reference.relmse(ref.image, truth)
    assert raw - exact == pytest.approx(own, rel=0.05)            # the bias the pair's mean leaves
    assert ref.floor == pytest.approx(own, rel=0.05)
    assert abs(ref.relmse(x) - exact) < 0.05 * (raw - exact)
    assert ref.error_map(x).shape == (180, 320)
    assert ref.error_map(x).mean() == pytest.approx(ref.relmse(x))

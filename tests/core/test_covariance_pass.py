"""The covariance pass skips the chain of paths that cannot enter a pixel's eq. 21 average."""
import numpy as np
import pytest

import core.covariance_pass as covariance_pass
from core.build import SceneBuilder, look_at, plane_mesh, translate
from core.covariance_pass import CovarianceTracer
from core.occlusion_grid import OcclusionGrid
from core.settings import RenderSettings
from core.uniform import TraceContext

K = 4


@pytest.fixture(scope="module")
def spot_lit():
    """A floor lit by a narrow spot: most of it gets no light (zero-weight paths)."""
    b = SceneBuilder(16, 12)
    v, f, _ = plane_mesh(4, 4)
    b.mesh(v, f, b.material(specular_weight=0.3, roughness=0.3))
    b.spot_light((40, 40, 40), translate(0, 0, 3), 0.3)
    b.set_camera(look_at((0, -4, 3), (0, 0, 0)))
    scene = b.build()
    ctx = TraceContext(scene, RenderSettings())
    tracer = CovarianceTracer(ctx, OcclusionGrid.build(scene, 16, np.random.default_rng(0)))
    rng = np.random.default_rng(2)
    n = 400 * K
    px = rng.random((n, 2)) * [16, 12]
    yield tracer, px, rng.random((n, 2)), rng.random(n)
    ctx.accel.close()


def _needed(weight, hit):
    pos = weight > 0
    return hit & (pos | ~np.repeat(pos.reshape(-1, K).any(axis=1), K))


def test_zero_weight_paths_of_weighted_groups_are_not_traced(spot_lit):
    tracer, px, lens, time = spot_lit
    full = tracer.paths(px, lens, time, np.random.default_rng(7))
    grouped = tracer.paths(px, lens, time, np.random.default_rng(7), K)
    need = _needed(full[1], full[6] >= 0)
    skipped = (full[6] >= 0) & ~need
    assert skipped.sum() > 0.2 * px.shape[0] and need.sum() > 50
    np.testing.assert_array_equal(grouped[0][..., need], full[0][..., need])
    assert np.all(grouped[0][..., skipped] == 0) and np.any(full[0][..., skipped] != 0)
    for a, b in zip(grouped[1:], full[1:]):                 # weights, flags, objects: every path
        np.testing.assert_array_equal(a, b)
    # ... so the field of the pass is the same with the skipping switched off
    f1 = tracer.trace(np.arange(16 * 12), K, np.random.default_rng(3))
    keep = covariance_pass.SKIP_KEEP_MAX
    covariance_pass.SKIP_KEEP_MAX = 0.0
    try:
        f0 = tracer.trace(np.arange(16 * 12), K, np.random.default_rng(3))
    finally:
        covariance_pass.SKIP_KEEP_MAX = keep
    np.testing.assert_array_equal(f1.S, f0.S)
    np.testing.assert_array_equal(f1.weight, f0.weight)


def test_groups_whose_weighted_paths_fail_trace_the_skipped_ones(spot_lit, monkeypatch):
    tracer, px, lens, time = spot_lit
    full = tracer.paths(px, lens, time, np.random.default_rng(7))
    hit = full[6] >= 0
    pos = full[1] > 0
    mixed = np.flatnonzero((pos & hit).reshape(-1, K).any(1) & (~pos & hit).reshape(-1, K).any(1))
    g = mixed[0]
    rows = np.arange(g * K, (g + 1) * K)
    hits = np.flatnonzero(hit)
    calls = []
    real = tracer._covariances

    def failing(q, *args):
        X = real(q, *args)
        if not calls:              # the weighted paths of group g come out non-finite
            X[..., np.isin(hits[q], rows[pos[rows]])] = np.nan
        calls.append(hits[q])
        return X

    monkeypatch.setattr(tracer, "_covariances", failing)
    grouped = tracer.paths(px, lens, time, np.random.default_rng(7), K)
    assert len(calls) == 2 and set(calls[1]) == set(rows[hit[rows] & ~pos[rows]])
    again = rows[hit[rows] & ~pos[rows]]
    np.testing.assert_array_equal(grouped[0][..., again], full[0][..., again])

import numpy as np
import pytest

from core.allocate import (allocate, budget_for_error, budget_for_time, estimated_relmse, top_up,
                           variance_weights)


def test_counts_follow_density_and_keep_budget():
    rng = np.random.default_rng(1)
    d = rng.uniform(0.1, 10.0, 5000)
    c = allocate(d, 16 * d.size, 1, 256)
    assert c.sum() == 16 * d.size
    assert c.min() >= 1 and c.max() <= 256
    # proportional where no clamp binds: counts / density nearly constant
    free = (c > 1) & (c < 256)
    ratio = c[free] / d[free]
    assert np.std(ratio) / np.mean(ratio) < 0.2
    assert np.corrcoef(c, d)[0, 1] > 0.99


def test_clamps_hand_budget_to_others():
    d = np.array([1000.0, 1.0, 1.0, 1.0])
    c = allocate(d, 40, 2, 16)
    assert c[0] == 16 and c.sum() == 40 and np.all(c[1:] == 8)
    assert allocate(d, 1, 2, 16).tolist() == [2, 2, 2, 2]          # below the floor
    assert allocate(d, 1e6, 2, 16).tolist() == [16, 16, 16, 16]    # above the ceiling


def test_fixed_pixels_keep_their_count_and_the_rest_shares_the_budget():
    d = np.arange(10, dtype=float) + 1.0
    fixed = np.full(10, -1)
    fixed[:2] = 30                          # clipped to max_samples = 20
    c = allocate(d, 60, 1, 20, fixed)
    assert c[:2].tolist() == [20, 20] and c.sum() == 60
    assert np.all(np.diff(c[2:]) >= 0)      # the others still follow their density


def test_bad_densities_are_conservative_and_zero_density_spread():
    d = np.array([np.nan, np.inf, 0.0, 0.0, 1.0])
    c = allocate(d, 30, 1, 10)
    assert c[0] == 10 and c[1] == 10 and c.sum() == 30
    assert allocate(np.zeros(4), 20, 1, 10).tolist() == [5, 5, 5, 5]
    with pytest.raises(ValueError):
        allocate(d, 10, 5, 2)


def test_time_and_error_budgets():
    assert budget_for_time(2.0, 1e-3) == pytest.approx(2000)
    assert budget_for_time(-1.0, 1e-3) == 0
    with pytest.raises(ValueError):
        budget_for_time(1.0, 0.0)
    assert budget_for_error(1000, 0.04, 0.01) == pytest.approx(4000)
    assert budget_for_error(1000, 0.001, 0.01) == pytest.approx(1000)
    rng = np.random.default_rng(0)
    mean = np.full((100, 3), 2.0)
    var = np.full((100, 3), 0.5)
    n = np.full(100, 10)
    assert estimated_relmse(mean, var, n) == pytest.approx(0.05 / 4.01)
    # the estimate matches the actual error of means of random samples
    x = rng.normal(2.0, np.sqrt(0.5), (100, 10, 3))
    actual = np.mean((x.mean(1) - 2.0) ** 2 / (4 + 1e-2))
    assert 0.5 < actual / estimated_relmse(mean, var, n) < 2.0


def test_top_up_fills_above_what_each_pixel_has():
    w = np.array([1.0, 1.0, 4.0, 0.0, 2.0])
    spent = np.array([2, 30, 2, 2, 2])
    extra = top_up(w, spent, spent.sum() + 40, 64)
    assert extra.dtype == np.int64 and extra.min() >= 0 and extra.sum() == 40
    assert extra[1] == 0 and extra[3] == 0        # above its share already; no weight
    final = spent + extra
    # where neither the floor nor the cap binds, the final counts follow the weights
    assert abs(final[2] / final[0] - 4.0) < 0.5 and abs(final[4] / final[0] - 2.0) < 0.3
    # the cap binds: the rest goes to the others; nothing to give: nothing given
    capped = top_up(w, spent, spent.sum() + 40, 8)
    assert (spent + capped).max() <= 30 and np.all((spent + capped)[[0, 2, 4]] <= 8)
    assert top_up(w, spent, spent.sum(), 64).sum() == 0
    assert top_up(np.zeros(5), spent, 1e6, 64).sum() == 0
    assert top_up(np.array([np.nan, 1.0, np.inf, -1.0, 1.0]), spent, spent.sum() + 10, 64)[[0, 2, 3]].sum() == 0


def test_top_up_meets_its_total_exactly_whatever_the_round_off():
    """The water level's float sum can fall a hair below the goal (24575.999999999996 for a
    24576-sample render of the test scene, which then came out one sample short); the rounding
    still meets the goal, or every weighted pixel's cap."""
    rng = np.random.default_rng(0)
    for _ in range(300):
        p = int(rng.integers(10, 3000))
        w = rng.random(p) ** 3
        w[rng.random(p) < 0.05] = 0.0
        spent = rng.integers(0, 20, p)
        goal = int(spent.sum() + rng.integers(1, 30 * p))
        extra = top_up(w, spent, goal, 512)
        room = (np.maximum(spent, 512) - spent)[w > 0].sum()
        assert extra.min() >= 0 and np.all(spent + extra <= np.maximum(spent, 512))
        assert spent.sum() + extra.sum() == min(goal, spent.sum() + room)


def test_variance_weights_follow_relative_noise_over_filter_area():
    h, w = 8, 8
    mean = np.full((h * w, 3), 0.5)
    var = np.full((h * w, 3), 0.01)
    var[:32] = 0.16                                 # the top half is 16 times as noisy
    counts = np.full(h * w, 8)
    area = np.ones(h * w)
    wt = variance_weights(mean, var, counts, area, w, h).reshape(h, w)
    assert np.allclose(wt[:3], np.sqrt(0.16 / 0.26)) and np.allclose(wt[5:], np.sqrt(0.01 / 0.26))
    # a 4 times wider filter footprint averages 4 times the pixels: half the weight
    wide = variance_weights(mean, var, counts, np.full(h * w, 4.0), w, h).reshape(h, w)
    assert np.allclose(wide, wt / 2)
    # a pixel with one sample (no variance of its own) takes its 3 x 3 neighbours'
    c1 = counts.copy()
    c1[6 * w + 6] = 1
    var1 = var.copy()
    var1[6 * w + 6] = 0.0
    assert np.isclose(variance_weights(mean, var1, c1, area, w, h).reshape(h, w)[6, 6], wt[6, 6])
    # a quiet pixel beside noisy ones counts as noisy as its neighbourhood; noisier alone stays
    assert wt[4, 0] > wt[5, 0] and np.all(np.isfinite(wt))


def _plain_bisection(d, lo, hi, total):
    """_scaled_to_total's scale found by evaluating every entry at each step."""
    pos = d[d > 0]
    a = np.log(max(float(np.min(lo)), 1e-3) / pos.max()) - 1.0
    b = np.log(float(np.max(hi)) / pos.min()) + 1.0
    for _ in range(200):
        m = 0.5 * (a + b)
        if np.clip(np.exp(m) * d, lo, hi).sum() < total:
            a = m
        else:
            b = m
    return np.exp(b)


@pytest.mark.parametrize("per_entry_lo", [False, True])
def test_settled_bisection_finds_the_scale_of_a_plain_one(per_entry_lo):
    # the entries settled step by step (at lo, at hi or linear within the bracket) leave the
    # same scale as evaluating all of them: clamps binding at both ends, zeros, per-entry lo
    from core.allocate import _scaled_to_total
    rng = np.random.default_rng(5)
    d = np.exp(rng.normal(0, 2, 200_000))
    d[rng.random(d.size) < 0.05] = 0.0
    lo = rng.integers(0, 30, d.size).astype(np.float64) if per_entry_lo else 1.0
    hi = 256.0
    base = float(np.sum(np.broadcast_to(lo, d.shape)))
    for total in (base + 2.0 * d.size, base + 20.0 * d.size, base + 120.0 * d.size):
        x = _scaled_to_total(d, (float(d[d > 0].min()), float(d.max())), lo, hi, total)
        s = _plain_bisection(d, lo, hi, total)
        np.testing.assert_allclose(x, np.clip(s * d, lo, hi), rtol=1e-12, atol=1e-12)
        assert x.sum() >= total * (1 - 1e-12)
        assert np.any(x == hi) and np.any(x == np.broadcast_to(lo, d.shape))

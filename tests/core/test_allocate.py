import numpy as np
import pytest

from core.allocate import allocate, budget_for_error, budget_for_time, estimated_relmse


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

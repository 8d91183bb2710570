"""Per-pixel sample allocation: predicted densities -> integer sample counts under a budget.

The adaptive renderer spends a total budget of radiance samples (``spp`` per pixel on average, or
what a time budget or an error target allows) in proportion to the predicted density (paper eq. 23),
with every pixel's count clamped to [min_samples, max_samples] ("water filling": the proportional
share of the clamped pixels is handed to the others so the total stays on budget). Later rounds
add samples above what each pixel has (``top_up``), by the prediction or by the variance of the
samples so far (``variance_weights``).
"""
from __future__ import annotations

import numpy as np

BISECTION_STEPS = 64      # iterations of the bisection on the density scale (log domain)
SETTLE_WIDTH = 1.0        # bracket width (log) from which each bisection step settles entries
RELMSE_EPSILON = 1e-2     # the relMSE denominator's offset (DESIGN.md: (x-ref)^2 / (ref^2 + 1e-2))


def allocate(density: np.ndarray, budget: float, min_samples: int, max_samples: int,
             fixed: np.ndarray | None = None) -> np.ndarray:
    """Integer sample counts for P pixels.

    density: (P,) float64, predicted samples per pixel at any common scale (>= 0; NaN or +inf is
    treated as "needs the maximum", a conservative fallback). budget: total samples wanted.
    fixed: optional (P,) int, a count imposed on a pixel (clipped to the clamps), -1 where the
    density decides (the confluence fallback: plain stratified sampling at the mean budget).
    Returns (P,) int64 counts in [min_samples, max_samples] summing to
    clip(round(budget), P * min_samples, P * max_samples) when the fixed pixels leave room,
    proportional to density where no clamp binds.
    """
    d = np.asarray(density, np.float64).ravel()
    p = d.size
    lo, hi = int(min_samples), int(max_samples)
    if lo < 0 or hi < lo:
        raise ValueError(f"need 0 <= min_samples <= max_samples, got {min_samples}, {max_samples}")
    if p == 0:
        return np.zeros(0, np.int64)
    d = np.where(np.isfinite(d), np.maximum(d, 0.0), np.inf)
    total = int(np.clip(np.rint(budget), p * lo, p * hi))
    out = np.zeros(p, np.int64)
    free = np.ones(p, bool)
    if fixed is not None:
        fx = np.asarray(fixed, np.int64).ravel()
        free = fx < 0
        out[~free] = np.clip(fx[~free], lo, hi)
        total = int(np.clip(total - out[~free].sum(), free.sum() * lo, free.sum() * hi))
    if free.all():            # (no copies of whole-image arrays where no pixel is fixed)
        return _round_to_total(_water_fill(d, float(total), lo, hi), total, lo, hi)
    if free.any():
        x = _water_fill(d[free], float(total), lo, hi)
        out[free] = _round_to_total(x, total, lo, hi)
    return out


def _water_fill(d: np.ndarray, total: float, lo: int, hi: int) -> np.ndarray:
    """Real-valued clip(s * d, lo, hi) with the scale s chosen so the sum is ``total``; +inf
    densities sit at ``hi`` unless even ``lo`` elsewhere leaves too little for them."""
    inf = np.isinf(d)
    finite = ~inf
    n_inf = int(inf.sum())
    x = np.full(d.size, float(lo))
    # forced / infinite pixels first, shared equally if the budget cannot give them all hi
    rest_min = lo * (d.size - n_inf)
    x[inf] = np.clip((total - rest_min) / max(n_inf, 1), lo, hi)
    remaining = total - x[inf].sum()
    every = n_inf == 0
    df = d if every else d[finite]
    if df.size == 0:
        return x
    n_pos = int(np.count_nonzero(df > 0))
    if remaining <= lo * df.size:
        return x
    if n_pos == 0:  # no information: spread evenly
        x[finite] = np.clip(remaining / df.size, lo, hi)
        return x
    n_zero = df.size - n_pos
    if remaining >= hi * n_pos + lo * n_zero:  # all that want samples are full: spread the rest
        spare = (remaining - hi * n_pos) / max(n_zero, 1)
        x[finite] = np.where(df > 0, hi, np.clip(spare, lo, hi))
        return x
    span = (float(np.min(df, where=df > 0, initial=np.inf)), float(df.max()))
    scaled = _scaled_to_total(df, span, lo, hi, remaining)
    if every:
        return scaled
    x[finite] = scaled
    return x


def _scaled_to_total(d, span, lo, hi, total) -> np.ndarray:
    """clip(s d, lo, hi) (lo, hi scalars or like d) for the scale s whose sum reaches ``total``:
    f(s) = sum clip(s d, lo, hi) is continuous and non-decreasing, so bisection on log s between
    bounds from the ``span`` (smallest, largest) of d's positive entries (there are some); the
    upper end, so the sum is >= total.
    Each step also settles the entries whose clip no longer depends on s within the bracket
    [e^a, e^b] (at lo for every s in it, at hi, or s d throughout): their sums and the sum of
    d over the linear ones stand in for them, and the later steps evaluate the others only
    (``_Undecided``). 1280x720, the adaptive render's three allocations: 0.3-0.4 s each with
    every entry at each of the 64 steps."""
    a = np.log(max(float(np.min(lo)), 1e-3) / span[1]) - 1.0
    b = np.log(float(np.max(hi)) / span[0]) + 1.0
    rest = _Undecided(d, lo, hi)
    for _ in range(BISECTION_STEPS):
        m = 0.5 * (a + b)
        if rest.sum(np.exp(m)) < total:
            a = m
        else:
            b = m
        if b - a <= SETTLE_WIDTH:
            rest.settle(np.exp(a), np.exp(b))
    return np.clip(np.exp(b) * d, lo, hi)


class _Undecided:
    """The entries of ``_scaled_to_total``'s sum not yet settled: d, lo, hi of those (1-D), and
    the settled ones' sum (``fixed``, their lo or hi) and sum of d (``slope``, the linear ones)."""

    def __init__(self, d, lo, hi):
        self.d = d
        self.lo = np.broadcast_to(lo, d.shape)
        self.hi = np.broadcast_to(hi, d.shape)
        self.fixed = 0.0
        self.slope = 0.0
        self._buf = np.empty(d.shape)   # (one buffer for every step: fresh pages cost, see heap)

    def sum(self, s) -> float:
        """f(s) = sum clip(s d, lo, hi) over every entry."""
        x = np.multiply(self.d, s, out=self._buf[:self.d.size])
        return self.fixed + s * self.slope + float(np.clip(x, self.lo, self.hi, out=x).sum())

    def settle(self, s0, s1) -> None:
        """Settle the entries whose clip is the same function of s for every s in [s0, s1]."""
        low = s1 * self.d <= self.lo            # at lo throughout (d >= 0: s d grows with s)
        high = s0 * self.d >= self.hi           # at hi throughout
        lin = (s0 * self.d >= self.lo) & (s1 * self.d <= self.hi) & ~low & ~high
        done = low | high | lin
        if not done.any():
            return
        self.fixed += float(self.lo[low].sum()) + float(self.hi[high].sum())
        self.slope += float(self.d[lin].sum())
        keep = ~done
        self.d, self.lo, self.hi = self.d[keep], self.lo[keep], self.hi[keep]


def _round_to_total(x: np.ndarray, total: int, lo: int, hi: int) -> np.ndarray:
    """Floor ``x`` and hand the remainder to the largest fractional parts (largest-remainder
    rounding), staying in [lo, hi] and summing exactly to ``total``."""
    base = np.clip(np.floor(x), lo, hi).astype(np.int64)
    short = total - int(base.sum())
    if short > 0:
        frac = np.where(base < hi, x - base, -1.0)
        idx = np.argpartition(-frac, min(short, x.size) - 1)[:short]
        base[idx] += 1
    elif short < 0:
        frac = np.where(base > lo, x - base, 2.0)
        idx = np.argpartition(frac, min(-short, x.size) - 1)[:-short]
        base[idx] -= 1
    return np.clip(base, lo, hi)


def budget_for_time(seconds_left: float, seconds_per_sample: float) -> float:
    """Samples affordable in ``seconds_left`` at the measured cost per sample (0 if none left)."""
    if not np.isfinite(seconds_per_sample) or seconds_per_sample <= 0:
        raise ValueError(f"seconds_per_sample must be positive and finite, got {seconds_per_sample}")
    return max(0.0, float(seconds_left) / float(seconds_per_sample))


def estimated_relmse(mean: np.ndarray, var: np.ndarray, counts: np.ndarray) -> float:
    """Estimated relMSE of per-pixel means: mean over pixels and channels of
    (var / n) / (mean^2 + 1e-2). mean, var: (P, C) float64 (per-sample variance), counts (P,).
    Pixels with no sample count as relMSE 1. Conservative for the filtered image."""
    n = np.asarray(counts, np.float64)[:, None]
    err = np.where(n > 0, var / np.maximum(n, 1.0), 1.0) / (np.square(mean) + RELMSE_EPSILON)
    return float(np.mean(err)) if err.size else 0.0


def budget_for_error(spent: float, current_error: float, target: float) -> float:
    """Total samples predicted to bring ``current_error`` (relMSE, falls as 1 / samples) down to
    ``target``, given ``spent`` samples so far."""
    if target <= 0:
        raise ValueError(f"error_target must be positive, got {target}")
    return float(spent) * max(1.0, float(current_error) / float(target))


def top_up(weight: np.ndarray, spent: np.ndarray, total: float, max_samples: int) -> np.ndarray:
    """Extra integer counts (P,) >= 0 bringing ``spent`` (P,) int up to ``total`` samples in all,
    so that spent + extra = clip(s * weight, spent, max_samples) for the scale s that meets the
    total (water filling above what each pixel already has: samples are never taken back).
    weight: (P,) float64 >= 0 (non-finite: treated as 0)."""
    w = np.asarray(weight, np.float64).ravel()
    w = np.where(np.isfinite(w), np.maximum(w, 0.0), 0.0)
    have = np.asarray(spent, np.int64).ravel()
    hi = np.maximum(have, int(max_samples))
    goal = int(np.clip(np.rint(total), have.sum(), hi.sum()))
    if goal <= have.sum() or not np.any(w > 0):
        return np.zeros(have.size, np.int64)
    pos = w > 0
    full = np.where(pos, hi, have)
    if full.sum() <= goal:                                    # every weighted pixel full
        return full - have
    # (x sums to the goal up to round-off, either side: rounded to the goal itself)
    x = _scaled_to_total(w, (float(np.min(w, where=pos, initial=np.inf)), float(w.max())), have, hi, goal)
    return _round_to_total(x, goal, have, hi) - have


VARIANCE_POOL = 1          # px: half-width of the box the relative variance is pooled over


def variance_weights(mean: np.ndarray, var: np.ndarray, counts: np.ndarray, area: np.ndarray,
                     width: int, height: int) -> np.ndarray:
    """Budget weights (P,) for the image's P = width * height pixels from their samples so far:
    sqrt(r / A), the count that minimises the summed error r / (n A) for a given total, with r the
    relative per-sample variance mean_c var / (mean^2 + 1e-2) (the relMSE's weighting) pooled as
    max(own, mean over the (2 VARIANCE_POOL + 1)^2 box of pixels with 2 or more samples), so that
    a pixel whose few samples agree does not look noiseless beside noisy ones, and A (P,) the
    number of pixels the pixel's reconstruction filter averages (px^2, >= 1). mean, var: (P, C)
    per-pixel mean and per-sample variance; counts (P,): samples so far. (Pooling by the box
    mean alone, or over 5 x 5, measured worse on the snooker scene: adaptive.VARIANCE_SHARE.)"""
    r = np.mean(np.asarray(var, np.float64) / (np.square(mean) + RELMSE_EPSILON), axis=1)
    ok = np.asarray(counts) >= 2
    r = np.where(ok & np.isfinite(r), r, 0.0)
    num = _box_sum(r.reshape(height, width), VARIANCE_POOL)
    den = _box_sum(ok.reshape(height, width).astype(np.float64), VARIANCE_POOL)
    pooled = np.maximum(r, np.maximum(num / np.maximum(den, 1e-12), 0.0).ravel())   # round-off < 0
    return np.sqrt(pooled / np.maximum(np.asarray(area, np.float64), 1.0))


def _box_sum(a: np.ndarray, k: int) -> np.ndarray:
    """(H, W) sums of ``a`` over (2k + 1)^2 boxes (zero outside the image)."""
    p = np.pad(a, k)
    c = np.zeros((p.shape[0] + 1, p.shape[1] + 1))
    c[1:, 1:] = p.cumsum(0).cumsum(1)
    n = 2 * k + 1
    return c[n:, n:] - c[:-n, n:] - c[n:, :-n] + c[:-n, :-n]

"""prediction.plan: which pixels are sharp (mirrors: mean budget), and what filter they get
(confluence: the small isotropic one)."""
from types import SimpleNamespace

import numpy as np

from core.prediction import SHARP_FILTER_STD, plan


def test_confluence_pixels_get_the_small_isotropic_filter_and_others_eq24():
    w, h = 6, 4
    npx = w * h
    pixels = np.arange(npx)
    S = np.zeros((npx, 5, 5))
    S[:, 0, 0] = S[:, 1, 1] = 1e-4                      # smooth image content: wide eq. 24 filters
    field = SimpleNamespace(S=S, occluded=np.zeros(npx), defocus=np.zeros(npx), motion=np.zeros(npx),
                            mirror=np.zeros(npx), textured=np.zeros(npx), silhouette=np.zeros(npx, bool), block=None)
    field.occluded[0], field.defocus[0], field.motion[0] = 0.5, 2.0, 2.0   # confluence
    field.mirror[5] = 0.9                                                  # a mirror pixel
    mask = np.array([True, True, True, True, True])
    pl = plan(field, pixels, mask, (w, h), 8.0)
    assert pl.confluence[0] and pl.confluence.sum() == 1
    assert pl.sharp[5] and pl.sharp.sum() == 1                # confluence keeps its density's share
    np.testing.assert_allclose(pl.F[0], np.eye(2) * SHARP_FILTER_STD ** 2)
    others = np.flatnonzero(~pl.confluence)          # the mirror pixel keeps its eq. 24 filter
    assert np.all(np.linalg.eigvalsh(pl.F[others])[:, 0] > 4 * SHARP_FILTER_STD ** 2)
    small = plan(field, pixels, mask, (w, h), 0.5)       # a filter_window below the sharp std caps it
    assert np.linalg.eigvalsh(small.F[0]).max() <= 0.5 ** 2 + 1e-12


def test_silhouette_pixels_get_a_larger_budget_share():
    from core.prediction import SILHOUETTE_WEIGHT
    w, h = 6, 4
    npx = w * h
    S = np.zeros((npx, 5, 5))
    S[:, 0, 0] = S[:, 1, 1] = 1e-2
    field = SimpleNamespace(S=S, occluded=np.zeros(npx), defocus=np.zeros(npx), motion=np.zeros(npx),
                            mirror=np.zeros(npx), textured=np.zeros(npx), silhouette=np.zeros(npx, bool), block=None)
    field.silhouette[7] = True
    pl = plan(field, np.arange(npx), np.array([True, True, False, False, False]), (w, h), 8.0)
    assert SILHOUETTE_WEIGHT > 1
    np.testing.assert_allclose(pl.weight[7], SILHOUETTE_WEIGHT * pl.weight[8])
    np.testing.assert_allclose(pl.weight[np.arange(npx) != 7], pl.weight[8])


def test_budget_shares_stay_above_the_floor_of_the_mean_share():
    """A pixel the prediction finds nearly empty (no spectrum) still gets WEIGHT_FLOOR of the mean
    share of density^DENSITY_EXPONENT; the shares above the floor keep their density's."""
    from core.prediction import DENSITY_EXPONENT, WEIGHT_FLOOR
    w, h = 8, 4
    npx = w * h
    S = np.zeros((npx, 5, 5))
    S[4:, 0, 0] = S[4:, 1, 1] = 0.3                       # four pixels with nothing to sample first
    S[-4:, 0, 0] = S[-4:, 1, 1] = 3.0                     # four with much more
    field = SimpleNamespace(S=S, occluded=np.zeros(npx), defocus=np.zeros(npx), motion=np.zeros(npx),
                            mirror=np.zeros(npx), textured=np.zeros(npx), silhouette=np.zeros(npx, bool), block=None)
    pl = plan(field, np.arange(npx), np.array([True, True, False, False, False]), (w, h), 8.0)
    share = pl.density ** DENSITY_EXPONENT
    floor = WEIGHT_FLOOR * share.mean()
    assert 0 < WEIGHT_FLOOR < 1 and share[0] < floor < share[4] < share[-1]
    np.testing.assert_allclose(pl.weight[:4], floor)                   # raised to the floor
    np.testing.assert_allclose(pl.weight[4:], share[4:])               # the others as they were


def test_textured_pixels_get_the_higher_floor_in_proportion_to_their_textured_paths():
    """Where a pixel's paths hit a texture, its share floor rises from WEIGHT_FLOOR towards
    TEXTURED_WEIGHT_FLOOR times the mean share (by the textured fraction); a share above the
    floor keeps its density's."""
    from core.prediction import DENSITY_EXPONENT, TEXTURED_WEIGHT_FLOOR, WEIGHT_FLOOR
    w, h = 8, 4
    npx = w * h
    S = np.zeros((npx, 5, 5))
    S[:, 0, 0] = S[:, 1, 1] = 0.3                        # the same sparse content everywhere ...
    S[-4:, 0, 0] = S[-4:, 1, 1] = 300.0                  # ... but for four dense pixels
    textured = np.zeros(npx)
    textured[:4], textured[4:8], textured[-1] = 1.0, 0.5, 1.0
    field = SimpleNamespace(S=S, occluded=np.zeros(npx), defocus=np.zeros(npx), motion=np.zeros(npx),
                            mirror=np.zeros(npx), textured=textured, silhouette=np.zeros(npx, bool), block=None)
    pl = plan(field, np.arange(npx), np.array([True, True, False, False, False]), (w, h), 8.0)
    share = pl.density ** DENSITY_EXPONENT
    mean = share.mean()
    assert WEIGHT_FLOOR < TEXTURED_WEIGHT_FLOOR and share[0] < WEIGHT_FLOOR * mean
    np.testing.assert_allclose(pl.weight[:4], TEXTURED_WEIGHT_FLOOR * mean)
    np.testing.assert_allclose(pl.weight[4:8], 0.5 * (WEIGHT_FLOOR + TEXTURED_WEIGHT_FLOOR) * mean)
    np.testing.assert_allclose(pl.weight[8:-4], WEIGHT_FLOOR * mean)
    assert share[-1] > TEXTURED_WEIGHT_FLOOR * mean
    np.testing.assert_allclose(pl.weight[-4:], share[-4:])              # above every floor


def test_a_region_plan_is_the_whole_image_plan_with_zero_covariance_outside(monkeypatch):
    # the region path (a scatter into a zeroed image) and the whole-image path (field.S used
    # as it is) agree bit for bit (the share floor, relative to the rendered pixels' mean, aside)
    monkeypatch.setattr("core.prediction.WEIGHT_FLOOR", 0.0)
    rng = np.random.default_rng(3)
    w, h = 9, 7
    npx = w * h
    A = rng.normal(size=(npx, 5, 5)) * 0.05
    S = A @ np.swapaxes(A, 1, 2)
    region = np.flatnonzero((np.arange(npx) % w >= 2) & (np.arange(npx) // w < 5))
    zeros = lambda dtype=float: np.zeros(npx, dtype)
    inside = np.zeros(npx, bool)
    inside[region] = True
    full = SimpleNamespace(S=np.where(inside[:, None, None], S, 0.0), occluded=zeros(),
                           defocus=rng.uniform(0, 3, npx) * inside, motion=rng.uniform(0, 3, npx) * inside,
                           mirror=zeros(), textured=zeros(), silhouette=(rng.random(npx) < 0.2) & inside)
    part = SimpleNamespace(**{k: v[region] for k, v in vars(full).items()}, block=None)
    full.block = None
    mask = np.array([True, True, True, True, True])
    a, b = plan(full, np.arange(npx), mask, (w, h), 8.0), plan(part, region, mask, (w, h), 8.0)
    for name in ("covariance", "source", "density", "weight", "F", "confluence", "sharp"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert np.unique(a.density).size > 3 and a.weight.max() > a.weight.min()


def test_a_tiled_field_is_analysed_once_per_tile_with_the_same_plan(monkeypatch):
    # a field with one row per tile (CovarianceField.block: each pixel's row) gives the plan of
    # the same field expanded to pixels, bit for bit, for the whole image and for a region, and
    # density_and_filter sees one row per tile (plus the zero row of the pixels outside a region)
    import core.density as dn
    rng = np.random.default_rng(5)
    w, h, t = 8, 6, 2
    npx = w * h
    y, x = np.divmod(np.arange(npx), w)
    block = (y // t) * (w // t) + x // t
    A = rng.normal(size=(block.max() + 1, 5, 5)) * 0.05
    tiles = A @ np.swapaxes(A, 1, 2)
    zeros = np.zeros(npx)
    def field(b):             # S: one row per pixel, or per tile with the pixels' rows ``block``
        return SimpleNamespace(S=tiles[block] if b is None else tiles, occluded=zeros,
                               defocus=rng.uniform(0, 3, npx), motion=zeros, mirror=zeros, textured=zeros,
                               silhouette=np.zeros(npx, bool), block=b)
    mask = np.array([True, True, True, True, True])
    rows = []
    orig = dn.density_and_filter
    monkeypatch.setattr(dn, "density_and_filter", lambda S, *a: (rows.append(S.shape[0]), orig(S, *a))[1])
    per_pixel, tiled = field(None), field(block)
    tiled.defocus = per_pixel.defocus
    a, b = plan(per_pixel, np.arange(npx), mask, (w, h), 8.0), plan(tiled, np.arange(npx), mask, (w, h), 8.0)
    assert rows == [npx, block.max() + 1]
    for name in ("covariance", "source", "density", "weight", "F", "confluence", "sharp"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert np.unique(a.density).size > 3
    region = np.flatnonzero(np.arange(npx) % w >= 3)        # a region of a tiled field, and expanded
    rows.clear()
    part = SimpleNamespace(**{k: (v if k == "S" else v[region]) for k, v in vars(tiled).items()})
    part_pixels = SimpleNamespace(**vars(part))
    part_pixels.S, part_pixels.block = tiles[block][region], None
    c, d = plan(part, region, mask, (w, h), 8.0), plan(part_pixels, region, mask, (w, h), 8.0)
    assert rows == [block.max() + 2, region.size + 1]        # (each with the zero row outside)
    for name in ("covariance", "source", "density", "weight", "F", "confluence", "sharp"):
        np.testing.assert_array_equal(getattr(c, name), getattr(d, name))

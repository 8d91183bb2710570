"""Bilinear texture lookup (Cycles' Linear interpolation, repeat wrapping) and equirect mapping."""
import numpy as np

from core import textures
from core.build import SceneBuilder


def _scene(img):
    b = SceneBuilder(4, 4)
    b.texture(img)
    return b.build()


IMG = np.arange(4 * 3 * 3, dtype=float).reshape(4, 3, 3)  # 4 rows, 3 columns


def _uv_of_texel(i, j, h=4, w=3):
    return np.array([(i + 0.5) / w, 1 - (j + 0.5) / h])


def test_texel_centres_return_texels_row_zero_on_top():
    scene = _scene(IMG)
    uv = np.array([_uv_of_texel(i, j) for j in range(4) for i in range(3)])
    got = textures.lookup(scene, np.zeros(len(uv), int), uv)
    np.testing.assert_allclose(got, IMG.reshape(-1, 3), atol=1e-4)


def test_bilinear_between_texels_and_repeat_wrap():
    scene = _scene(IMG)
    mid = (_uv_of_texel(0, 1) + _uv_of_texel(1, 2)) / 2
    got = textures.lookup(scene, np.zeros(3, int), np.array([mid, mid + [1, -2], mid + [-3, 5]]))
    want = IMG[1:3, 0:2].mean(axis=(0, 1))
    np.testing.assert_allclose(got, np.tile(want, (3, 1)), atol=1e-4)
    # u = 0 lies between the last and the first column
    edge = textures.lookup(scene, np.zeros(1, int), np.array([[0.0, 1 - 0.5 / 4]]))
    np.testing.assert_allclose(edge[0], (IMG[0, 0] + IMG[0, 2]) / 2, atol=1e-4)


def test_no_texture_is_one_and_nan_uv_or_texels_are_finite():
    scene = _scene(IMG)
    got = textures.lookup(scene, np.array([-1, 0]), np.array([[0.3, 0.3], [np.nan, np.inf]]))
    np.testing.assert_array_equal(got[0], 1.0)
    assert np.all(np.isfinite(got))
    bad = IMG.copy()
    bad[0, 0] = np.nan
    bad[1, 1] = np.inf
    got = textures.lookup(_scene(bad), np.zeros(3, int), np.array([_uv_of_texel(0, 0), _uv_of_texel(1, 1), [0.1, 0.9]]))
    assert np.all(np.isfinite(got)) and np.all(got[:2] == 0)


def test_equirect_round_trip_and_blender_orientation():
    rng = np.random.default_rng(0)
    d = rng.normal(size=(100, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    np.testing.assert_allclose(textures.equirect_to_direction(textures.direction_to_equirect(d)), d, atol=1e-12)
    uv = textures.direction_to_equirect(np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0], [0, -1.0, 0]]))
    np.testing.assert_allclose(uv[0], [0.5, 0.5])   # +X at the image centre
    np.testing.assert_allclose(uv[1], [0.25, 0.5])  # +Y a quarter to the left
    np.testing.assert_allclose(uv[2, 1], 1.0)       # +Z at the top row
    np.testing.assert_allclose(uv[3], [0.75, 0.5])

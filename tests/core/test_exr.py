import zlib

import numpy as np
import OpenEXR
import pytest

from core import exr
from core.png import srgb_encode, write_png


def _image(h=6, w=5, seed=0):
    return np.random.default_rng(seed).random((h, w, 4)).astype(np.float32) * 3


def test_round_trip_image_and_passes(tmp_path):
    img = _image()
    passes = {"Depth": np.linspace(1, 2, 30, dtype=np.float32).reshape(6, 5),
              "Vector": _image(seed=1), "Normal": _image(seed=2)[..., :3], "Albedo": _image(seed=3)[..., :3],
              "SampleDensity": _image(seed=4)[..., :1], "Covariance": np.random.rand(6, 5, 15)}
    exr.write(tmp_path / "a.exr", img, passes)
    names = set(OpenEXR.File(str(tmp_path / "a.exr"), separate_channels=True).channels())
    assert {"R", "G", "B", "A", "Depth.Z", "Vector.X", "Vector.W", "Normal.Z", "Albedo.R",
            "SampleDensity.X", "Covariance.14"} <= names
    back, got = exr.read(tmp_path / "a.exr")
    assert back.dtype == np.float32
    np.testing.assert_array_equal(back, img)
    assert set(got) == set(passes)
    for k, v in passes.items():
        v = np.asarray(v, np.float32)
        np.testing.assert_array_equal(got[k], v if v.ndim == 3 else v[..., None])


def test_blender_layer_names_and_rgb_image(tmp_path):
    rgb = _image()[..., :3]
    exr.write(tmp_path / "b.exr", rgb, {"Depth": np.ones((6, 5))}, layer="ViewLayer")
    names = set(OpenEXR.File(str(tmp_path / "b.exr"), separate_channels=True).channels())
    assert {"ViewLayer.Combined.R", "ViewLayer.Combined.A", "ViewLayer.Depth.Z"} <= names
    img, passes = exr.read(tmp_path / "b.exr")
    np.testing.assert_array_equal(img[..., :3], rgb)
    assert np.all(img[..., 3] == 1) and list(passes) == ["Depth"]


def test_reads_blender_multi_part_files(tmp_path):
    # Blender 5 writes one part per pass, named "<layer>.<pass>" with channels "<layer>.<pass>.<C>"
    h, w = 4, 3
    img = _image(h, w)
    vec = _image(h, w, 7)
    parts = [OpenEXR.Part({"name": "ViewLayer.Combined"},
                          {f"ViewLayer.Combined.{c}": img[..., i].copy() for i, c in enumerate("RGBA")}),
             OpenEXR.Part({"name": "ViewLayer.Depth"}, {"ViewLayer.Depth.Z": vec[..., 0].copy()}),
             OpenEXR.Part({"name": "ViewLayer.Vector"},
                          {f"ViewLayer.Vector.{c}": vec[..., i].copy() for i, c in enumerate("WXYZ")}),
             OpenEXR.Part({"name": "ViewLayer.Diffuse Color"},
                          {f"ViewLayer.Diffuse Color.{c}": vec[..., i].copy() for i, c in enumerate("BGR")})]
    with OpenEXR.File(parts) as f:
        f.write(str(tmp_path / "multi.exr"))
    back, passes = exr.read(tmp_path / "multi.exr")
    np.testing.assert_array_equal(back, img)
    np.testing.assert_array_equal(passes["Depth"][..., 0], vec[..., 0])
    np.testing.assert_array_equal(passes["Vector"], vec[..., [1, 2, 3, 0]])  # X, Y, Z, W
    np.testing.assert_array_equal(passes["Diffuse Color"], vec[..., [2, 1, 0]])  # R, G, B


def test_write_rejects_bad_shapes(tmp_path):
    with pytest.raises(ValueError, match="image"):
        exr.write(tmp_path / "x.exr", np.zeros((4, 4)))
    with pytest.raises(ValueError, match="Depth"):
        exr.write(tmp_path / "x.exr", np.zeros((4, 4, 4)), {"Depth": np.zeros((3, 4))})


def _decode_png(path):
    data = open(path, "rb").read()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    pos, chunks = 8, {}
    while pos < len(data):
        n = int.from_bytes(data[pos:pos + 4], "big")
        kind, payload = data[pos + 4:pos + 8], data[pos + 8:pos + 8 + n]
        crc = int.from_bytes(data[pos + 8 + n:pos + 12 + n], "big")
        assert crc == zlib.crc32(kind + payload) & 0xFFFFFFFF
        chunks[kind] = chunks.get(kind, b"") + payload
        pos += 12 + n
    w, h = int.from_bytes(chunks[b"IHDR"][:4], "big"), int.from_bytes(chunks[b"IHDR"][4:8], "big")
    raw = np.frombuffer(zlib.decompress(chunks[b"IDAT"]), np.uint8).reshape(h, 1 + 3 * w)
    assert np.all(raw[:, 0] == 0)
    return raw[:, 1:].reshape(h, w, 3)


def test_png_is_srgb_encoded_clamped_and_readable(tmp_path):
    lin = np.array([[[0.0, 0.5, 1.0], [0.0031308, 0.2140, 7.0]], [[np.nan, -1.0, np.inf], [0.05, 0.18, 0.9]]])
    write_png(tmp_path / "a.png", lin)
    px = _decode_png(tmp_path / "a.png")
    assert px.shape == (2, 2, 3)
    assert px[0, 0].tolist() == [0, 188, 255]       # 0.5 linear is 188 in sRGB
    assert px[0, 1].tolist() == [10, 127, 255]      # linear segment end; sRGB(0.214) = 0.4997; clamp
    assert px[1, 0].tolist() == [0, 0, 255]         # NaN and negatives -> 0, +inf -> 255
    np.testing.assert_allclose(srgb_encode([0.0031308, 1.0]), [0.0031308 * 12.92, 1.0], rtol=1e-6)
    from PIL import Image  # an independent decoder (Pillow comes with matplotlib)
    np.testing.assert_array_equal(np.asarray(Image.open(tmp_path / "a.png")), px)

"""A minimal 8-bit RGB PNG writer (zlib only): linear colour -> sRGB -> clamped 8 bits."""
from __future__ import annotations

import os
import struct
import zlib

import numpy as np


def srgb_encode(linear) -> np.ndarray:
    """The sRGB transfer function (OETF) of linear values, clamped to [0, 1]; NaN -> 0."""
    x = np.nan_to_num(np.asarray(linear, np.float64), nan=0.0, posinf=1.0, neginf=0.0)
    x = np.clip(x, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def write_png(path, rgb) -> None:
    """Write ``rgb`` (H, W, 3) linear RGB (or (H, W, 4), alpha ignored), row 0 = top, as an
    8-bit sRGB PNG at ``path``."""
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] not in (3, 4) or rgb.shape[0] < 1 or rgb.shape[1] < 1:
        raise ValueError(f"expected an (H, W, 3) image, got shape {rgb.shape}")
    h, w = rgb.shape[:2]
    q = np.round(srgb_encode(rgb[:, :, :3]) * 255.0).astype(np.uint8)
    raw = np.concatenate([np.zeros((h, 1), np.uint8), q.reshape(h, w * 3)], axis=1)  # filter 0
    ihdr = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)
    data = b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", ihdr) + _chunk(b"IDAT", zlib.compress(raw.tobytes(), 6)) \
        + _chunk(b"IEND", b"")
    with open(os.fspath(path), "wb") as f:
        f.write(data)


def _chunk(kind: bytes, payload: bytes) -> bytes:
    return struct.pack(">I", len(payload)) + kind + payload + struct.pack(">I", zlib.crc32(kind + payload) & 0xFFFFFFFF)

"""Frames as the server takes them: a path or encoded bytes as they are, a PIL image or a NumPy
array encoded as PNG here (RGB arrays as they are, BGR ones — OpenCV's — said so and turned
around), and depth as a 16-bit PNG (millimetres from a `uint16` array; metres from a float array,
written in millimetres). No imaging library is needed: PNG is written with `zlib`."""

from __future__ import annotations

import os
import struct
import zlib
from pathlib import Path
from typing import Any, Literal

import numpy as np

ChannelOrder = Literal["rgb", "bgr"]
# What a frame may be given as.
Image = str | os.PathLike | bytes | np.ndarray | Any


def png(pixels: np.ndarray) -> bytes:
    """A PNG of an H×W×3 `uint8` (RGB) or H×W `uint16` (grey) array."""
    if pixels.dtype == np.uint8 and pixels.ndim == 3 and pixels.shape[2] == 3:
        colour, depth, rows = 2, 8, pixels
    elif pixels.dtype == np.uint16 and pixels.ndim == 2:
        colour, depth, rows = 0, 16, pixels.astype(">u2")
    else:
        raise ValueError(f"a PNG here is H×W×3 uint8 or H×W uint16, not {pixels.shape} {pixels.dtype}")
    h, w = pixels.shape[:2]
    raw = b"".join(b"\x00" + rows[y].tobytes() for y in range(h))

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    header = struct.pack(">IIBBBBB", w, h, depth, colour, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(raw, 1)) + chunk(b"IEND", b"")


def image_bytes(image: Image, channel_order: ChannelOrder | None = None) -> tuple[bytes, str]:
    """The encoded frame and a file name for it. An array's channel order must be said."""
    if isinstance(image, bytes):
        return image, "frame"
    if isinstance(image, (str, os.PathLike)):
        p = Path(image)
        return p.read_bytes(), p.name
    if isinstance(image, np.ndarray):
        if channel_order not in ("rgb", "bgr"):
            raise ValueError("say which channel order the array holds: channel_order='rgb', or 'bgr' for OpenCV's")
        rgb = image[..., ::-1] if channel_order == "bgr" else image
        return png(np.ascontiguousarray(rgb, dtype=np.uint8)), "frame.png"
    if hasattr(image, "convert") and hasattr(image, "size"):  # a PIL image
        return png(np.asarray(image.convert("RGB"), dtype=np.uint8)), "frame.png"
    raise TypeError(f"an image is a path, bytes, a PIL image or a NumPy array, not {type(image).__name__}")


def depth_bytes(depth: Image) -> tuple[bytes, str]:
    """The depth frame as the server takes it: files as they are, arrays as a 16-bit PNG."""
    if isinstance(depth, np.ndarray):
        if depth.dtype == np.uint16:
            return png(depth), "depth.png"
        if np.issubdtype(depth.dtype, np.floating):
            mm = np.nan_to_num(depth * 1000.0, nan=0.0, posinf=0.0, neginf=0.0)
            return png(np.clip(np.rint(mm), 0, 65535).astype(np.uint16)), "depth.png"
        raise ValueError(f"depth arrays are uint16 (millimetres, or the units depth_scale says) or float (metres), not {depth.dtype}")
    data, name = image_bytes(depth)
    return data, name

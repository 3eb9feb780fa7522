"""The server's PLY clouds (binary little-endian or ASCII, `float x y z` and `uchar red green
blue`) read into NumPy arrays."""

from __future__ import annotations

import numpy as np


def read(data: bytes) -> tuple[np.ndarray, np.ndarray]:
    """The points (N×3 `float32`, metres, camera optical frame) and their colours (N×3 `uint8`)."""
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode("ascii").splitlines()
    n = next(int(line.split()[2]) for line in header if line.startswith("element vertex"))
    body = data[end:]
    if "format ascii 1.0" in header:
        rows = np.array([line.split() for line in body.decode("ascii").splitlines()[:n]], dtype=np.float64).reshape(n, 6)
        return rows[:, :3].astype(np.float32), rows[:, 3:].astype(np.uint8)
    vertex = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("r", "u1"), ("g", "u1"), ("b", "u1")])
    v = np.frombuffer(body, dtype=vertex, count=n)
    xyz = np.stack([v["x"], v["y"], v["z"]], axis=1)
    rgb = np.stack([v["r"], v["g"], v["b"]], axis=1)
    return xyz, rgb

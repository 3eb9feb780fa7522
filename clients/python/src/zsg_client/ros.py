"""ROS messages to what this client sends and back, for ROS 1 and ROS 2 alike: a
`sensor_msgs/Image` (colour, or depth as REP 118 says) to arrays, a `CameraInfo` to intrinsics,
clouds to `PointCloud2` data, boxes to `RegionOfInterest` fields and onto an annotated image.
Plain functions of NumPy arrays and any object with the message's fields (rospy's, rclpy's, or
DDS samples), so no ROS installation is needed to use or test them."""

from __future__ import annotations

import numpy as np

from .models import Box

# Channel order of the colour encodings taken (sensor_msgs/image_encodings).
_CHANNELS = {"rgb8": (3, [0, 1, 2]), "bgr8": (3, [2, 1, 0]), "rgba8": (4, [0, 1, 2]), "bgra8": (4, [2, 1, 0]), "mono8": (1, [0, 0, 0])}


class UnsupportedImage(ValueError):
    """An image that cannot be sent; the message says which encodings are taken."""


def _rows(msg, dtype: np.dtype, channels: int) -> np.ndarray:
    """The image's pixels as (height, width, channels), honouring `step` padding and byte order."""
    itemsize = np.dtype(dtype).itemsize
    if msg.step < msg.width * channels * itemsize or len(msg.data) < msg.step * msg.height:
        raise UnsupportedImage(f"image of {msg.width}x{msg.height} with step {msg.step} holds {len(msg.data)} bytes: too few")
    dt = np.dtype(dtype).newbyteorder(">" if msg.is_bigendian else "<")
    rows = np.frombuffer(bytes(msg.data), np.uint8, msg.step * msg.height).reshape(msg.height, msg.step)
    return rows[:, : msg.width * channels * itemsize].copy().view(dt).reshape(msg.height, msg.width, channels)


def rgb_pixels(msg) -> np.ndarray:
    """A `sensor_msgs/Image` colour frame as (height, width, 3) uint8 RGB."""
    if msg.encoding not in _CHANNELS:
        raise UnsupportedImage(f"colour encoding {msg.encoding!r} is not supported: publish one of {', '.join(_CHANNELS)}")
    channels, order = _CHANNELS[msg.encoding]
    return np.ascontiguousarray(_rows(msg, np.uint8, channels)[:, :, order])


def depth_units(msg) -> tuple[np.ndarray, float]:
    """A `sensor_msgs/Image` depth frame (REP 118) as (height, width) uint16 and units per metre:
    16UC1 is millimetres as it is; 32FC1 metres become millimetres, non-finite and non-positive
    values invalid (0), beyond 65.535 m clipped to invalid too."""
    if msg.encoding in ("16UC1", "mono16"):
        return _rows(msg, np.uint16, 1)[:, :, 0].astype("<u2"), 1000.0
    if msg.encoding == "32FC1":
        m = _rows(msg, np.float32, 1)[:, :, 0]
        mm = np.where(np.isfinite(m) & (m > 0), np.rint(m * 1000.0), 0.0)
        return np.where(mm <= 65535, mm, 0).astype("<u2"), 1000.0
    raise UnsupportedImage(f"depth encoding {msg.encoding!r} is not supported: publish 16UC1 (millimetres) or 32FC1 (metres), as REP 118 says")


def check_compressed(fmt: str) -> None:
    """Refuses a `sensor_msgs/CompressedImage` that is neither JPEG nor PNG, by its `format`
    ("jpeg", "png", "rgb8; jpeg compressed bgr8")."""
    f = fmt.lower()
    if not any(name in f for name in ("jpeg", "jpg", "png")):
        raise UnsupportedImage(f"compressed format {fmt!r} is neither JPEG nor PNG")


def intrinsics(camera_info) -> dict[str, float]:
    """fx, fy, cx, cy from a `sensor_msgs/CameraInfo`'s K (row-major 3x3; `K` in ROS 1, `k` in ROS 2)."""
    k = list(camera_info.K if hasattr(camera_info, "K") else camera_info.k)
    return {"fx": float(k[0]), "fy": float(k[4]), "cx": float(k[2]), "cy": float(k[5])}


def cloud_fields() -> list[tuple[str, int]]:
    """PointCloud2 field names and byte offsets: x y z float32 and rgb packed in a float32 (as PCL does)."""
    return [("x", 0), ("y", 4), ("z", 8), ("rgb", 12)]


def cloud_bytes(xyz: np.ndarray, rgb: np.ndarray) -> bytes:
    """Points (N×3 metres) and their colours (N×3 uint8) as PointCloud2 data, 16 bytes each: x, y,
    z, then 0x00RRGGBB as a float32's bits."""
    out = np.zeros(len(xyz), np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("rgb", "<u4")]))
    out["x"], out["y"], out["z"] = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    c = rgb.astype(np.uint32)
    out["rgb"] = (c[:, 0] << 16) | (c[:, 1] << 8) | c[:, 2]
    return out.tobytes()


def read_cloud_bytes(data: bytes, count: int) -> tuple[np.ndarray, np.ndarray]:
    """The inverse of `cloud_bytes`, for a subscriber (and the tests)."""
    rec = np.frombuffer(data, np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("rgb", "<u4")]), count)
    rgb = np.stack([(rec["rgb"] >> 16) & 255, (rec["rgb"] >> 8) & 255, rec["rgb"] & 255], axis=1).astype(np.uint8)
    return np.stack([rec["x"], rec["y"], rec["z"]], axis=1), rgb


def roi(box: Box, width: int, height: int) -> tuple[int, int, int, int]:
    """A box (x1, y1, x2, y2 in pixels, x2/y2 exclusive) as RegionOfInterest's x_offset, y_offset,
    width, height: whole pixels covering it, within the image."""
    x1, y1 = max(0, int(np.floor(box.x1))), max(0, int(np.floor(box.y1)))
    x2, y2 = min(width, int(np.ceil(box.x2))), min(height, int(np.ceil(box.y2)))
    return x1, y1, max(0, x2 - x1), max(0, y2 - y1)


# Box colours of the demo page, best first.
COLOURS = [(0, 200, 255), (255, 170, 0), (120, 220, 90), (230, 90, 200)]


def annotate(rgb: np.ndarray, boxes: list[Box], thickness: int = 3) -> np.ndarray:
    """A copy of the frame with each box outlined, best first in the first colour."""
    out = rgb.copy()
    h, w = out.shape[:2]
    for i, b in enumerate(boxes):
        x, y, bw, bh = roi(b, w, h)
        if bw == 0 or bh == 0:
            continue
        colour = COLOURS[i % len(COLOURS)]
        t = min(thickness, bw, bh)
        out[y : y + t, x : x + bw] = colour
        out[y + bh - t : y + bh, x : x + bw] = colour
        out[y : y + bh, x : x + t] = colour
        out[y : y + bh, x + bw - t : x + bw] = colour
    return out

"""The client's ROS conversions (`zsg_client.ros`), on stand-ins for the messages (ROS 1 and 2
share these fields): images to arrays, the frame sent for them, camera info to intrinsics, PLY to
PointCloud2 data and back, boxes to regions and onto the annotated image."""

from __future__ import annotations

import struct
import sys
from types import SimpleNamespace

import numpy as np
import pytest
from conftest import ROOT

sys.path.insert(0, str(ROOT / "clients" / "python" / "src"))
from zsg_client import (
    ply,  # noqa: E402
    ros,  # noqa: E402
)
from zsg_client.models import Box  # noqa: E402
from zsg_client.stream import frame_message  # noqa: E402


def image(arr: np.ndarray, encoding: str, pad: int = 0, bigendian: bool = False) -> SimpleNamespace:
    """A stand-in for sensor_msgs/Image with `pad` bytes after each row."""
    h, w = arr.shape[:2]
    data = arr.astype(arr.dtype.newbyteorder(">" if bigendian else "<")).reshape(h, -1).view(np.uint8)
    rows = np.concatenate([data, np.zeros((h, pad), np.uint8)], axis=1)
    return SimpleNamespace(height=h, width=w, encoding=encoding, is_bigendian=int(bigendian), step=rows.shape[1], data=rows.tobytes())


def test_colour_encodings_become_rgb_with_row_padding_dropped() -> None:
    rgb = np.arange(2 * 3 * 3, dtype=np.uint8).reshape(2, 3, 3)
    assert np.array_equal(ros.rgb_pixels(image(rgb, "rgb8", pad=5)), rgb)
    assert np.array_equal(ros.rgb_pixels(image(rgb[:, :, ::-1].copy(), "bgr8")), rgb)
    bgra = np.concatenate([rgb[:, :, ::-1], np.full((2, 3, 1), 255, np.uint8)], axis=2)
    assert np.array_equal(ros.rgb_pixels(image(bgra, "bgra8")), rgb)
    with pytest.raises(ros.UnsupportedImage, match="rgb8"):
        ros.rgb_pixels(image(rgb, "yuv422"))


def test_depth_follows_rep_118_millimetres_as_they_are_metres_converted_and_bad_values_invalid() -> None:
    mm = np.array([[0, 1000], [65535, 1234]], np.uint16)
    units, scale = ros.depth_units(image(mm, "16UC1", pad=2, bigendian=True))
    assert scale == 1000.0 and units.dtype == np.dtype("<u2") and np.array_equal(units, mm)
    m = np.array([[np.nan, 1.0], [-0.5, 70.0], [np.inf, 0.0015]], np.float32)
    units, _ = ros.depth_units(image(m, "32FC1"))
    assert units.tolist() == [[0, 1000], [0, 0], [0, 2]]
    with pytest.raises(ros.UnsupportedImage, match="REP 118"):
        ros.depth_units(image(mm, "8UC1"))


def test_the_frame_the_bridge_sends_carries_its_stamp_and_raw_depth_of_its_size_only() -> None:
    rgb, mm = np.full((2, 3, 3), 1, np.uint8), np.full((2, 3), 2, np.uint16)
    with pytest.raises(ValueError, match="channel_order"):
        frame_message(7, (rgb, mm))  # an array's channel order must be said, as ground() asks
    msg = frame_message(7, (rgb, mm), timestamp_us=1_700_000_000_000_000, channel_order="rgb")
    magic, version, rgb_code, depth_code, _, fid, ts, w, h, nr, nd = struct.unpack("<4sBBBBQQHHII", msg[:36])
    assert (magic, version, rgb_code, depth_code, fid, ts, w, h, nr, nd) == (b"ZSGF", 1, 2, 2, 7, 1_700_000_000_000_000, 3, 2, 18, 12)
    assert msg[36:] == b"\x01" * 18 + b"\x02\x00" * 6
    # Depth of another size than the colour frame goes as a 16-bit PNG (the server scales it).
    other = frame_message(8, (rgb, np.zeros((4, 6), np.uint16)), channel_order="bgr")
    assert other[5:7] == bytes([2, 1]) and other[36 + 18 : 36 + 22] == b"\x89PNG"
    assert frame_message(1, b"\xff\xd8jpeg")[5:7] == bytes([0, 0])
    ros.check_compressed("rgb8; jpeg compressed bgr8")
    ros.check_compressed("png")
    with pytest.raises(ros.UnsupportedImage, match="neither JPEG nor PNG"):
        ros.check_compressed("tiff")


def test_a_ply_becomes_pointcloud2_data_whose_points_and_colours_read_back_exactly() -> None:
    pts = np.array([[0.1, -0.2, 0.9], [1e-7, 3.5, 0.25]], np.float32)
    cols = np.array([[255, 0, 10], [1, 2, 3]], np.uint8)
    header = (
        b"ply\nformat binary_little_endian 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n"
    )
    body = b"".join(struct.pack("<fffBBB", *p, *c) for p, c in zip(pts.tolist(), cols.tolist()))
    data = ros.cloud_bytes(*ply.read(header + body))
    assert len(data) == 2 * 16
    xyz, rgb = ros.read_cloud_bytes(data, 2)
    assert np.array_equal(xyz, pts) and np.array_equal(rgb, cols)
    assert struct.unpack_from("<I", data, 12)[0] == 0xFF000A


def test_boxes_become_whole_pixel_regions_within_the_image_and_are_drawn() -> None:
    assert ros.roi(Box(10.4, 5.6, 20.2, 9.0, 1.0), 640, 480) == (10, 5, 11, 4)
    assert ros.roi(Box(-3, 470.5, 700, 490, 1.0), 640, 480) == (0, 470, 640, 10)
    frame = np.zeros((20, 30, 3), np.uint8)
    out = ros.annotate(frame, [Box(5, 4, 25, 16, 1.0)])
    assert tuple(out[4, 10]) == ros.COLOURS[0] and tuple(out[10, 5]) == ros.COLOURS[0]
    assert tuple(out[10, 15]) == (0, 0, 0), "inside the box stays as it was"
    assert frame.sum() == 0, "the frame itself is not drawn on"


def test_intrinsics_come_from_k_as_ros_1_and_ros_2_spell_it() -> None:
    k = [570.3, 0, 320.5, 0, 571.0, 240.5, 0, 0, 1]
    want = {"fx": 570.3, "fy": 571.0, "cx": 320.5, "cy": 240.5}
    assert ros.intrinsics(SimpleNamespace(K=k)) == want == ros.intrinsics(SimpleNamespace(k=k))

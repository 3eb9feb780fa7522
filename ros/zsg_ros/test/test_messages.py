"""The ROS 1 bridge's messages without a ROS master: an answer without a cloud or oriented box
becomes NaN, never the camera's origin; an oriented box becomes a pose and an extent."""

from __future__ import annotations

import numpy as np
from zsg_client.models import OrientedBox


def test_an_answer_without_a_cloud_carries_a_nan_centroid_not_the_origin() -> None:
    from std_msgs.msg import Header
    from zsg_ros.bridge import nan_point

    p = nan_point(Header(frame_id="camera_depth_optical_frame"))
    assert p.header.frame_id == "camera_depth_optical_frame"
    assert all(np.isnan(v) for v in (p.point.x, p.point.y, p.point.z))


def test_an_oriented_box_becomes_a_pose_and_an_extent_and_none_is_nan() -> None:
    from std_msgs.msg import Header
    from zsg_ros.bridge import nan_pose, oriented_box

    header = Header(frame_id="camera_depth_optical_frame")
    box = OrientedBox(centre=[0.1, -0.05, 0.9], extents=[0.2, 0.08, 0.12], rotation=[0.0, 0.7071068, 0.0, 0.7071068])
    pose, extent = oriented_box(header, box)
    p, q, v = pose.pose.position, pose.pose.orientation, extent.vector
    assert np.allclose([p.x, p.y, p.z], box.centre)
    assert np.allclose([q.x, q.y, q.z, q.w], box.rotation) and np.allclose([v.x, v.y, v.z], box.extents)
    assert pose.header.frame_id == extent.header.frame_id == "camera_depth_optical_frame"
    none_pose, none_extent = nan_pose(header)
    assert all(np.isnan(x) for x in (none_pose.pose.position.z, none_pose.pose.orientation.w, none_extent.vector.y))

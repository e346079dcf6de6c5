"""Ground truth of a bag: the rows of one frame's pose, as T_world_camera over time."""

from __future__ import annotations

import numpy as np

from semantic.errors import InputError
from semantic.geometry import poses_from_tum
from semantic.io.rosbag.scan import Scan, body
from semantic.io.trajectory import Trajectory
from semantic.types import Calibration


def groundtruth_trajectory(scan: Scan, calibration: Calibration) -> Trajectory | None:
    """The camera's poses in the world (the messages' parent frame); None: no such topic."""
    if "groundtruth" not in scan.topics:
        return None
    topic = scan.topics["groundtruth"]
    rows = np.array(scan.rows.get("groundtruth", []), dtype=np.float64).reshape(-1, 8)
    if len(rows) == 0:
        raise InputError(
            scan.path,
            f"topic {topic} (reader.bag.groundtruth) has no pose of frame "
            f"{scan.frame_ids.get('groundtruth', '')!r} (reader.bag.groundtruth_frame)",
        )
    rows = rows[np.argsort(rows[:, 0], kind="stable")]
    rows = rows[np.r_[True, np.diff(rows[:, 0]) > 0]]  # a repeated stamp adds nothing
    T_frame_camera = _offset(scan, calibration, scan.frame_ids["groundtruth"], topic)
    return Trajectory(rows[:, 0], poses_from_tum(rows[:, 1:]) @ T_frame_camera)


def _offset(scan: Scan, calibration: Calibration, frame: str, topic: str) -> np.ndarray:
    """(4, 4) T_frame_camera: how the ground truth's frame holds the camera."""
    camera_frame = scan.frame_ids["color"]
    if frame == camera_frame:
        return np.eye(4)
    if frame == body(scan):
        return calibration.T_body_camera
    T = scan.tf.lookup(frame, camera_frame)
    if T is None:
        raise InputError(
            scan.path,
            f"topic {topic} (reader.bag.groundtruth) is the pose of {frame!r}, and no "
            f"/tf_static transform links it to the camera frame {camera_frame!r} "
            "(set reader.bag.groundtruth_frame)",
        )
    return T

"""ROS bags to and from semfuse's folders: the library side of ``convert`` and ``export``."""

from __future__ import annotations

import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np

from fusion.config import ReaderConfig
from fusion.pipeline.results import RunResult, read_result
from semantic.errors import InputError
from semantic.geometry import invert
from semantic.io import SequenceReader, SequenceWriter, Trajectory
from semantic.io.rosbag import RosbagSequence
from semantic.io.rosbag_config import RosFrames
from semantic.io.rosbag_writer import (
    BodyOdometry,
    ColorEncoding,
    DepthEncoding,
    PoseTopic,
    Storage,
    body_covariance,
    write_pose_bag,
    write_sequence_bag,
)
from semantic.io.writer import FrameEncoder

POSE_TOPIC = "/semfuse/pose"
FIXES_TOPIC = "/semfuse/fixes"
REJECTED_FIXES_TOPIC = "/semfuse/fixes_rejected"


def write_sequence(sequence: SequenceReader, folder: Path) -> Path:
    """Write any sequence in the sequence format (lossless PNG images); returns ``folder``."""
    folder = Path(folder)
    if folder.exists() and any(folder.iterdir()):
        raise InputError(folder, "exists and is not empty")
    # the frames' times are capture times already: written with a latency, they would be
    # shifted again when read
    cal = replace(sequence.calibration, color_latency=0.0, depth_latency=0.0)
    with SequenceWriter(folder, cal, FrameEncoder(cal.camera.depth_scale, "png")) as out:
        for frame in sequence:
            out.add_frame(
                frame.timestamp, frame.color, frame.depth, frame.detections, frame.groundtruth
            )
        if sequence.detections is not None:
            out.ensure_lists(("detections.txt",))
        if sequence.imu is not None:
            out.add_imu(sequence.imu.t, sequence.imu.gyro, sequence.imu.accel)
        if sequence.ranges is not None:
            out.add_ranges(sequence.ranges.t, sequence.ranges.range)
    return folder


def convert_bag(bag: Path, out_dir: Path, reader: ReaderConfig | None = None) -> Path:
    """Write a ROS 2 or ROS 1 bag as a sequence folder ``out_dir``; returns it.

    Ground truth is written at the frame times (interpolated, as ``reader`` allows).
    """
    reader = reader or ReaderConfig()
    sequence = RosbagSequence(
        bag, reader.max_association_dt, reader.groundtruth_max_gap, reader.camera, reader.bag
    )
    return write_sequence(sequence, out_dir)


def write_result_bag(
    result_folder: Path,
    out: Path,
    storage: Storage = "sqlite3",
    frames: RosFrames | None = None,
    T_body_camera: np.ndarray | None = None,
) -> Path:
    """Write a run's result folder as a bag for RViz; returns ``out``.

    /semfuse/path: nav_msgs/Path of trajectory.txt (one message, at the last pose);
    /semfuse/pose: PoseWithCovarianceStamped per fused estimate, covariance in ROS order and
    frame; /semfuse/fixes and /semfuse/fixes_rejected: the semantic fixes the estimator took
    or refused (a semantic-only run: every fix is taken) as PoseStamped. These poses are of
    the camera optical frame in the map frame. A fused run adds REP 105's frames: the body
    (camera pose and ``T_body_camera``; None: identity, base_link is the camera) in odom
    (odom.txt: the odometry chained, continuous) on /tf with map -> odom carrying the
    corrections, and nav_msgs/Odometry on /odometry/filtered with the fused covariance and
    the odometry's twist.
    """
    result = read_result(result_folder)
    fixes = result.fixes
    topics = []
    odometry = None
    if result.fused is not None:
        fused = result.fused
        topics.append(PoseTopic(POSE_TOPIC, Trajectory(fused.t, fused.poses), fused.covariance))
        mount = np.eye(4) if T_body_camera is None else T_body_camera
        odometry = BodyOdometry(
            Trajectory(fused.t, fused.poses @ invert(mount)),
            np.array([body_covariance(mount, c) for c in fused.covariance]).reshape(-1, 6, 6),
            mount,
            *_odom_of_body(result, mount),
        )
    for topic, keep in ((FIXES_TOPIC, fixes.accepted), (REJECTED_FIXES_TOPIC, ~fixes.accepted)):
        if np.any(keep):
            topics.append(PoseTopic(topic, Trajectory(fixes.t[keep], fixes.poses[keep])))
    return write_pose_bag(out, result.trajectory, topics, storage, frames, odometry)


def _odom_of_body(
    result: RunResult, mount: np.ndarray
) -> tuple[np.ndarray, np.ndarray] | tuple[None, None]:
    """odom.txt as the body's: T_odom_base (N, 4, 4) and the steps' covariances (N, 6, 6), at
    the estimates' times; (None, None) for a folder written before odom.txt."""
    odom, fused = result.odom, result.fused
    if odom is None or fused is None:
        return None, None
    if len(odom.t) != len(fused.t) or np.any(odom.t != fused.t):
        raise InputError(
            result.folder / "odom.txt",
            f"{len(odom.t)} poses, not at the {len(fused.t)} times of estimates.txt",
        )
    steps = np.array(
        [body_covariance(mount, c) if np.isfinite(c).all() else c for c in odom.step_covariance]
    ).reshape(-1, 6, 6)
    return odom.poses @ invert(mount), steps


_RESULT_FILES = ("trajectory.txt", "estimates.txt", "measurements.txt")  # what `run` writes


def export_folder(
    folder: Path,
    out: Path,
    storage: Storage = "sqlite3",
    image_encoding: ColorEncoding = "bgr8",
    depth_encoding: DepthEncoding = "16UC1",
    reader: ReaderConfig | None = None,
    frames: RosFrames | None = None,
    sequence: Path | None = None,
) -> Path:
    """A result folder (it has metrics.json) as a result bag, its body placed by the mount of
    ``sequence``'s calibration (None: base_link is the camera); any other sequence as a bag."""
    reader = reader or ReaderConfig()
    if (Path(folder) / "metrics.json").is_file():
        if sequence is None:
            warnings.warn(
                f"{folder}: base_link is the camera's optical frame (z forward, not REP 103's "
                "x forward): give the run's sequence (--sequence) for the body and its mount",
                stacklevel=2,
            )
        mount = None if sequence is None else reader.open(sequence).calibration.T_body_camera
        return write_result_bag(folder, out, storage, frames, mount)
    if any((Path(folder) / name).is_file() for name in _RESULT_FILES):
        raise InputError(folder, "a result folder without its metrics.json: not exported")
    sequence = reader.open(folder)
    return write_sequence_bag(sequence, out, storage, image_encoding, depth_encoding)

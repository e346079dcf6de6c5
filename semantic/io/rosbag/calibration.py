"""The calibration of a bag: its folder's calibration.yaml, else CameraInfo, /tf_static and
the Range messages; 16-bit depth reads as millimetres either way."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from semantic.config import validate
from semantic.errors import InputError
from semantic.geometry import is_rigid
from semantic.io.calibration import CameraModel, load_calibration
from semantic.io.rosbag.bag import float32
from semantic.io.rosbag.images import DEPTH_MM
from semantic.io.rosbag.scan import Scan, body
from semantic.io.rosbag.typestore import COMPRESSED
from semantic.types import Calibration, CameraIntrinsics, RangefinderSpec


def bag_calibration(scan: Scan, folder: Path, camera: str | None, notes: list[str]) -> Calibration:
    """The calibration; ``notes`` gets what was assumed for want of data."""
    depth = scan.first["depth"]
    depth_16bit = scan.types["depth"] == COMPRESSED or depth.encoding != "32FC1"
    if camera is not None or (folder / "calibration.yaml").is_file():
        calibration = load_calibration(folder, camera)
        notes.append(
            f"calibration from {folder / 'calibration.yaml'}"
            if camera is None
            else f"TUM {camera} intrinsics"
        )
    else:
        calibration = _from_messages(scan, notes)
    scale = calibration.camera.depth_scale
    if depth_16bit and scale != DEPTH_MM:
        notes.append(f"16-bit depth read as millimetres, not the calibration's {scale:g}/m")
        calibration = replace(calibration, camera=replace(calibration.camera, depth_scale=DEPTH_MM))
    return calibration


def _from_messages(scan: Scan, notes: list[str]) -> Calibration:
    if "camera_info" not in scan.first:
        raise InputError(
            scan.path,
            "no calibration: the bag has no sensor_msgs/CameraInfo message "
            "(name its topic with reader.bag.camera_info) and its folder no calibration.yaml",
        )
    topic = scan.topics["camera_info"]
    intrinsics = _intrinsics(scan.first["camera_info"], scan.path, topic)
    frame = body(scan)
    camera_frame = scan.frame_ids["color"]
    rangefinder = None
    if "range" in scan.first:
        first = scan.first["range"]
        T_rf = _static(scan, frame, scan.frame_ids["range"], "T_body_rangefinder", notes)
        rangefinder = RangefinderSpec(T_rf, float32(first.min_range), float32(first.max_range))
    if "imu" in scan.topics:
        notes.append("no IMU noise model: no ROS message has one (give calibration.yaml)")
    return Calibration(
        camera=intrinsics,
        T_body_camera=_static(scan, frame, camera_frame, "T_body_camera", notes),
        rangefinder=rangefinder,
    )


def _static(scan: Scan, a: str, b: str, what: str, notes: list[str]) -> np.ndarray:
    """(4, 4) T_a_b from /tf_static; the identity, with a note, when no transform links them."""
    T = scan.tf.lookup(a, b)
    if T is None:
        notes.append(f"{what} = identity: no /tf_static transform from {a!r} to {b!r}")
        return np.eye(4)
    if not is_rigid(T, tol=1e-4):  # a NaN or unnormalised quaternion, a NaN translation
        raise InputError(scan.path, f"/tf_static: {a!r} to {b!r} is no rigid transform")
    return T


def _intrinsics(msg: Any, path: Path, topic: str) -> CameraIntrinsics:
    where = f"topic {topic} (reader.bag.camera_info)"
    model = msg.distortion_model
    d = [float(v) for v in _field(msg, "d")]
    if model not in ("", "plumb_bob", "rational_polynomial") or any(d[5:]):
        raise InputError(
            path,
            f"{where}: distortion {model!r} with {len(d)} coefficients is not supported "
            "(plumb_bob k1 k2 p1 p2 k3)",
        )
    k = [float(v) for v in _field(msg, "k")]
    if msg.width <= 0 or msg.height <= 0 or k[0] <= 0 or k[4] <= 0:
        raise InputError(path, f"{where}: no calibration (size {msg.width}x{msg.height}, K {k})")
    # calibration.yaml's checks: finite numbers, the principal point inside the image
    fields = dict(width=msg.width, height=msg.height, fx=k[0], fy=k[4], cx=k[2], cy=k[5])
    c = validate(CameraModel, {**fields, "distortion": (d + [0.0] * 5)[:5]}, f"{path}: {where}")
    return CameraIntrinsics(
        c.width, c.height, c.fx, c.fy, c.cx, c.cy, tuple(c.distortion), DEPTH_MM
    )


def _field(camera_info: Any, name: str) -> Any:
    """A CameraInfo matrix by its ROS 2 name (``k``); ROS 1 spells them in capitals (``K``)."""
    return getattr(camera_info, name if hasattr(camera_info, name) else name.upper())

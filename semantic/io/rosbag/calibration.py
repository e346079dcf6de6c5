"""The calibration of a bag: its folder's calibration.yaml, else CameraInfo, /tf_static and
the Range messages; 16-bit depth reads as millimetres either way. An IMU without a noise model
in calibration.yaml takes its white noise from the Imu messages' covariances and the rest
from a consumer MEMS part's densities (:data:`~semantic.types.CONSUMER_MEMS_IMU`)."""

from __future__ import annotations

import warnings
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from semantic.config import validate
from semantic.errors import InputError
from semantic.geometry import is_rigid
from semantic.io.calibration import CameraModel, load_calibration, load_calibration_file
from semantic.io.rosbag.bag import float32
from semantic.io.rosbag.images import DEPTH_MM
from semantic.io.rosbag.scan import Scan, body
from semantic.io.rosbag.typestore import COMPRESSED
from semantic.types import (
    CONSUMER_MEMS_IMU,
    Calibration,
    CameraIntrinsics,
    ImuNoise,
    RangefinderSpec,
)


def bag_calibration(scan: Scan, folder: Path, camera: str | None, notes: list[str]) -> Calibration:
    """The calibration; ``notes`` gets what was assumed for want of data."""
    depth = scan.first["depth"]
    depth_16bit = scan.types["depth"] == COMPRESSED or depth.encoding != "32FC1"
    sidecar = folder / "calibration.yaml"
    if camera is not None:
        calibration = load_calibration(folder, camera)
        notes.append(f"TUM {camera} intrinsics")
    elif sidecar.is_file():
        from_info = _camera_info(scan) if "camera_info" in scan.first else None
        calibration = load_calibration_file(sidecar, from_info)
        notes.append(f"calibration from {sidecar}")
        if from_info is not None and calibration.camera == from_info:
            notes.append(f"camera from CameraInfo on {scan.topics['camera_info']}")
    else:
        calibration = _from_messages(scan, notes)
    if calibration.imu is None and "imu" in scan.topics:
        calibration = replace(calibration, imu=_imu_noise(scan, notes))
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
    intrinsics = _camera_info(scan)
    frame = body(scan)
    camera_frame = scan.frame_ids["color"]
    rangefinder = None
    if "range" in scan.first:
        first = scan.first["range"]
        T_rf = _static(scan, frame, scan.frame_ids["range"], "T_body_rangefinder", notes)
        rangefinder = RangefinderSpec(T_rf, float32(first.min_range), float32(first.max_range))
    return Calibration(
        camera=intrinsics,
        T_body_camera=_static(scan, frame, camera_frame, "T_body_camera", notes),
        rangefinder=rangefinder,
    )


def _imu_noise(scan: Scan, notes: list[str]) -> ImuNoise | None:
    """The IMU's noise model from its messages: the rate from their stamps, white noise from
    their covariances (per-sample variances, density^2 x rate) where set (REP 145: all zero is
    unknown, -1 first is absent); bias walks, which no message carries, and unset white noise
    from :data:`CONSUMER_MEMS_IMU`. None (with a note) when there are too few samples."""
    t = np.unique([row[0] for row in scan.rows.get("imu", [])])
    topic = scan.topics["imu"]
    if len(t) < 2:
        notes.append(f"no IMU noise model: fewer than 2 samples on {topic}")
        return None
    rate = float(1.0 / np.median(np.diff(t)))
    first = scan.first["imu"]
    densities = {}
    for name, field in (
        ("gyro_noise_density", "angular_velocity_covariance"),
        ("accel_noise_density", "linear_acceleration_covariance"),
    ):
        cov = np.asarray(getattr(first, field), dtype=np.float64).reshape(3, 3)
        variance = float(np.mean(np.diag(cov)))
        if np.isfinite(cov).all() and cov[0, 0] != -1.0 and variance > 0:
            densities[name] = float(np.sqrt(variance / rate))
    defaults = sorted(
        {"gyro_noise_density", "accel_noise_density", "gyro_random_walk", "accel_random_walk"}
        - set(densities)
    )
    noise = replace(CONSUMER_MEMS_IMU, rate_hz=rate, **densities)
    said = ", ".join(f"{name} {getattr(noise, name):.3g}" for name in defaults)
    if "gyro_noise_density" in densities and "accel_noise_density" in densities:
        notes.append(
            f"IMU at {rate:.0f} Hz: white noise from {topic}'s covariances, consumer MEMS "
            f"defaults for {said} (fusion.imu.* overrides)"
        )
    else:
        message = (
            f"{scan.path}: no IMU noise model (calibration.yaml, or covariances on {topic}): "
            f"consumer MEMS defaults {said}; set fusion.imu.* to your part's"
        )
        notes.append(message)
        warnings.warn(message, stacklevel=2)
    return noise


def _static(scan: Scan, a: str, b: str, what: str, notes: list[str]) -> np.ndarray:
    """(4, 4) T_a_b from /tf_static; the identity, with a note, when no transform links them."""
    T = scan.tf.lookup(a, b)
    if T is None:
        notes.append(f"{what} = identity: no /tf_static transform from {a!r} to {b!r}")
        return np.eye(4)
    if not is_rigid(T, tol=1e-4):  # a NaN or unnormalised quaternion, a NaN translation
        raise InputError(scan.path, f"/tf_static: {a!r} to {b!r} is no rigid transform")
    return T


def _camera_info(scan: Scan) -> CameraIntrinsics:
    topic = scan.topics["camera_info"]
    return _intrinsics(scan.first["camera_info"], scan.path, topic)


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

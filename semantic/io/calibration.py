"""``calibration.yaml``: reading, writing, and TUM RGB-D's published intrinsics as fallback."""

from __future__ import annotations

import re
from copy import deepcopy
from dataclasses import asdict
from pathlib import Path

import numpy as np
import yaml
from pydantic import Field, ValidationInfo, field_validator
from scipy.spatial.transform import Rotation

from semantic.config import StrictModel, load_yaml_model, read_yaml, validate
from semantic.errors import CalibrationError
from semantic.geometry import is_rigid, make_pose
from semantic.types import Calibration, CameraIntrinsics, DepthNoise, ImuNoise, RangefinderSpec

# The Kinect's accelerometer axes: its optical frame's turned half about the optical axis (x
# and y negated); no data here refines it for freiburg2 and freiburg3.
_KINECT_HALF_TURN = np.diag([-1.0, -1.0, 1.0])

# Fallback calibrations: TUM RGB-D's published colour intrinsics (vision.in.tum.de, "File
# Formats"; freiburg3 frames are already undistorted) and the accelerometer rotation. Their
# depth is taken as captured with its colour image: the Kinect's stamps are the driver's, 10-20
# ms apart and jittering, and on fr1/rpy semantic fixes (ICP on the depth) agree with the
# ground truth at the colour stamps better than at the depth stamps (1.51 against 2.01 deg on
# its last 40 %, 2.56 against 2.93 on its fastest-turning 40 %).
#
# Their depth camera (PrimeSense's infrared sensor) has a rolling shutter read over about its
# 30 Hz frame period. On fr1/rpy, de-skewing by the ground truth's turn, ICP from the ground
# truth fits best at a 30 ms readout (against 0 and 60), and maps built at the ground truth
# agree with themselves better in rotation (keyframes aligned to the rest move a median 1.1
# deg, not 2.0, on a map of all but its fastest-turning 40 %; 1.9, not 2.2, on its first 60 %).
_KINECT_READOUT = 1.0 / 30.0
# fr1's images were captured about 16 ms before their colour stamps (on the ground truth's
# clock): the fr1/rpy mapping run's poses, estimated without ground truth, turn at the ground
# truth's rate 16 ms earlier (rotation speeds correlated, its first 60 %); those estimated on
# its last 40 %, not fitted, agree best 14-18 ms earlier (0.56 against 0.89 deg at 16 and 0).
# Depth-only ICP between frames puts the depth 22 ms before its own stamps (26 over the whole
# slice), the colour images' homographies theirs 10 ms before; taking each stream at its own
# time so was no better (fastest-turning 40 % fused 4.40 cm / 1.50 deg against 4.11 / 1.26).
# No data here measures fr2's or fr3's, recorded with other clocks.
_FR1_LATENCY = 0.016
TUM_CALIBRATIONS: dict[str, Calibration] = {
    "freiburg1": Calibration(
        CameraIntrinsics(
            640, 480, 517.3, 516.5, 318.6, 255.3, (0.2624, -0.9531, -0.0054, 0.0026, 1.1633)
        ),
        # Wahba fit of the mean specific force between frames against ground-truth up on
        # fr1_rpy's first 361 frames; the pure half turn leaves 4.5 deg median, this 2.0 deg.
        # from_matrix: the nearest rotation again, as rounding left it 1e-4 off orthonormal.
        R_camera_accelerometer=Rotation.from_matrix(
            [[-0.9984, 0.0257, -0.0494], [-0.028, -0.9985, 0.0469], [-0.0481, 0.0482, 0.9977]]
        ).as_matrix(),
        depth_with_color=True,
        depth_readout=_KINECT_READOUT,
        color_latency=_FR1_LATENCY,
        depth_latency=_FR1_LATENCY,  # unused: the depth is taken with its colour image
    ),
    "freiburg2": Calibration(
        CameraIntrinsics(
            640, 480, 520.9, 521.0, 325.1, 249.7, (0.2312, -0.7849, -0.0033, -0.0001, 0.9172)
        ),
        R_camera_accelerometer=_KINECT_HALF_TURN,
        depth_with_color=True,
        depth_readout=_KINECT_READOUT,
    ),
    "freiburg3": Calibration(
        CameraIntrinsics(640, 480, 535.4, 539.2, 320.1, 247.6),
        R_camera_accelerometer=_KINECT_HALF_TURN,
        depth_with_color=True,
        depth_readout=_KINECT_READOUT,
    ),
}
TUM_CAMERAS: dict[str, CameraIntrinsics] = {k: c.camera for k, c in TUM_CALIBRATIONS.items()}

# "freiburg2", "fr2" as a name part: not inside a word ("xfr1") nor a longer number ("fr10")
_TUM_NAME = re.compile(r"(?<![a-z])(?:freiburg|fr)([123])(?![0-9])", re.IGNORECASE)


def _square(value: list[list[float]], n: int) -> np.ndarray:
    if len(value) != n or any(len(row) != n for row in value):
        raise ValueError(f"must be a {n}x{n} matrix ({n} rows of {n} numbers)")
    return np.array(value, dtype=float)


def _check_rigid(value: list[list[float]]) -> list[list[float]]:
    if not is_rigid(_square(value, 4), tol=1e-4):
        raise ValueError("must be a 4x4 rigid transform (orthonormal rotation, last row 0 0 0 1)")
    return value


def _check_rotation(value: list[list[float]]) -> list[list[float]]:
    if not is_rigid(make_pose(_square(value, 3), np.zeros(3)), tol=1e-4):
        raise ValueError("must be a 3x3 rotation (orthonormal, determinant +1)")
    return value


class CameraModel(StrictModel):
    width: int = Field(gt=0, description="image width (px)")
    height: int = Field(gt=0, description="image height (px)")
    fx: float = Field(gt=0, description="focal length x (px)")
    fy: float = Field(gt=0, description="focal length y (px)")
    cx: float = Field(description="principal point x (px)")
    cy: float = Field(description="principal point y (px)")
    distortion: list[float] = Field(
        default=[0.0] * 5, min_length=5, max_length=5, description="k1 k2 p1 p2 k3 (OpenCV)"
    )
    depth_scale: float = Field(default=5000.0, gt=0, description="depth PNG units per metre")

    @field_validator("cx", "cy")
    @classmethod
    def _inside_image(cls, value: float, info: ValidationInfo) -> float:
        side = info.data.get("width" if info.field_name == "cx" else "height")
        if side is not None and not 0 <= value <= side:
            raise ValueError(f"must lie in the image (0..{side} px)")
        return value


class RangefinderModel(StrictModel):
    T_body_rangefinder: list[list[float]] = Field(description="rangefinder frame in body (4x4)")
    min_range: float = Field(ge=0, description="shortest valid reading (m)")
    max_range: float = Field(gt=0, description="longest valid reading (m)")

    _rigid = field_validator("T_body_rangefinder")(_check_rigid)

    @field_validator("max_range")
    @classmethod
    def _above_min(cls, value: float, info: ValidationInfo) -> float:
        low = info.data.get("min_range")
        if low is not None and value <= low:
            raise ValueError(f"must be greater than min_range ({low})")
        return value


class ImuModel(StrictModel):
    rate_hz: float = Field(gt=0, description="sample rate (Hz)")
    gyro_noise_density: float = Field(ge=0, description="gyro white noise (rad/s/sqrt(Hz))")
    accel_noise_density: float = Field(ge=0, description="accel white noise (m/s^2/sqrt(Hz))")
    gyro_random_walk: float = Field(ge=0, description="gyro bias random walk (rad/s^2/sqrt(Hz))")
    accel_random_walk: float = Field(ge=0, description="accel bias random walk (m/s^3/sqrt(Hz))")


class DepthNoiseModel(StrictModel):
    base: float = Field(DepthNoise.base, ge=0, description="depth noise std at zero range (m)")
    quadratic: float = Field(
        DepthNoise.quadratic, ge=0, description="its growth: std = base + quadratic z^2 (1/m)"
    )

    @field_validator("quadratic")
    @classmethod
    def _some_noise(cls, value: float, info: ValidationInfo) -> float:
        # A noiseless depth sensor would weigh its points infinitely (singular ICP systems).
        if value == 0 and info.data.get("base") == 0:
            raise ValueError("base and quadratic are both 0: no depth sensor is noiseless")
        return value


class CalibrationModel(StrictModel):
    camera: CameraModel
    T_body_camera: list[list[float]] = Field(
        default=np.eye(4).tolist(), description="camera optical frame in body frame (4x4)"
    )
    R_camera_accelerometer: list[list[float]] = Field(
        default=np.eye(3).tolist(),
        description="accelerometer.txt's axes in the camera optical frame (3x3 rotation)",
    )
    depth_noise: DepthNoiseModel = Field(
        DepthNoiseModel(), description="random depth error (default: Kinect v1)"
    )
    rangefinder: RangefinderModel | None = None
    imu: ImuModel | None = None
    gravity: float = Field(default=9.81, gt=0, description="gravity magnitude (m/s^2)")
    depth_with_color: bool | None = Field(
        None,
        description="true: the depth stamps are not capture times, each depth image was "
        "taken with its colour image (TUM's Kinect recordings); absent or false: at its stamp",
    )
    depth_readout: float = Field(
        0.0,
        ge=0,
        le=0.1,
        description="time from the depth image's first row to its last, for a rolling-shutter "
        "sensor (about its frame period; 0: every row at once, a global shutter); each depth "
        "cloud is de-skewed by the camera's motion over it, stamped at the middle row (s)",
    )
    color_latency: float = Field(
        0.0,
        ge=0,
        le=0.2,
        description="how long before its stamp each colour image was captured, on the clock "
        "of the IMU, rangefinder and ground truth (a driver that stamps images when they "
        "arrive); frames and their poses are at the capture times, stamp - latency (s)",
    )
    depth_latency: float = Field(
        0.0,
        ge=0,
        le=0.2,
        description="the same for each depth image (unless depth_with_color) (s)",
    )

    _rigid = field_validator("T_body_camera")(_check_rigid)
    _rotation = field_validator("R_camera_accelerometer")(_check_rotation)


def load_calibration_file(path: Path, camera: CameraIntrinsics | None = None) -> Calibration:
    """``calibration.yaml`` at ``path``; without a ``camera`` section, ``camera`` (a bag's
    CameraInfo) fills it, so a hand-written file need not repeat what the driver publishes."""
    data = read_yaml(path)
    if camera is not None and isinstance(data, dict) and data.get("camera") is None:
        data = {**data, "camera": asdict(camera)}
    return to_calibration(validate(CalibrationModel, data, path))


def load_calibration(folder: Path, camera: str | None = None) -> Calibration:
    """The sequence's calibration: ``calibration.yaml`` if present, else TUM's by folder name.

    ``camera`` ('freiburg1'..'freiburg3') forces the TUM fallback (intrinsics, accelerometer).
    """
    path = folder / "calibration.yaml"
    if camera is not None:
        key = _tum_key(camera)
        if key is None:
            known = ", ".join(TUM_CALIBRATIONS)
            raise CalibrationError(folder, f"unknown camera {camera!r} (known: {known})")
        return _tum_calibration(key)
    if path.is_file():
        return to_calibration(load_yaml_model(CalibrationModel, path))
    key = _tum_key(folder.resolve().name)
    if key is None:
        raise CalibrationError(
            path,
            "not found, and the folder name names no TUM camera "
            "(give --set reader.camera=freiburgN)",
        )
    return _tum_calibration(key)


def _tum_calibration(key: str) -> Calibration:
    # a copy: each reader owns its arrays, the published values stay as they are
    return deepcopy(TUM_CALIBRATIONS[key])


def _tum_key(name: str) -> str | None:
    match = _TUM_NAME.search(name)
    return f"freiburg{match.group(1)}" if match else None


def to_calibration(m: CalibrationModel) -> Calibration:
    c = m.camera
    camera = CameraIntrinsics(
        c.width, c.height, c.fx, c.fy, c.cx, c.cy, tuple(c.distortion), c.depth_scale
    )
    rangefinder = None
    if m.rangefinder is not None:
        r = m.rangefinder
        rangefinder = RangefinderSpec(np.array(r.T_body_rangefinder), r.min_range, r.max_range)
    imu = ImuNoise(**m.imu.model_dump()) if m.imu is not None else None
    return Calibration(
        camera,
        np.array(m.T_body_camera),
        rangefinder,
        imu,
        m.gravity,
        np.array(m.R_camera_accelerometer),
        DepthNoise(**m.depth_noise.model_dump()),
        bool(m.depth_with_color),
        m.depth_readout,
        m.color_latency,
        m.depth_latency,
    )


def save_calibration(path: Path, calib: Calibration) -> None:
    """Write ``calibration.yaml``; a calibration that would not load back is a ConfigError."""
    r = calib.rangefinder
    data = {
        "camera": asdict(calib.camera),
        "T_body_camera": np.asarray(calib.T_body_camera, dtype=float).tolist(),
        "R_camera_accelerometer": np.asarray(calib.R_camera_accelerometer, dtype=float).tolist(),
        "depth_noise": asdict(calib.depth_noise),
        "rangefinder": None
        if r is None
        else {
            "T_body_rangefinder": np.asarray(r.T_body_rangefinder, dtype=float).tolist(),
            "min_range": r.min_range,
            "max_range": r.max_range,
        },
        "imu": None if calib.imu is None else asdict(calib.imu),
        "gravity": calib.gravity,
        "depth_with_color": True if calib.depth_with_color else None,
        "depth_readout": calib.depth_readout,
        "color_latency": calib.color_latency,
        "depth_latency": calib.depth_latency,
    }
    model = validate(CalibrationModel, data, path)
    text = yaml.safe_dump(model.model_dump(mode="json", exclude_none=True), sort_keys=False)
    path.write_text(text, encoding="utf-8")

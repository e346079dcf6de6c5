"""Simulation settings: sensor models with realistic defaults (units in every description)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from semantic.config import StrictModel
from semantic.types import CONSUMER_MEMS_IMU as _MEMS


class CameraSim(StrictModel):
    width: int = Field(640, gt=0, le=4096, description="image width (px)")
    height: int = Field(480, gt=0, le=4096, description="image height (px)")
    fx: float = Field(525.0, gt=0, description="focal length x (px)")
    fy: float = Field(525.0, gt=0, description="focal length y (px)")
    fps: float = Field(30.0, gt=0, le=240, description="frame rate (Hz)")
    color_format: Literal["jpg", "png"] = Field("jpg", description="colour image file format")
    jpeg_quality: int = Field(92, ge=10, le=100, description="JPEG quality (percent)")
    pixel_noise: float = Field(2.0, ge=0, description="image noise std (8-bit intensity units)")
    pitch_deg: float = Field(15.0, ge=-90, le=90, description="camera tilt below body x (deg)")
    offset: tuple[float, float, float] = Field(
        (0.08, 0.0, 0.02), description="camera position in the body frame (m)"
    )
    latency: float = Field(
        0.0,
        ge=0,
        le=0.1,
        description="how long before its stamp each colour and depth image is captured: "
        "rendered at the camera's pose then, while the IMU, rangefinder and ground truth are "
        "stamped at their true times, as a driver stamping images on arrival does (TUM fr1's "
        "about 16 ms; 0: stamped at capture) (s)",
    )


class DepthSim(StrictModel):
    min_range: float = Field(0.3, ge=0, description="closest measurable depth (m)")
    max_range: float = Field(8.0, gt=0, description="farthest measurable depth (m)")
    sigma_base: float = Field(0.002, ge=0, description="depth noise std at zero range (m)")
    sigma_quadratic: float = Field(
        0.003, ge=0, description="depth noise growth: std = base + k z^2 (1/m)"
    )
    edge_jump: float = Field(0.05, gt=0, description="relative depth jump that marks an edge (-)")
    edge_dropout: float = Field(0.6, ge=0, le=1, description="probability of losing edge pixels")
    dark_albedo: float = Field(0.15, ge=0, le=1, description="albedo below which depth drops out")
    dark_dropout: float = Field(0.7, ge=0, le=1, description="dropout probability on dark areas")
    outlier_fraction: float = Field(
        0.004, ge=0, le=0.5, description="fraction of pixels with a random depth (salt and pepper)"
    )
    dropout: float = Field(0.0, ge=0, le=0.5, description="fraction of pixels lost at random (-)")
    time_offset: float = Field(
        0.0,
        ge=-0.02,
        le=0.02,
        description="depth image time minus colour image time: each depth image is rendered "
        "at the camera's pose then and stamped so, as an unsynchronised RGB-D camera's are "
        "(a Kinect's 10-20 ms; 0: synchronised streams; at most the readers' 20 ms pairing "
        "window) (s)",
    )
    readout: float = Field(
        0.0,
        ge=0,
        le=0.1,
        description="a rolling shutter's time from the depth image's first row to its last: "
        "each row is rendered at the camera's pose then, the image stamped at the middle "
        "row's (a Kinect's about 33 ms; 0: a global shutter) (s)",
    )
    flying_pixels: float = Field(
        0.0,
        ge=0,
        le=1,
        description="share of depth-edge pixels that report a depth between the two surfaces "
        "instead of dropping out, as a time-of-flight sensor's mixed pixels do (-)",
    )
    correlated_fraction: float = Field(
        0.7,
        ge=0,
        le=1,
        description="share of the noise variance that is smooth over correlation_px, as a "
        "structured-light sensor's matching window makes it: averaging pixels removes little "
        "of it (-)",
    )
    correlation_px: float = Field(8.0, gt=0, description="size of the smooth noise's patches (px)")
    quantization: float = Field(
        2.9e-3,
        ge=0,
        description="inverse-depth step, the depth step at 1 m: disparity comes in equal "
        "steps, so depth steps grow with z^2 (Kinect v1: 1 / (8 f b), f 580 px, b 7.5 cm) "
        "(1/m; 0: none)",
    )
    depth_scale: float = Field(5000.0, gt=0, description="depth PNG units per metre")


class ImuSim(StrictModel):
    """Defaults of a consumer MEMS IMU (ICM-20948 class) after factory calibration."""

    rate_hz: float = Field(_MEMS.rate_hz, gt=0, le=2000, description="sample rate (Hz)")
    gyro_noise_density: float = Field(
        _MEMS.gyro_noise_density, ge=0, description="gyro noise (rad/s/sqrt(Hz))"
    )
    accel_noise_density: float = Field(
        _MEMS.accel_noise_density, ge=0, description="accel noise (m/s^2/sqrt(Hz))"
    )
    gyro_random_walk: float = Field(
        _MEMS.gyro_random_walk, ge=0, description="gyro bias walk (rad/s^2/sqrt(Hz))"
    )
    accel_random_walk: float = Field(
        _MEMS.accel_random_walk, ge=0, description="accel bias walk (m/s^3/sqrt(Hz))"
    )
    gyro_bias_sigma: float = Field(5e-3, ge=0, description="initial gyro bias std (rad/s)")
    accel_bias_sigma: float = Field(0.05, ge=0, description="initial accel bias std (m/s^2)")


class RangefinderSim(StrictModel):
    """A downward time-of-flight ranger (VL53L1X class)."""

    rate_hz: float = Field(50.0, gt=0, le=1000, description="sample rate (Hz)")
    sigma_base: float = Field(0.01, ge=0, description="noise std at zero range (m)")
    sigma_relative: float = Field(0.01, ge=0, description="noise std per metre of range (-)")
    min_range: float = Field(0.05, ge=0, description="shortest reported range (m)")
    max_range: float = Field(4.0, gt=0, description="longest reported range (m)")
    outlier_probability: float = Field(0.01, ge=0, le=1, description="chance of a spurious echo")
    offset: tuple[float, float, float] = Field(
        (0.0, 0.0, -0.03), description="sensor position in the body frame (m)"
    )


class DetectorSim(StrictModel):
    """A detector's behaviour, modelled on a small YOLO at 640x480."""

    min_pixels: int = Field(150, ge=1, description="visible pixels below which an object is missed")
    min_box_side: float = Field(12.0, ge=1, description="shortest detectable box side (px)")
    miss_rate: float = Field(0.03, ge=0, le=1, description="miss probability, unoccluded and near")
    miss_per_occlusion: float = Field(
        0.6, ge=0, le=1, description="added miss probability at full occlusion (-)"
    )
    miss_per_metre: float = Field(
        0.06, ge=0, le=1, description="added miss probability per metre beyond 3 m"
    )
    box_jitter: float = Field(0.03, ge=0, le=0.5, description="corner noise std / box size (-)")
    false_positive_rate: float = Field(
        0.1, ge=0, le=20, description="spurious boxes per frame (mean; more is no detector)"
    )
    confusion_rate: float = Field(0.02, ge=0, le=1, description="probability of a wrong class")
    score_threshold: float = Field(0.25, ge=0, le=1, description="boxes below are not reported")


class TrajectorySim(StrictModel):
    aggressive_at: float | None = Field(
        None, ge=0, description="start of the aggressive segment (s); default 40 % of a flight"
    )
    aggressive_duration: float = Field(2.5, gt=0, description="aggressive segment length (s)")
    kidnap_at: float | None = Field(None, ge=0, description="time of a kidnap (s); none if unset")
    kidnap_yaw_deg: float = Field(
        180.0, description="kidnap: rotation of the pose about the free area's centre (deg)"
    )


class SimulationConfig(StrictModel):
    camera: CameraSim = CameraSim()
    depth: DepthSim = DepthSim()
    imu: ImuSim = ImuSim()
    rangefinder: RangefinderSim = RangefinderSim()
    detector: DetectorSim = DetectorSim()
    trajectory: TrajectorySim = TrajectorySim()
    gravity: float = Field(9.81, gt=0, description="gravity magnitude (m/s^2)")
    start_time: float = Field(
        1000.0,
        ge=0,
        le=1e10,  # year 2286 as Unix time: later, a float's resolution passes a microsecond
        description="timestamp of the first sample (s)",
    )


# Depth sensors of other kinds than the default structured-light one, as DepthSim overrides
# (the robustness study's noise models; the calibration each writes states its own noise).
DEPTH_MODELS: dict[str, dict[str, float]] = {
    # Microsoft Kinect v1 class: the defaults (correlated noise, disparity steps)
    "kinect": {},
    # white per-pixel noise (a stereo or synthetic sensor without a matching window)
    "white": {
        "sigma_base": 0.0,
        "sigma_quadratic": 0.0015,
        "correlated_fraction": 0.0,
        "quantization": 0.0,
        "dropout": 0.02,
        "outlier_fraction": 0.005,
    },
    # time of flight: mostly white noise growing slowly with range, no disparity steps, mixed
    # pixels at depth edges, fewer losses on dark surfaces
    "tof": {
        "sigma_base": 0.0015,
        "sigma_quadratic": 0.0008,
        "correlated_fraction": 0.2,
        "correlation_px": 4.0,
        "quantization": 0.0,
        "flying_pixels": 0.5,
        "edge_dropout": 0.3,
        "dark_dropout": 0.3,
        "outlier_fraction": 0.001,
        "max_range": 6.0,
    },
}

# Detector behaviours, as DetectorSim overrides: the default small YOLO and a poorer one.
DETECTOR_MODELS: dict[str, dict[str, float]] = {
    "default": {},
    "poor": {
        "miss_rate": 0.1,
        "miss_per_occlusion": 0.8,
        "box_jitter": 0.06,
        "false_positive_rate": 0.4,
        "confusion_rate": 0.05,
    },
}


class SimulationFile(StrictModel):
    """A simulator config file: its one section (``configs/simulation.yaml``)."""

    simulation: SimulationConfig = SimulationConfig()

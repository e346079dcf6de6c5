"""Typed records that flow from the readers through the front-end to the estimator.

Conventions: poses are 4x4 float64 homogeneous matrices ``T_a_b`` mapping points in frame b
into frame a. The camera frame is the optical frame (x right, y down, z forward); the world
frame has z up.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics with OpenCV's five-parameter distortion [k1, k2, p1, p2, k3]."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)
    depth_scale: float = 5000.0  # depth PNG units per metre

    @property
    def K(self) -> np.ndarray:
        """3x3 camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def is_distorted(self) -> bool:
        return any(abs(c) > 0.0 for c in self.distortion)

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N,) u, v of camera-frame points (N, 3) in front of the camera through the lens
        model (OpenCV's five-term distortion, as cv2.projectPoints, ten times faster), pixel
        centres at integers."""
        x, y = points[:, 0] / points[:, 2], points[:, 1] / points[:, 2]
        if self.is_distorted:
            k1, k2, p1, p2, k3 = self.distortion
            r2 = x * x + y * y
            radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
            x, y = (
                x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
                y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y,
            )
        return self.fx * x + self.cx, self.fy * y + self.cy

    def in_image(
        self, points: np.ndarray, max_depth: float = np.inf
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Indices (K,) of the camera-frame points (N, 3) in front of the camera, within
        ``max_depth``, whose projection falls inside the image, and their u, v (K,) each."""
        z = points[:, 2]
        # a loose bound on x / z and y / z first: the lens model only for points near the view
        near = np.flatnonzero(
            (z > 0)
            & (z <= max_depth)
            & (np.abs(points[:, 0]) < self.width / self.fx * z)
            & (np.abs(points[:, 1]) < self.height / self.fy * z)
        )
        u, v = self.project(points[near])
        inside = (u > -0.5) & (u < self.width - 0.5) & (v > -0.5) & (v < self.height - 0.5)
        return near[inside], u[inside], v[inside]


@dataclass(frozen=True)
class ImuNoise:
    """Continuous-time IMU noise parameters (SI units), as in Kalibr's imu.yaml."""

    rate_hz: float
    gyro_noise_density: float  # rad/s/sqrt(Hz)
    accel_noise_density: float  # m/s^2/sqrt(Hz)
    gyro_random_walk: float  # rad/s^2/sqrt(Hz)
    accel_random_walk: float  # m/s^3/sqrt(Hz)


# A consumer MEMS IMU (ICM-20948 / BMI088 class, after factory calibration), datasheet-order
# densities: what a sequence without a noise model is assumed to carry, and what the simulator
# makes by default.
CONSUMER_MEMS_IMU = ImuNoise(
    rate_hz=200.0,
    gyro_noise_density=1.7e-4,
    accel_noise_density=2.0e-3,
    gyro_random_walk=2.0e-5,
    accel_random_walk=3.0e-3,
)


@dataclass(frozen=True)
class RangefinderSpec:
    """Downward rangefinder: mounting and valid interval (m); it measures along its +z axis."""

    T_body_rangefinder: np.ndarray  # (4, 4)
    min_range: float
    max_range: float


@dataclass(frozen=True)
class DepthNoise:
    """Random depth error std of the RGB-D sensor, ``base + quadratic z^2`` (m) at z-depth z.

    The default is the Microsoft Kinect v1's (structured light: the error grows with the
    square of range; Nguyen et al., 3DIMPVT 2012, fit 0.0012 + 0.0019 (z - 0.4)^2, taken here
    without the offset, which overstates it by at most 1.5 mm below 1 m).
    """

    base: float = 0.0012  # m
    quadratic: float = 0.0019  # 1/m

    def sigma(self, z: np.ndarray | float) -> np.ndarray:
        """Std (m) at z-depth ``z`` (m), any shape."""
        return self.base + self.quadratic * np.square(z)


@dataclass(frozen=True)
class Calibration:
    """Everything ``calibration.yaml`` holds; sensors absent from a sequence are None."""

    camera: CameraIntrinsics
    T_body_camera: np.ndarray = field(default_factory=lambda: np.eye(4))  # (4, 4)
    rangefinder: RangefinderSpec | None = None
    imu: ImuNoise | None = None
    gravity: float = 9.81
    # (3, 3) f_camera = R @ f_accelerometer: the accelerometer's axes in the optical frame
    R_camera_accelerometer: np.ndarray = field(default_factory=lambda: np.eye(3))
    depth_noise: DepthNoise = DepthNoise()
    # The depth stamps are not capture times and each depth image was taken with its colour
    # image (TUM's Kinect recordings); False: at its own stamp.
    depth_with_color: bool = False
    # s from the depth image's first row to its last (a rolling shutter; 0: all at once)
    depth_readout: float = 0.0
    # s the colour (depth) images were captured before their stamps, on the clock of the IMU
    # and the ground truth (a driver that stamps images on arrival); readers subtract them
    color_latency: float = 0.0
    depth_latency: float = 0.0


@dataclass(frozen=True)
class Detection:
    """One detector box in colour-image pixels (0-based corners, x1 <= x2, y1 <= y2)."""

    class_name: str
    score: float
    box: np.ndarray  # (4,) float64: x1, y1, x2, y2

    @property
    def center(self) -> np.ndarray:
        """(2,) box centre in pixels."""
        return np.array([(self.box[0] + self.box[2]) / 2.0, (self.box[1] + self.box[3]) / 2.0])

    @property
    def short_side(self) -> float:
        return float(min(self.box[2] - self.box[0], self.box[3] - self.box[1]))


@dataclass(frozen=True)
class ImuSamples:
    """IMU samples in the body frame, time-ordered. Empty arrays when none fell in the interval."""

    t: np.ndarray  # (N,) s
    gyro: np.ndarray  # (N, 3) rad/s
    accel: np.ndarray  # (N, 3) m/s^2, specific force

    def __len__(self) -> int:
        return len(self.t)


@dataclass(frozen=True)
class AccelSamples:
    """Accelerometer-only samples (TUM's accelerometer.txt) in the camera optical frame.

    The file holds them in the sensor's own axes; the reader turns them into the optical frame
    with ``Calibration.R_camera_accelerometer`` (for TUM's Kinect about a half turn about z).
    """

    t: np.ndarray  # (N,) s
    accel: np.ndarray  # (N, 3) m/s^2, specific force

    def __len__(self) -> int:
        return len(self.t)

    def last(self, seconds: float) -> AccelSamples:
        """The samples of the final ``seconds`` up to the last one."""
        if not len(self.t):
            return self
        keep = self.t >= self.t[-1] - seconds
        return AccelSamples(self.t[keep], self.accel[keep])


@dataclass(frozen=True)
class RangeSamples:
    """Rangefinder readings along the sensor's +z axis."""

    t: np.ndarray  # (N,) s
    range: np.ndarray  # (N,) m

    def __len__(self) -> int:
        return len(self.t)


@dataclass(frozen=True)
class Frame:
    """One associated colour/depth pair and the other sensors' data since the previous frame.

    ``imu``, ``accel`` and ``ranges`` hold the samples with previous-frame time < t <= frame time
    (for the first frame: all samples up to its time). A sensor the sequence lacks is None;
    ``detections`` is None when the sequence has no detections file.
    """

    index: int
    timestamp: float  # s, colour image time
    color: np.ndarray  # (H, W, 3) uint8, BGR (OpenCV order)
    depth: np.ndarray  # (H, W) float32 metres, 0 where there is no measurement
    depth_timestamp: float  # s, when the depth image was taken (see Calibration.depth_with_color)
    detections: list[Detection] | None = None
    imu: ImuSamples | None = None
    accel: AccelSamples | None = None
    ranges: RangeSamples | None = None
    # (4, 4) the true T_world_camera at the frame time, if known (estimates are not kept here)
    groundtruth: np.ndarray | None = None
    # s, colour images after the previous frame's and before this one that no depth image was
    # paired with (pairing is one to one): they get the estimator's prediction, no measurement
    unpaired_before: tuple[float, ...] = ()

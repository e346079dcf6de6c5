"""A frame's object graph: object nodes, pairwise-distance edges and a rangefinder node."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ObjectGraph:
    """Objects seen in one frame, in the camera optical frame.

    ``gravity`` is the unit down direction in the camera frame when an IMU gives it; with
    ``height`` (camera above the floor, from the rangefinder) it fixes each object's height,
    which the map also knows: the rangefinder node of the seed method.
    """

    timestamp: float
    classes: np.ndarray  # (N,) str
    scores: np.ndarray  # (N,)
    positions: np.ndarray  # (N, 3) m
    covariances: np.ndarray  # (N, 3, 3) m^2
    descriptors: list[np.ndarray]  # N arrays (M_i, D) uint8
    boxes: np.ndarray  # (N, 4) px
    gravity: np.ndarray | None = None  # (3,) unit vector, camera frame
    height: float | None = None  # m, camera optical centre above the floor

    def __len__(self) -> int:
        return len(self.classes)

    @property
    def distances(self) -> np.ndarray:
        """(N, N) edge lengths: pairwise distances between object centres (m)."""
        diff = self.positions[:, None, :] - self.positions[None, :, :]
        return np.linalg.norm(diff, axis=2)

    @property
    def heights_relative(self) -> np.ndarray | None:
        """(N,) each object's height above the camera (m, world up), when gravity is known."""
        if self.gravity is None:
            return None
        return -(self.positions @ self.gravity)

    def below_rangefinder(self, T_world_camera: np.ndarray, tolerance: float) -> bool:
        """Whether a pose puts the camera lower than the rangefinder node allows.

        The beam can hit an object below the drone, which shortens the range, but never
        passes through the floor: a true camera is at least ``height`` above it. So only
        a pose more than ``tolerance`` (m) below that is ruled out; one above it may be
        over a desk. False without a rangefinder node.
        """
        return self.height is not None and T_world_camera[2, 3] < self.height - tolerance


def gravity_in_camera(
    accel_body: np.ndarray, gyro_body: np.ndarray, T_body_camera: np.ndarray
) -> np.ndarray | None:
    """Unit down direction in the camera frame from IMU samples (N, 3) each, body frame.

    A hovering or slowly moving drone measures -g; the mean over the frame interval suffices
    for the height checks (a few degrees of tilt error move a 2 m distant object by ~10 cm).
    A manoeuvring one does not: turning (centripetal acceleration) or a specific force far
    from 1 g gives no direction (a 30 deg error was seen in a 400 deg/s spin).
    """
    if len(gyro_body) and np.linalg.norm(gyro_body, axis=1).max() > 0.5:  # rad/s: turning
        return None
    return down_in_camera(accel_body @ T_body_camera[:3, :3])


def down_in_camera(accel_camera: np.ndarray) -> np.ndarray | None:
    """Unit down direction in the camera frame from specific-force samples (N, 3) in it (an
    accelerometer alone, as TUM's Kinect has), when their mean is 1 g within 1 m/s^2: the
    camera not accelerating; else, or without samples, None."""
    if len(accel_camera) == 0:
        return None
    mean = accel_camera.mean(axis=0)
    norm = np.linalg.norm(mean)
    if abs(norm - 9.81) > 1.0:
        return None
    return -mean / norm


def camera_height(
    ranges: np.ndarray,
    gravity_camera: np.ndarray,
    T_body_camera: np.ndarray,
    T_body_rangefinder: np.ndarray,
    min_range: float,
    max_range: float,
) -> float | None:
    """Camera height above the floor from the latest valid ranges (M,) and the down direction.

    The beam length times the cosine of its tilt gives the sensor's height; the lever arm
    between sensor and camera is added along gravity. None when no reading is valid.
    """
    valid = ranges[(ranges >= min_range) & (ranges <= max_range)]
    if len(valid) == 0:
        return None
    R_cam_body = T_body_camera[:3, :3].T
    beam = R_cam_body @ T_body_rangefinder[:3, 2]  # sensor +z in the camera frame
    cos_tilt = float(beam @ gravity_camera)
    if cos_tilt < 0.85:  # beyond ~30 deg of tilt the beam likely hits walls or objects
        return None
    sensor_in_camera = R_cam_body @ (T_body_rangefinder[:3, 3] - T_body_camera[:3, 3])
    # Height of the camera = height of the sensor + how far the sensor sits below the camera.
    return float(np.median(valid)) * cos_tilt + float(sensor_in_camera @ gravity_camera)

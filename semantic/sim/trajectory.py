"""Smooth drone trajectories (C4 quintic splines) whose attitude follows the thrust direction.

A quadrotor tilts to accelerate: its body z axis is parallel to ``a + g e_z``, and its heading
is the commanded yaw (differential flatness). Position and yaw are quintic B-splines, so
acceleration and jerk are continuous and an IMU derived from them is consistent with the poses.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import BSpline, make_interp_spline
from scipy.spatial.transform import Rotation

from semantic.sim.world import FreeArea

_KNOT_RATE = 20.0  # design samples per second that the splines interpolate
_OMEGA_STEP = 1e-4  # s, central-difference step for angular velocity (error ~ step^2)


@dataclass(frozen=True)
class Kidnap:
    """From time ``t`` on, the true pose is ``T_jump @ pose``: the drone was carried elsewhere."""

    t: float
    T_jump: np.ndarray  # (4, 4)


class BodyTrajectory:
    """Body (IMU) frame pose over [t0, t1]: x forward, y left, z up; world z up."""

    def __init__(
        self,
        t: np.ndarray,
        xyz_yaw: np.ndarray,
        gravity: float,
        kidnap: Kidnap | None = None,
    ) -> None:
        """Interpolate design samples ``xyz_yaw`` (N, 4) at times ``t`` (N,); yaw unwrapped."""
        self.t0, self.t1 = float(t[0]), float(t[-1])
        self.gravity = gravity
        self.kidnap = kidnap
        self._p: BSpline = make_interp_spline(t, xyz_yaw[:, :3], k=5)
        self._yaw: BSpline = make_interp_spline(t, xyz_yaw[:, 3], k=5)
        self._v = self._p.derivative(1)
        self._a = self._p.derivative(2)

    def position(self, t: np.ndarray) -> np.ndarray:
        """(N, 3) smooth (un-kidnapped) position."""
        return self._p(t)

    def velocity(self, t: np.ndarray) -> np.ndarray:
        return self._v(t)

    def acceleration(self, t: np.ndarray) -> np.ndarray:
        return self._a(t)

    def yaw(self, t: np.ndarray) -> np.ndarray:
        return self._yaw(t)

    def rotation(self, t: np.ndarray) -> np.ndarray:
        """(N, 3, 3) R_world_body: body z along the thrust, heading given by yaw."""
        thrust = self._a(t) + np.array([0.0, 0.0, self.gravity])
        z = thrust / np.linalg.norm(thrust, axis=1, keepdims=True)
        yaw = self._yaw(t)
        heading = np.stack([np.cos(yaw), np.sin(yaw), np.zeros_like(yaw)], axis=1)
        y = np.cross(z, heading)
        y /= np.linalg.norm(y, axis=1, keepdims=True)
        x = np.cross(y, z)
        return np.stack([x, y, z], axis=2)

    def angular_velocity(self, t: np.ndarray) -> np.ndarray:
        """(N, 3) body-frame angular rate (rad/s) from a central difference of the rotation."""
        h = _OMEGA_STEP
        R_minus, R_plus = self.rotation(t - h), self.rotation(t + h)
        delta = np.einsum("nji,njk->nik", R_minus, R_plus)  # R(t-h)^T R(t+h)
        return Rotation.from_matrix(delta).as_rotvec() / (2.0 * h)

    def specific_force(self, t: np.ndarray) -> np.ndarray:
        """(N, 3) what an ideal accelerometer measures in the body frame: R^T (a - g_vec)."""
        f_world = self._a(t) + np.array([0.0, 0.0, self.gravity])
        return np.einsum("nji,nj->ni", self.rotation(t), f_world)

    def pose(self, t: np.ndarray) -> np.ndarray:
        """(N, 4, 4) true T_world_body, with the kidnap applied after its time."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        T = np.tile(np.eye(4), (len(t), 1, 1))
        T[:, :3, :3] = self.rotation(t)
        T[:, :3, 3] = self._p(t)
        if self.kidnap is not None:
            after = t >= self.kidnap.t
            T[after] = self.kidnap.T_jump @ T[after]
        return T


def _min_jerk(s: np.ndarray) -> np.ndarray:
    """Smooth step 0 -> 1 on s in [0, 1] with zero velocity and acceleration at both ends."""
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10.0 - 15.0 * s + 6.0 * s**2)


def mapping_path(
    area: FreeArea, duration: float, speed: float = 0.3
) -> tuple[np.ndarray, np.ndarray]:
    """Slow survey round the free area at about ``speed`` (m/s), camera facing outwards and
    swinging to oblique views, the second loop nearer the centre; starts and ends at rest.
    A 60 s survey of the office makes about two loops.

    Returns design times (N,) and samples (N, 4) of x, y, z, yaw.
    """
    t = np.arange(0.0, duration + 1e-9, 1.0 / _KNOT_RATE)
    ease = min(3.0, duration / 4.0)
    ramp = _min_jerk(t / ease) * _min_jerk((duration - t) / ease)
    rx, ry = area.radii
    theta = np.cumsum(ramp) / _KNOT_RATE * speed / (0.5 * (rx + ry))
    # The second loop runs closer to the centre, to see nearby objects whole from farther.
    scale = 1.0 - 0.45 * _min_jerk((theta - 1.5 * np.pi) / np.pi)
    cx, cy = area.center
    z_lo, z_hi = area.height
    x = cx + scale * rx * np.cos(theta)
    y = cy + scale * ry * np.sin(theta)
    z = (z_lo + z_hi) / 2.0 + (z_hi - z_lo) / 2.0 * 0.6 * np.sin(1.5 * theta)
    yaw = theta + np.deg2rad(35.0) * np.sin(theta / 2.0)
    return t, np.stack([x, y, z, yaw], axis=1)


def flight_path(
    area: FreeArea,
    duration: float,
    aggressive_at: float | None,
    aggressive_duration: float = 2.5,
    aggressive_turns: float = 1.5,
) -> tuple[np.ndarray, np.ndarray]:
    """A Lissajous flight through the free area with altitude changes and, optionally, an
    aggressive segment: a 1.5-turn yaw spin (peak about 400 deg/s) while the path speeds up
    several-fold (peak near 3 m/s).
    """
    t = np.arange(0.0, duration + 1e-9, 1.0 / _KNOT_RATE)
    ramp = _min_jerk(t / 2.0)  # take off from hover
    tau = np.cumsum(ramp) / _KNOT_RATE
    yaw_extra = np.zeros_like(t)
    if aggressive_at is not None:
        s = (t - aggressive_at) / aggressive_duration
        tau = tau + 7.0 * _min_jerk(s)  # 7 s of path covered in the segment
        yaw_extra = 2.0 * np.pi * aggressive_turns * _min_jerk(s)
    cx, cy = area.center
    rx, ry = area.radii
    z_lo, z_hi = area.height
    x = cx + 0.9 * rx * np.sin(2.0 * np.pi * tau / 23.0)
    y = cy + 0.9 * ry * np.sin(2.0 * np.pi * tau / 17.0 + 0.7)
    z = (z_lo + z_hi) / 2.0 + (z_hi - z_lo) / 2.0 * 0.8 * np.sin(2.0 * np.pi * tau / 11.0)
    yaw = 2.0 * np.pi * tau / 26.0 + np.deg2rad(40.0) * np.sin(2.0 * np.pi * tau / 9.0)
    return t, np.stack([x, y, z, yaw + yaw_extra], axis=1)


def kidnap_about(area: FreeArea, t: float, yaw_deg: float) -> Kidnap:
    """A jump by rotating the whole pose about the free area's vertical axis."""
    c, s = np.cos(np.deg2rad(yaw_deg)), np.sin(np.deg2rad(yaw_deg))
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    centre = np.array([*area.center, 0.0])
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = centre - R @ centre
    return Kidnap(t, T)

"""The factors iSAM2 puts between two keyframes without a gyroscope, and on a keyframe from the
rangefinder: pure builders from the readings gathered since the last keyframe (the estimator
keeps the readings and the state)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import gtsam
import numpy as np
from gtsam.symbol_shorthand import V, X

from fusion.estimator.config import AttitudeConfig, MotionModelConfig
from fusion.estimator.factors import (
    attitude_factor,
    constant_velocity_factor,
    predicted_range,
    tilt_cos,
)
from semantic.types import RangefinderSpec

_FREE = 1e3  # sigma (m) of a between-factor's translation that constrains only the rotation


def motion_model_factors(
    i: int,
    j: int,
    dt: float,
    motion: MotionModelConfig,
    turn_rate: np.ndarray | None,
) -> list[gtsam.NonlinearFactor]:
    """Constant velocity from keyframe ``i`` to ``j``, ``dt`` s apart: t_j = t_i + v_i dt and a
    random walk on velocity; with ``turn_rate`` (3,) rad/s in the body frame (given where no
    odometry measured the turn), a random walk on rotation about turning on at that rate."""
    factors: list[gtsam.NonlinearFactor] = []
    if turn_rate is not None:
        rot_only = np.array([motion.rotation_walk] * 3 + [_FREE] * 3) * np.sqrt(dt)
        turn = gtsam.Pose3(gtsam.Rot3.Expmap(turn_rate * dt), np.zeros(3))
        factors.append(
            gtsam.BetweenFactorPose3(X(i), X(j), turn, gtsam.noiseModel.Diagonal.Sigmas(rot_only))
        )
    factors.append(constant_velocity_factor(i, j, dt, motion.position_walk * dt))
    factors.append(
        gtsam.BetweenFactorVector(
            V(i),
            V(j),
            np.zeros(3),
            gtsam.noiseModel.Isotropic.Sigma(3, motion.accel_density * np.sqrt(dt)),
        )
    )
    return factors


def gravity_attitude_factor(
    j: int,
    accel_means: Sequence[np.ndarray],
    gravity: float,
    attitude: AttitudeConfig,
    T_body_camera: np.ndarray,
) -> gtsam.NonlinearFactor | None:
    """Roll and pitch of keyframe ``j`` from the mean of the accelerometer's per-frame means
    (3,) (camera axes, m/s^2) since the last keyframe; None without readings, or when their
    norm says the body was accelerating."""
    if not len(accel_means):
        return None
    mean = np.mean(accel_means, axis=0)
    norm = np.linalg.norm(mean)
    if abs(norm - gravity) >= attitude.norm_tolerance:
        return None
    return attitude_factor(
        X(j), mean / norm, np.deg2rad(attitude.sigma_deg), T_body_sensor=T_body_camera
    )


@dataclass(frozen=True)
class RangeAtKeyframe:
    """The rangefinder's readings since the last keyframe as one reading at the keyframe's
    time: their median (m), moved by the predicted climb rate, how long before the keyframe
    they were taken at the median (s), and the cosine of the beam's tilt from vertical."""

    range_m: float
    age_s: float
    cos_tilt: float


def range_at_keyframe(
    readings: Sequence[tuple[float, float]],
    t: float,
    T_world_body: np.ndarray,
    velocity: np.ndarray,
    rangefinder: RangefinderSpec,
    max_tilt_deg: float,
    gate_m: float,
) -> RangeAtKeyframe | None:
    """``readings`` (time s, range m) moved to ``t`` at the predicted climb rate (``velocity``
    (3,), world), kept within ``gate_m`` of the range the predicted pose ``T_world_body``
    (4, 4) expects, as their median; None when the beam tilts more than ``max_tilt_deg`` or no
    reading is near (every beam hit an object). One reading per keyframe: readings a few ms
    apart share their error (the same object or floor patch), so n factors would count it n
    times."""
    cos = tilt_cos(T_world_body, rangefinder.T_body_rangefinder)
    if cos < np.cos(np.deg2rad(max_tilt_deg)):
        return None
    expected = predicted_range(T_world_body, rangefinder.T_body_rangefinder)
    kept = [(t_r, r) for t_r, r in readings if rangefinder.min_range <= r <= rangefinder.max_range]
    moved = np.array([r + velocity[2] * (t - t_r) / cos for t_r, r in kept])
    ages = np.array([t - t_r for t_r, _ in kept])
    near = np.abs(moved - expected) <= gate_m
    if not near.any():
        return None
    return RangeAtKeyframe(float(np.median(moved[near])), float(np.median(ages[near])), cos)

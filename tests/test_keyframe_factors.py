"""iSAM2's keyframe builders: the rangefinder's readings as one reading at the keyframe, and
the gyro-less motion model's factors."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import V, X

from fusion.estimator.config import AttitudeConfig, MotionModelConfig
from fusion.estimator.keyframe_factors import (
    gravity_attitude_factor,
    motion_model_factors,
    range_at_keyframe,
)
from semantic.geometry import make_pose
from semantic.types import RangefinderSpec

DOWN = RangefinderSpec(make_pose(np.diag([1.0, -1.0, -1.0]), [0, 0, 0]), 0.1, 8.0)


def _at(height: float, roll_deg: float = 0.0) -> np.ndarray:
    R = gtsam.Rot3.Roll(np.deg2rad(roll_deg)).matrix()
    return make_pose(R, [0.0, 0.0, height])


def test_readings_move_to_the_keyframe_by_the_climb_rate_and_give_their_median():
    climbing = np.array([0.0, 0.0, 0.5])  # m/s
    readings = [(0.9, 1.45), (0.95, 1.475), (0.99, 1.495)]  # each 1.5 m once moved to t = 1
    r = range_at_keyframe(readings, 1.0, _at(1.5), climbing, DOWN, 30.0, 0.3)
    assert r is not None
    assert r.range_m == pytest.approx(1.5)
    assert r.age_s == pytest.approx(0.05)
    assert r.cos_tilt == pytest.approx(1.0)


def test_a_beam_off_an_object_or_a_tilted_body_gives_no_reading():
    still = np.zeros(3)
    on_a_table = [(1.0, 0.7)]  # 80 cm short of the floor the pose expects
    assert range_at_keyframe(on_a_table, 1.0, _at(1.5), still, DOWN, 30.0, 0.3) is None
    tilted = _at(1.5, roll_deg=40.0)
    assert range_at_keyframe([(1.0, 1.96)], 1.0, tilted, still, DOWN, 30.0, 0.3) is None
    out_of_range = [(1.0, 9.0)]
    assert range_at_keyframe(out_of_range, 1.0, _at(9.0), still, DOWN, 30.0, 0.3) is None


def test_the_motion_model_turns_on_at_the_given_rate_only_when_asked():
    motion = MotionModelConfig()
    free = motion_model_factors(0, 1, 0.1, motion, np.array([0.0, 0.0, 1.0]))
    held = motion_model_factors(0, 1, 0.1, motion, None)
    assert len(free) == len(held) + 1
    values = gtsam.Values()
    values.insert(X(0), gtsam.Pose3())
    values.insert(X(1), gtsam.Pose3(gtsam.Rot3.Yaw(0.1), np.zeros(3)))  # 1 rad/s for 0.1 s
    values.insert(V(0), np.zeros(3))
    values.insert(V(1), np.zeros(3))
    assert free[0].error(values) == pytest.approx(0.0, abs=1e-12)  # on the turn it predicts


def test_gravity_gives_an_attitude_factor_only_when_the_body_is_not_accelerating():
    attitude, T_bc = AttitudeConfig(), np.eye(4)
    at_rest = [np.array([0.0, 0.0, 9.81])]
    assert gravity_attitude_factor(1, at_rest, 9.81, attitude, T_bc) is not None
    pushed = [np.array([0.0, 5.0, 9.81])]  # 1.2 m/s^2 over gravity
    assert gravity_attitude_factor(1, pushed, 9.81, attitude, T_bc) is None
    assert gravity_attitude_factor(1, [], 9.81, attitude, T_bc) is None

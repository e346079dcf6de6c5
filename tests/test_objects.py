"""Single matched objects as body-pose measurements: the model, its gate, both estimators."""

from __future__ import annotations

from dataclasses import replace

import gtsam
import numpy as np
import pytest

from fusion.estimator.config import FusionConfig
from fusion.estimator.ekf import EkfEstimator
from fusion.estimator.isam2 import Isam2Estimator
from fusion.estimator.objects import gate_objects, predicted_in_body
from semantic.frontend.measurement import ObjectMatches
from semantic.geometry import invert
from semantic.sim.synthetic import synthetic_run


def test_prediction_jacobian_matches_central_differences_and_gtsam():
    T = gtsam.Pose3(gtsam.Rot3.Ypr(0.4, -0.2, 0.1), np.array([1.0, -2.0, 0.5])).matrix()
    world = np.array([3.0, 1.0, 1.5])
    p, H = predicted_in_body(T, world)
    numeric = np.zeros((3, 6))
    for i in range(6):
        xi = np.zeros(6)
        xi[i] = 1e-6
        plus = predicted_in_body(gtsam.Pose3(T).retract(xi).matrix(), world)[0]
        minus = predicted_in_body(gtsam.Pose3(T).retract(-xi).matrix(), world)[0]
        numeric[:, i] = (plus - minus) / 2e-6
    np.testing.assert_allclose(H, numeric, atol=1e-6)
    factor = gtsam.KnownLandmarkFactorPose3(0, world, p, gtsam.noiseModel.Unit.Create(3))
    values = gtsam.Values()
    values.insert(0, gtsam.Pose3(T))
    np.testing.assert_allclose(factor.linearize(values).jacobian()[0], H, atol=1e-9)


def _matches(T_world_camera: np.ndarray, landmarks: np.ndarray, sigma: float) -> ObjectMatches:
    k = len(landmarks)
    camera = (invert(T_world_camera) @ np.c_[landmarks, np.ones(k)].T).T[:, :3]
    cov = np.repeat((np.eye(3) * sigma**2)[None], k, axis=0)
    return ObjectMatches(camera, cov, np.arange(k), landmarks, cov * 0.25)


def test_gate_keeps_the_right_landmark_and_drops_a_wrong_one():
    T_wb = np.eye(4)
    landmarks = np.array([[2.0, 0.5, 0.0], [2.0, -0.5, 0.3]])
    objects = _matches(T_wb, landmarks, 0.02)
    wrong = replace(objects, landmark_positions=landmarks + [[0.0, 0.0, 0.0], [0.0, 0.8, 0.0]])
    cov = np.diag([1e-4] * 3 + [1e-3] * 3)
    assert [o.landmark for o in gate_objects(wrong, T_wb, cov, np.eye(4), 11.34)] == [0]
    assert len(gate_objects(objects, T_wb, cov, np.eye(4), 11.34)) == 2


@pytest.mark.parametrize("estimator", [Isam2Estimator, EkfEstimator])
def test_two_objects_in_view_hold_the_pose_without_fixes(estimator):
    """After 3 s of fixes only two landmarks are seen (no pose fix): with object factors the
    error stays bounded; without them the estimate dead-reckons."""
    data = synthetic_run(duration=20.0, gap=(3.0, 20.0), seed=5)
    rng = np.random.default_rng(1)
    inputs = []
    for frame, T in zip(data.inputs, data.truth, strict=True):
        ahead = T @ np.array([[0.6, 0.1, 2.5, 1.0], [-0.5, -0.2, 3.0, 1.0]]).T
        objects = _matches(T, ahead.T[:, :3] + rng.normal(0, 0.01, (2, 3)), 0.03)
        inputs.append(replace(frame, objects=objects))
    errors = {}
    for use in (True, False):
        est = estimator(data.calibration, FusionConfig(use_objects=use))
        out = [est.process(f) for f in inputs]
        late = [k for k, e in enumerate(out) if e.timestamp > 10.0]
        errors[use] = max(
            np.linalg.norm(out[k].T_world_camera[:3, 3] - data.truth[k][:3, 3]) for k in late
        )
    assert errors[True] < 0.15
    assert errors[False] > 3 * errors[True]

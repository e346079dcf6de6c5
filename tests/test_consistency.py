"""Honest covariances: NEES and 3-sigma coverage, and the estimators held to them."""

from __future__ import annotations

import numpy as np
import pytest

from fusion.consistency import position_consistency
from fusion.estimator.config import FusionConfig
from fusion.estimator.ekf import EkfEstimator
from fusion.estimator.isam2 import Isam2Estimator
from semantic.geometry import make_pose
from semantic.sim.synthetic import synthetic_run


def test_nees_of_errors_drawn_from_the_covariance_is_three():
    rng = np.random.default_rng(0)
    n = 4000
    R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # camera yawed 90 deg
    cov_camera = np.diag([0.01, 0.04, 0.09])  # in the camera frame, as estimators report it
    error_world = rng.multivariate_normal(np.zeros(3), R @ cov_camera @ R.T, size=n)
    truth = np.repeat(np.eye(4)[None], n, axis=0)
    est = np.array([make_pose(R, e) for e in error_world])
    cov = np.zeros((n, 6, 6))
    cov[:, 3:, 3:] = cov_camera
    c = position_consistency(est, cov, truth)
    assert c.mean_nees == pytest.approx(3.0, abs=0.15)
    assert c.within_3sigma_fraction == pytest.approx(0.992, abs=0.01)
    # the same errors against a covariance taken in the wrong frame are caught
    wrong = position_consistency(est, cov[:, [0, 1, 2, 5, 4, 3]][:, :, [0, 1, 2, 5, 4, 3]], truth)
    assert wrong.within_3sigma_fraction < 0.9


@pytest.mark.parametrize("estimator", [Isam2Estimator, EkfEstimator])
def test_thirty_seconds_without_fixes_keep_an_honest_covariance(estimator):
    """IMU and rangefinder only for 30 s after 3 s of fixes: the error grows to tens of metres
    and the covariance must grow with it, across the graph's periodic restarts."""
    data = synthetic_run(duration=33.0, gap=(3.0, 33.0), seed=4)
    est = estimator(data.calibration, FusionConfig())
    out = [est.process(f) for f in data.inputs]
    idx = [k for k, e in enumerate(out) if e.T_world_camera is not None and e.timestamp >= 3.0]
    c = position_consistency(
        np.array([out[k].T_world_camera for k in idx]),
        np.array([out[k].covariance for k in idx]),
        data.truth[idx],
    )
    assert 0.5 <= c.mean_nees <= 6.0
    assert c.within_3sigma_fraction >= 0.95

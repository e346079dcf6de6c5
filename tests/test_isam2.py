"""The iSAM2 estimator on synthetic inputs (true IMU and rangefinder, noisy fixes)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from fusion.estimator.base import Status
from fusion.estimator.config import FusionConfig
from fusion.estimator.isam2 import Isam2Estimator
from fusion.metrics import pose_errors
from fusion.synthetic import SyntheticRun, synthetic_run
from semantic.types import AccelSamples


def run(data: SyntheticRun, cfg: FusionConfig | None = None):
    est = Isam2Estimator(data.calibration, cfg or FusionConfig())
    return [est.process(f) for f in data.inputs]


def errors(data: SyntheticRun, out, since: float = 0.0):
    idx = [k for k, e in enumerate(out) if e.T_world_camera is not None and e.timestamp >= since]
    return pose_errors(np.array([out[k].T_world_camera for k in idx]), data.truth[idx]), idx


def test_initialises_from_consistent_fixes_then_tracks_every_frame():
    data = synthetic_run(duration=10.0)
    out = run(data)
    assert out[0].status == Status.NOT_INITIALISED and out[0].T_world_camera is None
    first = next(k for k, e in enumerate(out) if e.T_world_camera is not None)
    assert out[first].event == "initialised" and first <= 9  # third fix, every 3rd frame
    assert all(e.T_world_camera is not None for e in out[first:])
    (pos, rot), idx = errors(data, out, since=1.0)
    assert np.sqrt(np.mean(pos**2)) < 0.03
    assert np.sqrt(np.mean(rot**2)) < 1.0
    # the reported covariance is in the right range: errors mostly within 3 sigma
    sig = np.array([np.sqrt(np.trace(out[k].covariance[3:, 3:])) for k in idx])
    assert np.mean(pos < 3 * sig) > 0.9


def test_outlier_fixes_are_rejected():
    data = synthetic_run(duration=12.0, outlier_rate=0.3, seed=1)
    out = run(data)
    (pos, _), _ = errors(data, out, since=2.0)
    assert np.sqrt(np.mean(pos**2)) < 0.08
    rejected = [k for k, e in enumerate(out) if e.fix_accepted is False]
    planted = set(np.flatnonzero(data.outlier))
    assert len(planted & set(rejected)) >= 0.9 * len(planted)


def test_gap_without_fixes_grows_the_covariance():
    data = synthetic_run(duration=10.0, gap=(5.0, 7.0), seed=2)
    out = run(data)
    during = [e for e in out if 5.6 <= e.timestamp < 7.0]
    assert all(e.status == Status.DEAD_RECKONING for e in during)
    sig = [np.trace(e.covariance[3:, 3:]) for e in during]
    assert sig[-1] > 2 * sig[0]
    (pos, _), idx = errors(data, out)
    in_gap = [i for i, k in enumerate(idx) if 5.0 <= out[k].timestamp < 7.0]
    assert pos[in_gap].max() < 0.5  # IMU and rangefinder carry it through


def test_kidnap_is_recovered():
    data = synthetic_run(duration=14.0, kidnap_at=8.0, seed=3)
    out = run(data)
    assert any(e.event == "re-localized" for e in out if e.timestamp >= 8.0)
    (pos, _), idx = errors(data, out)
    after = [i for i, k in enumerate(idx) if out[k].timestamp >= 10.0]
    assert pos[after].max() < 0.25


@pytest.mark.parametrize("loss", ["none", "huber", "cauchy", "tukey", "geman_mcclure"])
def test_robust_losses_all_run(loss: str):
    data = synthetic_run(duration=4.0, outlier_rate=0.2, seed=4)
    out = run(data, FusionConfig(robust_loss=loss))
    assert out[-1].T_world_camera is not None


def test_accelerometer_only_sequences_use_attitude_and_motion_model():
    """TUM-style input: no gyroscope, a camera-frame accelerometer, fixes every third frame."""
    # Without a gyro a 400 deg/s spin cannot be followed between fixes: fly without it.
    data = synthetic_run(duration=7.0, seed=5, aggressive=False)
    R_cb = data.calibration.T_body_camera[:3, :3].T
    inputs = [
        replace(f, imu=None, accel=AccelSamples(f.imu.t, f.imu.accel @ R_cb.T)) for f in data.inputs
    ]
    calibration = replace(data.calibration, imu=None)
    est = Isam2Estimator(calibration, FusionConfig())
    out = [est.process(f) for f in inputs]
    (pos, _), _ = errors(data, out, since=1.0)
    assert np.sqrt(np.mean(pos**2)) < 0.05
    assert all(e.T_world_camera is not None for e in out[10:])


def test_gravity_from_the_accelerometer_when_the_map_is_tilted():
    """A map frame tilted 8 deg from gravity: with gravity_from=accelerometer the estimator
    finds gravity at start-up (hovering) and tracks; assuming z up it would not. (No
    rangefinder: its floor is the plane z = 0, which a tilted map does not have.)"""
    data = synthetic_run(duration=6.0, seed=6, aggressive=False)
    c, s = np.cos(np.deg2rad(8.0)), np.sin(np.deg2rad(8.0))
    tilt = np.eye(4)
    tilt[:3, :3] = [[1, 0, 0], [0, c, -s], [0, s, c]]
    tilted = [
        replace(
            f,
            ranges=None,
            fix=None
            if f.fix is None
            else replace(f.fix, T_world_camera=tilt @ f.fix.T_world_camera),
        )
        for f in data.inputs
    ]
    truth = tilt @ data.truth
    rmse = {}
    for source in ("map", "accelerometer"):
        est = Isam2Estimator(data.calibration, FusionConfig(gravity_from=source))
        out = [est.process(f) for f in tilted]
        idx = [k for k, e in enumerate(out) if e.T_world_camera is not None and e.timestamp > 1]
        pos, _ = pose_errors(np.array([out[k].T_world_camera for k in idx]), truth[idx])
        rmse[source] = float(np.sqrt(np.mean(pos**2)))
    assert rmse["accelerometer"] < 0.03
    assert rmse["map"] > rmse["accelerometer"]

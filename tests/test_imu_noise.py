"""The IMU noise both estimators use: the calibration's densities, each overridden by
fusion.imu; the four overrides alone are a model, and IMU samples with no model are an error
naming what to set (iSAM2 used to switch preintegration off in silence)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from fusion.estimator.config import FusionConfig, ImuNoiseOverride
from fusion.estimator.ekf import EkfEstimator
from fusion.estimator.imu_noise import imu_densities
from fusion.estimator.isam2 import Isam2Estimator
from semantic.errors import ConfigError
from semantic.sim.synthetic import synthetic_run
from semantic.types import CONSUMER_MEMS_IMU

FOUR = dict(
    gyro_noise_density=1e-3, accel_noise_density=1e-2, gyro_random_walk=1e-4, accel_random_walk=1e-3
)


def test_overrides_replace_the_calibrations_densities_one_by_one():
    n = imu_densities(CONSUMER_MEMS_IMU, ImuNoiseOverride(gyro_noise_density=1e-3, noise_scale=2))
    assert n.gyro == pytest.approx(2e-3)
    assert n.accel == pytest.approx(2 * CONSUMER_MEMS_IMU.accel_noise_density)
    assert imu_densities(None, ImuNoiseOverride(gyro_noise_density=1e-3)) is None
    alone = imu_densities(None, ImuNoiseOverride(**FOUR, noise_scale=1))
    assert (alone.gyro, alone.accel, alone.gyro_walk, alone.accel_walk) == tuple(FOUR.values())


@pytest.mark.parametrize("estimator", [Isam2Estimator, EkfEstimator])
def test_imu_samples_without_a_noise_model_are_an_error_unless_fusion_imu_gives_one(estimator):
    data = synthetic_run(duration=3.0)
    calibration = replace(data.calibration, imu=None)
    with pytest.raises(ConfigError, match=r"fusion\.imu"):
        est = estimator(calibration, FusionConfig())
        for frame in data.inputs:
            est.process(frame)
    cfg = FusionConfig(imu=ImuNoiseOverride(**FOUR))
    est = estimator(calibration, cfg)
    out = [est.process(f) for f in data.inputs]
    tracked = [e for e in out if e.T_world_camera is not None]
    assert len(tracked) > 0.8 * len(out)
    err = [
        np.linalg.norm(e.T_world_camera[:3, 3] - t[:3, 3])
        for e, t in zip(out, data.truth, strict=True)
        if e.T_world_camera is not None
    ]
    assert np.median(err) < 0.05

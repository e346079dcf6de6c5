"""Synthetic estimator inputs: true flight, simulated IMU and rangefinder, noisy pose fixes.

No rendering: fixes are the true camera poses perturbed with a known covariance, with an
optional share replaced by gross outliers, so estimators can be tested fast and exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np

from semantic.frontend.measurement import FrameInput, PoseFix
from semantic.sim.config import SimulationConfig
from semantic.sim.sensors import imu_measurements, range_measurements
from semantic.sim.simulate import build_trajectory, calibration_for
from semantic.sim.world import load_world
from semantic.types import Calibration, ImuSamples, RangeSamples


@dataclass
class SyntheticRun:
    calibration: Calibration
    inputs: list[FrameInput]
    truth: np.ndarray  # (N, 4, 4) true T_world_camera per frame
    outlier: np.ndarray  # (N,) bool: the frame's fix is a planted outlier


def _floor_caster(origins: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance along each ray to the floor plane z = 0 (inf when pointing up)."""
    with np.errstate(divide="ignore"):
        t = np.where(dirs[:, 2] < -1e-6, -origins[:, 2] / dirs[:, 2], np.inf)
    return t, np.zeros(len(t), np.int32)


def synthetic_run(
    duration: float = 12.0,
    fix_every: int = 3,
    sigma_rot: float = 0.01,
    sigma_pos: float = 0.02,
    outlier_rate: float = 0.0,
    kidnap_at: float | None = None,
    gap: tuple[float, float] | None = None,
    seed: int = 0,
    aggressive: bool = True,
    fix_correlation: float = 0.0,
) -> SyntheticRun:
    """A flight of ``duration`` s (with its aggressive segment at 40 % unless ``aggressive``
    is False), fixes every ``fix_every``-th 30 Hz frame with the given noise (rad, m). With
    ``fix_correlation`` (s) > 0 their errors are a first-order Gauss-Markov process of that
    correlation time (same marginal noise), as a real front-end's are from frame to frame."""
    rng = np.random.default_rng(seed)
    trajectory = {"kidnap_at": kidnap_at}
    if not aggressive:
        trajectory["aggressive_at"] = duration  # a segment that does not fit is left out
    cfg = SimulationConfig.model_validate({"trajectory": trajectory})
    calib = calibration_for(cfg)
    traj = build_trajectory(load_world("office"), "flight", duration, cfg)
    t_imu = np.arange(0.0, duration + 1e-9, 1.0 / cfg.imu.rate_hz)
    gyro, accel, _, _ = imu_measurements(traj, t_imu, cfg.imu, rng)
    t_rng, ranges = range_measurements(
        traj,
        np.arange(0.0, duration, 1.0 / cfg.rangefinder.rate_hz),
        calib.rangefinder.T_body_rangefinder,
        cfg.rangefinder,
        _floor_caster,
        rng,
    )
    t_frames = np.arange(0.0, duration, 1.0 / cfg.camera.fps)
    truth = traj.pose(t_frames) @ calib.T_body_camera
    cov = np.diag([sigma_rot**2] * 3 + [sigma_pos**2] * 3)
    inputs, outlier = [], np.zeros(len(t_frames), bool)
    prev = -np.inf
    xi, t_fix = None, -np.inf
    for k, t in enumerate(t_frames):
        sel_i = (t_imu > prev) & (t_imu <= t)
        sel_r = (t_rng > prev) & (t_rng <= t)
        prev = t
        fix = None
        in_gap = gap is not None and gap[0] <= t < gap[1]
        if k % fix_every == 0 and not in_gap:
            fresh = rng.multivariate_normal(np.zeros(6), cov)
            rho = np.exp(-(t - t_fix) / fix_correlation) if fix_correlation > 0 else 0.0
            xi = fresh if xi is None else rho * xi + np.sqrt(1.0 - rho**2) * fresh
            t_fix = t
            error = xi
            if rng.random() < outlier_rate:
                outlier[k] = True
                axis = rng.normal(size=3)
                error = np.empty(6)
                error[:3] = axis / np.linalg.norm(axis) * np.deg2rad(rng.uniform(10, 90))
                d = rng.normal(size=3)
                error[3:] = d / np.linalg.norm(d) * rng.uniform(0.5, 3.0)
            T = gtsam.Pose3(truth[k]).retract(error).matrix()
            fix = PoseFix(t, T, cov, 5, 5, np.zeros((0, 2), int), T, None, None)
        inputs.append(
            FrameInput(
                float(t),
                ImuSamples(t_imu[sel_i], gyro[sel_i], accel[sel_i]),
                None,
                RangeSamples(t_rng[sel_r], ranges[sel_r]),
                fix,
            )
        )
    return SyntheticRun(calib, inputs, truth, outlier)

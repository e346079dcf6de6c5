"""Estimator update time against run length: iSAM2 and the EKF at keyframe checkpoints of one
synthetic run, and a batch Levenberg-Marquardt re-solve of the whole graph."""

from __future__ import annotations

import time
from collections.abc import Sequence

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, V, X

from fusion.bench.record import Record, Skipped
from fusion.bench.speed.common import FrameTimes
from fusion.estimator.base import Estimator
from fusion.estimator.config import FusionConfig
from fusion.estimator.ekf import EkfEstimator
from fusion.estimator.factors import pose_prior_factor
from fusion.estimator.isam2 import Isam2Estimator
from fusion.pipeline.pipeline import Pipeline
from semantic.frontend.measurement import FrameInput
from semantic.sim.synthetic import SyntheticRun, synthetic_run
from semantic.types import Calibration


class CheckpointTimes(FrameTimes):
    """An estimator's update time per frame in the window before a checkpoint of
    ``keyframes``, and at its frames with a fix alone (iSAM2 adds a keyframe, the EKF makes
    its update)."""

    keyframes: int
    at_keyframes: FrameTimes


class BatchSolve(Record):
    """One Levenberg-Marquardt solve of the graph of ``keyframes``: solve and build time (s),
    iterations, factors and the final error."""

    keyframes: int
    solve_s: float
    build_s: float
    iterations: int
    factors: int
    final_error: float


class SkippedSolve(Skipped):
    """A batch size not solved: its solve was predicted to exceed the budget."""

    keyframes: int


class UpdateScaling(Record):
    """Estimator update time against run length over one synthetic run (``run_s`` seconds,
    ``frames`` at 30 Hz, a keyframe every ``keyframe_interval_s``): iSAM2 and the EKF at each
    checkpoint (keyframes), and a batch LM re-solve at each within ``batch_budget_s`` (s)."""

    checkpoints: list[int]
    keyframe_interval_s: float
    run_s: float
    frames: int
    seed: int
    window: str
    isam2: list[CheckpointTimes]
    ekf: list[CheckpointTimes]
    batch_lm: list[BatchSolve | SkippedSolve]
    batch_budget_s: float


def _online_times(estimator: Estimator, run: SyntheticRun) -> np.ndarray:
    """(N,) ``Estimate.update_seconds`` of each frame."""
    steps = Pipeline(None, estimator).replay(run.inputs)
    return np.array([step.estimate.update_seconds for step in steps])


def _window(t: np.ndarray, keyframes: int, interval: float) -> np.ndarray:
    """(N,) bool: frames within the last tenth (at least 20 keyframes) before a checkpoint."""
    width = max(20, keyframes // 10)
    return (t > (keyframes - width) * interval) & (t <= keyframes * interval + 1e-9)


def _checkpoint_times(
    estimator: Estimator, run: SyntheticRun, checkpoints: Sequence[int], interval: float
) -> list[CheckpointTimes]:
    """The estimator's update times over the run, in the window before each checkpoint
    (keyframes ``interval`` s apart)."""
    times = _online_times(estimator, run)
    t = np.array([f.timestamp for f in run.inputs])
    fixed = np.array([f.fix is not None for f in run.inputs])
    out = []
    for c in checkpoints:
        window = _window(t, c, interval)
        out.append(
            # frames with a fix: iSAM2 adds a keyframe, the EKF makes its update
            CheckpointTimes.of(
                times[window], keyframes=c, at_keyframes=FrameTimes.of(times[window & fixed])
            )
        )
    return out


def _imu_params(calibration: Calibration, cfg: FusionConfig) -> gtsam.PreintegrationCombinedParams:
    """Preintegration noise as the iSAM2 estimator sets it (calibration densities scaled)."""
    imu, s = calibration.imu, cfg.imu.noise_scale
    p = gtsam.PreintegrationCombinedParams(np.array([0.0, 0.0, -calibration.gravity]))
    p.setGyroscopeCovariance(np.eye(3) * (imu.gyro_noise_density * s) ** 2)
    p.setAccelerometerCovariance(np.eye(3) * (imu.accel_noise_density * s) ** 2)
    p.setBiasOmegaCovariance(np.eye(3) * (imu.gyro_random_walk * s) ** 2)
    p.setBiasAccCovariance(np.eye(3) * (imu.accel_random_walk * s) ** 2)
    p.setIntegrationCovariance(np.eye(3) * 1e-8)
    return p


def _integrate(
    pim: gtsam.PreintegratedCombinedMeasurements,
    frame: FrameInput,
    held: tuple[np.ndarray, np.ndarray] | None,
    t_held: float | None,
) -> tuple[tuple[np.ndarray, np.ndarray] | None, float | None]:
    """Preintegrate a frame's IMU samples: the mean of neighbouring samples between them, the
    last one held to the frame time. Returns the held (accel, gyro) sample and its time."""
    for t, w, a in zip(frame.imu.t, frame.imu.gyro, frame.imu.accel, strict=True):
        if held is not None and t > t_held:
            pim.integrateMeasurement(0.5 * (held[0] + a), 0.5 * (held[1] + w), t - t_held)
        held, t_held = (a, w), float(t)
    if held is not None and frame.timestamp > t_held:
        pim.integrateMeasurement(held[0], held[1], frame.timestamp - t_held)
        t_held = frame.timestamp
    return held, t_held


def batch_problem(
    run: SyntheticRun, n_keyframes: int, cfg: FusionConfig
) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
    """The whole-run graph iSAM2 would hold without marginalisation: a keyframe at every fix
    (every 0.1 s), CombinedImuFactors between them, robust pose priors from the fixes and
    priors on the first state; initial values from the fixes."""
    T_cb = np.linalg.inv(run.calibration.T_body_camera)
    ad_bc = gtsam.Pose3(run.calibration.T_body_camera).AdjointMap()
    params = _imu_params(run.calibration, cfg)
    keyed = [k for k, f in enumerate(run.inputs) if f.fix is not None][:n_keyframes]
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    pim = gtsam.PreintegratedCombinedMeasurements(params, gtsam.imuBias.ConstantBias())
    held, t_held, prev_pos, prev_t = None, None, None, None
    for j, k in enumerate(keyed):
        frame = run.inputs[k]
        T_wb = frame.fix.T_world_camera @ T_cb
        velocity = (
            np.zeros(3)
            if prev_pos is None
            else (T_wb[:3, 3] - prev_pos) / (frame.timestamp - prev_t)
        )
        values.insert(X(j), gtsam.Pose3(T_wb))
        values.insert(V(j), velocity)
        values.insert(B(j), gtsam.imuBias.ConstantBias())
        cov = ad_bc @ (cfg.prior_scale**2 * frame.fix.covariance) @ ad_bc.T
        graph.add(pose_prior_factor(X(j), T_wb, cov, cfg.robust_loss, cfg.robust_threshold))
        if j == 0:
            graph.add(
                gtsam.PriorFactorVector(
                    V(0), velocity, gtsam.noiseModel.Isotropic.Sigma(3, cfg.initial_velocity_sigma)
                )
            )
            sig = [cfg.initial_accel_bias_sigma] * 3 + [cfg.initial_gyro_bias_sigma] * 3
            graph.add(
                gtsam.PriorFactorConstantBias(
                    B(0),
                    gtsam.imuBias.ConstantBias(),
                    gtsam.noiseModel.Diagonal.Sigmas(np.array(sig)),
                )
            )
        else:
            graph.add(gtsam.CombinedImuFactor(X(j - 1), V(j - 1), X(j), V(j), B(j - 1), B(j), pim))
            pim = gtsam.PreintegratedCombinedMeasurements(params, gtsam.imuBias.ConstantBias())
        if j + 1 < len(keyed):  # integrate up to the next keyframe, as iSAM2 does
            for f in run.inputs[k + 1 : keyed[j + 1] + 1]:
                held, t_held = _integrate(pim, f, held, t_held)
        prev_pos, prev_t = T_wb[:3, 3], frame.timestamp
    return graph, values


def batch_solve(run: SyntheticRun, n_keyframes: int, cfg: FusionConfig) -> BatchSolve:
    """Seconds of one Levenberg-Marquardt solve of the batch graph of ``n_keyframes``."""
    t0 = time.perf_counter()
    graph, values = batch_problem(run, n_keyframes, cfg)
    built = time.perf_counter() - t0
    optimizer = gtsam.LevenbergMarquardtOptimizer(graph, values, gtsam.LevenbergMarquardtParams())
    start = time.perf_counter()
    optimizer.optimize()
    return BatchSolve(
        keyframes=n_keyframes,
        solve_s=time.perf_counter() - start,
        build_s=built,
        iterations=int(optimizer.iterations()),
        factors=int(graph.size()),
        final_error=float(optimizer.error()),
    )


def batch_series(
    run: SyntheticRun, checkpoints: Sequence[int], cfg: FusionConfig, budget_s: float
) -> list[BatchSolve | SkippedSolve]:
    """Batch solves at increasing sizes; a size whose solve is predicted (linear growth from
    the last one measured, the best case) to exceed ``budget_s`` is skipped, with the rest."""
    out: list[BatchSolve | SkippedSolve] = []
    last: BatchSolve | None = None
    for n in checkpoints:
        if last is not None and last.solve_s * n / last.keyframes > budget_s:
            predicted = last.solve_s * n / last.keyframes
            out.append(
                SkippedSolve(keyframes=n, skipped=f"predicted {predicted:.0f} s > {budget_s:g} s")
            )
            continue
        last = batch_solve(run, n, cfg)
        out.append(last)
    return out


def update_scaling(
    checkpoints: Sequence[int] = (100, 1_000, 10_000), budget_s: float = 20.0, seed: int = 7
) -> UpdateScaling:
    """Per-frame update time of iSAM2 and the EKF at keyframe checkpoints of one synthetic run
    (30 Hz frames, a fix every 3rd, a keyframe every 0.1 s), and a batch LM re-solve of the
    same kind of graph holding every keyframe up to each checkpoint."""
    cfg = FusionConfig()
    checkpoints = sorted(checkpoints)
    duration = checkpoints[-1] * cfg.keyframe_interval + 0.05  # the last checkpoint included
    run = synthetic_run(duration, seed=seed, aggressive=False)
    interval = cfg.keyframe_interval
    isam2 = _checkpoint_times(Isam2Estimator(run.calibration, cfg), run, checkpoints, interval)
    ekf = _checkpoint_times(EkfEstimator(run.calibration, cfg), run, checkpoints, interval)
    return UpdateScaling(
        checkpoints=checkpoints,
        keyframe_interval_s=interval,
        run_s=duration,
        frames=len(run.inputs),
        seed=seed,
        window="frames of the last tenth (at least 20 keyframes) before each checkpoint",
        isam2=isam2,
        ekf=ekf,
        batch_lm=batch_series(run, checkpoints, cfg, budget_s),
        batch_budget_s=budget_s,
    )

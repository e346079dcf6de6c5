"""``semfuse run``: localize every frame of a sequence and write a result folder."""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from pathlib import Path

import gtsam
import numpy as np
from tqdm import tqdm

from fusion.config import Config
from fusion.estimator.base import Estimate, Estimator, FrameInput
from fusion.estimator.config import FalseFixes, InitConfig
from fusion.estimator.gating import known_start
from fusion.evaluation import EvaluationError, evaluate
from fusion.metrics import fix_metrics, pose_errors
from fusion.pipeline.detectors import detector_for
from fusion.pipeline.results import ResultWriter, make_result_folder
from fusion.recording import RunRecorder
from semantic.errors import ConfigError
from semantic.frontend import FrontEnd
from semantic.io import Trajectory, write_tum_trajectory
from semantic.io.prefetch import prefetched
from semantic.measurement import FrameResult, PoseFix
from semantic.odometry import OdometryStep
from semantic.semantic_map import SemanticMap
from semantic.types import Calibration, Frame


@dataclass(frozen=True)
class RunSummary:
    folder: Path
    frames: int
    localized: int
    metrics: dict


def make_estimator(cfg: Config, calibration: Calibration) -> Estimator:
    if cfg.fusion.estimator == "ekf":
        from fusion.estimator.ekf import EkfEstimator

        return EkfEstimator(calibration, cfg.fusion)
    from fusion.estimator.isam2 import Isam2Estimator

    return Isam2Estimator(calibration, cfg.fusion)


def run_sequence(
    sequence_path: Path,
    map_path: Path,
    cfg: Config,
    mode: str = "fused",
    results_root: Path = Path("results"),
    progress: bool = True,
) -> RunSummary:
    """Localize every frame of a sequence against a map and write a result folder.

    ``mode`` "semantic": each frame's fix on its own (trajectory.txt holds the localized
    frames). "fused": fixes, IMU and rangefinder through the configured estimator
    (trajectory.txt holds every frame after initialisation). measurements.txt lists every
    frame's fix and whether it was accepted. Lines are flushed as they are made, and the
    metrics of the frames done so far are written even if the run fails.
    """
    if mode not in ("semantic", "fused"):
        raise ConfigError("--mode", "mode", f"{mode!r} is not 'semantic' or 'fused'")
    sequence = cfg.reader.open(sequence_path)
    smap = SemanticMap.load(map_path)
    detector = detector_for(sequence, cfg.frontend.detector)
    frontend = FrontEnd(smap, sequence.calibration, cfg.frontend, detector)
    estimator = make_estimator(cfg, sequence.calibration) if mode == "fused" else None
    injector = FalseFixInjector(cfg.fusion.false_fixes) if cfg.fusion.false_fixes.rate else None
    start = start_frame(cfg.fusion.init, sequence.groundtruth_at_frames)
    folder = make_result_folder(results_root, sequence.name)
    results: list[FrameResult] = []
    estimates: list[Estimate] = []
    gt = sequence.groundtruth_at_frames
    recorder = None
    if cfg.output.record:
        recorder = RunRecorder(
            folder / "run.rrd",
            recording_name=f"{sequence.name} ({mode})",
            image_every=cfg.output.image_every,
        )
        recorder.log_map(smap)
        if sequence.groundtruth is not None:
            recorder.log_groundtruth(sequence.groundtruth.t, sequence.groundtruth.poses)
    with ResultWriter(folder, cfg) as out:
        try:
            loop_started = time.perf_counter()
            # Frames are read and their boxes detected ahead, on the reading thread.
            for detected in tqdm(
                prefetched(map(frontend.detect, sequence)),
                total=len(sequence),
                desc=f"localize ({mode})",
                unit="frame",
                disable=not progress,
            ):
                frame = detected.frame
                prior = None
                if estimates and estimates[-1].T_world_camera is not None:
                    prior = estimates[-1].T_world_camera  # moved on by odometry, gates matching
                output = frontend.process(detected, prior)
                detections, result = output.detections, output.result
                results.append(result)
                if result.localized and injector is not None:
                    result = injector(result)
                estimate = None
                if estimator is not None:
                    fix = result if result.localized else None
                    is_start = start is not None and frame.index == start[0]
                    if is_start:
                        fix = known_start(frame.timestamp, start[1], cfg.fusion.init)
                    estimate = estimator.process(
                        FrameInput(
                            frame.timestamp,
                            frame.imu,
                            frame.accel,
                            frame.ranges,
                            fix,
                            is_start,
                            accepted_odometry(output.odometry),
                        )
                    )
                    estimates.append(estimate)
                    out.estimate(estimate)
                accepted = result.localized if estimate is None else bool(estimate.fix_accepted)
                out.measurement(result, accepted=accepted)
                T_out = (
                    result.T_world_camera
                    if estimate is None and result.localized
                    else (estimate.T_world_camera if estimate is not None else None)
                )
                if T_out is not None:
                    out.pose(frame.timestamp, T_out)
                if recorder is not None:
                    record_frame(
                        recorder,
                        frame,
                        detections,
                        result,
                        estimate,
                        accepted,
                        sequence.calibration,
                        gt,
                    )
        finally:
            metrics = semantic_metrics(results, gt)
            loop = time.perf_counter() - loop_started if results else 0.0
            metrics["frame_loop"] = {
                "seconds": loop,
                "frames_per_second": len(results) / loop if loop > 0 else None,
            }
            metrics["evaluation"] = (
                estimates_evaluation(estimates, sequence.groundtruth)
                if estimator is not None
                else fixes_evaluation(results, sequence.groundtruth)
            )
            smoothed, metrics["smoothed_evaluation"] = smoothed_output(
                estimator, sequence.groundtruth
            )
            if smoothed is not None:
                write_tum_trajectory(folder / "smoothed.txt", smoothed)
            if estimator is not None:
                metrics["fused"] = fused_metrics(estimates, gt)
                if injector is not None:
                    metrics["fused"]["false_fixes_injected"] = len(injector.injected)
            out.metrics(metrics)
            if recorder is not None:
                recorder.close()
    return RunSummary(folder, len(results), sum(r.localized for r in results), metrics)


def accepted_odometry(step: OdometryStep | None) -> OdometryStep | None:
    """The step, if the front-end accepted it: what the estimators are given."""
    return step if step is not None and step.accepted else None


def start_frame(
    init: InitConfig, groundtruth_at_frames: tuple[np.ndarray, np.ndarray] | None
) -> tuple[int, np.ndarray] | None:
    """The frame index and true camera pose to start from, when configured to."""
    if not init.start_from_groundtruth:
        return None
    if groundtruth_at_frames is None or not groundtruth_at_frames[1].any():
        raise ConfigError(
            "config", "fusion.init.start_from_groundtruth", "the sequence has no ground truth"
        )
    first = int(np.argmax(groundtruth_at_frames[1]))
    return first, groundtruth_at_frames[0][first]


class FalseFixInjector:
    """Replaces a share of fixes by the same pose moved by a random offset (a test switch)."""

    def __init__(self, cfg: FalseFixes) -> None:
        self.cfg = cfg
        self.rng = np.random.default_rng(cfg.seed)
        self.injected: list[float] = []

    def __call__(self, fix: PoseFix) -> PoseFix:
        if self.rng.random() >= self.cfg.rate:
            return fix
        axis, direction = self.rng.normal(size=3), self.rng.normal(size=3)
        xi = np.concatenate(
            [
                axis / np.linalg.norm(axis) * np.deg2rad(self.rng.uniform(*self.cfg.angle)),
                direction / np.linalg.norm(direction) * self.rng.uniform(*self.cfg.offset),
            ]
        )
        self.injected.append(fix.timestamp)
        false_pose = gtsam.Pose3(fix.T_world_camera).retract(xi).matrix()
        return replace(fix, T_world_camera=false_pose)


def run_semantic(
    sequence_path: Path,
    map_path: Path,
    cfg: Config,
    results_root: Path = Path("results"),
    progress: bool = True,
) -> RunSummary:
    """Semantic-only localization (see :func:`run_sequence`)."""
    return run_sequence(sequence_path, map_path, cfg, "semantic", results_root, progress)


def fused_trajectory(estimates: list[Estimate]) -> Trajectory:
    """The fused output as a trajectory: every frame after initialisation."""
    rows = [(e.timestamp, e.T_world_camera) for e in estimates if e.T_world_camera is not None]
    return _trajectory(rows)


def _trajectory(rows: list[tuple[float, np.ndarray]]) -> Trajectory:
    return Trajectory(
        np.array([t for t, _ in rows]), np.array([T for _, T in rows]).reshape(-1, 4, 4)
    )


def trajectory_evaluation(est: Trajectory, groundtruth: Trajectory | None) -> dict | None:
    """ATE, RPE(1 s) and recall of an estimated trajectory against the ground truth."""
    if groundtruth is None or len(est) < 2:
        return None
    try:
        return evaluate(est, groundtruth)
    except EvaluationError as exc:
        return {"error": str(exc)}


def estimates_evaluation(estimates: list[Estimate], groundtruth: Trajectory | None) -> dict | None:
    """Evaluation of the fused output (every frame after initialisation)."""
    return trajectory_evaluation(fused_trajectory(estimates), groundtruth)


def smoothed_output(
    estimator: Estimator | None, groundtruth: Trajectory | None
) -> tuple[Trajectory | None, dict | None]:
    """The smoothed trajectory of an estimator that revises past poses (iSAM2; None for a
    filter), and its evaluation."""
    smoothed = getattr(estimator, "smoothed_trajectory", None)
    if smoothed is None:
        return None, None
    traj = Trajectory(*smoothed())
    return traj, trajectory_evaluation(traj, groundtruth)


def fixes_evaluation(results: list[FrameResult], groundtruth: Trajectory | None) -> dict | None:
    """Evaluation of the semantic-only output (the localized frames)."""
    rows = [(r.timestamp, r.T_world_camera) for r in results if r.localized]
    return trajectory_evaluation(_trajectory(rows), groundtruth)


def record_frame(
    recorder: RunRecorder,
    frame: Frame,
    detections: list,
    result: FrameResult,
    estimate: Estimate | None,
    accepted: bool,
    calibration: Calibration,
    gt: tuple[np.ndarray, np.ndarray] | None,
) -> None:
    t = frame.timestamp
    T = None
    if estimate is not None and estimate.T_world_camera is not None:
        T = estimate.T_world_camera
        recorder.log_estimate(t, T, estimate.status.value, estimate.covariance)
    if result.localized:
        recorder.log_semantic(t, result.T_world_camera, accepted)
        T = T if T is not None else result.T_world_camera
    recorder.log_frame(t, frame.color, detections, calibration.camera, T)
    values: dict[str, float | None] = {
        "inliers": float(result.n_inliers) if result.localized else None,
        "update_ms": 1e3 * estimate.update_seconds if estimate is not None else None,
        "innovation": estimate.innovation if estimate is not None else None,
        "frontend_ms": 1e3 * sum(result.timings.values()),
    }
    if T is not None and gt is not None and gt[1][frame.index]:
        values["position_error_m"] = float(np.linalg.norm(T[:3, 3] - gt[0][frame.index][:3, 3]))
    recorder.log_scalars(t, values)


def fused_metrics(estimates: list[Estimate], gt: tuple[np.ndarray, np.ndarray] | None) -> dict:
    """Errors of the fused output at every frame it gave a pose, status counts, update time."""
    out: dict = {"frames": len(estimates)}
    status = [e.status.value for e in estimates]
    out["status"] = {s: status.count(s) for s in sorted(set(status))}
    out["events"] = [f"{e.timestamp:.3f} {e.event}" for e in estimates if e.event]
    times = np.array([e.update_seconds for e in estimates]) * 1e3
    if len(times):
        out["update_ms"] = {
            "median": float(np.median(times)),
            "p95": float(np.percentile(times, 95)),
            "max": float(times.max()),
        }
    accepted = [e.fix_accepted for e in estimates if e.fix_accepted is not None]
    out["fixes_accepted"] = int(sum(accepted))
    out["fixes_rejected"] = int(len(accepted) - sum(accepted))
    if gt is not None:
        poses, valid = gt
        idx = [k for k, e in enumerate(estimates) if valid[k] and e.T_world_camera is not None]
        out["frames_with_estimate"] = len(idx)
        out["frames_with_groundtruth"] = int(valid.sum())
        if idx:
            pos, rot = pose_errors(np.array([estimates[k].T_world_camera for k in idx]), poses[idx])
            out["position_rmse_m"] = float(np.sqrt(np.mean(pos**2)))
            out["position_median_m"] = float(np.median(pos))
            out["position_max_m"] = float(pos.max())
            out["rotation_rmse_deg"] = float(np.sqrt(np.mean(rot**2)))
    return out


def semantic_metrics(results: list[FrameResult], gt: tuple[np.ndarray, np.ndarray] | None) -> dict:
    """Fix quality against ground truth (when present) and the front-end's stage timings."""
    metrics: dict = {"frames": len(results), "localized": sum(r.localized for r in results)}
    if gt is not None and results:
        poses, valid = gt
        idx = [k for k, r in enumerate(results) if valid[k]]
        fixes = [k for k in idx if results[k].localized]
        T_fix = np.array([results[k].T_world_camera for k in fixes]).reshape(-1, 4, 4)
        metrics["semantic"] = fix_metrics(T_fix, poses[fixes], len(idx))
    stages: dict[str, list[float]] = {}
    for r in results:
        for stage, seconds in r.timings.items():
            stages.setdefault(stage, []).append(seconds)
    metrics["timing_ms"] = {
        stage: {"median": 1e3 * float(np.median(v)), "p95": 1e3 * float(np.percentile(v, 95))}
        for stage, v in stages.items()
    }
    totals = [sum(r.timings.values()) for r in results]
    if totals:
        metrics["timing_ms"]["frontend_total"] = {
            "median": 1e3 * float(np.median(totals)),
            "p95": 1e3 * float(np.percentile(totals, 95)),
        }
    reasons: dict[str, int] = {}
    for r in results:
        if not r.localized:
            key = r.reason.split(" (")[0].split(":")[0]
            reasons[key] = reasons.get(key, 0) + 1
    metrics["not_localized_reasons"] = reasons
    return metrics

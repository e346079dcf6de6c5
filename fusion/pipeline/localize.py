"""``semfuse run``: localize every frame of a sequence and write a result folder."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from fusion.config import Config
from fusion.estimator.base import Estimate, Estimator, FrameInput
from fusion.metrics import fix_metrics, pose_errors
from fusion.pipeline.detectors import detector_for
from fusion.pipeline.results import ResultWriter, make_result_folder
from semantic.errors import ConfigError
from semantic.io import open_sequence
from semantic.localizer import SemanticLocalizer
from semantic.measurement import FrameResult
from semantic.semantic_map import SemanticMap
from semantic.types import Calibration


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
    sequence = open_sequence(
        sequence_path,
        cfg.reader.max_association_dt,
        cfg.reader.groundtruth_max_gap,
        cfg.reader.camera,
    )
    smap = SemanticMap.load(map_path)
    localizer = SemanticLocalizer(smap, sequence.calibration, cfg.frontend)
    detector = detector_for(sequence, cfg.frontend.detector)
    estimator = make_estimator(cfg, sequence.calibration) if mode == "fused" else None
    folder = make_result_folder(results_root, sequence.name)
    results: list[FrameResult] = []
    estimates: list[Estimate] = []
    gt = sequence.groundtruth_at_frames
    with ResultWriter(folder, cfg) as out:
        try:
            for frame in tqdm(
                sequence,
                total=len(sequence),
                desc=f"localize ({mode})",
                unit="frame",
                disable=not progress,
            ):
                detections = detector.detect(frame.color, frame.timestamp)
                prior = None
                if estimates and estimates[-1].T_world_camera is not None:
                    prior = estimates[-1].T_world_camera  # last frame's estimate gates matching
                result = localizer.localize(frame, detections, prior)
                results.append(result)
                if estimator is None:
                    out.measurement(result, accepted=result.localized)
                    if result.localized:
                        out.pose(result.timestamp, result.T_world_camera)
                    continue
                estimate = estimator.process(
                    FrameInput(
                        frame.timestamp,
                        frame.imu,
                        frame.accel,
                        frame.ranges,
                        result if result.localized else None,
                    )
                )
                estimates.append(estimate)
                out.measurement(result, accepted=bool(estimate.fix_accepted))
                if estimate.T_world_camera is not None:
                    out.pose(estimate.timestamp, estimate.T_world_camera)
        finally:
            metrics = semantic_metrics(results, gt)
            if estimator is not None:
                metrics["fused"] = fused_metrics(estimates, gt)
            out.metrics(metrics)
    return RunSummary(folder, len(results), sum(r.localized for r in results), metrics)


def run_semantic(
    sequence_path: Path,
    map_path: Path,
    cfg: Config,
    results_root: Path = Path("results"),
    progress: bool = True,
) -> RunSummary:
    """Semantic-only localization (see :func:`run_sequence`)."""
    return run_sequence(sequence_path, map_path, cfg, "semantic", results_root, progress)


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

"""``semfuse run``: localize every frame of a sequence and write a result folder."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from fusion.config import Config
from fusion.metrics import fix_metrics
from fusion.pipeline.detectors import detector_for
from fusion.pipeline.results import ResultWriter, make_result_folder
from semantic.io import open_sequence
from semantic.localizer import SemanticLocalizer
from semantic.measurement import FrameResult
from semantic.semantic_map import SemanticMap


@dataclass(frozen=True)
class RunSummary:
    folder: Path
    frames: int
    localized: int
    metrics: dict


def run_semantic(
    sequence_path: Path,
    map_path: Path,
    cfg: Config,
    results_root: Path = Path("results"),
    progress: bool = True,
) -> RunSummary:
    """Semantic-only localization: each frame on its own against the map.

    Writes trajectory.txt (localized frames), measurements.txt (every frame), config.yaml
    and metrics.json into a new folder under ``results_root``. Lines are flushed as they are
    made, and the metrics of the frames done so far are written even if the run fails.
    """
    sequence = open_sequence(
        sequence_path,
        cfg.reader.max_association_dt,
        cfg.reader.groundtruth_max_gap,
        cfg.reader.camera,
    )
    smap = SemanticMap.load(map_path)
    localizer = SemanticLocalizer(smap, sequence.calibration, cfg.frontend)
    detector = detector_for(sequence, cfg.frontend.detector)
    folder = make_result_folder(results_root, sequence.name)
    results: list[FrameResult] = []
    gt = sequence.groundtruth_at_frames
    with ResultWriter(folder, cfg) as out:
        try:
            for frame in tqdm(
                sequence, total=len(sequence), desc="localize", unit="frame", disable=not progress
            ):
                detections = detector.detect(frame.color, frame.timestamp)
                result = localizer.localize(frame, detections)
                results.append(result)
                out.measurement(result, accepted=result.localized)
                if result.localized:
                    out.pose(result.timestamp, result.T_world_camera)
        finally:
            metrics = semantic_metrics(results, gt)
            out.metrics(metrics)
    return RunSummary(folder, len(results), sum(r.localized for r in results), metrics)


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

"""``semfuse run``: localize every frame of a sequence and write a result folder."""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from fusion.config import Config
from fusion.estimator.base import Estimator
from fusion.pipeline.detectors import class_overlap_warning, detector_for
from fusion.pipeline.metrics import FrameLoop, RunMetrics, run_metrics, smoothed_output
from fusion.pipeline.observers import NoRecording, Recording
from fusion.pipeline.results import (
    COMPLETE,
    ResultWriter,
    failure_status,
    make_result_folder,
    mark_latest,
)
from fusion.pipeline.step import FrameStep, Fusion, track
from fusion.recording import Viewer
from semantic.errors import ConfigError, InputError, Interrupted
from semantic.frontend.step import FrontEnd
from semantic.io import write_tum_trajectory
from semantic.io.prefetch import prefetched
from semantic.mapping.semantic_map import SemanticMap
from semantic.progress import bar_disabled
from semantic.types import Calibration


@dataclass(frozen=True)
class RunSummary:
    folder: Path
    frames: int
    localized: int
    metrics: RunMetrics
    class_overlap: str | None = None  # the detector reports (nearly) none of the map's classes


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
    viewer: Viewer | None = None,
) -> RunSummary:
    """Localize every frame of a sequence against a map and write a result folder.

    ``mode`` "semantic": each frame's fix on its own (trajectory.txt holds the localized
    frames). "fused": fixes, IMU and rangefinder through the configured estimator
    (trajectory.txt holds every frame after initialisation). measurements.txt lists every
    frame's fix and whether it was accepted. Lines are flushed as they are made, and the
    metrics of the frames done so far are written even if the run fails. When recording, run.rrd
    goes into the folder and, with ``viewer``, to a live viewer as well.
    """
    if mode not in ("semantic", "fused"):
        raise ConfigError("--mode", "mode", f"{mode!r} is not 'semantic' or 'fused'")
    sequence = cfg.reader.open(sequence_path)
    smap = SemanticMap.load(map_path, cfg.frontend.descriptors.kind)
    detector = detector_for(sequence, cfg.frontend.detector)
    overlap = class_overlap_warning(
        detector.class_names, cfg.frontend.detector.class_map, list(smap.classes)
    )
    if overlap is not None:
        warnings.warn(f"{map_path}: {overlap}", stacklevel=2)
    try:
        frontend = FrontEnd(smap, sequence.calibration, cfg.frontend, detector)
    except ValueError as exc:  # the one a map can cause: clouds too small for an ICP target
        raise InputError(map_path, f"cannot localize against its clouds ({exc})") from None
    estimator = make_estimator(cfg, sequence.calibration) if mode == "fused" else None
    gt = sequence.groundtruth_at_frames
    fusion = Fusion(estimator, cfg.fusion, gt)
    folder = make_result_folder(results_root, sequence.name)
    recording = (
        Recording(
            folder / "run.rrd",
            f"{sequence.name} ({mode})",
            sequence.calibration.camera,
            smap,
            sequence.groundtruth,
            gt,
            cfg.output.image_every,
            viewer=viewer,
            image_mb_per_min=cfg.output.image_mb_per_min,
        )
        if cfg.output.record
        else NoRecording()
    )
    steps: list[FrameStep] = []
    status = COMPLETE
    with ResultWriter(folder, cfg) as out, recording:
        started = time.perf_counter()
        try:
            # Frames are read and their boxes detected ahead, on the reading thread.
            frames = prefetched(map(frontend.detect, sequence))
            for step in tqdm(
                track(frames, frontend, fusion, (out, recording)),
                total=len(sequence),
                desc=f"localize ({mode})",
                unit="frame",
                disable=bar_disabled(progress),
            ):
                steps.append(step)
            recording.close()  # inside: a recording that cannot be written fails the run
        except BaseException as exc:
            status = failure_status(exc)
            if isinstance(exc, KeyboardInterrupt):
                raise Interrupted(
                    f"interrupted after {len(steps)} of {len(sequence)} frames; what was done "
                    f"is in {folder} (status: interrupted)"
                ) from None
            exc.add_note(f"the {len(steps)} frames before are in {folder} (status: failed)")
            raise
        finally:
            loop = time.perf_counter() - started
            smoothed, smoothed_eval = smoothed_output(estimator, sequence.groundtruth)
            if smoothed is not None:
                write_tum_trajectory(folder / "smoothed.txt", smoothed)
            injected = fusion.injector.injected if fusion.injector is not None else None
            metrics = run_metrics(
                steps,
                sequence.groundtruth,
                gt,
                estimator,
                smoothed_eval,
                None if injected is None else len(injected),
                FrameLoop(seconds=loop, frames_per_second=len(steps) / loop if loop > 0 else None),
            )
            out.metrics(metrics.to_json(), status)
    mark_latest(folder)
    return RunSummary(folder, len(steps), metrics.localized, metrics, overlap)


def run_semantic(
    sequence_path: Path,
    map_path: Path,
    cfg: Config,
    results_root: Path = Path("results"),
    progress: bool = True,
) -> RunSummary:
    """Semantic-only localization (see :func:`run_sequence`)."""
    return run_sequence(sequence_path, map_path, cfg, "semantic", results_root, progress)

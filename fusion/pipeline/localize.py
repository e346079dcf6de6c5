"""``semfuse run``: localize every frame of a sequence and write a result folder."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from fusion.config import Config
from fusion.estimator.base import Estimator
from fusion.pipeline.frame_step import FrameStep
from fusion.pipeline.metrics import FrameLoop, RunMetrics, run_metrics, smoothed_output
from fusion.pipeline.observers import NoRecording, Recording
from fusion.pipeline.pipeline import InputWrapper, Pipeline, make_estimator, make_frontend
from fusion.pipeline.results import (
    COMPLETE,
    INTERRUPTED,
    ResultWriter,
    failure_status,
    make_result_folder,
    mark_latest,
)
from fusion.recording import Viewer
from semantic.errors import ConfigError, Interrupted
from semantic.io import SequenceReader, write_tum_trajectory
from semantic.mapping.semantic_map import SemanticMap
from semantic.progress import bar_disabled


@dataclass(frozen=True)
class RunSummary:
    folder: Path
    frames: int
    localized: int
    metrics: RunMetrics
    class_overlap: str | None = None  # the detector reports (nearly) none of the map's classes


def run_sequence(
    sequence_path: Path,
    map_path: Path,
    cfg: Config,
    mode: str = "fused",
    results_root: Path = Path("results"),
    progress: bool = True,
    viewer: Viewer | None = None,
    wrap_input: Callable[[SequenceReader], Sequence[InputWrapper]] | None = None,
) -> RunSummary:
    """Localize every frame of a sequence against a map and write a result folder.

    ``mode`` "semantic": each frame's fix on its own (trajectory.txt holds the localized
    frames). "fused": fixes, IMU and rangefinder through the configured estimator
    (trajectory.txt holds every frame after initialisation). measurements.txt lists every
    frame's fix and whether it was accepted. Lines are flushed as they are made, and the
    metrics of the frames done so far are written even if the run fails. When recording, run.rrd
    goes into the folder and, with ``viewer``, to a live viewer as well. ``wrap_input``: a
    harness's wrappers of the estimator's input for the sequence (:mod:`.switches`).
    """
    if mode not in ("semantic", "fused"):
        raise ConfigError("--mode", "mode", f"{mode!r} is not 'semantic' or 'fused'")
    sequence = cfg.reader.open(sequence_path)
    frontend, smap, overlap = make_frontend(sequence, map_path, cfg)
    estimator = make_estimator(cfg, sequence.calibration) if mode == "fused" else None
    wrappers = wrap_input(sequence) if wrap_input is not None and estimator is not None else ()
    folder = make_result_folder(results_root, sequence.name)
    recording = _recording(folder, sequence, smap, mode, cfg, viewer)
    steps: list[FrameStep] = []  # what was done, kept when the run fails
    with ResultWriter(folder, cfg) as out, recording:
        pipeline = Pipeline(frontend, estimator, wrappers, (out, recording))
        started, status = time.perf_counter(), COMPLETE
        try:
            steps.extend(
                tqdm(
                    pipeline.run(sequence),
                    total=len(sequence),
                    desc=f"localize ({mode})",
                    unit="frame",
                    disable=bar_disabled(progress),
                )
            )
            recording.close()  # inside: a recording that cannot be written fails the run
        except KeyboardInterrupt:
            status = INTERRUPTED
            raise Interrupted(
                f"interrupted after {len(steps)} of {len(sequence)} frames; what was done is in "
                f"{folder} (status: interrupted)"
            ) from None
        except BaseException as exc:
            status = failure_status(exc)
            exc.add_note(f"the {len(steps)} frames before are in {folder} (status: failed)")
            raise
        finally:
            loop = FrameLoop.of(len(steps), time.perf_counter() - started)
            metrics = _write_metrics(out, status, steps, sequence, estimator, pipeline, loop)
    mark_latest(folder)
    return RunSummary(folder, len(steps), metrics.localized, metrics, overlap)


def _recording(
    folder: Path,
    sequence: SequenceReader,
    smap: SemanticMap,
    mode: str,
    cfg: Config,
    viewer: Viewer | None,
) -> Recording | NoRecording:
    """The run's rerun recording (run.rrd, and the live ``viewer`` if given), or none."""
    if not cfg.output.record:
        return NoRecording()
    return Recording(
        folder / "run.rrd",
        f"{sequence.name} ({mode})",
        sequence.calibration.camera,
        smap,
        sequence.groundtruth,
        sequence.groundtruth_at_frames,
        cfg.output.image_every,
        viewer=viewer,
        image_mb_per_min=cfg.output.image_mb_per_min,
    )


def _write_metrics(
    out: ResultWriter,
    status: str,
    steps: list[FrameStep],
    sequence: SequenceReader,
    estimator: Estimator | None,
    pipeline: Pipeline,
    loop: FrameLoop,
) -> RunMetrics:
    """The frames done so far evaluated, written with the run's ``status``: smoothed.txt (an
    estimator that revises past poses) and metrics.json."""
    smoothed, smoothed_eval = smoothed_output(estimator, sequence.groundtruth)
    if smoothed is not None:
        write_tum_trajectory(out.folder / "smoothed.txt", smoothed)
    injected = pipeline.injected
    metrics = run_metrics(
        steps,
        sequence.groundtruth,
        sequence.groundtruth_at_frames,
        estimator,
        smoothed_eval,
        None if injected is None else len(injected),
        loop,
    )
    out.metrics(metrics.to_json(), status)
    return metrics


def run_semantic(
    sequence_path: Path,
    map_path: Path,
    cfg: Config,
    results_root: Path = Path("results"),
    progress: bool = True,
) -> RunSummary:
    """Semantic-only localization (see :func:`run_sequence`)."""
    return run_sequence(sequence_path, map_path, cfg, "semantic", results_root, progress)

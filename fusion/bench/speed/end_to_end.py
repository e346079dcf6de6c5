"""End-to-end frame rate: wall time of whole fused runs, detections replayed (recording off and
on) and FastestDet run on every frame."""

from __future__ import annotations

import time
from pathlib import Path

import yaml

from fusion.bench.record import Failed, Record, Skipped
from fusion.bench.speed.common import shared_paths
from fusion.config import load_config
from fusion.pipeline.localize import run_sequence
from fusion.pipeline.metrics import Timing
from semantic.errors import SemfuseError
from semantic.io import open_sequence

# COCO names of FastestDet for the office world's classes it knows.
OFFICE_CLASS_MAP = {"pottedplant": "plant", "tvmonitor": "monitor", "diningtable": "table"}


class TimedRun(Record):
    """One fused run: frames (and how many localized), wall time (s) and frame rate, whether
    the rerun recording was on, the frames not localized by reason, and the run's own
    front-end stage times (ms, by stage)."""

    frames: int
    localized: int
    wall_s: float
    fps: float
    record: bool
    not_localized_reasons: dict[str, int]
    timing_ms: dict[str, Timing]


class EndToEndRuns(Record):
    """The three runs: detections replayed (recording off, then on) and FastestDet run."""

    replayed: TimedRun | Failed
    replayed_recorded: TimedRun | Failed
    detector_run: TimedRun | Failed | Skipped


class EndToEnd(Record):
    """Whole fused runs over one flight: its frames, duration (s), image size (width, height)
    and the runs of each (``repeats``)."""

    flight: str
    frames: int
    duration_s: float
    image_size: tuple[int, int]
    repeats: int
    runs: EndToEndRuns


def _timed_run(
    flight: Path, map_path: Path, overrides: list[str], results: Path
) -> TimedRun | Failed:
    """Wall time and frame rate of one fused ``run_sequence``; a run that fails is reported
    with its error."""
    cfg = load_config(None, overrides)
    start = time.perf_counter()
    try:
        summary = run_sequence(flight, map_path, cfg, "fused", results, progress=False)
    except (SemfuseError, yaml.YAMLError) as exc:  # e.g. config.yaml cannot be written
        return Failed(error=f"{type(exc).__name__}: {str(exc).splitlines()[0][:200]}")
    wall = time.perf_counter() - start
    return TimedRun(
        frames=summary.frames,
        localized=summary.localized,
        wall_s=wall,
        fps=summary.frames / wall,
        record=cfg.output.record,
        not_localized_reasons=summary.metrics.not_localized_reasons,
        timing_ms=summary.metrics.timing_ms,  # the run's own front-end stages
    )


def detector_overrides(model: Path) -> list[str]:
    """Config overrides that run FastestDet on the frames instead of replaying boxes."""
    class_map = ", ".join(f"{k}: {v}" for k, v in OFFICE_CLASS_MAP.items())
    return [
        "frontend.detector.source=model",
        "frontend.detector.kind=fastestdet",
        f"frontend.detector.model_path={model}",
        f"frontend.detector.class_map={{{class_map}}}",
    ]


def end_to_end(flight: Path, map_path: Path, work: Path, shared: Path | None) -> EndToEnd:
    """Wall time of ``run_sequence`` (fused, iSAM2) over the whole flight, from opening the
    sequence to the metrics written: detections replayed (record off, then on) and
    FastestDet run on every frame (record off). One run each."""
    results = work / "e2e_results"
    replayed = _timed_run(flight, map_path, ["output.record=false"], results)
    recorded = _timed_run(flight, map_path, ["output.record=true"], results)
    _, model = shared_paths(shared)
    if model is None:
        detector_run = Skipped(skipped=f"FastestDet model not found under {shared}")
    else:
        overrides = ["output.record=false", *detector_overrides(model)]
        detector_run = _timed_run(flight, map_path, overrides, results)
    sequence = open_sequence(flight)
    cam = sequence.calibration.camera
    t = sequence.timestamps
    return EndToEnd(
        flight=sequence.name,
        frames=len(sequence),
        duration_s=float(t[-1] - t[0]) if len(t) > 1 else 0.0,
        image_size=(cam.width, cam.height),
        repeats=1,
        runs=EndToEndRuns(replayed=replayed, replayed_recorded=recorded, detector_run=detector_run),
    )

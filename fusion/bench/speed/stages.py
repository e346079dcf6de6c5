"""Per-stage timing: where each frame's time goes (decode, detector, the front-end's stages,
the estimators' updates and logging), and FastestDet on the real TUM frames."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import cv2

from fusion.bench.record import Record, Skipped
from fusion.bench.speed.common import DESK, MB, FrameTimes, shared_paths
from fusion.config import Config, load_config
from fusion.estimator.config import FusionConfig
from fusion.pipeline.frame_step import FrameStep, Observer
from fusion.pipeline.observers import Recording
from fusion.pipeline.pipeline import Pipeline, make_estimator, make_frontend
from fusion.pipeline.replay import FrontendPass, replay
from semantic.detect import create_detector
from semantic.frontend.step import Detected, FrontEnd
from semantic.types import Frame

FRONTEND_STAGES = ("lift", "describe", "graph", "match", "pose", "icp")  # StageTimer names
STAGES = (
    "decode",
    "detector",
    "detector_replay",
    *FRONTEND_STAGES,
    "frontend_total",
    "estimator_isam2",
    "estimator_ekf",
    "logging",
)
STAGE_LABELS = {
    "decode": "decode (colour + depth images)",
    "detector": "detector (FastestDet 352x352, real TUM images)",
    "detector_replay": "detector (replayed detections.txt)",
    "lift": "depth lifting",
    "describe": "descriptors",
    "graph": "graph build",
    "match": "matching",
    "pose": "pose (RANSAC)",
    "icp": "ICP",
    "frontend_total": "front-end total (lift to ICP)",
    "estimator_isam2": "estimator update, iSAM2",
    "estimator_ekf": "estimator update, EKF",
    "logging": "logging (rerun recorder)",
}


class DetectorTimes(FrameTimes):
    """FastestDet's time per call over ``images`` real images, each run ``repeats`` times;
    sizes (width, height) of the images and of the network's input."""

    images: int
    repeats: int
    image_size: tuple[int, int]
    input_size: tuple[int, int]


class StageTiming(Record):
    """Every stage's time per frame over one pass of the flight, frame by frame in one thread:
    the pass's frames (and how many localized), image size (width, height) and formats (colour,
    depth), the recording's one-off set-up and closing (ms) and file size (MB), the frame
    loop's wall time (s), and what the decode, logging and estimator figures time."""

    logging_setup_ms: float
    loop_s: float
    logging_close_ms: float
    rrd_mb: float
    flight: str
    frames: int
    localized: int
    image_size: tuple[int, int]
    image_formats: tuple[str, str]
    stages: dict[str, DetectorTimes | FrameTimes | Skipped]  # by stage, STAGES first
    decode_what: str
    logging_method: str
    estimator_method: str


def fastestdet_timing(shared: Path | None, repeats: int = 5) -> DetectorTimes | Skipped:
    """FastestDet (352x352 input) on the real TUM fr1/desk frames (640x480): per call,
    resize and normalisation, the network and box decoding with NMS; one warm-up call."""
    rgb, model = shared_paths(shared)
    if rgb is None or model is None:
        return Skipped(skipped=f"FastestDet model or {DESK} not found under {shared}")
    images = [cv2.imread(str(p)) for p in sorted(rgb.glob("*.png"))]
    detector = create_detector("fastestdet", model, None, 0.35, 0.45, 100, 2)
    detector.detect(images[0], 0.0)  # onnxruntime allocates on the first run
    seconds = []
    for _ in range(repeats):
        for image in images:
            start = time.perf_counter()
            detector.detect(image, 0.0)
            seconds.append(time.perf_counter() - start)
    h, w = images[0].shape[:2]
    return DetectorTimes.of(
        seconds,
        images=len(images),
        repeats=repeats,
        image_size=(w, h),
        input_size=tuple(getattr(detector, "input_hw", (352, 352)))[::-1],
    )


class _StageLog:
    """Observer: each step's detector, front-end stage and odometry times."""

    def __init__(self, log: dict[str, list[float]]) -> None:
        self.log = log

    def on_step(self, step: FrameStep) -> None:
        output, timings = step.output, step.result.timings
        self.log["detector_replay"].append(output.detector_seconds)
        for stage, seconds in timings.items():
            self.log.setdefault(stage, []).append(seconds)
        if output.odometry is not None:
            self.log.setdefault("odometry", []).append(output.odometry.seconds)
        self.log["frontend_total"].append(sum(timings.values()))


class _Timed:
    """Observer: another observer's time per step, into ``log[name]``."""

    def __init__(self, observer: Observer, log: dict[str, list[float]], name: str) -> None:
        self.observer, self.log, self.name = observer, log, name

    def on_step(self, step: FrameStep) -> None:
        started = time.perf_counter()
        self.observer.on_step(step)
        self.log[self.name].append(time.perf_counter() - started)


def _timed_frames(
    frames: Iterator[Frame], frontend: FrontEnd, log: dict[str, list[float]]
) -> Iterator[Detected]:
    """The sequence's frames, each read (timed as "decode") then detected, in this thread."""
    while True:
        started = time.perf_counter()
        frame = next(frames, None)
        if frame is None:
            return
        log["decode"].append(time.perf_counter() - started)
        yield frontend.detect(frame)


def _instrumented_pass(
    flight: Path, map_path: Path, cfg: Config, rrd: Path, log: dict[str, list[float]]
) -> tuple[FrontendPass, dict]:
    """Run the flight frame by frame as ``run_sequence`` does (the per-frame step, iSAM2's
    prediction gating the matcher), in one thread, timing reading, detection, the front-end's
    stages and the recording. Returns the pass and its figures (of :class:`StageTiming`, but
    the stages' times and the logging and estimator methods)."""
    sequence = cfg.reader.open(flight)
    frontend, smap, _ = make_frontend(sequence, map_path, cfg)
    gt = sequence.groundtruth_at_frames
    estimator = make_estimator(cfg, sequence.calibration)
    setup = time.perf_counter()
    recording = Recording(
        rrd,
        f"{sequence.name} (speed)",
        sequence.calibration.camera,
        smap,
        sequence.groundtruth,
        gt,
        cfg.output.image_every,
        image_mb_per_min=cfg.output.image_mb_per_min,
    )
    setup_ms = 1e3 * (time.perf_counter() - setup)
    observers = (_StageLog(log), _Timed(recording, log, "logging"))
    pipeline = Pipeline(frontend, estimator, observers=observers)
    loop_start = time.perf_counter()
    steps = list(pipeline.track(_timed_frames(iter(sequence), frontend, log)))
    t4 = time.perf_counter()
    loop_s = t4 - loop_start  # every frame's work, without set-up and metrics
    recording.close()
    close_ms = 1e3 * (time.perf_counter() - t4)
    cam = sequence.calibration.camera
    formats = (_image_format(flight / "rgb"), _image_format(flight / "depth"))
    figures = dict(
        logging_setup_ms=setup_ms,
        loop_s=loop_s,
        logging_close_ms=close_ms,
        rrd_mb=rrd.stat().st_size / MB,
        flight=sequence.name,
        frames=len(steps),
        localized=int(sum(s.result.full for s in steps)),
        image_size=(cam.width, cam.height),
        image_formats=formats,
        decode_what="reading the next frame from the sequence (colour {} + depth {} "
        "decoded, IMU and rangefinder slices)".format(*formats),
    )
    fp = FrontendPass(
        sequence.name,
        sequence.calibration,
        [s.sensors for s in steps],
        [s.output for s in steps],
        sequence.groundtruth,
        gt,
    )
    return fp, figures


def _image_format(folder: Path) -> str:
    """'PNG', 'JPG'...: the suffix of the folder's first image ('?' if none)."""
    first = min(folder.iterdir(), default=None) if folder.is_dir() else None
    return first.suffix.lstrip(".").upper() if first is not None else "?"


def estimator_updates(fp: FrontendPass, fusion: FusionConfig) -> dict[str, list[float]]:
    """``Estimate.update_seconds`` of iSAM2 and of the EKF replayed over the same fixes."""
    out = {}
    for name in ("isam2", "ekf"):
        run = replay(fp, fusion.model_copy(update={"estimator": name}))
        out[f"estimator_{name}"] = [e.update_seconds for e in run.estimates]
    return out


def stage_timing(
    flight: Path, map_path: Path, work: Path, shared: Path | None, detector_repeats: int = 5
) -> StageTiming:
    """Median and p95 (ms) per frame of every stage over the flight, plus FastestDet on real
    images. Front-end stages count the frames they ran in (ICP only after a consistent set)."""
    work.mkdir(parents=True, exist_ok=True)
    cfg = load_config()
    log: dict[str, list[float]] = {stage: [] for stage in STAGES}
    fp, figures = _instrumented_pass(flight, map_path, cfg, work / "stages.rrd", log)
    log.update(estimator_updates(fp, cfg.fusion))
    stages: dict[str, DetectorTimes | FrameTimes | Skipped] = {
        stage: FrameTimes.of(seconds) for stage, seconds in log.items() if stage != "detector"
    }
    stages["detector"] = fastestdet_timing(shared, detector_repeats)
    order = [*STAGES, *sorted(set(stages) - set(STAGES))]  # a stage added later goes last
    return StageTiming(
        **figures,
        stages={stage: stages[stage] for stage in order},
        logging_method="the recording of each step (fusion.pipeline.observers.Recording) timed "
        "directly per frame (main-thread cost: it queues the step; the recording's writer "
        "thread encodes and logs it, which the end-to-end run with recording includes)",
        estimator_method="Estimate.update_seconds, iSAM2 and EKF replayed over the same "
        "front-end fixes (fusion.pipeline.replay)",
    )

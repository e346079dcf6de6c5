"""Per-stage timing: where each frame's time goes (decode, detector, the front-end's stages,
the estimators' updates and logging), and FastestDet on the real TUM frames."""

from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path

import cv2

from fusion.bench.speed.common import DESK, MB, shared_paths, summary_ms
from fusion.config import Config, load_config
from fusion.estimator.base import FrameInput
from fusion.estimator.config import FusionConfig
from fusion.estimator.gating import known_start
from fusion.pipeline.detectors import detector_for
from fusion.pipeline.localize import accepted_odometry, make_estimator, record_frame, start_frame
from fusion.pipeline.replay import FrontendPass, replay
from fusion.recording import RunRecorder
from semantic.detect import create_detector
from semantic.frontend import FrontEnd
from semantic.semantic_map import SemanticMap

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


def fastestdet_timing(shared: Path | None, repeats: int = 5) -> dict:
    """FastestDet (352x352 input) on the real TUM fr1/desk frames (640x480): per call,
    resize and normalisation, the network and box decoding with NMS; one warm-up call."""
    rgb, model = shared_paths(shared)
    if rgb is None or model is None:
        return {"skipped": f"FastestDet model or {DESK} not found under {shared}"}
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
    return {
        "images": len(images),
        "repeats": repeats,
        "image_size": [w, h],
        "input_size": list(getattr(detector, "input_hw", (352, 352)))[::-1],
        **summary_ms(seconds),
    }


def _instrumented_pass(
    flight: Path, map_path: Path, cfg: Config, rrd: Path, log: dict[str, list[float]]
) -> tuple[FrontendPass, dict]:
    """Run the flight frame by frame as ``run_sequence`` does (fused, iSAM2 prior gating the
    matcher), timing reading, detection, the front-end's stages and the recorder's calls."""
    sequence = cfg.reader.open(flight)
    smap = SemanticMap.load(map_path)
    detector = detector_for(sequence, cfg.frontend.detector)
    frontend = FrontEnd(smap, sequence.calibration, cfg.frontend, detector)
    estimator = make_estimator(cfg, sequence.calibration)
    gt = sequence.groundtruth_at_frames
    start = start_frame(cfg.fusion.init, gt)
    setup = time.perf_counter()
    recorder = RunRecorder(
        rrd, recording_name=f"{sequence.name} (speed)", image_every=cfg.output.image_every
    )
    recorder.log_map(smap)
    if sequence.groundtruth is not None:
        recorder.log_groundtruth(sequence.groundtruth.t, sequence.groundtruth.poses)
    extra = {"logging_setup_ms": 1e3 * (time.perf_counter() - setup)}
    inputs, results, prior = [], [], None
    frames = iter(sequence)
    loop_start = time.perf_counter()
    for _ in range(len(sequence)):
        t0 = time.perf_counter()
        frame = next(frames)
        t1 = time.perf_counter()
        output = frontend.process(frontend.detect(frame), prior)
        detections, result = output.detections, output.result
        log["decode"].append(t1 - t0)
        log["detector_replay"].append(output.detector_seconds)
        results.append(result)
        for stage, seconds in result.timings.items():
            log.setdefault(stage, []).append(seconds)
        if output.odometry is not None:
            log.setdefault("odometry", []).append(output.odometry.seconds)
        log["frontend_total"].append(sum(result.timings.values()))
        fix = result if result.localized else None
        odometry = accepted_odometry(output.odometry)
        inputs.append(
            FrameInput(frame.timestamp, frame.imu, frame.accel, frame.ranges, fix, False, odometry)
        )
        is_start = start is not None and frame.index == start[0]
        if is_start:
            fix = known_start(frame.timestamp, start[1], cfg.fusion.init)
        estimate = estimator.process(replace(inputs[-1], fix=fix, start=is_start))
        prior = estimate.T_world_camera
        accepted = bool(estimate.fix_accepted)
        t3 = time.perf_counter()
        record_frame(
            recorder, frame, detections, result, estimate, accepted, sequence.calibration, gt
        )
        log["logging"].append(time.perf_counter() - t3)
    t4 = time.perf_counter()
    extra["loop_s"] = t4 - loop_start  # every frame's work, without set-up and metrics
    recorder.close()
    extra["logging_close_ms"] = 1e3 * (time.perf_counter() - t4)
    extra["rrd_mb"] = rrd.stat().st_size / MB
    cam = sequence.calibration.camera
    extra.update(
        flight=sequence.name,
        frames=len(results),
        localized=int(sum(r.localized for r in results)),
        image_size=[cam.width, cam.height],
        image_formats=[_image_format(flight / "rgb"), _image_format(flight / "depth")],
    )
    fp = FrontendPass(
        sequence.name, sequence.calibration, inputs, results, sequence.groundtruth, gt
    )
    return fp, extra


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
) -> dict:
    """Median and p95 (ms) per frame of every stage over the flight, plus FastestDet on real
    images. Front-end stages count the frames they ran in (ICP only after a consistent set)."""
    work.mkdir(parents=True, exist_ok=True)
    cfg = load_config()
    log: dict[str, list[float]] = {stage: [] for stage in STAGES}
    fp, extra = _instrumented_pass(flight, map_path, cfg, work / "stages.rrd", log)
    log.update(estimator_updates(fp, cfg.fusion))
    stages = {stage: summary_ms(seconds) for stage, seconds in log.items() if stage != "detector"}
    stages["detector"] = fastestdet_timing(shared, detector_repeats)
    order = [*STAGES, *sorted(set(stages) - set(STAGES))]  # a stage added later goes last
    return {
        **extra,
        "stages": {stage: stages[stage] for stage in order},
        "decode_what": "reading the next frame from the sequence (colour {} + depth {} "
        "decoded, IMU and rangefinder slices)".format(*extra["image_formats"]),
        "logging_method": "the recorder calls of fusion.pipeline.localize.record_frame timed "
        "directly per frame (main-thread cost; rerun encodes and writes on its own thread, "
        "which the end-to-end run with recording includes)",
        "estimator_method": "Estimate.update_seconds, iSAM2 and EKF replayed over the same "
        "front-end fixes (fusion.pipeline.replay)",
    }

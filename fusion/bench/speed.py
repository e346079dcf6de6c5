"""Speed and scaling (issue 5): where each frame's time goes, end-to-end frame rate, and how
matching, estimator updates and memory grow with map size and run length.

Every figure is a measurement of the code as the pipeline runs it, stamped with what was
measured (frames, sizes, durations). Nothing here asserts a speed: the goals are reported
as met or not met. Per-frame figures are the median and 95th percentile over frames.
"""

from __future__ import annotations

import json
import math
import os
import resource
import subprocess
import sys
import time
import tracemalloc
from collections.abc import Sequence
from dataclasses import asdict, dataclass, replace
from functools import partial
from pathlib import Path

import cv2
import gtsam
import numpy as np
import yaml
from gtsam.symbol_shorthand import B, V, X

from fusion.config import Config, load_config
from fusion.estimator.base import FrameInput
from fusion.estimator.config import FusionConfig
from fusion.estimator.ekf import EkfEstimator
from fusion.estimator.factors import pose_prior_factor
from fusion.estimator.gating import known_start
from fusion.estimator.isam2 import Isam2Estimator
from fusion.pipeline.detectors import detector_for
from fusion.pipeline.localize import _record, make_estimator, run_sequence, start_frame
from fusion.pipeline.mapping import map_sequence
from fusion.pipeline.replay import FrontendPass, replay
from fusion.recording import RunRecorder
from fusion.synthetic import SyntheticRun, synthetic_run
from semantic.detect import create_detector
from semantic.errors import SemfuseError
from semantic.graph import ObjectGraph
from semantic.io import open_sequence
from semantic.localizer import SemanticLocalizer
from semantic.match import (
    MatchConfig,
    candidate_pools,
    compatibility,
    consistent_set,
    pool_similarity,
    rank_candidates,
)
from semantic.semantic_map import SemanticMap
from semantic.sim.simulate import simulate
from semantic.sim.world import load_world
from semantic.types import Calibration

GOALS = {
    "fps_detector_run": 30.0,  # frames/s, end to end with FastestDet run, 640x480, 2 cores
    "fps_detector_replayed": 60.0,  # frames/s, end to end with recorded boxes
    "match_ms_100k": 5.0,  # ms per frame at 100,000 landmarks
}
GOAL_MAP_SIZE = 100_000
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
# COCO names of FastestDet for the office world's classes it knows.
OFFICE_CLASS_MAP = {"pottedplant": "plant", "tvmonitor": "monitor", "diningtable": "table"}
DESK = "tum_fr1_desk_9"
MB = 1024.0 * 1024.0


@dataclass(frozen=True)
class SpeedSizes:
    """How much each sub-measurement does; tests pass tiny ones."""

    map_sizes: tuple[int, ...] = (100, 1_000, 10_000, 100_000)  # landmarks
    match_frames: int = 100  # frame graphs timed per map size and case
    objects_per_frame: int = 6
    descriptors_per_landmark: int = 16
    descriptors_per_object: int = 64  # a frame's keypoints in one box
    checkpoints: tuple[int, ...] = (100, 1_000, 10_000)  # keyframes
    batch_budget_s: float = 20.0  # largest batch solve attempted (predicted seconds)
    memory_minutes: float = 10.0
    detector_repeats: int = 5  # passes over the real TUM frames

    @classmethod
    def for_mode(cls, quick: bool) -> SpeedSizes:
        if not quick:
            return cls()
        return cls(match_frames=50, checkpoints=(100, 1_000), memory_minutes=2.0)


# --- small helpers ---------------------------------------------------------------------------


def summary_ms(seconds: Sequence[float]) -> dict:
    """Median, 95th percentile, mean and max (ms) of per-frame times (s), and their count.
    The mean is what sets a frame rate; the median is the typical frame."""
    ms = 1e3 * np.asarray(seconds, dtype=float)
    if len(ms) == 0:
        return {"n": 0, "median_ms": None, "p95_ms": None, "mean_ms": None, "max_ms": None}
    return {
        "n": int(len(ms)),
        "median_ms": float(np.median(ms)),
        "p95_ms": float(np.percentile(ms, 95)),
        "mean_ms": float(ms.mean()),
        "max_ms": float(ms.max()),
    }


def shared_paths(shared: Path | None) -> tuple[Path | None, Path | None]:
    """The real TUM fr1/desk colour folder and the FastestDet model, each None when absent.

    ``shared`` may be the shared folder (``../shared``) or its data folder (``../shared/data``).
    """
    if shared is None:
        return None, None
    shared = Path(shared)
    roots = [shared, shared.parent] if shared.name == "data" else [shared]
    rgb = next((r / "data" / DESK / "rgb" for r in roots if (r / "data" / DESK).is_dir()), None)
    if rgb is None and (shared / DESK / "rgb").is_dir():
        rgb = shared / DESK / "rgb"
    model = next(
        (
            r / "models" / "fastestdet" / "FastestDet.onnx"
            for r in roots
            if (r / "models" / "fastestdet" / "FastestDet.onnx").is_file()
        ),
        None,
    )
    return rgb, model


def _ru_maxrss_mb() -> float:
    """``ru_maxrss`` of this process (MB; Linux reports KiB). On Linux it carries over the
    parent's peak through fork and exec, so a child's value is at least its parent's."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _peak_rss_mb() -> float:
    """Peak resident set size of this process's own memory so far (MB): ``VmHWM``, which
    exec resets; ``ru_maxrss`` where /proc is missing."""
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            line = next(ln for ln in f if ln.startswith("VmHWM:"))
        return int(line.split()[1]) / 1024.0
    except (OSError, StopIteration, ValueError):
        return _ru_maxrss_mb()


# --- 1. per-stage timing ---------------------------------------------------------------------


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
    sequence = open_sequence(
        flight, cfg.reader.max_association_dt, cfg.reader.groundtruth_max_gap, cfg.reader.camera
    )
    smap = SemanticMap.load(map_path)
    localizer = SemanticLocalizer(smap, sequence.calibration, cfg.frontend)
    detector = detector_for(sequence, cfg.frontend.detector)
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
        detections = detector.detect(frame.color, frame.timestamp)
        t2 = time.perf_counter()
        log["decode"].append(t1 - t0)
        log["detector_replay"].append(t2 - t1)
        result = localizer.localize(frame, detections, prior)
        results.append(result)
        for stage, seconds in result.timings.items():
            log.setdefault(stage, []).append(seconds)
        log["frontend_total"].append(sum(result.timings.values()))
        fix = result if result.localized else None
        inputs.append(FrameInput(frame.timestamp, frame.imu, frame.accel, frame.ranges, fix))
        is_start = start is not None and frame.index == start[0]
        if is_start:
            fix = known_start(frame.timestamp, start[1], cfg.fusion.init)
        estimate = estimator.process(replace(inputs[-1], fix=fix, start=is_start))
        prior = estimate.T_world_camera
        accepted = bool(estimate.fix_accepted)
        t3 = time.perf_counter()
        _record(recorder, frame, detections, result, estimate, accepted, sequence.calibration, gt)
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
        "logging_method": "the recorder calls of fusion.pipeline.localize._record timed "
        "directly per frame (main-thread cost; rerun encodes and writes on its own thread, "
        "which the end-to-end run with recording includes)",
        "estimator_method": "Estimate.update_seconds, iSAM2 and EKF replayed over the same "
        "front-end fixes (fusion.pipeline.replay)",
    }


# --- 2. end-to-end frame rate ----------------------------------------------------------------


def _timed_run(flight: Path, map_path: Path, overrides: list[str], results: Path) -> dict:
    """Wall time and frame rate of one fused ``run_sequence``; a run that fails is reported
    with its error (a result of the section, not the end of it)."""
    cfg = load_config(None, overrides)
    start = time.perf_counter()
    try:
        summary = run_sequence(flight, map_path, cfg, "fused", results, progress=False)
    except (SemfuseError, yaml.YAMLError) as exc:  # e.g. config.yaml cannot be written
        return {"error": f"{type(exc).__name__}: {str(exc).splitlines()[0][:200]}"}
    wall = time.perf_counter() - start
    return {
        "frames": summary.frames,
        "localized": summary.localized,
        "wall_s": wall,
        "fps": summary.frames / wall,
        "record": cfg.output.record,
        "not_localized_reasons": summary.metrics.get("not_localized_reasons", {}),
        "timing_ms": summary.metrics.get("timing_ms", {}),  # the run's own front-end stages
    }


def detector_overrides(model: Path) -> list[str]:
    """Config overrides that run FastestDet on the frames instead of replaying boxes."""
    class_map = ", ".join(f"{k}: {v}" for k, v in OFFICE_CLASS_MAP.items())
    return [
        "frontend.detector.source=model",
        "frontend.detector.kind=fastestdet",
        f"frontend.detector.model_path={model}",
        f"frontend.detector.class_map={{{class_map}}}",
    ]


def end_to_end(flight: Path, map_path: Path, work: Path, shared: Path | None) -> dict:
    """Wall time of ``run_sequence`` (fused, iSAM2) over the whole flight, from opening the
    sequence to the metrics written: detections replayed (record off, then on) and
    FastestDet run on every frame (record off). One run each."""
    results = work / "e2e_results"
    runs = {
        "replayed": _timed_run(flight, map_path, ["output.record=false"], results),
        "replayed_recorded": _timed_run(flight, map_path, ["output.record=true"], results),
    }
    _, model = shared_paths(shared)
    if model is None:
        runs["detector_run"] = {"skipped": f"FastestDet model not found under {shared}"}
    else:
        overrides = ["output.record=false", *detector_overrides(model)]
        runs["detector_run"] = _timed_run(flight, map_path, overrides, results)
    sequence = open_sequence(flight)
    cam = sequence.calibration.camera
    t = sequence.timestamps
    return {
        "flight": sequence.name,
        "frames": len(sequence),
        "duration_s": float(t[-1] - t[0]) if len(t) > 1 else 0.0,
        "image_size": [cam.width, cam.height],
        "repeats": 1,
        "runs": runs,
    }


# --- 3. matching against map size ------------------------------------------------------------


@dataclass
class Building:
    """A synthetic multi-room building: the office room's objects repeated on a grid of rooms,
    each room's layout jittered, every landmark with its own descriptors."""

    map: SemanticMap
    room_of: np.ndarray  # (L,) room index of each landmark
    room_origins: np.ndarray  # (R, 2) south-west corner of each room (m)
    room_size: np.ndarray  # (3,) m


def synthetic_building(
    n_landmarks: int, descriptors_per_landmark: int = 16, seed: int = 0
) -> Building:
    """A map of exactly ``n_landmarks`` landmarks (the last room may be partly filled)."""
    rng = np.random.default_rng(seed)
    world = load_world("office")
    classes = np.array([o.class_name for o in world.objects])
    centres = np.array([o.center for o in world.objects])
    size = np.asarray(world.spec.room.size, float)
    per_room = len(classes)
    rooms = math.ceil(n_landmarks / per_room)
    cols = math.ceil(math.sqrt(rooms))
    origins = np.array(
        [[(r % cols) * (size[0] + 0.2), (r // cols) * (size[1] + 0.2)] for r in range(rooms)]
    )
    room_of = np.repeat(np.arange(rooms), per_room)[:n_landmarks]
    local = np.tile(centres, (rooms, 1))[:n_landmarks]
    local[:, :2] += rng.normal(0.0, 0.2, (n_landmarks, 2))  # no two rooms alike
    local[:, :2] = np.clip(local[:, :2], 0.1, size[:2] - 0.1)
    positions = local + np.c_[origins[room_of], np.zeros(n_landmarks)]
    d = descriptors_per_landmark
    smap = SemanticMap(
        classes=np.tile(classes, rooms)[:n_landmarks],
        positions=positions,
        covariances=np.tile(np.eye(3) * 0.03**2, (n_landmarks, 1, 1)),
        observations=np.full(n_landmarks, 10),
        descriptors=_sift_like(rng, n_landmarks * d),
        descriptor_offsets=np.arange(n_landmarks + 1, dtype=np.int64) * d,
        keyframe_poses=np.zeros((0, 4, 4)),
        cloud_points=np.zeros((0, 3), np.float32),
        cloud_offsets=np.zeros(1, np.int64),
        info={"descriptor_kind": "sift", "source": f"synthetic building, {rooms} rooms"},
    )
    return Building(smap, room_of, origins, size)


def _sift_like(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, 128) uint8 descriptors with SIFT's range and sparsity (many small bins)."""
    return np.minimum(20.0 * rng.standard_exponential((n, 128), np.float32), 255).astype(np.uint8)


def _level_camera(yaw: float, position: np.ndarray) -> np.ndarray:
    """(4, 4) T_world_camera of a level camera (optical z horizontal) looking along ``yaw``."""
    c, s = np.cos(yaw), np.sin(yaw)
    z = np.array([c, s, 0.0])
    x = np.array([s, -c, 0.0])
    T = np.eye(4)
    T[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
    T[:3, 3] = position
    return T


@dataclass(frozen=True)
class FrameCase:
    graph: ObjectGraph
    T_world_camera: np.ndarray  # (4, 4) true pose
    landmarks: np.ndarray  # (N,) true landmark of each node


def frame_case(
    building: Building, rng: np.random.Generator, n_objects: int = 6, n_desc: int = 64
) -> FrameCase:
    """A frame graph of ``n_objects`` objects of one full room, seen from a level camera
    inside it: positions with 3 cm noise, descriptors noisy copies of the landmarks'."""
    smap = building.map
    counts = np.bincount(building.room_of)
    room = int(rng.choice(np.flatnonzero(counts >= n_objects)))
    marks = rng.choice(np.flatnonzero(building.room_of == room), n_objects, replace=False)
    xy = building.room_origins[room] + rng.uniform(0.3, 0.7, 2) * building.room_size[:2]
    T = _level_camera(rng.uniform(-np.pi, np.pi), np.r_[xy, 1.2])
    R, t = T[:3, :3], T[:3, 3]
    positions = (smap.positions[marks] - t) @ R + rng.normal(0.0, 0.03, (n_objects, 3))
    descriptors = []
    for a in marks:
        own = smap.landmark_descriptors(int(a))
        picked = own[rng.integers(0, len(own), n_desc)].astype(float)
        descriptors.append(np.clip(picked + rng.normal(0.0, 4.0, picked.shape), 0, 255))
    graph = ObjectGraph(
        timestamp=0.0,
        classes=smap.classes[marks],
        scores=np.ones(n_objects),
        positions=positions,
        covariances=np.tile(np.eye(3) * 0.03**2, (n_objects, 1, 1)),
        descriptors=[d.astype(np.uint8) for d in descriptors],
        boxes=np.zeros((n_objects, 4)),
        gravity=R.T @ np.array([0.0, 0.0, -1.0]),
    )
    return FrameCase(graph, T, marks)


def match_once(
    smap: SemanticMap, graph: ObjectGraph, cfg: MatchConfig, prior: np.ndarray | None
) -> tuple[float, np.ndarray]:
    """Seconds of one frame's matching stage as ``SemanticLocalizer._match`` runs it (pools,
    ranking, compatibility, consistent set; the frame's descriptors are given, as after the
    describe stage), and the chosen (node, landmark) pairs (K, 2)."""
    similarity = partial(pool_similarity, kind="sift", ratio=0.8)
    start = time.perf_counter()
    pools = candidate_pools(graph, smap, cfg, prior, 0.0)
    cands = rank_candidates(graph, smap, pools, cfg, similarity, 0.8, "sift")
    chosen = consistent_set(cands, compatibility(graph, smap, cands, cfg), cfg)
    seconds = time.perf_counter() - start
    return seconds, np.stack([cands.node[chosen], cands.landmark[chosen]], axis=1)


def _warm_indexes(smap: SemanticMap) -> float:
    """Build every class's KD-tree and descriptor index (done once per map) and return the
    seconds it took, so per-frame timings hold no one-off build."""
    start = time.perf_counter()
    probe = smap.descriptors[:1]
    for name in smap.class_index:
        smap.descriptor_votes(name, probe, 0.8, "sift")
    return time.perf_counter() - start


def _perturbed(T: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A predicted pose: ``T`` off by ~5 cm and ~1 deg, as a tracking prior would be."""
    xi = np.r_[rng.normal(0.0, np.deg2rad(1.0), 3), rng.normal(0.0, 0.05, 3)]
    return gtsam.Pose3(T).retract(xi).matrix()


MATCH_CASES = ("no_prior", "with_prior")


@dataclass
class MatchBench:
    """One map size's building, frame cases and the timings gathered so far."""

    building: Building
    cases: list[FrameCase]
    priors: list[np.ndarray]  # (4, 4) predicted pose of each case
    build_s: float
    index_s: float
    seconds: dict[str, list[float]]  # per case kind
    correct: dict[str, int]


def match_bench(n_landmarks: int, sizes: SpeedSizes, seed: int = 0) -> MatchBench:
    """A building of ``n_landmarks``, its indexes built, and ``sizes.match_frames`` cases."""
    t0 = time.perf_counter()
    building = synthetic_building(n_landmarks, sizes.descriptors_per_landmark, seed)
    build_s = time.perf_counter() - t0
    index_s = _warm_indexes(building.map)
    rng = np.random.default_rng(seed + 1)
    cases = [
        frame_case(building, rng, sizes.objects_per_frame, sizes.descriptors_per_object)
        for _ in range(sizes.match_frames)
    ]
    priors = [_perturbed(c.T_world_camera, rng) for c in cases]
    empty = {case: [] for case in MATCH_CASES}
    return MatchBench(building, cases, priors, build_s, index_s, empty, dict.fromkeys(empty, 0))


def time_cases(bench: MatchBench, which: range, cfg: MatchConfig) -> None:
    """Time the matching of cases ``which`` without and with their prior; add to ``bench``."""
    for k in which:
        case = bench.cases[k]
        for kind, prior in zip(MATCH_CASES, (None, bench.priors[k]), strict=True):
            s, pairs = match_once(bench.building.map, case.graph, cfg, prior)
            bench.seconds[kind].append(s)
            right = len(pairs) >= 3 and np.all(case.landmarks[pairs[:, 0]] == pairs[:, 1])
            bench.correct[kind] += int(right)


def match_entry(bench: MatchBench) -> dict:
    smap = bench.building.map
    out = {
        "landmarks": len(smap),
        "rooms": len(bench.building.room_origins),
        "descriptors": len(smap.descriptors),
        "map_build_s": bench.build_s,
        "index_build_s": bench.index_s,
    }
    for kind in MATCH_CASES:
        n = len(bench.seconds[kind])
        out[kind] = {**summary_ms(bench.seconds[kind]), "correct_fraction": bench.correct[kind] / n}
    return out


def _growth(entries: list[dict], case: str) -> dict:
    """Time ratio largest / smallest map, against the size ratio (linear growth), and the
    log-log slope (1: linear, 0: constant)."""
    n = np.array([e["landmarks"] for e in entries], float)
    ms = np.array([e[case]["median_ms"] for e in entries], float)
    slope = float(np.polyfit(np.log(n), np.log(ms), 1)[0]) if len(n) > 1 else None
    return {
        "time_ratio": float(ms[-1] / ms[0]),
        "size_ratio": float(n[-1] / n[0]),
        "loglog_slope": slope,
    }


def matching_scaling(sizes: SpeedSizes, seed: int = 0, rounds: int = 5) -> dict:
    """Matching time per frame against map size (synthetic buildings of ``sizes.map_sizes``
    landmarks), median over ``match_frames`` frame graphs of one room each. The sizes are
    timed in interleaved rounds, so a burst of other load on the shared cores falls on all
    sizes alike instead of on one."""
    cfg = MatchConfig()
    benches = [match_bench(n, sizes, seed) for n in sorted(sizes.map_sizes)]
    rounds = max(1, min(rounds, sizes.match_frames))
    for r in range(rounds):
        for bench in benches:
            time_cases(bench, range(r, sizes.match_frames, rounds), cfg)
    entries = [match_entry(b) for b in benches]
    return {
        "sizes": [e["landmarks"] for e in entries],
        "frames": sizes.match_frames,
        "objects_per_frame": sizes.objects_per_frame,
        "descriptors_per_landmark": sizes.descriptors_per_landmark,
        "descriptors_per_object": sizes.descriptors_per_object,
        "room": "office (8 x 6 m, 30 objects, 14 classes), jittered per room",
        "rounds": rounds,
        "entries": entries,
        "growth": {case: _growth(entries, case) for case in MATCH_CASES},
    }


# --- 4. estimator update against run length --------------------------------------------------


def _online_times(estimator, run: SyntheticRun) -> np.ndarray:
    """(N,) ``Estimate.update_seconds`` of each frame."""
    return np.array([estimator.process(frame).update_seconds for frame in run.inputs])


def _window(t: np.ndarray, keyframes: int, interval: float) -> np.ndarray:
    """(N,) bool: frames within the last tenth (at least 20 keyframes) before a checkpoint."""
    width = max(20, keyframes // 10)
    return (t > (keyframes - width) * interval) & (t <= keyframes * interval + 1e-9)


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


def batch_solve(run: SyntheticRun, n_keyframes: int, cfg: FusionConfig) -> dict:
    """Seconds of one Levenberg-Marquardt solve of the batch graph of ``n_keyframes``."""
    t0 = time.perf_counter()
    graph, values = batch_problem(run, n_keyframes, cfg)
    built = time.perf_counter() - t0
    optimizer = gtsam.LevenbergMarquardtOptimizer(graph, values, gtsam.LevenbergMarquardtParams())
    start = time.perf_counter()
    optimizer.optimize()
    return {
        "keyframes": n_keyframes,
        "solve_s": time.perf_counter() - start,
        "build_s": built,
        "iterations": int(optimizer.iterations()),
        "factors": int(graph.size()),
        "final_error": float(optimizer.error()),
    }


def batch_series(
    run: SyntheticRun, checkpoints: Sequence[int], cfg: FusionConfig, budget_s: float
) -> list[dict]:
    """Batch solves at increasing sizes; a size whose solve is predicted (linear growth from
    the last one measured, the best case) to exceed ``budget_s`` is skipped, with the rest."""
    out, last = [], None
    for n in checkpoints:
        if last is not None and last["solve_s"] * n / last["keyframes"] > budget_s:
            predicted = last["solve_s"] * n / last["keyframes"]
            out.append({"keyframes": n, "skipped": f"predicted {predicted:.0f} s > {budget_s:g} s"})
            continue
        last = batch_solve(run, n, cfg)
        out.append(last)
    return out


def update_scaling(
    checkpoints: Sequence[int] = (100, 1_000, 10_000), budget_s: float = 20.0, seed: int = 7
) -> dict:
    """Per-frame update time of iSAM2 and the EKF at keyframe checkpoints of one synthetic run
    (30 Hz frames, a fix every 3rd, a keyframe every 0.1 s), and a batch LM re-solve of the
    same kind of graph holding every keyframe up to each checkpoint."""
    cfg = FusionConfig()
    checkpoints = sorted(checkpoints)
    duration = checkpoints[-1] * cfg.keyframe_interval + 0.05  # the last checkpoint included
    run = synthetic_run(duration, seed=seed, aggressive=False)
    t = np.array([f.timestamp for f in run.inputs])
    out: dict = {
        "checkpoints": checkpoints,
        "keyframe_interval_s": cfg.keyframe_interval,
        "run_s": duration,
        "frames": len(run.inputs),
        "seed": seed,
        "window": "frames of the last tenth (at least 20 keyframes) before each checkpoint",
    }
    fixed = np.array([f.fix is not None for f in run.inputs])
    for name, cls in (("isam2", Isam2Estimator), ("ekf", EkfEstimator)):
        times = _online_times(cls(run.calibration, cfg), run)
        out[name] = []
        for c in checkpoints:
            window = _window(t, c, cfg.keyframe_interval)
            out[name].append(
                {
                    "keyframes": c,
                    **summary_ms(times[window]),
                    # frames with a fix: iSAM2 adds a keyframe, the EKF makes its update
                    "at_keyframes": summary_ms(times[window & fixed]),
                }
            )
    out["batch_lm"] = batch_series(run, checkpoints, cfg, budget_s)
    out["batch_budget_s"] = budget_s
    return out


# --- 5. peak memory --------------------------------------------------------------------------


def memory_run(duration_s: float, seed: int = 11) -> dict:
    """In this process: iSAM2 over a synthetic run of ``duration_s``, untraced (peak RSS), then
    again traced (tracemalloc peak of the Python and numpy allocations made during the loop;
    GTSAM's C++ heap is in RSS only). Meant to run in a fresh subprocess."""
    after_import = _peak_rss_mb()
    run = synthetic_run(duration_s, seed=seed, aggressive=False)
    before = _peak_rss_mb()
    estimator = Isam2Estimator(run.calibration, FusionConfig())
    for frame in run.inputs:
        estimator.process(frame)  # estimates are dropped, as a run writes them out
    peak, ru_maxrss = _peak_rss_mb(), _ru_maxrss_mb()
    del estimator
    tracemalloc.start()
    estimator = Isam2Estimator(run.calibration, FusionConfig())
    for frame in run.inputs:
        estimator.process(frame)
    current, traced_peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return {
        "duration_s": duration_s,
        "frames": len(run.inputs),
        "maxrss_after_import_mb": after_import,
        "maxrss_before_run_mb": before,
        "maxrss_mb": peak,
        "run_rss_growth_mb": peak - before,
        "ru_maxrss_mb": ru_maxrss,
        "tracemalloc_peak_mb": traced_peak / MB,
        "tracemalloc_retained_mb": current / MB,
    }


def memory_subprocess(duration_s: float, seed: int = 11) -> dict:
    """:func:`memory_run` in a fresh Python process, so nothing measured before counts."""
    code = (
        "import json, sys; from fusion.bench.speed import memory_run; "
        "print(json.dumps(memory_run(float(sys.argv[1]), int(sys.argv[2]))))"
    )
    done = subprocess.run(
        [sys.executable, "-c", code, repr(duration_s), str(seed)],
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(done.stdout.strip().splitlines()[-1])


def peak_memory(minutes: float = 10.0) -> dict:
    """Peak memory of an iSAM2 run of ``minutes`` and of one half as long (to show whether
    it grows with length), each in its own subprocess."""
    full, half = memory_subprocess(60.0 * minutes), memory_subprocess(30.0 * minutes)
    return {
        "estimator": "isam2",
        "input": "fusion.synthetic.synthetic_run (30 Hz frames, 200 Hz IMU, fixes every 0.1 s)",
        "runs": [half, full],
        "growth_mb_full_minus_half": full["maxrss_mb"] - half["maxrss_mb"],
        "tracemalloc_full_over_half": full["tracemalloc_peak_mb"] / half["tracemalloc_peak_mb"],
    }


# --- the section -----------------------------------------------------------------------------


def machine_load() -> dict:
    """Cores, load average and BLAS thread settings when the section starts: the cores are
    shared, and small matrix products slow down badly when BLAS threads contend for them."""
    keys = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
    return {
        "cores": os.cpu_count(),
        "load_average_1min": os.getloadavg()[0],
        "thread_env": {k: os.environ[k] for k in keys if k in os.environ},
        "load_average_after": {},  # 1-min load average after each sub-measurement
    }


def simulate_flight(work: Path, quick: bool) -> tuple[Path, Path]:
    """The office mapping run (10 Hz), its map and a 30 Hz 640x480 flight, made once."""
    smap, flight = work / "office_map.npz", work / "office_flight"
    if not smap.is_file():
        mapping = work / "office_mapping"
        sim = load_config(None, ["simulation.camera.fps=10"]).simulation
        simulate("office", mapping, "mapping", 60.0, 1, sim, progress=False)
        map_sequence(mapping, smap, load_config(), progress=False)
    if not (flight / "groundtruth.txt").is_file():
        duration = 10.0 if quick else 60.0
        simulate("office", flight, "flight", duration, 2, load_config().simulation, progress=False)
    return flight, smap


def goals(section: dict) -> list[dict]:
    """Each goal of issue 5 with its target, the measured value and whether it is met."""
    runs = section["end_to_end"]["runs"]
    rows = [
        (
            "end to end, FastestDet run, frames/s",
            GOALS["fps_detector_run"],
            runs["detector_run"].get("fps"),
            True,
        ),
        (
            "end to end, detections replayed, frames/s",
            GOALS["fps_detector_replayed"],
            runs["replayed"].get("fps"),
            True,
        ),
    ]
    by_size = {e["landmarks"]: e for e in section["matching"]["entries"]}
    big = by_size.get(GOAL_MAP_SIZE)
    for case, label in (("no_prior", "no pose prior"), ("with_prior", "with pose prior")):
        value = big[case]["median_ms"] if big is not None else None
        rows.append(
            (
                f"matching at 100,000 landmarks, {label}, ms/frame",
                GOALS["match_ms_100k"],
                value,
                False,
            )
        )
    return [
        {
            "goal": goal,
            "target": target,
            "value": value,
            "met": None if value is None else (value >= target if at_least else value <= target),
        }
        for goal, target, value, at_least in rows
    ]


def speed_section(
    work: Path,
    quick: bool,
    shared_data: Path | None,
    progress: bool = False,
    flight: tuple[Path, Path] | None = None,
    *,
    sizes: SpeedSizes | None = None,
) -> dict:
    """The whole "Speed and scaling" section. ``flight`` is (sequence, map) of an office
    flight at 640x480, 30 Hz; simulated under ``work`` when None. ``sizes`` overrides the
    quick/full amounts (tests)."""
    work = Path(work)
    work.mkdir(parents=True, exist_ok=True)
    sizes = sizes or SpeedSizes.for_mode(quick)
    say = print if progress else (lambda _msg: None)
    sequence, map_path = flight if flight is not None else simulate_flight(work, quick)
    seconds: dict[str, float] = {}
    section: dict = {"quick": quick, "sizes": asdict(sizes), "machine": machine_load()}
    # memory first: a child's ru_maxrss starts from this process's peak at the spawn
    steps = (
        ("memory", lambda: peak_memory(sizes.memory_minutes)),
        (
            "stages",
            lambda: stage_timing(
                sequence, map_path, work / "stages", shared_data, sizes.detector_repeats
            ),
        ),
        ("end_to_end", lambda: end_to_end(sequence, map_path, work, shared_data)),
        ("matching", lambda: matching_scaling(sizes)),
        ("update_scaling", lambda: update_scaling(sizes.checkpoints, sizes.batch_budget_s)),
    )
    for name, step in steps:
        say(f"speed: {name} ...")
        start = time.perf_counter()
        section[name] = step()
        seconds[name] = time.perf_counter() - start
        section["machine"]["load_average_after"][name] = os.getloadavg()[0]
    section["machine"]["load_average_end_1min"] = os.getloadavg()[0]
    section["goals"] = goals(section)
    section["seconds"] = seconds
    return section


# --- report ----------------------------------------------------------------------------------


def _ms(value: float | None, digits: int = 2) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def _met(met: bool | None) -> str:
    return "not measured" if met is None else ("met" if met else "not met")


def _table(head: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    return [
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
        *("| " + " | ".join(r) + " |" for r in rows),
    ]


def _goals_markdown(section: dict) -> list[str]:
    rows = [
        [g["goal"], f"{g['target']:g}", _ms(g["value"], 1), _met(g["met"])]
        for g in section["goals"]
    ]
    return _table(["goal", "target", "measured", "status"], rows)


def _stages_markdown(st: dict) -> list[str]:
    w, h = st["image_size"]
    md = [
        f"Per frame over the {st['frames']}-frame flight `{st['flight']}` ({w}x{h}, "
        f"{st['localized']} localized), median and 95th percentile. Front-end stages count the "
        "frames they ran in. Decode: "
        + st["decode_what"]
        + ". Logging: "
        + st["logging_method"]
        + f"; set-up {st['logging_setup_ms']:.0f} ms and closing {st['logging_close_ms']:.0f} ms "
        f"once per run, {st['rrd_mb']:.1f} MB written. Estimator: {st['estimator_method']}. "
        f"The frame loop of this pass (decode to logging, iSAM2 inline) took "
        f"{st['loop_s']:.1f} s: {st['frames'] / st['loop_s']:.1f} frames/s; the mean sets the "
        "frame rate, the median is the typical frame.",
        "",
    ]
    rows = []
    for stage, f in st["stages"].items():
        label = STAGE_LABELS.get(stage, stage)
        if "skipped" in f:
            rows.append([label, "-", "-", "-", "-", f"skipped: {f['skipped']}"])
            continue
        note = ""
        if stage == "detector":
            note = (
                f"{f['images']} images x {f['repeats']}, {f['image_size'][0]}x{f['image_size'][1]}"
            )
        cells = [_ms(f[k]) for k in ("median_ms", "p95_ms", "mean_ms")]
        rows.append([label, str(f["n"]), *cells, note])
    return md + _table(["stage", "frames", "median (ms)", "p95 (ms)", "mean (ms)", "note"], rows)


def _end_to_end_markdown(e2e: dict) -> list[str]:
    w, h = e2e["image_size"]
    md = [
        f"`run_sequence` (fused, iSAM2) over `{e2e['flight']}`: {e2e['frames']} frames, "
        f"{e2e['duration_s']:.0f} s at {w}x{h}; wall time from opening the sequence to the "
        f"metrics written, {e2e['repeats']} run each. The FastestDet run maps COCO names to the "
        "office classes it knows (pottedplant, tvmonitor, diningtable); fewer objects found "
        "means less front-end work, so read its frame rate with its localized share.",
        "",
    ]
    labels = {
        "replayed": ("replayed (detections.txt)", "off"),
        "replayed_recorded": ("replayed (detections.txt)", "on"),
        "detector_run": ("FastestDet run", "off"),
    }
    rows = []
    for key, (detector, record) in labels.items():
        r = e2e["runs"][key]
        if "skipped" in r or "error" in r:
            why = f"skipped: {r['skipped']}" if "skipped" in r else f"failed: {r['error']}"
            rows.append([detector, record, "-", "-", "-", why])
            continue
        reasons = sorted(r["not_localized_reasons"].items(), key=lambda kv: -kv[1])
        note = ""
        if reasons and r["localized"] < r["frames"] / 2:
            note = "mostly not localized: " + ", ".join(f"{k} ({v})" for k, v in reasons[:2])
        rows.append(
            [
                detector,
                record,
                f"{r['localized']} / {r['frames']}",
                f"{r['wall_s']:.1f}",
                f"{r['fps']:.1f}",
                note,
            ]
        )
    md += _table(
        ["detector", "rerun recording", "localized / frames", "wall (s)", "frames/s", "note"], rows
    )
    off, on = e2e["runs"]["replayed"], e2e["runs"]["replayed_recorded"]
    if "wall_s" in off and "wall_s" in on:
        extra = 1e3 * (on["wall_s"] - off["wall_s"]) / on["frames"]
        md += ["", f"Recording adds {extra:.1f} ms per frame end to end (its threads included)."]
    return md


def _matching_markdown(m: dict) -> list[str]:
    md = [
        f"Synthetic buildings of office rooms on a grid ({m['room']}); "
        f"{m['descriptors_per_landmark']} SIFT-like descriptors per landmark, frame graphs of "
        f"{m['objects_per_frame']} objects of one room with {m['descriptors_per_object']} "
        f"descriptors each; {m['frames']} frames per size, sizes interleaved in "
        f"{m['rounds']} rounds. Time of the matching stage "
        "(candidate pools, ranking, compatibility, consistent set) per frame; the per-map index "
        "build is done before timing and shown apart. 'correct': frames whose chosen set is "
        "at least 3 true correspondences and nothing else.",
        "",
    ]
    rows = []
    for e in m["entries"]:
        a, b = e["no_prior"], e["with_prior"]
        rows.append(
            [
                f"{e['landmarks']:,}",
                str(e["rooms"]),
                _ms(a["median_ms"]),
                _ms(a["p95_ms"]),
                f"{100 * a['correct_fraction']:.0f} %",
                _ms(b["median_ms"]),
                _ms(b["p95_ms"]),
                f"{100 * b['correct_fraction']:.0f} %",
                f"{e['index_build_s']:.2f}",
            ]
        )
    head = [
        "landmarks",
        "rooms",
        "no prior median (ms)",
        "p95 (ms)",
        "correct",
        "with prior median (ms)",
        "p95 (ms)",
        "correct",
        "index build (s)",
    ]
    md += _table(head, rows) + [""]
    for case, label in (("no_prior", "no prior"), ("with_prior", "with prior")):
        g = m["growth"][case]
        slope = "-" if g["loglog_slope"] is None else f"{g['loglog_slope']:.2f}"
        md.append(
            f"- {label}: time x{g['time_ratio']:.2f} for map x{g['size_ratio']:,.0f} "
            f"(linear growth: x{g['size_ratio']:,.0f}); log-log slope {slope} (1 = linear)."
        )
    return md


def _update_markdown(u: dict) -> list[str]:
    md = [
        f"One synthetic run of {u['run_s']:.0f} s ({u['frames']} frames at 30 Hz, a keyframe every "
        f"{u['keyframe_interval_s']:g} s), seed {u['seed']}. iSAM2 and EKF: per-frame "
        f"`update_seconds`, {u['window']}. Batch LM: one Levenberg-Marquardt solve of the graph "
        "of every keyframe so far (IMU factors, fix priors, first-state priors), the cost a "
        f"batch re-solve would pay per update; sizes predicted above {u['batch_budget_s']:g} s "
        "are not run.",
        "",
    ]
    rows = []
    for iso, ekf, lm in zip(u["isam2"], u["ekf"], u["batch_lm"], strict=True):
        if "skipped" in lm:
            lm_cells = [f"skipped ({lm['skipped']})", "-"]
        else:
            lm_cells = [_ms(1e3 * lm["solve_s"], 1), str(lm["iterations"])]
        rows.append(
            [
                f"{iso['keyframes']:,}",
                _ms(iso["median_ms"]),
                _ms(iso["p95_ms"]),
                _ms(iso["at_keyframes"]["median_ms"]),
                _ms(ekf["median_ms"]),
                _ms(ekf["p95_ms"]),
                _ms(ekf["at_keyframes"]["median_ms"]),
                *lm_cells,
            ]
        )
    head = [
        "keyframes",
        "iSAM2 median (ms)",
        "iSAM2 p95 (ms)",
        "iSAM2 at keyframes (ms)",
        "EKF median (ms)",
        "EKF p95 (ms)",
        "EKF at keyframes (ms)",
        "batch LM solve (ms)",
        "LM iterations",
    ]
    return md + _table(head, rows)


def _memory_markdown(mem: dict) -> list[str]:
    md = [
        f"{mem['estimator']} over {mem['input']}, each run in a fresh subprocess. Peak RSS "
        "is the process's own high-water mark (`VmHWM`: Python, libraries, the run's input "
        "data); the loop growth is what the estimator added to it. `ru_maxrss` is shown too, "
        "but on Linux a child inherits its parent's peak through fork and exec, so it reads "
        "at least the benchmark process's own peak. tracemalloc (a second, traced pass) sees "
        "Python and numpy allocations only; GTSAM's C++ heap is in RSS.",
        "",
    ]
    rows = [
        [
            f"{r['duration_s'] / 60:g}",
            str(r["frames"]),
            f"{r['maxrss_mb']:.0f}",
            f"{r['maxrss_after_import_mb']:.0f}",
            f"{r['maxrss_before_run_mb']:.0f}",
            f"{r['run_rss_growth_mb']:.1f}",
            f"{r['tracemalloc_peak_mb']:.1f}",
            f"{r['ru_maxrss_mb']:.0f}",
        ]
        for r in mem["runs"]
    ]
    head = [
        "run (min)",
        "frames",
        "peak RSS (MB)",
        "after imports (MB)",
        "before the loop (MB)",
        "loop growth (MB)",
        "tracemalloc peak (MB)",
        "ru_maxrss (MB)",
    ]
    return (
        md
        + _table(head, rows)
        + [
            "",
            f"Twice the length: peak RSS {mem['growth_mb_full_minus_half']:+.1f} MB, tracemalloc "
            f"peak x{mem['tracemalloc_full_over_half']:.2f} (what stays per frame: iSAM2 keeps "
            "each frame's link to its keyframe for the smoothed trajectory).",
        ]
    )


def speed_markdown(section: dict) -> str:
    """The section as markdown: goals, then one table per sub-measurement (units in heads)."""
    machine = section["machine"]
    after = ", ".join(f"{k} {v:.1f}" for k, v in machine.get("load_average_after", {}).items())
    md = [
        "## Speed and scaling",
        "",
        f"{'Quick' if section['quick'] else 'Full'} run on {machine['cores']} cores, shared: "
        "timings include other work on them. 1-minute load average at the start "
        f"{machine['load_average_1min']:.1f}, after each part: {after}. Median and 95th "
        "percentile (p95) over frames.",
        "",
        "### Goals",
        "",
        *_goals_markdown(section),
        "",
        "### Per-stage time per frame",
        "",
        *_stages_markdown(section["stages"]),
        "",
        "### End to end",
        "",
        *_end_to_end_markdown(section["end_to_end"]),
        "",
        "### Matching time against map size",
        "",
        *_matching_markdown(section["matching"]),
        "",
        "### Estimator update time against run length",
        "",
        *_update_markdown(section["update_scaling"]),
        "",
        "### Peak memory",
        "",
        *_memory_markdown(section["memory"]),
        "",
    ]
    return "\n".join(md)


def _matching_plot(m: dict, out: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = np.array(m["sizes"], float)
    fig, ax = plt.subplots(figsize=(6, 4))
    for case, label in (("no_prior", "no pose prior"), ("with_prior", "with pose prior")):
        ms = np.array([e[case]["median_ms"] for e in m["entries"]])
        ax.loglog(n, ms, "o-", label=f"{label} (median)")
    first = m["entries"][0]["no_prior"]["median_ms"]
    ax.loglog(n, first * n / n[0], "k--", label="linear growth")
    ax.axhline(GOALS["match_ms_100k"], color="grey", lw=0.8, ls=":", label="goal at 100k")
    ax.set_xlabel("landmarks in the map")
    ax.set_ylabel("matching time per frame (ms)")
    ax.set_title("Matching time against map size")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out


def _update_plot(u: dict, out: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for key, label, colour in (("isam2", "iSAM2", "C0"), ("ekf", "EKF", "C1")):
        k = [r["keyframes"] for r in u[key]]
        at_kf = [r["at_keyframes"]["median_ms"] for r in u[key]]
        ax.loglog(k, at_kf, "o-", color=colour, label=f"{label}, frames with a fix (median)")
        every = [r["median_ms"] for r in u[key]]
        ax.loglog(k, every, "o:", color=colour, alpha=0.6, label=f"{label}, every frame (median)")
    solved = [r for r in u["batch_lm"] if "solve_s" in r]
    if solved:
        ax.loglog(
            [r["keyframes"] for r in solved],
            [1e3 * r["solve_s"] for r in solved],
            "s-",
            color="C2",
            label="batch LM re-solve of the whole graph",
        )
    ax.set_xlabel("keyframes in the run")
    ax.set_ylabel("update time (ms)")
    ax.set_title("Estimator update time against run length")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out


def speed_plots(section: dict, out_dir: Path) -> list[Path]:
    """PNG plots: matching time against map size (log-log, with a linear-growth line) and
    estimator update time against run length (iSAM2, batch LM, EKF)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    return [
        _matching_plot(section["matching"], out_dir / "speed_matching_vs_map_size.png"),
        _update_plot(section["update_scaling"], out_dir / "speed_update_vs_run_length.png"),
    ]

"""The front-end once, the estimator many times: for tuning noise, notebooks and benchmarks.

The fusion settings do not change what the front-end sees, so a sequence's fixes are computed
once (:func:`frontend_pass`) and every estimator configuration is replayed over them
(:func:`replay`) in a fraction of the time of a full run. The front-end runs without the
estimator's predicted pose, as in ``semfuse run --mode semantic``; a live fused run may match a
few more frames because the prediction narrows the candidates.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from fusion.config import Config
from fusion.estimator.base import Estimate, FrameInput
from fusion.estimator.config import FusionConfig
from fusion.estimator.gating import known_start
from fusion.pipeline.detectors import detector_for
from fusion.pipeline.localize import (
    FalseFixInjector,
    accepted_odometry,
    estimates_evaluation,
    fused_metrics,
    fused_trajectory,
    make_estimator,
    semantic_metrics,
    smoothed_output,
    start_frame,
)
from semantic.detect import Detector
from semantic.frontend import FrontEnd
from semantic.io import SequenceReader, Trajectory
from semantic.io.prefetch import prefetched
from semantic.measurement import FrameResult
from semantic.semantic_map import SemanticMap
from semantic.types import Calibration


@dataclass
class FrontendPass:
    """A sequence's sensor data and front-end fixes, frame by frame (held in memory)."""

    name: str
    calibration: Calibration
    inputs: list[FrameInput]  # fix: the front-end's fix (None where not localized)
    results: list[FrameResult]
    groundtruth: Trajectory | None
    groundtruth_at_frames: tuple[np.ndarray, np.ndarray] | None  # (N, 4, 4) poses, (N,) valid

    @property
    def semantic_metrics(self) -> dict:
        return semantic_metrics(self.results, self.groundtruth_at_frames)


@dataclass
class Replay:
    """One estimator configuration over a front-end pass."""

    estimates: list[Estimate]
    metrics: dict  # fused_metrics plus "evaluation" (ATE, RPE, recall; None without truth)
    injected: list[float]  # times of the false fixes put in place of real ones
    smoothed: Trajectory | None  # iSAM2's revised past poses (None: a filter)

    @property
    def trajectory(self) -> Trajectory:
        return fused_trajectory(self.estimates)


def frontend_pass(
    sequence_path: Path,
    map_path: Path,
    cfg: Config,
    progress: bool = False,
    wrap_detector: Callable[[Detector, SequenceReader], Detector] | None = None,
) -> FrontendPass:
    """Read a sequence and localize each frame against the map on its own.

    ``wrap_detector`` may replace the sequence's detector (e.g. by a :class:`NoisyDetector`
    around it)."""
    sequence = cfg.reader.open(sequence_path)
    detector = detector_for(sequence, cfg.frontend.detector)
    if wrap_detector is not None:
        detector = wrap_detector(detector, sequence)
    frontend = FrontEnd(SemanticMap.load(map_path), sequence.calibration, cfg.frontend, detector)
    inputs, results = [], []
    for detected in tqdm(
        prefetched(map(frontend.detect, sequence)),
        total=len(sequence),
        desc="front-end",
        unit="frame",
        disable=not progress,
    ):
        frame = detected.frame
        output = frontend.process(detected)
        result = output.result
        results.append(result)
        fix = result if result.localized else None
        odometry = accepted_odometry(output.odometry)
        inputs.append(
            FrameInput(frame.timestamp, frame.imu, frame.accel, frame.ranges, fix, False, odometry)
        )
    return FrontendPass(
        sequence.name,
        sequence.calibration,
        inputs,
        results,
        sequence.groundtruth,
        sequence.groundtruth_at_frames,
    )


def replay(run: FrontendPass, fusion: FusionConfig) -> Replay:
    """Run the configured estimator over the pass's inputs (false fixes injected if set)."""
    estimator = make_estimator(Config(fusion=fusion), run.calibration)
    injector = FalseFixInjector(fusion.false_fixes) if fusion.false_fixes.rate else None
    start = start_frame(fusion.init, run.groundtruth_at_frames)
    estimates = []
    for k, frame in enumerate(run.inputs):
        if start is not None and k == start[0]:
            fix = known_start(frame.timestamp, start[1], fusion.init)
            frame = replace(frame, fix=fix, start=True)
        elif frame.fix is not None and injector is not None:
            frame = replace(frame, fix=injector(frame.fix))
        estimates.append(estimator.process(frame))
    metrics = fused_metrics(estimates, run.groundtruth_at_frames)
    metrics["evaluation"] = estimates_evaluation(estimates, run.groundtruth)
    smoothed, metrics["smoothed_evaluation"] = smoothed_output(estimator, run.groundtruth)
    injected = injector.injected if injector is not None else []
    return Replay(estimates, metrics, injected, smoothed)

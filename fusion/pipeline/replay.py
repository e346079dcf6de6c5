"""The front-end once, the estimator many times: for tuning noise, notebooks and benchmarks.

The fusion settings do not change what the front-end sees, so a sequence's fixes are computed
once (:func:`frontend_pass`) and every estimator configuration is replayed over them
(:func:`replay`) in a fraction of the time of a full run. The front-end runs without the
estimator's predicted pose, as in ``semfuse run --mode semantic``; a live fused run may match a
few more frames because the prediction narrows the candidates. Both are a
:class:`fusion.pipeline.pipeline.Pipeline`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rerun as rr
from tqdm import tqdm

from fusion.config import Config
from fusion.estimator.base import Estimate
from fusion.estimator.config import FusionConfig
from fusion.pipeline.frame_step import FrameStep, Observer
from fusion.pipeline.metrics import RunMetrics, output_trajectory, run_metrics, smoothed_output
from fusion.pipeline.observers import Recording
from fusion.pipeline.pipeline import InputWrapper, Pipeline, make_estimator, make_frontend
from semantic.detect import Detector
from semantic.frontend.measurement import FrameInput, FrameResult
from semantic.frontend.step import FrontendOutput
from semantic.io import SequenceReader, Trajectory
from semantic.mapping.semantic_map import SemanticMap
from semantic.progress import bar_disabled
from semantic.types import Calibration


@dataclass
class FrontendPass:
    """A sequence's sensor data and front-end output, frame by frame (held in memory)."""

    name: str
    calibration: Calibration
    inputs: list[FrameInput]  # fix: the front-end's fix (None where not localized)
    outputs: list[FrontendOutput]
    groundtruth: Trajectory | None
    groundtruth_at_frames: tuple[np.ndarray, np.ndarray] | None  # (N, 4, 4) poses, (N,) valid

    @property
    def results(self) -> list[FrameResult]:
        return [o.result for o in self.outputs]

    @property
    def semantic_metrics(self) -> RunMetrics:
        """The front-end's figures on their own (as a semantic-only run's)."""
        steps = [
            FrameStep(k, None, o, i, i, None)
            for k, (i, o) in enumerate(zip(self.inputs, self.outputs, strict=True))
        ]
        return run_metrics(steps, self.groundtruth, self.groundtruth_at_frames, None)


@dataclass
class Replay:
    """One estimator configuration over a front-end pass."""

    steps: list[FrameStep]
    metrics: RunMetrics  # the fused figures and "evaluation" (None without ground truth)
    injected: list[float]  # times of the false fixes put in place of real ones
    smoothed: Trajectory | None  # iSAM2's revised past poses (None: a filter)

    @property
    def estimates(self) -> list[Estimate]:
        return [s.estimate for s in self.steps if s.estimate is not None]

    @property
    def trajectory(self) -> Trajectory:
        return output_trajectory(self.steps)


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
    frontend, _, _ = make_frontend(sequence, map_path, cfg, wrap_detector)
    steps = list(
        tqdm(
            Pipeline(frontend, None).run(sequence),
            total=len(sequence),
            desc="front-end",
            unit="frame",
            disable=bar_disabled(progress),
        )
    )
    return FrontendPass(
        sequence.name,
        sequence.calibration,
        [s.sensors for s in steps],
        [s.output for s in steps],
        sequence.groundtruth,
        sequence.groundtruth_at_frames,
    )


def replay(
    run: FrontendPass,
    fusion: FusionConfig,
    observers: Sequence[Observer] = (),
    wrappers: Sequence[InputWrapper] = (),
) -> Replay:
    """Run the configured estimator over the pass's inputs, through a harness's ``wrappers``
    of them (:mod:`fusion.pipeline.switches`)."""
    estimator = make_estimator(Config(fusion=fusion), run.calibration)
    pipeline = Pipeline(None, estimator, wrappers, observers)
    steps = list(pipeline.replay(run.inputs, run.outputs))
    smoothed, smoothed_eval = smoothed_output(estimator, run.groundtruth)
    injected = pipeline.injected
    metrics = run_metrics(
        steps,
        run.groundtruth,
        run.groundtruth_at_frames,
        estimator,
        smoothed_eval,
        None if injected is None else len(injected),
    )
    return Replay(steps, metrics, injected or [], smoothed)


def record_replay(
    run: FrontendPass, result: Replay, smap: SemanticMap | None, name: str
) -> rr.RecordingStream:
    """An in-memory recording of one estimator replay over a front-end pass: the map, the
    ground truth, the fused trajectory by status with its uncertainty, the fixes accepted and
    rejected, and the metric series (no camera images: a pass keeps none). Show it inline
    with ``stream.notebook_show()`` or write it with ``stream.save(path)``."""
    camera = run.calibration.camera
    with Recording(
        None, name, camera, smap, run.groundtruth, run.groundtruth_at_frames, camera_view=False
    ) as recording:
        for step in result.steps:
            recording.on_step(step)
    return recording.stream

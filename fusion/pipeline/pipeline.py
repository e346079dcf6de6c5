"""One run's parts, assembled once, and the per-frame loop through them.

Every kind of run is a :class:`Pipeline`: ``semfuse run`` (front-end and estimator, its
result folder and recording as observers), the front-end pass kept for replays (no estimator),
an estimator replayed over such a pass or over synthetic input (no front-end), and the
benchmark's timed runs. A harness changes what the estimator is given by wrappers of its input
(:mod:`fusion.pipeline.switches`); observers see every step as it is made.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, replace
from functools import partial
from pathlib import Path

import numpy as np

from fusion.config import Config
from fusion.estimator.base import Estimate, Estimator
from fusion.pipeline.detectors import class_overlap_warning, detector_for
from fusion.pipeline.frame_step import FrameStep, Observer, sensor_input
from fusion.pipeline.switches import FalseFixInjector
from semantic.detect import Detector
from semantic.errors import InputError
from semantic.frontend.measurement import FrameInput
from semantic.frontend.step import Detected, FrontEnd, FrontendOutput
from semantic.io import SequenceReader
from semantic.io.prefetch import prefetched
from semantic.io.sequence import slice_samples
from semantic.mapping.semantic_map import SemanticMap
from semantic.types import Calibration, Frame

InputWrapper = Callable[[int, FrameInput], FrameInput]


def make_estimator(cfg: Config, calibration: Calibration) -> Estimator:
    if cfg.fusion.estimator == "ekf":
        from fusion.estimator.ekf import EkfEstimator

        return EkfEstimator(calibration, cfg.fusion)
    from fusion.estimator.isam2 import Isam2Estimator

    return Isam2Estimator(calibration, cfg.fusion)


def make_frontend(
    sequence: SequenceReader,
    map_path: Path,
    cfg: Config,
    wrap_detector: Callable[[Detector, SequenceReader], Detector] | None = None,
) -> tuple[FrontEnd, SemanticMap, str | None]:
    """The sequence's detector (``wrap_detector`` may replace it, e.g. by a noisy one around
    it) and the map at ``map_path`` as one front-end, the map, and the warning (also issued)
    when the detector reports (nearly) none of the map's classes."""
    smap = SemanticMap.load(map_path, cfg.frontend.descriptors.kind)
    detector = detector_for(sequence, cfg.frontend.detector)
    if wrap_detector is not None:
        detector = wrap_detector(detector, sequence)
    overlap = class_overlap_warning(
        detector.class_names, cfg.frontend.detector.class_map, list(smap.classes)
    )
    if overlap is not None:
        warnings.warn(f"{map_path}: {overlap}", stacklevel=2)
    try:
        frontend = FrontEnd(smap, sequence.calibration, cfg.frontend, detector)
    except ValueError as exc:  # the one a map can cause: clouds too small for an ICP target
        raise InputError(map_path, f"cannot localize against its clouds ({exc})") from None
    return frontend, smap, overlap


@dataclass
class Pipeline:
    """A front-end (None: its output is given, as in a replay), an estimator (None: the
    front-end's fixes on their own), the wrappers of the estimator's input and the observers."""

    frontend: FrontEnd | None
    estimator: Estimator | None
    wrappers: Sequence[InputWrapper] = ()
    observers: Sequence[Observer] = ()

    @property
    def injected(self) -> list[float] | None:
        """The times of the false fixes injected (None: no injector)."""
        injector = next((w for w in self.wrappers if isinstance(w, FalseFixInjector)), None)
        return None if injector is None else injector.injected

    def track(self, frames: Iterable[Detected]) -> Iterator[FrameStep]:
        """The live loop: each detected frame through the front-end, with the estimate of the
        frame before as its prior, then through the estimator; each step is yielded without
        its images (``frame`` None) for the caller to keep."""
        assert self.frontend is not None, "tracking needs a front-end"
        previous = previous_covariance = None
        for index, item in enumerate(frames):
            predict = None if self.estimator is None else partial(self._predicted, item.frame)
            output = self.frontend.process(item, previous, previous_covariance, predict)
            step = self._step(index, item.frame, output, sensor_input(item.frame, output))
            if step.estimate is not None:
                previous = step.estimate.T_world_camera
                previous_covariance = step.estimate.covariance
            yield replace(step, frame=None)

    def run(self, sequence: SequenceReader) -> Iterator[FrameStep]:
        """:meth:`track` over the sequence, its frames read and detected ahead on the reading
        thread."""
        assert self.frontend is not None, "a sequence needs a front-end"
        return self.track(prefetched(map(self.frontend.detect, sequence)))

    def replay(
        self, inputs: Sequence[FrameInput], outputs: Sequence[FrontendOutput] | None = None
    ) -> Iterator[FrameStep]:
        """The estimator over input already made (a front-end pass's, with its ``outputs``,
        or a synthetic run's)."""
        for index, sensors in enumerate(inputs):
            output = None if outputs is None else outputs[index]
            yield self._step(index, None, output, sensors)

    def _step(
        self, index: int, frame: Frame | None, output: FrontendOutput | None, sensors: FrameInput
    ) -> FrameStep:
        fed, estimate, predictions = sensors, None, ()
        if self.estimator is not None:
            for wrapper in self.wrappers:
                fed = wrapper(index, fed)
            predictions = self._predictions(fed)
            estimate = self.estimator.process(fed)
        step = FrameStep(index, frame, output, sensors, fed, estimate, predictions)
        for observer in self.observers:
            observer.on_step(step)
        return step

    def _predicted(self, frame: Frame) -> tuple[np.ndarray, np.ndarray] | None:
        """The estimator's pose and covariance predicted at ``frame`` from its IMU samples,
        the state unchanged (None: not initialised)."""
        assert self.estimator is not None
        estimate = self.estimator.predict(frame.timestamp, frame.imu)
        if estimate.T_world_camera is None or estimate.covariance is None:
            return None
        return estimate.T_world_camera, estimate.covariance

    def _predictions(self, fed: FrameInput) -> tuple[Estimate, ...]:
        """The estimator's predictions at the colour frames without depth since the frame
        before (made first, from what preceded them)."""
        assert self.estimator is not None
        imu = fed.imu
        return tuple(
            self.estimator.predict(t, None if imu is None else slice_samples(imu, -np.inf, t))
            for t in fed.unpaired_before
        )

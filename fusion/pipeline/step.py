"""The per-frame step every run shares: the front-end's output in, the estimator's answer out.

A live run (``semfuse run``), a front-end pass kept for replays, an estimator replayed over such
a pass and the benchmark's timed pass are this step in a loop (:func:`track`, :func:`replay`);
what they write, record or collect are observers of it (:class:`Observer`).
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, replace
from typing import Protocol

import gtsam
import numpy as np

from fusion.estimator.base import Estimate, Estimator
from fusion.estimator.config import FalseFixes, FusionConfig, InitConfig
from fusion.estimator.gating import known_start
from semantic.errors import ConfigError
from semantic.frontend.measurement import FrameInput, FrameResult, PoseFix
from semantic.frontend.odometry import OdometryStep
from semantic.frontend.step import Detected, FrontEnd, FrontendOutput
from semantic.io.sequence import slice_samples
from semantic.types import Frame


@dataclass(frozen=True)
class FrameStep:
    """One frame through the step.

    ``sensors`` is the estimator's input as the frame and the front-end made it; ``fed`` what
    the estimator was given: the same, or with the known start pose or an injected false fix in
    place of the front-end's. ``frame`` is None in a replay (a pass keeps no images).
    """

    index: int
    frame: Frame | None
    output: FrontendOutput
    sensors: FrameInput
    fed: FrameInput
    estimate: Estimate | None  # None without an estimator (a semantic-only run)
    # the predictions at the colour frames without depth before this one (fed.unpaired_before)
    predictions: tuple[Estimate, ...] = ()

    @property
    def timestamp(self) -> float:
        return self.fed.timestamp

    @property
    def result(self) -> FrameResult:
        return self.output.result

    @property
    def accepted(self) -> bool:
        """The frame's fix was taken: by the estimator, or in a semantic run by being made."""
        if self.estimate is None:
            return self.result.full
        return bool(self.estimate.fix_accepted)

    @property
    def pose(self) -> np.ndarray | None:
        """(4, 4) the run's output T_world_camera for the frame: the estimate, or in a
        semantic run the fix; None when there is none."""
        if self.estimate is not None:
            return self.estimate.T_world_camera
        return self.result.T_world_camera if self.result.full else None


class Observer(Protocol):
    """Told of every step as it is made (result files, recordings, collectors, timers)."""

    def on_step(self, step: FrameStep) -> None: ...


def accepted_odometry(step: OdometryStep | None) -> OdometryStep | None:
    """The step, if the front-end accepted it: what the estimators are given."""
    return step if step is not None and step.accepted else None


def sensor_input(frame: Frame, output: FrontendOutput) -> FrameInput:
    """The estimator's input for a frame: its IMU, accelerometer and range samples, the fix
    (when localized) and the accepted odometry."""
    result = output.result
    fix = result if result.localized else None
    objects = None if result.localized else result.objects
    odometry = accepted_odometry(output.odometry)
    return FrameInput(
        frame.timestamp,
        frame.imu,
        frame.accel,
        frame.ranges,
        fix,
        False,
        odometry,
        objects,
        frame.unpaired_before,
    )


def start_frame(
    init: InitConfig, groundtruth_at_frames: tuple[np.ndarray, np.ndarray] | None
) -> tuple[int, np.ndarray] | None:
    """The frame index and true camera pose to start from, when configured to."""
    if not init.start_from_groundtruth:
        return None
    if groundtruth_at_frames is None or not groundtruth_at_frames[1].any():
        raise ConfigError(
            "config", "fusion.init.start_from_groundtruth", "the sequence has no ground truth"
        )
    first = int(np.argmax(groundtruth_at_frames[1]))
    return first, groundtruth_at_frames[0][first]


class FalseFixInjector:
    """Replaces a share of fixes by the same pose moved by a random offset (a test switch)."""

    def __init__(self, cfg: FalseFixes) -> None:
        self.cfg = cfg
        self.rng = np.random.default_rng(cfg.seed)
        self.injected: list[float] = []

    def __call__(self, fix: PoseFix) -> PoseFix:
        if self.rng.random() >= self.cfg.rate:
            return fix
        axis, direction = self.rng.normal(size=3), self.rng.normal(size=3)
        xi = np.concatenate(
            [
                axis / np.linalg.norm(axis) * np.deg2rad(self.rng.uniform(*self.cfg.angle)),
                direction / np.linalg.norm(direction) * self.rng.uniform(*self.cfg.offset),
            ]
        )
        self.injected.append(fix.timestamp)
        false_pose = gtsam.Pose3(fix.T_world_camera).retract(xi).matrix()
        return replace(fix, T_world_camera=false_pose)


class Fusion:
    """The estimator's half of the step: the known start pose in place of the first fix when
    configured, false fixes injected when configured, then the update. Without an estimator it
    passes the frame's input on unchanged."""

    def __init__(
        self,
        estimator: Estimator | None,
        cfg: FusionConfig,
        groundtruth_at_frames: tuple[np.ndarray, np.ndarray] | None,
    ) -> None:
        self.estimator = estimator
        self.cfg = cfg
        self.start = start_frame(cfg.init, groundtruth_at_frames) if estimator else None
        self.injector = (
            FalseFixInjector(cfg.false_fixes) if estimator and cfg.false_fixes.rate else None
        )

    def __call__(
        self, index: int, fed: FrameInput
    ) -> tuple[FrameInput, Estimate | None, tuple[Estimate, ...]]:
        """What the estimator was given, its answer, and its predictions at the colour frames
        without depth since the frame before (made first, from what preceded them)."""
        if self.estimator is None:
            return fed, None, ()
        imu = fed.imu
        predictions = tuple(
            self.estimator.predict(t, None if imu is None else slice_samples(imu, -np.inf, t))
            for t in fed.unpaired_before
        )
        if self.start is not None and index == self.start[0]:
            fed = replace(fed, fix=known_start(fed.timestamp, self.start[1], self.cfg.init))
            fed = replace(fed, start=True)
        elif fed.fix is not None and self.injector is not None:
            fed = replace(fed, fix=self.injector(fed.fix))
        return fed, self.estimator.process(fed), predictions


def track(
    prepared: Iterable[Detected],
    frontend: FrontEnd,
    fusion: Fusion,
    observers: Sequence[Observer] = (),
) -> Iterator[FrameStep]:
    """The live loop: each prepared frame through the front-end, with the estimate of the
    frame before as its prior, then through ``fusion``; observers see every step as it is
    made, and it is yielded without its images (``frame`` None) for the caller to keep."""
    previous = previous_covariance = None
    for index, item in enumerate(prepared):
        output = frontend.process(item, previous, previous_covariance)
        sensors = sensor_input(item.frame, output)
        fed, estimate, predictions = fusion(index, sensors)
        if estimate is not None:
            previous, previous_covariance = estimate.T_world_camera, estimate.covariance
        step = FrameStep(index, item.frame, output, sensors, fed, estimate, predictions)
        for observer in observers:
            observer.on_step(step)
        yield replace(step, frame=None)


def replay(
    inputs: Sequence[FrameInput],
    outputs: Sequence[FrontendOutput],
    fusion: Fusion,
    observers: Sequence[Observer] = (),
) -> list[FrameStep]:
    """An estimator over a front-end pass already made: the same step, without images."""
    steps = []
    for index, (sensors, output) in enumerate(zip(inputs, outputs, strict=True)):
        fed, estimate, predictions = fusion(index, sensors)
        step = FrameStep(index, None, output, sensors, fed, estimate, predictions)
        for observer in observers:
            observer.on_step(step)
        steps.append(step)
    return steps

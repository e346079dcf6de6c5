"""One frame through a run: what the front-end made of it, what the estimator was given and
what it answered (:class:`FrameStep`), and the observers that are told of every step
(:class:`Observer`). The loop that makes the steps is :class:`fusion.pipeline.pipeline.Pipeline`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from fusion.estimator.base import Estimate
from semantic.frontend.measurement import FrameInput, FrameResult
from semantic.frontend.odometry import OdometryStep
from semantic.frontend.step import FrontendOutput
from semantic.types import Frame


@dataclass(frozen=True)
class FrameStep:
    """One frame through a run.

    ``sensors`` is the estimator's input as the frame and the front-end made it; ``fed`` what
    the estimator was given: the same, or as a harness's wrapper changed it (a known start
    pose, an injected false fix). ``frame`` is None in a replay (a pass keeps no images);
    ``output`` is None for input made without a front-end (a synthetic run's).
    """

    index: int
    frame: Frame | None
    output: FrontendOutput | None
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
        assert self.output is not None, "a step made without a front-end has no result"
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

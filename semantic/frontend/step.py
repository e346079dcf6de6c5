"""The whole per-frame front-end: detector, semantic localizer and depth odometry. No I/O.

Detection needs only the colour image, so it is a step of its own (:meth:`FrontEnd.detect`)
that a runner can do ahead, on the thread that reads frames. Between fixes the last fix,
carried forward by the odometry, is the prior that gates the matcher and seeds ICP, so
tracking does not depend on an estimator running.

Times: ICP measures the camera where the depth image was taken (``Frame.depth_timestamp``),
and a frame's output is for its colour image's time; where the two streams are not
synchronised, the fix is moved over the gap at the odometry's last velocity
(:func:`at_color_time`). A rolling-shutter depth cloud is de-skewed at that velocity too.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import gtsam
import numpy as np

from semantic.detect import Detector
from semantic.frontend.config import FrontendConfig
from semantic.frontend.localizer import LiftedObjects, SemanticLocalizer
from semantic.frontend.measurement import FrameResult, PoseFix
from semantic.frontend.odometry import DepthOdometry, OdometryStep
from semantic.mapping.semantic_map import SemanticMap
from semantic.types import Calibration, Detection, Frame

_GYRO_WINDOW = 0.02  # s: about the colour-depth gap a fix is moved over (13-20 ms on fr1)


@dataclass(frozen=True)
class Detected:
    """A frame with its detector boxes."""

    frame: Frame
    detections: list[Detection]
    seconds: float  # the detector's wall time


@dataclass(frozen=True)
class FrontendOutput:
    """What the front-end says about one frame."""

    detections: list[Detection]
    result: FrameResult  # the semantic fix, or why there is none
    odometry: OdometryStep | None  # motion since the previous frame (None: first, or off)
    detector_seconds: float
    # how much the map's ICP residual model was scaled at run time by this frame (1: as
    # mapped; see semantic.frontend.residual.OnlineScale)
    residual_factor: float = 1.0
    objects: LiftedObjects | None = None  # the frame's lifted objects (None: a replay's)


class FrontEnd:
    """Detections, a fix and the motion since the previous frame, frame by frame."""

    def __init__(
        self,
        smap: SemanticMap,
        calibration: Calibration,
        cfg: FrontendConfig,
        detector: Detector,
    ) -> None:
        self.detector = detector
        self.localizer = SemanticLocalizer(smap, calibration, cfg)
        self._T_body_camera = np.asarray(calibration.T_body_camera, dtype=float)
        self.odometry = (
            DepthOdometry(calibration.camera, calibration.depth_noise, cfg.odometry)
            if cfg.use_odometry
            else None
        )
        self._tracked: np.ndarray | None = None  # (4, 4) the last fix moved on by odometry
        self._depth_time: float | None = None  # the previous frame's depth image time (s)
        self._time: float | None = None  # the previous frame's time (s)

    def detect(self, frame: Frame) -> Detected:
        """The frame's boxes; independent of every other frame, so it may run ahead."""
        started = time.perf_counter()
        detections = self.detector.detect(frame.color, frame.timestamp)
        return Detected(frame, detections, time.perf_counter() - started)

    def process(
        self,
        detected: Detected,
        previous: np.ndarray | None = None,
        previous_covariance: np.ndarray | None = None,
        predict: Callable[[], tuple[np.ndarray, np.ndarray] | None] | None = None,
    ) -> FrontendOutput:
        """The frame's output. ``previous`` (4, 4): the previous frame's T_world_camera as
        estimated (by a filter or smoother), with its (6, 6) covariance if known; without
        one the last fix carried forward frame by frame serves. Moved on by this frame's
        odometry, it is the prior that gates the matcher and seeds ICP. Where the odometry
        does not carry it (a gap, a step it could not follow), ``predict`` gives the
        estimator's prediction at this frame (pose and covariance, None: none), a prior
        carried by the IMU or motion model; without one the estimate unmoved is a prior as
        old as the frames' interval. Frames must come in time order."""
        frame, detections = detected.frame, detected.detections
        base = previous if previous is not None else self._tracked
        odometry = None
        # the estimate unmoved beats none for gating the matcher
        prior, age = previous, 0.0 if self._time is None else frame.timestamp - self._time
        # The odometry's step adds little to the estimate's own uncertainty over one frame.
        cov = previous_covariance if previous is not None else None
        if self.odometry is not None:
            odometry = self.odometry.step(frame.timestamp, frame.depth, color=frame.color)
        if odometry is not None and odometry.accepted and base is not None:
            prior, age = base @ odometry.T_previous_current, 0.0
        elif predict is not None and previous is not None:
            predicted = predict()
            if predicted is not None:
                (prior, cov), age = predicted, 0.0
        span = None if self._depth_time is None else frame.depth_timestamp - self._depth_time
        twist = motion_twist(odometry, span)
        if twist is None:  # a turn the odometry could not follow: the gyroscope's rate
            twist = gyro_twist(frame, self._T_body_camera)
        result = self.localizer.localize(frame, detections, prior, cov, age, twist)
        self._time = frame.timestamp
        if result.localized:
            gap = frame.timestamp - frame.depth_timestamp
            result = at_color_time(result, gap, odometry, span, twist)
        self._depth_time = frame.depth_timestamp
        self._tracked = result.T_world_camera if result.localized else prior
        factor = self.localizer.residual_factor
        lifted = self.localizer.lifted
        return FrontendOutput(detections, result, odometry, detected.seconds, factor, lifted)


def motion_twist(step: OdometryStep | None, span: float | None) -> np.ndarray | None:
    """(6,) the camera's mean motion [rad/s, m/s] in its frame over the odometry ``step``
    that spanned ``span`` s of depth images; None where no accepted step gives it."""
    if step is None or not step.accepted or span is None or span <= 0.0:
        return None
    return step.twist(span)


def gyro_twist(frame: Frame, T_body_camera: np.ndarray) -> np.ndarray | None:
    """(6,) the camera's motion [rad/s, m/s] in its frame from the mean gyroscope rate over
    the frame's last ``_GYRO_WINDOW`` s of samples (the translation is not measured: zero);
    None without gyroscope samples."""
    imu = frame.imu
    if imu is None or not len(imu):
        return None
    recent = imu.t >= imu.t[-1] - _GYRO_WINDOW
    rate = T_body_camera[:3, :3].T @ imu.gyro[recent].mean(axis=0)
    return np.r_[rate, np.zeros(3)]


def at_color_time(
    fix: PoseFix,
    gap: float,
    step: OdometryStep | None,
    span: float | None,
    twist: np.ndarray | None = None,
) -> PoseFix:
    """``fix``, measured at its frame's depth image time, moved ``gap`` s (colour time minus
    depth time) to the colour image's, at the velocity of the odometry ``step`` that spanned
    ``span`` s of depth images before it: T Exp(gap / span Log(T_previous_current)), the
    covariance carried over by the adjoint, plus the step's own share; without an accepted
    step, at ``twist`` (6,) (the gyroscope's, :func:`gyro_twist`). Unchanged when the
    streams are synchronous or neither gives the velocity."""
    measured = motion_twist(step, span)
    twist = measured if measured is not None else twist
    if gap == 0.0 or twist is None:
        return fix
    motion = gtsam.Pose3.Expmap(gap * twist)
    Ad = motion.inverse().AdjointMap()  # a right perturbation before the motion, after it
    covariance = Ad @ fix.covariance @ Ad.T
    if measured is not None and step is not None and span is not None:
        covariance = covariance + (gap / span) ** 2 * step.covariance
    return replace(
        fix,
        T_world_camera=fix.T_world_camera @ motion.matrix(),
        covariance=0.5 * (covariance + covariance.T),
    )

"""The whole per-frame front-end: detector, semantic localizer and depth odometry. No I/O.

Detection needs only the colour image, so it is a step of its own (:meth:`FrontEnd.detect`)
that a runner can do ahead, on the thread that reads frames. Between fixes the last fix,
carried forward by the odometry, is the prior that gates the matcher and seeds ICP, so
tracking does not depend on an estimator running.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from semantic.detect import Detector
from semantic.frontend.config import FrontendConfig
from semantic.frontend.localizer import LiftedObjects, SemanticLocalizer
from semantic.frontend.measurement import FrameResult
from semantic.frontend.odometry import DepthOdometry, OdometryStep
from semantic.mapping.semantic_map import SemanticMap
from semantic.types import Calibration, Detection, Frame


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
        self.odometry = (
            DepthOdometry(calibration.camera, calibration.depth_noise, cfg.odometry)
            if cfg.use_odometry
            else None
        )
        self._tracked: np.ndarray | None = None  # (4, 4) the last fix moved on by odometry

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
    ) -> FrontendOutput:
        """The frame's output. ``previous`` (4, 4): the previous frame's T_world_camera as
        estimated (by a filter or smoother), with its (6, 6) covariance if known; without
        one the last fix carried forward frame by frame serves. Moved on by this frame's
        odometry, it is the prior that gates the matcher and seeds ICP; a chain the odometry
        broke is dropped. Frames must come in time order."""
        frame, detections = detected.frame, detected.detections
        base = previous if previous is not None else self._tracked
        odometry = None
        prior = previous
        if self.odometry is not None:
            odometry = self.odometry.step(frame.timestamp, frame.depth, color=frame.color)
            moved = odometry is not None and odometry.accepted
            prior = base @ odometry.T_previous_current if moved and base is not None else None
            if prior is None and previous is not None:
                prior = previous  # the estimate unmoved beats none for gating the matcher
        # The odometry's step adds little to the estimate's own uncertainty over one frame.
        cov = previous_covariance if prior is not None and previous is not None else None
        result = self.localizer.localize(frame, detections, prior, cov)
        self._tracked = result.T_world_camera if result.localized else prior
        factor = self.localizer.residual_factor
        lifted = self.localizer.lifted
        return FrontendOutput(detections, result, odometry, detected.seconds, factor, lifted)

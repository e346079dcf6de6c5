"""What every estimator gives back per camera frame (it takes a
:class:`semantic.frontend.measurement.FrameInput`), and the skeleton both back-ends share."""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from dataclasses import dataclass, replace
from enum import StrEnum

import numpy as np

from fusion.estimator.config import FusionConfig
from fusion.estimator.gating import (
    FixCorrelation,
    FixGate,
    FixInitializer,
    LostRecovery,
    fix_covariance,
    started_back,
)
from semantic.frontend.measurement import FrameInput, PoseFix
from semantic.types import Calibration, ImuSamples


class Status(StrEnum):
    FUSED = "fused"  # a semantic fix was accepted at or shortly before this frame
    DEAD_RECKONING = "imu_range_only"  # propagating on IMU and rangefinder since the last fix
    NOT_INITIALISED = "not_initialised"  # no trustworthy fix yet: no pose output
    # a colour frame without a depth image: the prediction from the frame before, no measurement
    PREDICTED = "predicted"


@dataclass(frozen=True)
class Estimate:
    """The estimator's answer at one camera frame.

    ``covariance`` is the marginal 6x6 of T_world_camera in GTSAM's [rotation, translation]
    order for a right perturbation. ``fix_accepted`` is None when the frame had no fix.
    ``innovation`` is the fix's squared Mahalanobis distance to the prediction (None: no fix).
    """

    timestamp: float
    status: Status
    T_world_camera: np.ndarray | None  # (4, 4); None while not initialised
    covariance: np.ndarray | None  # (6, 6)
    fix_accepted: bool | None
    innovation: float | None
    update_seconds: float
    event: str = ""  # e.g. "initialised", "re-localized", "reset after numerical failure"


class Estimator(ABC):
    """Fed one FrameInput per camera frame, in time order (:meth:`process`).

    The skeleton of both back-ends (iSAM2 and the EKF): no pose until the initializer
    confirms a fix, then a start from it, caught up on the frames since; then per frame,
    propagation to the frame (IMU or motion model, odometry), the frame's fix gated against
    the prediction, a fresh start where the gate sees a jump (biases kept) or the estimate is
    lost (biases reset), and the rest fused. A back-end supplies the steps.
    """

    def __init__(self, calibration: Calibration, cfg: FusionConfig) -> None:
        self.calibration = calibration
        self.cfg = cfg
        self.T_body_camera = np.asarray(calibration.T_body_camera, dtype=float)
        self.gate = FixGate(cfg.gate)
        self.initializer = FixInitializer(cfg.init)
        self.odometry_rejected = 0  # odometry beyond its gate so far
        self._lost = LostRecovery(cfg)
        self._fix_correlation = FixCorrelation()
        self._last_accepted: float | None = None  # when a fix or an object was last fused
        self._object_seen: dict[int, float] = {}  # landmark: when last fused
        self._range_fused: dict[str, float] = {}  # when a range reading was last fused

    def process(self, frame: FrameInput) -> Estimate:
        """The estimate at the frame. A fix that starts the estimate over counts as accepted:
        the state is now built on it."""
        started = time.perf_counter()
        self._receive(frame)
        if not self.initialised:
            return self._offer(frame, started)
        self._propagate(frame)
        accepted, d2 = None, None
        if frame.fix is not None:
            T_pred, cov_pred = self._predicted_camera(frame.timestamp)
            decision = self.gate.test(
                frame.fix, T_pred, cov_pred, fix_covariance(frame.fix, self.cfg)
            )
            accepted, d2 = decision.accepted, decision.d2
            if decision.relocalize:  # a kidnap, or the estimate was wrong
                self._initialise(frame.fix, frame, relocalized_from=T_pred)
                return self._estimate(frame.timestamp, True, d2, started, "re-localized")
            if not accepted:
                chosen = self._lost.restart_from(frame.fix, frame.timestamp, self._last_accepted)
                if chosen is not None:
                    self._initialise(chosen, frame)
                    return self._estimate(frame.timestamp, True, d2, started, "re-initialised")
        event = self._update(frame, frame.fix if accepted else None)
        return self._estimate(frame.timestamp, accepted, d2, started, event)

    def _offer(self, frame: FrameInput, started: float) -> Estimate:
        """Before the start: the frame to the initializer, and a start once it confirms one."""
        frames = self.initializer.offer(frame)
        if frames is None:
            self._wait(frame)
            rejected = None if frame.fix is None else False
            return Estimate(
                frame.timestamp,
                Status.NOT_INITIALISED,
                None,
                None,
                rejected,
                None,
                time.perf_counter() - started,
            )
        first = frames[0]
        self._initialise(first.fix, first)
        if len(frames) > 1:  # started from a fix some frames back: catch up
            for later in frames[1:]:
                estimate = self.process(later)
            return replace(estimate, event=started_back(first, frame))
        return self._estimate(frame.timestamp, True, None, started, "initialised")

    def _started(self, fix: PoseFix, t: float) -> None:
        """The bookkeeping of every (re)start from ``fix`` at ``t``."""
        self.gate.reset(started=t)
        self._lost.started(t)
        self._fix_correlation.fused(fix)
        self._last_accepted = t

    # -- what a back-end supplies -----------------------------------------------------------

    @property
    @abstractmethod
    def initialised(self) -> bool: ...

    @abstractmethod
    def _receive(self, frame: FrameInput) -> None:
        """Check the frame's sensors against the calibration, and keep what waits for the
        next update."""

    @abstractmethod
    def _wait(self, frame: FrameInput) -> None:
        """A frame before the start: keep only what the start needs of its sensors."""

    @abstractmethod
    def _initialise(
        self, fix: PoseFix, frame: FrameInput, relocalized_from: np.ndarray | None = None
    ) -> None:
        """Start (over) from ``fix`` at ``frame`` (calling :meth:`_started`);
        ``relocalized_from``: the predicted T_world_camera (4, 4) the fix jumped from (the
        biases learnt so far stay: the pose was wrong, not the IMU)."""

    @abstractmethod
    def _propagate(self, frame: FrameInput) -> None:
        """To the frame's time: IMU or motion model, and the frame's odometry."""

    @abstractmethod
    def _predicted_camera(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """T_world_camera (4, 4) and its covariance (6, 6) at ``t``, after propagation."""

    @abstractmethod
    def _update(self, frame: FrameInput, fix: PoseFix | None) -> str:
        """Fuse the accepted ``fix`` (None: rejected or none) or else the frame's objects;
        returns the frame's event ("" for none)."""

    @abstractmethod
    def _estimate(
        self, t: float, accepted: bool | None, d2: float | None, started: float, event: str
    ) -> Estimate:
        """The estimate at ``t`` after the update."""

    @abstractmethod
    def predict(self, t: float, imu: ImuSamples | None) -> Estimate:
        """The pose at ``t`` (after the last frame processed) from the IMU samples ``imu``
        since it, the state left unchanged: status PREDICTED, or NOT_INITIALISED."""

    @abstractmethod
    def smoothed_trajectory(self) -> tuple[np.ndarray, np.ndarray] | None:
        """Times (N,) and camera poses (N, 4, 4) of every estimated frame as revised by later
        data (a smoother's), or None (a filter revises nothing)."""

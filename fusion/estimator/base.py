"""What every estimator gives back per camera frame (it takes a
:class:`semantic.frontend.measurement.FrameInput`), and the interface they share."""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum
from typing import Protocol

import numpy as np

from semantic.frontend.measurement import FrameInput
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


class Estimator(Protocol):
    """Fed one FrameInput per camera frame, in time order."""

    odometry_rejected: int  # odometry steps beyond the gate so far

    def __init__(self, calibration: Calibration, config: object) -> None: ...

    def process(self, frame: FrameInput) -> Estimate: ...

    def predict(self, t: float, imu: ImuSamples | None) -> Estimate:
        """The pose at ``t`` (after the last frame processed) from the IMU samples ``imu``
        since it, the state left unchanged: status PREDICTED, or NOT_INITIALISED."""
        ...

    def smoothed_trajectory(self) -> tuple[np.ndarray, np.ndarray] | None:
        """Times (N,) and camera poses (N, 4, 4) of every estimated frame as revised by later
        data (a smoother's), or None (a filter revises nothing)."""
        ...

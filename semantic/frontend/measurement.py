"""What the front-end says about a frame (a pose fix with its covariance, or why there is none),
and everything an estimator is given per frame."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from semantic.frontend.odometry import OdometryStep
from semantic.types import AccelSamples, ImuSamples, RangeSamples


@dataclass(frozen=True)
class ObjectMatches:
    """Objects of a frame associated with map landmarks from a predicted pose, one row each:
    what an estimator can use when there are too few for a pose of their own."""

    positions: np.ndarray  # (K, 3) lifted centres, camera frame
    covariances: np.ndarray  # (K, 3, 3) their covariances, camera frame
    landmarks: np.ndarray  # (K,) map landmark indices
    landmark_positions: np.ndarray  # (K, 3) world frame
    landmark_covariances: np.ndarray  # (K, 3, 3) world frame

    def __len__(self) -> int:
        return len(self.landmarks)


@dataclass(frozen=True)
class PoseFix:
    """The camera pose in the map from matched objects (refined by ICP when it passed), or,
    with ``source`` "map", from ICP against the map's clouds seeded by a predicted pose alone
    (map-ICP tracking: no object needed, ``correspondences`` empty).

    ``covariance`` is 6x6 in GTSAM's order [rotation, translation] for a right perturbation
    ``T = T_world_camera * Exp(xi)``.
    """

    timestamp: float
    T_world_camera: np.ndarray  # (4, 4)
    covariance: np.ndarray  # (6, 6)
    n_objects: int
    n_inliers: int
    correspondences: np.ndarray  # (K, 2) graph node, map landmark
    T_semantic: np.ndarray  # (4, 4) before ICP
    icp_fitness: float | None
    icp_rmse: float | None
    timings: dict[str, float] = field(default_factory=dict)  # stage -> seconds
    source: str = "objects"  # "objects", "map" (map-ICP tracking) or "start" (a known start)
    # Directions ICP's geometry left at its seed, the prediction, with their covariance
    # inflated: a partial fix an estimator can use, not a localization of its own.
    free_directions: int = 0
    # (6,) std [rotation (rad), position (m)] of the error any fix against this map makes from
    # a correct start (SemanticMap.fix_floor), which successive fixes share: not in
    # ``covariance``, an estimator's floor (None: not measured)
    map_floor: np.ndarray | None = None

    localized = True

    @property
    def full(self) -> bool:
        """The fix holds every direction: a localization on its own."""
        return self.free_directions == 0


@dataclass(frozen=True)
class NotLocalized:
    """No pose for this frame, and the honest reason (too few objects, no consistent set, ...)."""

    timestamp: float
    reason: str
    n_objects: int
    timings: dict[str, float] = field(default_factory=dict)
    objects: ObjectMatches | None = None  # associated from the prior, when there was one

    localized = False
    full = False


FrameResult = PoseFix | NotLocalized


@dataclass(frozen=True)
class FrameInput:
    """Everything that arrived since the previous camera frame, plus this frame's fix."""

    timestamp: float
    imu: ImuSamples | None  # body frame, previous frame < t <= timestamp
    accel: AccelSamples | None  # accelerometer-only sequences (TUM), camera frame
    ranges: RangeSamples | None
    fix: PoseFix | None  # the front-end's fix of this frame (None: not localized)
    start: bool = False  # the fix is a known start pose (a surveyed pad): initialise from it
    odometry: OdometryStep | None = None  # accepted camera motion since the previous frame
    objects: ObjectMatches | None = None  # landmark observations of a frame without a fix
    # s, colour images since the previous frame without a depth image (Frame.unpaired_before)
    unpaired_before: tuple[float, ...] = ()

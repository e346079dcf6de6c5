"""REP 105's odom frame of a fused run: the camera dead-reckoned from the first estimate by
the front-end's RGB-D odometry, so that ``odom -> base_link`` is continuous and ``map -> odom``
carries the corrections (robot_localization's two-filter set-up)."""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np

from semantic.frontend.odometry import OdometryStep
from semantic.geometry import invert


@dataclass(frozen=True)
class OdomPose:
    """The camera's pose in odom (4, 4) at ``t``, and the covariance (6, 6) of the motion since
    the previous one (GTSAM order, right perturbation; None where the odometry broke and the
    estimate's own motion bridged the frame)."""

    t: float
    T_odom_camera: np.ndarray
    step_covariance: np.ndarray | None


# chi-square 0.999 quantile for 6 dof: an odometry step further than this from the estimate's
# motion over its frame, within their uncertainties, is one the estimator gated as well
STEP_GATE = 22.46


class OdomChain:
    """Chains each frame's odometry onto the previous odom pose, from the first estimate
    (odom = map there). A frame whose odometry failed, does not start at the previous frame,
    is less certain in position than the two estimates together, or disagrees with the
    estimate's motion over the frame beyond ``STEP_GATE`` (squared Mahalanobis distance
    under the odometry's covariance plus both estimates': a fix that pulls an uncertain
    estimate far still leaves the odometry in), takes the estimate's motion: the chain never
    breaks, and only such a frame's motion can carry a correction."""

    def __init__(self) -> None:
        self._last: OdomPose | None = None
        self._estimate: tuple[np.ndarray, np.ndarray] | None = None  # the previous frame's

    def step(
        self,
        t: float,
        T_map_camera: np.ndarray | None,
        covariance: np.ndarray | None,
        odometry: OdometryStep | None,
    ) -> OdomPose | None:
        """The frame's odom pose (None until the estimator has a pose); ``covariance`` (6, 6)
        the estimate's (GTSAM order; None: unknown, the odometry is then taken as it is)."""
        if T_map_camera is None:
            return None
        cov = np.full((6, 6), np.nan) if covariance is None else np.asarray(covariance, float)
        last, previous = self._last, self._estimate
        self._estimate = (np.array(T_map_camera, dtype=np.float64), cov)
        if last is None or previous is None:
            self._last = OdomPose(t, self._estimate[0], None)
            return self._last
        moved = invert(previous[0]) @ T_map_camera
        if _agrees(odometry, last.t, moved, previous[1] + cov):
            assert odometry is not None
            T = last.T_odom_camera @ odometry.T_previous_current
            self._last = OdomPose(t, T, np.array(odometry.covariance, dtype=np.float64))
        else:
            self._last = OdomPose(t, last.T_odom_camera @ moved, None)
        return self._last


def _agrees(
    odometry: OdometryStep | None, t_previous: float, moved: np.ndarray, estimates: np.ndarray
) -> bool:
    """The odometry step is usable: accepted, from the previous frame, and within the gate of
    the estimate's motion ``moved`` (4, 4) given the estimates' summed covariance (6, 6)."""
    if odometry is None or not odometry.accepted or odometry.t_previous != t_previous:
        return False
    if not np.isfinite(estimates).all():
        return True
    # a step the geometry barely held (metres of std) says less than the estimates do
    if np.trace(odometry.covariance[3:, 3:]) > np.trace(estimates[3:, 3:]):
        return False
    r = gtsam.Pose3.Logmap(gtsam.Pose3(invert(odometry.T_previous_current) @ moved))
    return float(r @ np.linalg.solve(estimates + odometry.covariance, r)) <= STEP_GATE

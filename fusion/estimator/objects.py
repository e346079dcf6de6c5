"""Single matched objects as measurements of the body pose: a landmark's known map position
seen at its lifted position in the camera frame. One or two of them still constrain the pose
where a frame holds too few objects for a pose fix of its own.

The measurement is the landmark in the body frame, p_b = T_wb^-1 w_L; for a right
perturbation T_wb Exp([dtheta, dt]) it moves by [p_b]x dtheta - dt (GTSAM's
KnownLandmarkFactorPose3 has the same error and Jacobian).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from fusion.estimator.gating import widening_since
from semantic.frontend.measurement import ObjectMatches
from semantic.geometry import invert, skew


@dataclass(frozen=True)
class ObjectObservation:
    """One gated object: the landmark's world position, where the body saw it, and the noise
    of the difference (the lifted centre's and the landmark's, both in the body frame)."""

    landmark: int
    world: np.ndarray  # (3,)
    body: np.ndarray  # (3,) measured position in the body frame
    covariance: np.ndarray  # (3, 3) body frame
    d2: float  # squared Mahalanobis distance to its prediction


def predicted_in_body(T_world_body: np.ndarray, world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A world point (3,) in the body frame (3,) and its (3, 6) Jacobian with respect to the
    body pose's right perturbation [rotation, translation]."""
    p = invert(T_world_body) @ np.append(world, 1.0)
    return p[:3], np.hstack([skew(p[:3]), -np.eye(3)])


def gate_objects(
    objects: ObjectMatches,
    T_world_body: np.ndarray,
    pose_covariance: np.ndarray,
    T_body_camera: np.ndarray,
    chi2: float,
    floor: float = 0.0,
) -> list[ObjectObservation]:
    """The objects within ``chi2`` (3 dof) of their prediction from the body pose (4, 4) with
    covariance (6, 6) [rotation, translation]; each is tested on its own, its noise widened
    by the isotropic std ``floor`` (m)."""
    R_bc, t_bc = T_body_camera[:3, :3], T_body_camera[:3, 3]
    R_bw = T_world_body[:3, :3].T
    accepted = []
    for k in range(len(objects)):
        world = objects.landmark_positions[k]
        body = R_bc @ objects.positions[k] + t_bc
        noise = (
            R_bc @ objects.covariances[k] @ R_bc.T
            + R_bw @ objects.landmark_covariances[k] @ R_bw.T
            + np.eye(3) * floor**2
        )
        predicted, H = predicted_in_body(T_world_body, world)
        r = body - predicted
        S = H @ pose_covariance @ H.T + noise
        d2 = float(r @ np.linalg.solve(S, r))
        if d2 <= chi2:
            accepted.append(
                ObjectObservation(
                    int(objects.landmarks[k]), world, body, 0.5 * (noise + noise.T), d2
                )
            )
    return accepted


def decorrelated(
    observations: list[ObjectObservation], t: float, last_seen: dict[int, float], tau: float
) -> list[ObjectObservation]:
    """The gated observations at time ``t`` with their covariances widened for what they share
    with the same landmark's last fused observation (:func:`correlation_inflation`, time
    ``tau``): the lifted centre of an object seen from nearly the same pose is off the same
    way frame after frame. ``last_seen`` (landmark: time) is updated."""
    out = []
    for obs in observations:
        factor = widening_since(last_seen, obs.landmark, t, tau)
        out.append(replace(obs, covariance=obs.covariance * factor))
    return out

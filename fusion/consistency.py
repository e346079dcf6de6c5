"""Is a reported covariance honest? The normalized estimation error squared (NEES) of the
position and of the rotation, and how often the position's error stays inside its 3-sigma
bound, against ground truth."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fusion.estimator.gating import pose_residual

# An error within 3 sigma on every axis: 0.9973 per axis, 0.992 on all three if independent.
THREE_SIGMA = 3.0


@dataclass(frozen=True)
class Consistency:
    """``nees``: (N,) squared Mahalanobis position errors; ideal mean 3 (3 dof)."""

    nees: np.ndarray
    within_3sigma: np.ndarray  # (N,) bool: every axis' error inside 3 sigma

    @property
    def mean_nees(self) -> float:
        return float(np.mean(self.nees))

    @property
    def within_3sigma_fraction(self) -> float:
        return float(np.mean(self.within_3sigma))


def world_position_covariance(T_world_camera: np.ndarray, covariance: np.ndarray) -> np.ndarray:
    """(N, 3, 3) world-frame covariances of the camera positions, from (N, 4, 4) poses and
    their (N, 6, 6) covariances in GTSAM's [rotation, translation] right-perturbation order
    (the translation block is in the camera frame: rotate it into the world)."""
    R = T_world_camera[:, :3, :3]
    return R @ covariance[:, 3:, 3:] @ np.transpose(R, (0, 2, 1))


def position_consistency(
    T_est: np.ndarray, covariance: np.ndarray, T_true: np.ndarray
) -> Consistency:
    """NEES and 3-sigma coverage of estimated positions (N, 4, 4) with covariances (N, 6, 6)
    against true poses (N, 4, 4)."""
    if not len(T_est):
        raise ValueError("no estimates to check")
    error = T_est[:, :3, 3] - T_true[:, :3, 3]
    P = world_position_covariance(T_est, covariance)
    nees = np.einsum("ni,ni->n", error, np.linalg.solve(P, error[..., None])[..., 0])
    sigma = np.sqrt(np.diagonal(P, axis1=1, axis2=2))
    return Consistency(nees, np.all(np.abs(error) <= THREE_SIGMA * sigma, axis=1))


def rotation_nees(T_est: np.ndarray, covariance: np.ndarray, T_true: np.ndarray) -> np.ndarray:
    """(N,) squared Mahalanobis rotation errors of estimated poses (N, 4, 4) with covariances
    (N, 6, 6) in GTSAM's [rotation, translation] right-perturbation order against true poses
    (N, 4, 4): the error Log(R_est^T R_true), in the estimate's frame as its covariance is;
    ideal mean 3 (3 dof)."""
    if not len(T_est):
        raise ValueError("no estimates to check")
    error = np.array([pose_residual(E, T)[:3] for E, T in zip(T_est, T_true, strict=True)])
    return np.einsum(
        "ni,ni->n", error, np.linalg.solve(covariance[:, :3, :3], error[..., None])[..., 0]
    )

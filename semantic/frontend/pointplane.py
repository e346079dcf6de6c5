"""Weighted point-to-plane Gauss-Newton, shared by ICP against the map and frame-to-frame
odometry: they differ only in how source points find their planes.

The pose is T_target_source; steps are right perturbations ``T @ Exp(xi)`` in GTSAM's Pose3
tangent order [rotation (rad), translation (m)]. Directions the geometry leaves free are not
updated and get a large covariance (solution remapping, Zhang et al., ICRA 2016).
"""

from __future__ import annotations

from collections.abc import Callable

import gtsam
import numpy as np

# Source indices (K,), Jacobians (K, 6) and point-to-plane residuals (K,) of the pairs found
# at a pose within a pair distance; None when there are none.
Pairs = tuple[np.ndarray, np.ndarray, np.ndarray]
Associate = Callable[[np.ndarray, float], Pairs | None]

_CYCLE_TOLERANCE = 0.25  # |step + previous step| below this fraction of |step|: a 2-cycle
_MAD_TO_STD = 1.4826  # median absolute deviation of a unit Gaussian, inverted


def jacobians(p: np.ndarray, m: np.ndarray) -> np.ndarray:
    """(K, 6) d residual / d [omega, v] of n . (R p + t - q) for T @ Exp(xi): [p x m, m] with
    source points ``p`` (K, 3) and their planes' normals in the source frame ``m = R^T n``."""
    J = np.empty((len(p), 6))
    J[:, 0] = p[:, 1] * m[:, 2] - p[:, 2] * m[:, 1]
    J[:, 1] = p[:, 2] * m[:, 0] - p[:, 0] * m[:, 2]
    J[:, 2] = p[:, 0] * m[:, 1] - p[:, 1] * m[:, 0]
    J[:, 3:] = m
    return J


def rotation_scale(src: np.ndarray) -> float:
    """rms range of the (N, 3) source points (m): rotation times it is a displacement
    comparable to a translation."""
    return float(np.sqrt(np.mean(np.sum(src**2, axis=1))))


def _scaled_eigen(
    J: np.ndarray, w: np.ndarray, scale: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Eigen-decomposition of the information H = J^T diag(w) J in units where rotation is
    multiplied by ``scale``.

    Returns eigenvalues (6,) and eigenvectors (6, 6) of D H D, D = diag(1/scale x3, 1 x3)
    as (6,), and the scaled, weighted Jacobians sqrt(w) J D (K, 6).
    """
    D = np.r_[np.full(3, 1.0 / scale), np.ones(3)]
    Js = J * D * np.sqrt(w)[:, None]
    lam, V = np.linalg.eigh(Js.T @ Js)
    return lam, V, D, Js


def constrained_step(
    J: np.ndarray, r: np.ndarray, w: np.ndarray, scale: float, ratio: float
) -> tuple[np.ndarray, float]:
    """Weighted Gauss-Newton step (6,) restricted to the eigen-directions whose information is
    at least ``ratio`` of the largest, so that free ones keep their initial value, and the
    step's Mahalanobis length under the information (standard deviations of the estimate)."""
    lam, V, D, Js = _scaled_eigen(J, w, scale)
    strong = lam >= ratio * lam[-1]
    g = V.T @ (Js.T @ (np.sqrt(w) * r))
    coeff = -g[strong] / lam[strong]
    return D * (V[:, strong] @ coeff), float(np.sqrt(np.sum(lam[strong] * coeff**2)))


def covariance(
    J: np.ndarray,
    w: np.ndarray,
    s2: float,
    scale: float,
    ratio: float,
    degenerate_sigma: float,
    shared: tuple[np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, int]:
    """(6, 6) s2 H^-1 with the free eigen-directions (see :func:`constrained_step`) set to
    ``degenerate_sigma``^2 (m; rotation: m at the rms range), and how many there are.

    ``shared``: (K,) group of each pair and (K,) std (m) of an error all pairs of one group
    share (the target's surface there off as a whole), independent between groups. It adds
    H^-1 (sum_g a_g a_g^T) H^-1, a_g = sum over the group of w_i c_i J_i, in the constrained
    directions: an error common to a group does not average down with its pairs."""
    lam, V, D, Js = _scaled_eigen(J, w, scale)
    strong = lam >= ratio * lam[-1]
    var = np.where(strong, s2 / np.where(strong, lam, 1.0), degenerate_sigma**2)
    cov_s = (V * var) @ V.T
    if shared is not None:
        group, sigma = shared
        # Scaled units: sqrt(w) J D is Js, so w c J D = sqrt(w) c Js.
        A = np.zeros((int(group.max()) + 1, 6))
        np.add.at(A, group, Js * (np.sqrt(w) * sigma)[:, None])
        H_inv = (V[:, strong] / lam[strong]) @ V[:, strong].T
        cov_s = cov_s + H_inv @ (A.T @ A) @ H_inv
    cov = D[:, None] * cov_s * D[None, :]
    return (cov + cov.T) / 2.0, int((~strong).sum())


def cauchy_weights(u: np.ndarray, width: float, core: float = 0.0) -> np.ndarray:
    """(K,) weights of residuals ``u`` (K,) in units of their expected std, in units of their
    robust std (1.4826 x their median absolute value, at least 1): 1 within ``core`` of them,
    beyond it a Cauchy kernel of the excess that halves ``width`` further out. A flat core
    keeps the Gaussian bulk at full weight (down-weighting it drops the few pairs that hold a
    sparse scene's weak directions); a pair on an edge or a mixed pixel centimetres off still
    weighs next to nothing."""
    spread = max(_MAD_TO_STD * float(np.median(np.abs(u))), 1.0)
    excess = np.maximum(np.abs(u) / spread - core, 0.0)
    return 1.0 / (1.0 + (excess / width) ** 2)


def gauss_newton(
    associate: Associate,
    weight: np.ndarray,
    T: np.ndarray,
    distances: tuple[float, ...],
    max_iterations: int,
    convergence: float,
    scale: float,
    ratio: float,
    robust: tuple[float, float] | None = None,
) -> tuple[np.ndarray, int, bool]:
    """Iterate from the (4, 4) pose ``T``: one stage per pair distance, each ending when a step
    is shorter than ``convergence`` standard deviations of the estimate (widened when the
    residuals exceed their weights' model), at most ``max_iterations`` steps over all stages.
    ``weight`` (N,) is 1 / expected residual variance per source point. With ``robust``
    (width, core), the last stage weighs pairs by :func:`cauchy_weights` (iteratively reweighted:
    the first stages, whose residuals are large because the pose is off, stay least squares).

    Returns the pose, the steps taken and whether the last stage converged.
    """
    iterations, converged = 0, False
    for stage, distance in enumerate(distances):
        converged, previous = False, np.zeros(6)
        reweigh = robust is not None and stage == len(distances) - 1
        while iterations < max_iterations and not converged:
            pairs = associate(T, distance)
            if pairs is None:
                break
            iterations += 1
            keep, J, r = pairs
            w = weight[keep]
            if reweigh:
                w = w * cauchy_weights(r * np.sqrt(w), *robust)
            step, length = constrained_step(J, r, w, scale, ratio)
            # Pairs can flip between two sets, each undoing the other's step: stop midway.
            cycling = np.linalg.norm(step + previous) < _CYCLE_TOLERANCE * np.linalg.norm(step)
            if cycling:
                step = step / 2.0
            T = T @ gtsam.Pose3.Expmap(step).matrix()
            spread = max(float(np.sqrt(np.mean(w * r**2))), 1.0)
            converged = bool(cycling or length / spread < convergence)
            previous = step
    return T, iterations, converged

"""ICP against the map from a prior pose, searched over where the prior may be wrong.

ICP captures a seed only within a few centimetres and degrees of the truth. A prior wider than
that (a prediction carried across a gap by a motion model) started from once settles wherever
the nearest basin is, often a wrong one that fits a view of a desk nearly as well as the right
one. So from a wide prior ICP also starts from seeds spread along the directions in which the
prior is wider than ICP captures, and the accepted result of lowest cost wins (the cost counts
every source point, capped at the pair distance, so results from different seeds compare).
No I/O.
"""

from __future__ import annotations

import gtsam
import numpy as np

from semantic.frontend.icp import IcpConfig, IcpResult, IcpTarget, refine
from semantic.frontend.residual import ResidualModel

_STEPS = (1.0, -1.0, 2.0, -2.0)  # seeds at these many std along each wide direction


def wide_directions(
    covariance: np.ndarray, capture_m: float, capture_deg: float, max_directions: int
) -> np.ndarray:
    """(K, 6) tangent steps of one std [rotation (rad), translation (m)] along the principal
    directions of a prior's (6, 6) covariance whose std exceeds the capture (``capture_m``
    and ``capture_deg`` per axis: the directions are those of the covariance scaled by them),
    the widest first and ``max_directions`` at most; (0, 6) when the prior is narrow or its
    covariance unknown."""
    if not np.all(np.isfinite(covariance)):
        return np.zeros((0, 6))
    scale = np.r_[np.full(3, np.deg2rad(capture_deg)), np.full(3, capture_m)]
    scaled = covariance / np.outer(scale, scale)
    eigenvalues, vectors = np.linalg.eigh(0.5 * (scaled + scaled.T))
    wide = np.flatnonzero(eigenvalues > 1.0)[::-1][:max_directions]
    return (vectors[:, wide] * np.sqrt(eigenvalues[wide])).T * scale


def seeds_around(prior: np.ndarray, steps: np.ndarray) -> list[np.ndarray]:
    """(4, 4) poses: ``prior`` and ``prior @ Exp(k * step)`` for each of the (K, 6) ``steps``
    and each k of ``_STEPS`` (right perturbations, as the covariance's)."""
    seeds = [prior]
    for step in steps:
        seeds.extend(prior @ gtsam.Pose3.Expmap(k * step).matrix() for k in _STEPS)
    return seeds


def icp_from_prior(
    cloud: np.ndarray,
    target: IcpTarget,
    prior: np.ndarray,
    prior_covariance: np.ndarray | None,
    residual: ResidualModel,
    icp: IcpConfig,
    capture_m: float,
    capture_deg: float,
    max_directions: int,
) -> IcpResult:
    """ICP of the (N, 3) camera-frame ``cloud`` from the (4, 4) ``prior`` and, when its (6, 6)
    covariance is wider than the capture along some directions, from seeds along them
    (:func:`wide_directions`, :func:`seeds_around`): the accepted result of lowest cost, or
    the prior's own result when none is accepted."""
    steps = (
        np.zeros((0, 6))
        if prior_covariance is None or max_directions == 0
        else wide_directions(prior_covariance, capture_m, capture_deg, max_directions)
    )
    results = [refine(cloud, target, seed, residual, icp) for seed in seeds_around(prior, steps)]
    accepted = [r for r in results if r.accepted]
    return min(accepted, key=lambda r: r.cost) if accepted else results[0]


__all__ = ["icp_from_prior", "seeds_around", "wide_directions"]

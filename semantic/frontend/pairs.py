"""Which landmark pair two matched objects are, when their edge fits several (two chairs and
two desks, a symmetric room): each reading is posed with gravity, then the rangefinder's
height, the prior and the descriptors tell them apart, in that order, each only when it
leaves at least one reading standing. A choice that nothing tells is refused.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import gtsam
import numpy as np
from scipy.stats import chi2

from semantic.frontend.pose import PoseFailure, PoseHypothesis

# A reading agrees with the prior within this squared Mahalanobis distance (0.999, 6 dof).
_PRIOR_CHI2 = float(chi2.ppf(0.999, 6))
# Descriptors decide when the best reading's similarity is this many times the next one's.
_DESCRIPTOR_MARGIN = 2.0


@dataclass(frozen=True)
class PairReading:
    """One landmark pair the two objects may be: candidate indices (2,), their descriptor
    similarities (2,) and the two-object pose it gives (or why none)."""

    candidates: np.ndarray  # (2,) indices into the matcher's candidates
    similarity: np.ndarray  # (2,) in [0, 1]
    pose: PoseHypothesis | PoseFailure


@dataclass(frozen=True)
class PairEvidence:
    """What can tell readings apart besides their poses' own fit."""

    height: float | None = None  # the rangefinder's camera height (m)
    height_sigma: float = 0.03  # its std as a measurement (m)
    prior: np.ndarray | None = None  # (4, 4) predicted T_world_camera
    prior_covariance: np.ndarray | None = None  # (6, 6) [rotation, translation]
    prior_radius: float = 0.6  # without a covariance: the gate on position (m)


def decide_pair(
    readings: list[PairReading], evidence: PairEvidence
) -> tuple[PairReading, str] | PoseFailure:
    """The reading to use and what decided it ("" when it was the only one posed), or why
    none can be chosen."""
    posed = [r for r in readings if isinstance(r.pose, PoseHypothesis)]
    if not posed:
        failed = next((r.pose for r in readings if isinstance(r.pose, PoseFailure)), None)
        return failed or PoseFailure("two objects fit no landmark pair")
    if len(posed) == 1:
        return posed[0], ""
    tests: list[tuple[str, Callable[[PoseHypothesis], bool]]] = []
    if evidence.height is not None:
        tests.append(("the rangefinder's height", lambda h: _height_agrees(h, evidence)))
    if evidence.prior is not None:
        tests.append(("the prior", lambda h: _prior_agrees(h, evidence)))
    for name, agrees in tests:
        kept = [r for r in posed if agrees(r.pose)]
        if kept:  # evidence that every reading contradicts is itself off (beam on an object)
            if len(kept) == 1:
                return kept[0], name
            posed = kept
    score = [float(np.prod(r.similarity)) for r in posed]
    order = np.argsort(score)[::-1]
    best, second = score[order[0]], score[order[1]]
    if best > 0 and best >= _DESCRIPTOR_MARGIN * second:
        return posed[order[0]], "descriptors"
    return PoseFailure(
        f"two objects fit {len(posed)} landmark pairs that height, prior and descriptors do "
        "not tell apart: ambiguous"
    )


def _height_agrees(pose: PoseHypothesis, evidence: PairEvidence) -> bool:
    assert evidence.height is not None
    up = pose.T[2, :3]  # world z in the camera frame: the height's direction there
    spread = np.sqrt(up @ pose.covariance[3:, 3:] @ up + evidence.height_sigma**2)
    return bool(abs(pose.T[2, 3] - evidence.height) <= 3.0 * spread)


def _prior_agrees(pose: PoseHypothesis, evidence: PairEvidence) -> bool:
    assert evidence.prior is not None
    if evidence.prior_covariance is None:
        return bool(np.linalg.norm(pose.T[:3, 3] - evidence.prior[:3, 3]) <= evidence.prior_radius)
    xi = gtsam.Pose3.Logmap(gtsam.Pose3(evidence.prior).between(gtsam.Pose3(pose.T)))
    S = evidence.prior_covariance + pose.covariance
    try:
        return bool(xi @ np.linalg.solve(S, xi) <= _PRIOR_CHI2)
    except np.linalg.LinAlgError:
        return True  # a covariance that tells nothing rules nothing out

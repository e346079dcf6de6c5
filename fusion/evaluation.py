"""Trajectory accuracy against ground truth: ATE, RPE over an interval, and recall.

The definitions follow evo (github.com/MichaelGrupp/evo) so that numbers can be compared with
published results; evo is GPL-3 and is only used by the tests to cross-check, never imported here.

- Association (default): each pose of the trajectory with fewer poses (the estimate on a tie) is
  paired with the other trajectory's pose nearest in time, if within ``max_dt`` seconds; this is
  ``evo.core.sync.associate_trajectories`` with ``SyncMethod.nearest_time``. The pairs are made
  one-to-one: where evo would pair two poses with the same partner, only the closer one is kept.
  With ``interpolate_gap`` set, ground truth is instead interpolated at every estimate time that
  lies between two ground-truth samples at most ``interpolate_gap`` seconds apart.
- ATE: position error ``|p_est - p_gt|`` (evo ``APE``, ``PoseRelation.translation_part``) and
  rotation error, the angle of ``R_gt^T R_est`` (evo ``PoseRelation.rotation_angle_deg``).
  Without alignment the estimate's frame is taken to be the ground truth's (the map frame is the
  world frame); with it, the estimate is first moved by the Umeyama fit of its positions onto the
  ground truth's: SE(3), or Sim(3) with scale correction (evo ``traj.align``, ``-a`` / ``-as``);
  scale correction alone scales the estimate by the Sim(3) fit's scale (evo ``-s``).
- RPE: ``E = (gt_i^-1 gt_j)^-1 (est_i^-1 est_j)`` over evo's consecutive (``all_pairs=False``)
  pairs of associated poses ``delta`` apart, in a unit as evo's ``--delta_unit``: ``f`` frames
  (every ``delta``-th pose), ``m`` metres of the estimate's path (a pose is the next anchor
  once the path since the previous one reaches ``delta``), or ``s`` seconds, evo's path rule
  with time in place of distance (evo 1.38 refuses ``Unit.seconds``); in seconds, pairs
  stretching past ``delta * (1 + rel_tol)`` span a gap in the estimate and are left out.
- Recall: of all ground-truth frames, the fraction whose nearest estimate within ``max_dt`` has a
  position error below each threshold; a frame without an estimate that close is a miss.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict
from scipy.spatial.transform import Rotation, Slerp

from fusion.evo_interface import (
    EVO_REL_TOL,
    POSE_RELATIONS,
    PoseRelation,
    accumulated_pairs,
    angle_pairs_all,
    ape_errors,
    frame_pairs,
    path_pairs_all,
    rpe_error_poses,
    rpe_errors,
    successive_pairs,
)
from fusion.evo_interface import stats as evo_stats
from semantic.errors import SemfuseError
from semantic.geometry import invert, rotation_angle
from semantic.io.trajectory import Trajectory, read_tum_trajectory

MAX_DT = 0.02  # s, largest time difference of two associated poses
THRESHOLDS = (0.10, 0.25)  # m, position errors for recall
REL_TOL = 0.5  # RPE pairs longer than delta * (1 + REL_TOL) straddle a gap and are dropped
# RPE delta in frames, metres of path, degrees or radians of rotation (evo's), or seconds
DeltaUnit = Literal["f", "m", "d", "r", "s"]
DELTA_UNITS: dict[str, str] = {"f": "frames", "m": "m", "d": "deg", "r": "rad", "s": "s"}


class _Record(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class Stats(_Record):
    rmse: float
    mean: float
    median: float
    std: float
    max: float


class EvoStats(Stats):
    """evo's statistics of one pose relation's errors (its own min and sse too)."""

    min: float
    sse: float


class Ate(_Record):
    poses: int
    position_m: Stats
    rotation_deg: Stats
    alignment: list[list[float]] | None = None  # (4, 4) applied to the estimate first
    pose_relation: str = "trans_part"  # of ``errors`` (evo's -r)
    errors: EvoStats | None = None  # results written before evo's relations: none


class Rpe(_Record):
    delta: float
    delta_unit: str  # f (frames), m (metres of path), d / r (rotation), s (seconds)
    pairs: int
    translation_m: Stats
    rotation_deg: Stats
    all_pairs: bool = False
    pose_relation: str = "trans_part"
    errors: EvoStats | None = None


class Recall(_Record):
    frames: int
    with_estimate: int
    thresholds_m: list[float]
    fractions: list[float]


class Evaluation(_Record):
    """:func:`evaluate`'s figures; ``error`` alone when the trajectories could not be
    compared. ``time_offset_s``: the clock offset :func:`evaluate_files` found (None: none)."""

    ate: Ate | None = None
    rpe: Rpe | None = None
    recall: Recall | None = None
    matched: int | None = None
    gt_frames: int | None = None
    aligned: bool | None = None
    scale_corrected: bool | None = None
    time_offset_s: float | None = None
    error: str | None = None

    def to_json(self) -> dict[str, Any]:
        """Plain JSON: absent figures left out (an unaligned ATE has no alignment), the RPE
        and the clock offset null when there is none."""
        out = self.model_dump(mode="json", exclude_none=True)
        if self.error is None:
            out.setdefault("rpe", None)
            out.setdefault("time_offset_s", None)
        return out


class EvaluationError(SemfuseError):
    """Trajectories that cannot be compared: no common times, too few poses, degenerate fit."""


def _nearest(
    t_base: np.ndarray, t_other: np.ndarray, max_dt: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For each of ``t_base`` (N,), the index into sorted ``t_other`` (M,) nearest in time.

    Returns (idx_base, idx_other, dt) of equal length K for the matches within ``max_dt``; an
    exact tie goes to the earlier time, as in ``evo.core.sync.matching_time_indices``.
    """
    if len(t_base) == 0 or len(t_other) == 0:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty, np.zeros(0)
    upper = np.minimum(np.searchsorted(t_other, t_base, side="right"), len(t_other) - 1)
    d_upper = np.abs(t_other[upper] - t_base)
    d_lower = np.where(upper > 0, t_base - t_other[np.maximum(upper - 1, 0)], np.inf)
    take_upper = d_upper < d_lower
    idx = np.where(take_upper, upper, upper - 1)
    dt = np.where(take_upper, d_upper, d_lower)
    keep = dt <= max_dt
    return np.flatnonzero(keep), idx[keep], dt[keep]


def associate_trajectories(
    est: Trajectory, gt: Trajectory, max_dt: float = MAX_DT
) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs (idx_est (K,), idx_gt (K,)) of poses at the same time, in time order.

    Nearest-timestamp association within ``max_dt`` seconds, starting from the trajectory with
    fewer poses (the estimate on a tie), like ``evo.core.sync.associate_trajectories``; a pose
    claimed by two is kept only with the closer one, so the pairs are one-to-one.
    """
    est_is_base = len(est) <= len(gt)
    base, other = (est, gt) if est_is_base else (gt, est)
    idx_base, idx_other, dt = _nearest(base.t, other.t, max_dt)
    order = np.lexsort((idx_base, dt, idx_other))  # by partner, closest (then earliest) first
    first = np.unique(idx_other[order], return_index=True)[1]
    keep = np.sort(order[first])
    idx_base, idx_other = idx_base[keep], idx_other[keep]
    return (idx_base, idx_other) if est_is_base else (idx_other, idx_base)


def _span(traj: Trajectory) -> str:
    return f"{traj.t[0]:.3f}..{traj.t[-1]:.3f} s" if len(traj) else "no poses"


def _matched(
    est: Trajectory, gt: Trajectory, max_dt: float, interpolate_gap: float | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Associated times (K,) (the estimate's) and poses (K, 4, 4) of estimate and ground truth."""
    if interpolate_gap is None:
        i_est, i_gt = associate_trajectories(est, gt, max_dt)
        t, T_est, T_gt = est.t[i_est], est.poses[i_est], gt.poses[i_gt]
        how = f"within {max_dt} s of"
    else:
        T_gt, valid = gt.interpolate(est.t, interpolate_gap)
        t, T_est, T_gt = est.t[valid], est.poses[valid], T_gt[valid]
        how = f"between two samples at most {interpolate_gap} s apart of"
    if len(t) == 0:
        raise EvaluationError(
            f"no estimate pose lies {how} the ground truth "
            f"(estimate {_span(est)}, ground truth {_span(gt)})"
        )
    return t, T_est, T_gt


def align_se3(
    est_positions: np.ndarray, gt_positions: np.ndarray, with_scale: bool = False
) -> np.ndarray:
    """(4, 4) transform ``[[s R, t], [0, 1]]`` best mapping (N, 3) estimate positions onto gt.

    Least squares (Umeyama 1991, as ``evo.core.geometry.umeyama_alignment``); the scale ``s`` is
    1 unless ``with_scale``. Raises EvaluationError when the points are fewer than three or all
    on a line, which leaves the rotation undetermined.
    """
    x = np.asarray(est_positions, dtype=np.float64)
    y = np.asarray(gt_positions, dtype=np.float64)
    mean_x, mean_y = x.mean(axis=0), y.mean(axis=0)
    dx, dy = x - mean_x, y - mean_y
    cov = dy.T @ dx / len(x)
    u, d, vt = np.linalg.svd(cov)
    if len(x) < 3 or d[1] <= 1e-12 * max(d[0], np.finfo(float).tiny):
        raise EvaluationError(
            f"cannot align: the {len(x)} associated estimate positions are not spread in 2-D"
        )
    S = np.eye(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0.0:
        S[2, 2] = -1.0
    R = u @ S @ vt
    s = float(np.sum(d * np.diag(S)) / np.mean(np.sum(dx**2, axis=1))) if with_scale else 1.0
    T = np.eye(4)
    T[:3, :3] = s * R
    T[:3, 3] = mean_y - s * R @ mean_x
    return T


def align_poses(T_est: np.ndarray, T_gt: np.ndarray, rotation_weight: float = 1.0) -> np.ndarray:
    """(4, 4) rigid transform best mapping (N, 4, 4) estimated poses onto ground truth by their
    positions and rotations together: least squares of the position errors plus
    ``rotation_weight`` (m) squared times the chordal rotation errors ||R_gt - R R_est||_F^2,
    in closed form (an SVD). Where the camera hardly moves, as in TUM's fr1/rpy, positions
    alone leave the alignment's rotation undetermined; the rotations fix it."""
    p_est, p_gt = T_est[:, :3, 3], T_gt[:, :3, 3]
    mean_est, mean_gt = p_est.mean(axis=0), p_gt.mean(axis=0)
    M = (p_gt - mean_gt).T @ (p_est - mean_est)
    M = M + rotation_weight**2 * np.einsum("nij,nkj->ik", T_gt[:, :3, :3], T_est[:, :3, :3])
    u, _, vt = np.linalg.svd(M)
    S = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))])
    R = u @ S @ vt
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = mean_gt - R @ mean_est
    return T


def transform_trajectory(traj: Trajectory, T: np.ndarray) -> Trajectory:
    """The trajectory moved by a (4, 4) similarity ``[[s R, t], [0, 1]]``: ``p' = s R p + t``,
    ``R_i' = R R_i``."""
    sR = T[:3, :3]
    R = sR / np.cbrt(np.linalg.det(sR))
    poses = traj.poses.copy()
    poses[:, :3, :3] = R @ traj.poses[:, :3, :3]
    poses[:, :3, 3] = traj.poses[:, :3, 3] @ sR.T + T[:3, 3]
    return Trajectory(traj.t, poses)


def _stats(x: np.ndarray) -> Stats:
    """RMSE, mean, median, std and max of a (N,) error array."""
    every = evo_stats(x)
    return Stats(**{k: every[k] for k in ("rmse", "mean", "median", "std", "max")})


def ate(
    est: Trajectory,
    gt: Trajectory,
    align: bool = False,
    *,
    with_scale: bool = False,
    max_dt: float = MAX_DT,
    interpolate_gap: float | None = None,
    n_to_align: int | None = None,
    align_origin: bool = False,
    relation: PoseRelation = "trans_part",
) -> Ate:
    """Absolute trajectory error of the associated poses: position and rotation statistics,
    and evo's of ``relation``; with ``align`` or ``with_scale`` (fitted to the first
    ``n_to_align`` poses, None: all) or ``align_origin`` (the first poses made to coincide)
    also the (4, 4) similarity applied to the estimate first: the SE(3) fit, the Sim(3) fit
    (both), or the Sim(3) fit's scale alone (``with_scale`` only).
    """
    if align_origin and (align or with_scale):
        raise EvaluationError("align to the origin or by a fit, not both")
    t, T_est, T_gt = _matched(est, gt, max_dt, interpolate_gap)
    T = None
    if align or with_scale:
        n = len(t) if n_to_align is None else n_to_align
        if n < 1:
            raise EvaluationError(f"n_to_align must be at least 1, got {n_to_align}")
        T = align_se3(T_est[:n, :3, 3], T_gt[:n, :3, 3], with_scale)
        if not align:  # the fit's scale alone, about the origin (evo's correct_only_scale)
            T = np.diag([*[np.cbrt(np.linalg.det(T[:3, :3]))] * 3, 1.0])
    elif align_origin:
        T = T_gt[0] @ invert(T_est[0])
    if T is not None:
        T_est = transform_trajectory(Trajectory(t, T_est), T).poses
    pos, rot = pose_errors(T_est, T_gt)
    return Ate(
        poses=len(t),
        position_m=_stats(pos),
        rotation_deg=_stats(rot),
        alignment=None if T is None else T.tolist(),
        pose_relation=relation,
        errors=EvoStats(**evo_stats(ape_errors(T_est, T_gt, relation))),
    )


def rpe_pairs(t: np.ndarray, delta: float, rel_tol: float = REL_TOL) -> np.ndarray:
    """(K, 2) index pairs of the sorted times (N,) about ``delta`` seconds apart.

    Anchors: index 0, then each first index at least ``delta`` after the previous anchor; the
    pairs join successive anchors (evo's consecutive pairs), except those more than
    ``delta * (1 + rel_tol)`` apart.
    """
    if not np.isfinite(delta) or delta <= 0:
        raise EvaluationError(f"RPE delta must be a positive number, got {delta} s")
    anchors = [0] if len(t) else []
    for k in range(1, len(t)):
        if t[k] - t[anchors[-1]] >= delta:
            anchors.append(k)
    pairs = successive_pairs(anchors)
    return pairs[t[pairs[:, 1]] - t[pairs[:, 0]] <= delta * (1.0 + rel_tol)]


def delta_pairs(
    t: np.ndarray,
    T_est: np.ndarray,
    delta: float,
    unit: DeltaUnit,
    rel_tol: float,
    all_pairs: bool = False,
) -> np.ndarray:
    """RPE pairs of associated poses (times (K,), the estimate's poses (K, 4, 4), whose path
    and rotation evo measures) ``delta`` apart in ``unit`` (see the module docstring and
    :mod:`fusion.evo_interface`); ``all_pairs`` as evo's (not in seconds)."""
    if unit not in DELTA_UNITS:
        raise EvaluationError(f"RPE delta unit must be f, m, d, r or s, got {unit!r}")
    if not np.isfinite(delta) or delta <= 0:
        raise EvaluationError(
            f"RPE delta must be a positive number, got {delta} {DELTA_UNITS[unit]}"
        )
    if unit == "s":
        if all_pairs:
            raise EvaluationError("all pairs are by frames, path or angle (f, m, d, r), not s")
        return rpe_pairs(t, delta, rel_tol)
    if unit == "f":
        if delta != int(delta):
            raise EvaluationError(f"RPE delta in frames must be a whole number, got {delta}")
        return frame_pairs(len(t), int(delta), all_pairs)
    if unit == "m":
        if all_pairs:
            return path_pairs_all(T_est[:, :3, 3], delta, EVO_REL_TOL)
        return accumulated_pairs(np.linalg.norm(np.diff(T_est[:, :3, 3], axis=0), axis=1), delta)
    angle = np.deg2rad(delta) if unit == "d" else delta
    if angle > np.pi:
        raise EvaluationError(f"an RPE delta angle is at most 180 deg (pi rad), got {delta}")
    R = T_est[:, :3, :3]
    if all_pairs:
        return angle_pairs_all(R, angle, EVO_REL_TOL)
    steps = rotation_angle(np.swapaxes(R[:-1], 1, 2) @ R[1:])
    return accumulated_pairs(steps, angle)


def _rpe_of(
    t: np.ndarray,
    T_est: np.ndarray,
    T_gt: np.ndarray,
    delta: float,
    unit: DeltaUnit,
    rel_tol: float,
    relation: PoseRelation = "trans_part",
    all_pairs: bool = False,
) -> Rpe | None:
    """RPE of associated times (K,) and poses (K, 4, 4); None when no pair is ``delta`` apart."""
    pairs = delta_pairs(t, T_est, delta, unit, rel_tol, all_pairs)
    if len(pairs) == 0:
        return None
    E = rpe_error_poses(T_est, T_gt, pairs)
    return Rpe(
        delta=float(delta),
        delta_unit=unit,
        all_pairs=all_pairs,
        pairs=len(pairs),
        translation_m=_stats(np.linalg.norm(E[:, :3, 3], axis=1)),
        rotation_deg=_stats(np.rad2deg(rotation_angle(E[:, :3, :3]))),
        pose_relation=relation,
        errors=EvoStats(**evo_stats(rpe_errors(T_est, T_gt, pairs, E, relation))),
    )


def rpe(
    est: Trajectory,
    gt: Trajectory,
    delta: float = 1.0,
    *,
    delta_unit: DeltaUnit = "s",
    rel_tol: float = REL_TOL,
    max_dt: float = MAX_DT,
    interpolate_gap: float | None = None,
    relation: PoseRelation = "trans_part",
    all_pairs: bool = False,
) -> Rpe:
    """Relative pose error over ``delta`` (``delta_unit``: frames, metres, degrees, radians
    or seconds) of the associated poses: statistics of the norm of the translation and the
    angle of the rotation of each error pose ``E``. Unchanged by a rigid motion of the whole
    estimate, so it needs no alignment.
    """
    matched = _matched(est, gt, max_dt, interpolate_gap)
    result = _rpe_of(*matched, delta, delta_unit, rel_tol, relation, all_pairs)
    if result is None:
        raise EvaluationError(
            f"no two associated poses are {delta:g} {DELTA_UNITS[delta_unit]} apart "
            f"(estimate {_span(est)}); use a smaller delta"
        )
    return result


def recall(
    est: Trajectory,
    gt: Trajectory,
    thresholds: Sequence[float] = THRESHOLDS,
    *,
    max_dt: float = MAX_DT,
) -> Recall:
    """Fraction of all ground-truth frames localized within each position threshold (m).

    A frame counts when its nearest estimate within ``max_dt`` seconds is closer than the
    threshold; frames without such an estimate are misses.
    """
    i_gt, i_est, _ = _nearest(gt.t, est.t, max_dt)
    err = np.linalg.norm(est.poses[i_est, :3, 3] - gt.poses[i_gt, :3, 3], axis=1)
    n = len(gt)
    return Recall(
        frames=n,
        with_estimate=len(i_gt),
        thresholds_m=[float(x) for x in thresholds],
        fractions=[float(np.sum(err < x) / n) if n else 0.0 for x in thresholds],
    )


@dataclass(frozen=True)
class EvoOptions:
    """evo's options beyond alignment: ``pose_relation`` of the APE (and of the RPE unless
    ``rpe_relation``), RPE over ``all_pairs``, ``t_offset`` (s) added to the estimate's
    timestamps, the reference cut to ``[t_start, t_end]``, alignment fitted to the first
    ``n_to_align`` poses, or ``align_origin``: the first poses made to coincide."""

    pose_relation: PoseRelation = "trans_part"
    rpe_relation: PoseRelation | None = None
    all_pairs: bool = False
    t_offset: float = 0.0
    t_start: float | None = None
    t_end: float | None = None
    n_to_align: int | None = None
    align_origin: bool = False

    def applied(self, est: Trajectory, gt: Trajectory) -> tuple[Trajectory, Trajectory]:
        """The trajectories with the offset and the time range applied (as evo does)."""
        if not np.isfinite(self.t_offset):
            raise EvaluationError(f"t_offset must be a number, got {self.t_offset}")
        if self.t_offset:
            est = Trajectory(est.t + self.t_offset, est.poses)
        if self.t_start is not None or self.t_end is not None:
            lo = -np.inf if self.t_start is None else self.t_start
            hi = np.inf if self.t_end is None else self.t_end
            if lo > hi:
                raise EvaluationError(f"t_start {lo} is after t_end {hi}")
            keep = (gt.t >= lo) & (gt.t <= hi)
            if not keep.any():
                raise EvaluationError(f"no ground-truth pose between {lo} and {hi} s")
            gt = Trajectory(gt.t[keep], gt.poses[keep])
        return est, gt


def evaluate(
    est: Trajectory,
    gt: Trajectory,
    align: bool = False,
    delta: float = 1.0,
    *,
    delta_unit: DeltaUnit = "s",
    correct_scale: bool = False,
    max_dt: float = MAX_DT,
    interpolate_gap: float | None = None,
    thresholds: Sequence[float] = THRESHOLDS,
    options: EvoOptions | None = None,
) -> Evaluation:
    """ATE, RPE and recall.

    ``align``: SE(3) alignment first, Sim(3) with ``correct_scale``; ``correct_scale`` alone
    corrects the scale only (evo's ``-a``, ``-as``, ``-s``). The RPE is None when no
    associated poses are ``delta`` apart; the recall is of the aligned estimate.
    """
    if not np.isfinite(max_dt) or max_dt < 0:
        raise EvaluationError(f"the association tolerance must be a number >= 0, got {max_dt} s")
    o = options or EvoOptions()
    est, gt = o.applied(est, gt)
    ate_result = ate(
        est,
        gt,
        align,
        with_scale=correct_scale,
        max_dt=max_dt,
        interpolate_gap=interpolate_gap,
        n_to_align=o.n_to_align,
        align_origin=o.align_origin,
        relation=o.pose_relation,
    )
    if ate_result.alignment is not None:
        est = transform_trajectory(est, np.array(ate_result.alignment))
    matched = _matched(est, gt, max_dt, interpolate_gap)
    rpe_result = _rpe_of(
        *matched, delta, delta_unit, REL_TOL, o.rpe_relation or o.pose_relation, o.all_pairs
    )
    return Evaluation(
        ate=ate_result,
        rpe=rpe_result,
        recall=recall(est, gt, thresholds, max_dt=max_dt),
        matched=ate_result.poses,
        gt_frames=len(gt),
        aligned=bool(align),
        scale_corrected=bool(correct_scale),
    )


def time_offset(est: Trajectory, gt: Trajectory, max_lag: float = 2.0) -> float | None:
    """The shift (s) of the estimate's clock against the ground truth's that best lines up
    their speed profiles (speed needs neither alignment nor a common frame): ``est.t - s``
    is ground-truth time. None when it is within the estimate's frame period (association
    absorbs that), or they overlap too little or move too evenly to tell."""
    if len(est) < 3 or len(gt) < 3:
        return None
    period = float(np.median(np.diff(est.t)))
    step = period / 2
    lo, hi = max(est.t[0], gt.t[0]), min(est.t[-1], gt.t[-1])
    max_lag = min(max_lag, (hi - lo) / 4)
    if not step > 0 or max_lag < 2 * step:
        return None
    grid = np.arange(lo, hi, step)

    span = max(1, round(0.25 / step))  # speed over 0.25 s: above an estimate's noise

    def speed(traj: Trajectory, t: np.ndarray) -> np.ndarray:
        p = np.stack([np.interp(t, traj.t, traj.poses[:, i, 3]) for i in range(3)], axis=1)
        return np.linalg.norm(p[span:] - p[:-span], axis=1)

    reference = speed(gt, grid)
    lags = np.arange(-max_lag, max_lag + step / 2, step)
    scores = np.full(len(lags), -np.inf)
    for k, lag in enumerate(lags):
        inside = (grid + lag >= est.t[0]) & (grid + lag <= est.t[-1])
        inside = inside[:-span] & inside[span:]
        if inside.sum() < 10:
            continue
        a, b = reference[inside], speed(est, grid + lag)[inside]
        if a.std() > 0 and b.std() > 0:
            scores[k] = float(np.corrcoef(a, b)[0, 1])
    best = int(np.argmax(scores))
    at_zero = scores[int(np.argmin(np.abs(lags)))]
    # a clear peak only: an even motion correlates about as well at every lag
    if not scores[best] > 0.5 or scores[best] - at_zero < 0.01 or abs(lags[best]) <= period:
        return None
    return float(lags[best])


def _turn_speeds(rotation: Slerp, t: np.ndarray, span: float) -> np.ndarray:
    """(N,) the angle (rad) a trajectory's ``rotation`` (its slerp) turns from each of ``t``
    (N,) to ``span`` s later (every time inside the trajectory)."""
    return np.linalg.norm((rotation(t).inv() * rotation(t + span)).as_rotvec(), axis=1)


def rotation_lag(
    est: Trajectory, gt: Trajectory, max_lag: float = 0.05, span: float = 0.1
) -> float | None:
    """The lag (s, to 1 ms within +-``max_lag``) at which the estimate turns as the ground
    truth did: ``est.t - lag`` is ground-truth time. A camera whose images are stamped late
    (a latency missing from the calibration) shows it as a positive lag. The angles turned
    over ``span`` s are correlated, so no alignment is needed; windows across a gap of more
    than ``span`` in either are left out. None when the correlation is weak (r < 0.8: too
    still or too even a motion to tell) or best at an end of the range."""
    if len(est) < 3 or len(gt) < 3:
        return None
    lags = np.linspace(-max_lag, max_lag, 2 * round(max_lag / 1e-3) + 1)
    t = est.t[(est.t >= gt.t[0] + max_lag + 1e-6) & (est.t + span <= gt.t[-1] - max_lag - 1e-6)]
    t = t[t + span <= est.t[-1]]

    def unbroken(traj: Trajectory, t0: np.ndarray, width: float) -> np.ndarray:
        i, j = np.searchsorted(traj.t, t0, side="right") - 1, np.searchsorted(traj.t, t0 + width)
        widest = [np.diff(traj.t[a : b + 1]).max(initial=0.0) for a, b in zip(i, j, strict=True)]
        return np.array(widest) <= span

    t = t[unbroken(est, t, span) & unbroken(gt, t - max_lag, span + 2 * max_lag)]
    if len(t) < 10:
        return None
    turned = _turn_speeds(Slerp(est.t, Rotation.from_matrix(est.poses[:, :3, :3])), t, span)
    if turned.std() < 1e-3:  # rad: a turn that hardly varies lines up at every lag
        return None
    truth = Slerp(gt.t, Rotation.from_matrix(gt.poses[:, :3, :3]))
    scores = np.array(
        [np.corrcoef(turned, _turn_speeds(truth, t - lag, span))[0, 1] for lag in lags]
    )
    best = int(np.nanargmax(scores)) if np.isfinite(scores).any() else 0
    if not scores[best] >= 0.8 or best in (0, len(lags) - 1):
        return None
    return round(float(lags[best]), 3)


def time_offset_warning(result: Evaluation) -> str | None:
    """The warning an evaluation with a clock offset deserves (None: it has none)."""
    offset = result.time_offset_s
    if offset is None:
        return None
    return (
        f"the estimate's timestamps seem {offset:+.3f} s off the ground truth's, more than a "
        "frame period: the errors compare poses of different moments (shift its timestamps)"
    )


def evaluate_files(
    gt_path: Path,
    est_path: Path,
    align: bool = False,
    delta: float = 1.0,
    *,
    delta_unit: DeltaUnit = "s",
    correct_scale: bool = False,
    max_dt: float = MAX_DT,
    interpolate_gap: float | None = None,
    thresholds: Sequence[float] = THRESHOLDS,
    options: EvoOptions | None = None,
) -> Evaluation:
    """``evaluate`` of two TUM trajectory files, the reference first (as evo takes them),
    with the clock offset it finds (see ``time_offset``).

    Raises InputError (naming file and line) for an unreadable file and EvaluationError naming
    both files when they cannot be compared.
    """
    gt = read_tum_trajectory(Path(gt_path))
    est = read_tum_trajectory(Path(est_path))
    try:
        result = evaluate(
            est,
            gt,
            align,
            delta,
            delta_unit=delta_unit,
            correct_scale=correct_scale,
            max_dt=max_dt,
            interpolate_gap=interpolate_gap,
            thresholds=thresholds,
            options=options,
        )
        shifted = (options or EvoOptions()).applied(est, gt)
    except EvaluationError as exc:
        raise EvaluationError(f"{est_path} vs ground truth {gt_path}: {exc}") from exc
    return result.model_copy(update={"time_offset_s": time_offset(*shifted)})


def ape_series(
    est: Trajectory,
    gt: Trajectory,
    result: Evaluation,
    max_dt: float = MAX_DT,
    options: EvoOptions | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The (K,) times and APE errors behind an evaluation (its relation, after its
    alignment): what an evo result zip holds."""
    o = options or EvoOptions()
    est, gt = o.applied(est, gt)
    assert result.ate is not None
    if result.ate.alignment is not None:
        est = transform_trajectory(est, np.array(result.ate.alignment))
    t, T_est, T_gt = _matched(est, gt, max_dt, None)
    return t, ape_errors(T_est, T_gt, o.pose_relation)


def format_report(result: Evaluation) -> str:
    """A short plain-text table of an evaluation."""
    assert result.ate is not None and result.recall is not None
    head = f"{'':22}" + "".join(f"{k:>9}" for k in ("rmse", "mean", "median", "std", "max"))
    lines = [
        f"matched {result.matched} poses of {result.gt_frames} ground-truth frames"
        + ", "
        + _alignment_text(bool(result.aligned), bool(result.scale_corrected)),
        head,
    ]

    def row(label: str, stats: Stats | None) -> str:
        assert stats is not None
        return f"{label:22}" + "".join(
            f"{getattr(stats, k):9.4f}" for k in ("rmse", "mean", "median", "std", "max")
        )

    lines += [
        row("ATE position [m]", result.ate.position_m),
        row("ATE rotation [deg]", result.ate.rotation_deg),
    ]
    relation = result.ate.pose_relation
    if relation != "trans_part":  # trans_part is the position row
        name = f"APE {relation} [{POSE_RELATIONS[relation][1]}]"
        lines.append(row(name, result.ate.errors))
    r = result.rpe
    if r is None:
        lines.append("RPE: no associated poses far enough apart for the delta")
    else:
        unit = DELTA_UNITS[r.delta_unit]
        lines += [
            row(f"RPE {r.delta:g} {unit} trans [m]", r.translation_m),
            row(f"RPE {r.delta:g} {unit} rot [deg]", r.rotation_deg),
        ]
        if r.pose_relation != "trans_part":
            name = f"RPE {r.delta:g} {unit} {r.pose_relation} "
            lines.append(row(name + f"[{POSE_RELATIONS[r.pose_relation][1]}]", r.errors))
        lines.append(f"RPE pairs: {r.pairs}" + (" (all pairs)" if r.all_pairs else ""))
    rec = result.recall
    lines.append(
        "recall: "
        + ", ".join(
            f"{f:.1%} within {x:g} m" for x, f in zip(rec.thresholds_m, rec.fractions, strict=True)
        )
        + f" (of {rec.frames} frames, {rec.with_estimate} with an estimate)"
    )
    return "\n".join(lines)


def _alignment_text(aligned: bool, scale_corrected: bool) -> str:
    if aligned:
        return "estimate aligned (Sim(3))" if scale_corrected else "estimate aligned (SE(3))"
    return "estimate scale-corrected" if scale_corrected else "not aligned"


def pose_errors(T_est: np.ndarray, T_gt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position error (N,) in m and rotation error (N,) in deg of (N, 4, 4) pose pairs."""
    pos = np.linalg.norm(T_est[:, :3, 3] - T_gt[:, :3, 3], axis=1)
    rot = np.rad2deg(rotation_angle(np.swapaxes(T_gt[:, :3, :3], 1, 2) @ T_est[:, :3, :3]))
    return pos, rot


def fix_metrics(
    T_fix: np.ndarray,
    T_gt: np.ndarray,
    n_frames: int,
    wrong_position: float = 0.25,
    wrong_rotation_deg: float = 10.0,
) -> dict[str, float]:
    """Semantic-fix quality: localized fraction, error statistics, fraction of wrong fixes.

    ``T_fix`` and ``T_gt`` are (N, 4, 4) for the N localized frames that have ground truth;
    ``n_frames`` counts all frames with ground truth.
    """
    out: dict[str, float] = {
        "frames": n_frames,
        "localized": len(T_fix),
        "localized_fraction": len(T_fix) / n_frames if n_frames else 0.0,
    }
    if len(T_fix) == 0:
        return out
    pos, rot = pose_errors(T_fix, T_gt)
    wrong = (pos > wrong_position) | (rot > wrong_rotation_deg)
    good_pos, good_rot = pos[~wrong], rot[~wrong]
    out.update(
        position_median_m=float(np.median(pos)),
        position_rmse_m=float(np.sqrt(np.mean(pos**2))),
        rotation_median_deg=float(np.median(rot)),
        rotation_rmse_deg=float(np.sqrt(np.mean(rot**2))),
        wrong_fixes=int(wrong.sum()),
        wrong_fix_fraction=float(wrong.mean()),
        wrong_fix_fraction_of_frames=float(wrong.sum() / n_frames),
    )
    if len(good_pos):
        out.update(
            correct_position_rmse_m=float(np.sqrt(np.mean(good_pos**2))),
            correct_rotation_rmse_deg=float(np.sqrt(np.mean(good_rot**2))),
        )
    return out

"""A run's figures, built once from its steps, typed, and written as ``metrics.json``.

The same :func:`run_metrics` serves a live run, a replay and the benchmarks; readers of a result
folder get the same :class:`RunMetrics` back (:meth:`RunMetrics.from_json`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict

from fusion.config import ReaderConfig
from fusion.estimator.base import Estimator
from fusion.evaluation import (
    Evaluation,
    EvaluationError,
    associate_trajectories,
    evaluate,
    fix_metrics,
    pose_errors,
)
from fusion.pipeline.frame_step import FrameStep
from semantic.io import Trajectory


class _Record(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class FixQuality(_Record):
    """The front-end's fixes against ground truth (:func:`fusion.evaluation.fix_metrics`)."""

    frames: int
    localized: int
    localized_fraction: float
    position_median_m: float | None = None
    position_rmse_m: float | None = None
    rotation_median_deg: float | None = None
    rotation_rmse_deg: float | None = None
    wrong_fixes: int | None = None
    wrong_fix_fraction: float | None = None
    wrong_fix_fraction_of_frames: float | None = None
    correct_position_rmse_m: float | None = None
    correct_rotation_rmse_deg: float | None = None


class Timing(_Record):
    median: float
    p95: float
    max: float | None = None


class FrameLoop(_Record):
    seconds: float
    frames_per_second: float | None

    @classmethod
    def of(cls, frames: int, seconds: float) -> FrameLoop:
        """``frames`` done in ``seconds`` of wall time."""
        return cls(seconds=seconds, frames_per_second=frames / seconds if seconds > 0 else None)


class FusedQuality(_Record):
    """The estimator's output: status counts, events, update time, errors against truth."""

    frames: int
    status: dict[str, int]
    events: list[str]
    update_ms: Timing | None = None
    fixes_accepted: int
    fixes_rejected: int
    frames_with_estimate: int | None = None
    frames_with_groundtruth: int | None = None
    position_rmse_m: float | None = None
    position_median_m: float | None = None
    position_max_m: float | None = None
    rotation_rmse_deg: float | None = None
    false_fixes_injected: int | None = None

    @property
    def estimated_share(self) -> float:
        """The share of the estimator's frames that have an estimate."""
        return (self.frames_with_estimate or 0) / max(self.frames, 1)


class ResidualRescale(_Record):
    """The map's ICP residual model scaled at run time (the sequence's depth noisier than
    the map's model said): by ``factor`` in all, first from the frame at ``since`` (s)."""

    factor: float
    since: float


class RunMetrics(_Record):
    frames: int
    localized: int  # full fixes
    partial: int = 0  # fixes holding only some directions (the rest the prediction's)
    semantic: FixQuality | None = None  # with ground truth
    timing_ms: dict[str, Timing]
    not_localized_reasons: dict[str, int]
    frame_loop: FrameLoop | None = None  # a live run's
    evaluation: Evaluation | None = None
    smoothed_evaluation: Evaluation | None = None
    fused: FusedQuality | None = None  # with an estimator
    residual_rescale: ResidualRescale | None = None  # when the residual model was scaled

    def to_json(self) -> dict[str, Any]:
        """The metrics.json content: absent figures left out, the evaluations null."""
        out = self.model_dump(mode="json", exclude_none=True)
        for key in ("evaluation", "smoothed_evaluation"):
            out.setdefault(key, None)
        return out

    @classmethod
    def from_json(cls, data: Any) -> RunMetrics:
        return cls.model_validate(data)


def trajectory(rows: Sequence[tuple[float, np.ndarray]]) -> Trajectory:
    """A trajectory of (time, (4, 4) pose) rows."""
    return Trajectory(
        np.array([t for t, _ in rows]), np.array([T for _, T in rows]).reshape(-1, 4, 4)
    )


def output_trajectory(steps: Sequence[FrameStep]) -> Trajectory:
    """The run's output: every estimated frame, colour frames without depth included (fused),
    or every fix (semantic)."""
    predicted = [(p.timestamp, p.T_world_camera) for s in steps for p in s.predictions]
    poses = [(s.timestamp, s.pose) for s in steps] + predicted
    return trajectory(sorted(((t, T) for t, T in poses if T is not None), key=lambda r: r[0]))


# s: the ground truth is interpolated at the estimate's times between samples at most this far
# apart (the readers' default gap)
GROUNDTRUTH_GAP: float = ReaderConfig.model_fields["groundtruth_max_gap"].default


def trajectory_evaluation(est: Trajectory, groundtruth: Trajectory | None) -> Evaluation | None:
    """ATE, RPE(1 s) and recall of an estimated trajectory against the ground truth: taken
    at the estimate's times where its samples bracket them (frames at capture times, before
    their stamps, fall between the samples of a ground truth taken at the stamps), else, for
    a ground truth too sparse to interpolate at more of them, the nearest within 20 ms
    (evo's association)."""
    if groundtruth is None or len(est) < 2:
        return None
    _, bracketed = groundtruth.interpolate(est.t, GROUNDTRUTH_GAP)
    nearest, _ = associate_trajectories(est, groundtruth)
    gap = GROUNDTRUTH_GAP if bracketed.sum() >= len(nearest) else None
    try:
        return evaluate(est, groundtruth, interpolate_gap=gap)
    except EvaluationError as exc:
        return Evaluation(error=str(exc))


def smoothed_output(
    estimator: Estimator | None, groundtruth: Trajectory | None
) -> tuple[Trajectory | None, Evaluation | None]:
    """The smoothed trajectory of an estimator that revises past poses (iSAM2; None for a
    filter), and its evaluation."""
    smoothed = estimator.smoothed_trajectory() if estimator is not None else None
    if smoothed is None:
        return None, None
    traj = Trajectory(*smoothed)
    return traj, trajectory_evaluation(traj, groundtruth)


def _timing(seconds: Sequence[float], with_max: bool = False) -> Timing:
    ms = 1e3 * np.asarray(seconds, dtype=np.float64)
    return Timing(
        median=float(np.median(ms)),
        p95=float(np.percentile(ms, 95)),
        max=float(ms.max()) if with_max else None,
    )


def _fix_quality(
    steps: Sequence[FrameStep], gt: tuple[np.ndarray, np.ndarray] | None
) -> FixQuality | None:
    if gt is None or not steps:
        return None
    poses, valid = gt
    idx = [s.index for s in steps if valid[s.index]]
    fixes = [k for k in idx if steps[k].result.full]
    T_fix = np.array([steps[k].result.T_world_camera for k in fixes]).reshape(-1, 4, 4)
    return FixQuality(**fix_metrics(T_fix, poses[fixes], len(idx)))


def _stage_times(steps: Sequence[FrameStep]) -> dict[str, Timing]:
    stages: dict[str, list[float]] = {}
    for s in steps:
        for stage, seconds in s.result.timings.items():
            stages.setdefault(stage, []).append(seconds)
    out = {stage: _timing(v) for stage, v in stages.items()}
    if steps:
        out["frontend_total"] = _timing([sum(s.result.timings.values()) for s in steps])
    return out


def _reasons(steps: Sequence[FrameStep]) -> dict[str, int]:
    reasons: dict[str, int] = {}
    for s in steps:
        if not s.result.localized:
            key = s.result.reason.split(" (")[0].split(":")[0]
            reasons[key] = reasons.get(key, 0) + 1
    return reasons


def _fused_quality(
    steps: Sequence[FrameStep], gt: tuple[np.ndarray, np.ndarray] | None, injected: int | None
) -> FusedQuality:
    estimates = [s.estimate for s in steps if s.estimate is not None]
    status = [e.status.value for e in estimates]
    status += [p.status.value for s in steps for p in s.predictions]
    accepted = [e.fix_accepted for e in estimates if e.fix_accepted is not None]
    figures: dict[str, Any] = {
        "frames": len(estimates),
        "status": {s: status.count(s) for s in sorted(set(status))},
        "events": [f"{e.timestamp:.3f} {e.event}" for e in estimates if e.event],
        "update_ms": _timing([e.update_seconds for e in estimates], True) if estimates else None,
        "fixes_accepted": int(sum(accepted)),
        "fixes_rejected": int(len(accepted) - sum(accepted)),
        "false_fixes_injected": injected,
    }
    if gt is not None:
        poses, valid = gt
        idx = [s.index for s in steps if valid[s.index] and s.pose is not None]
        figures["frames_with_estimate"] = len(idx)
        figures["frames_with_groundtruth"] = int(valid.sum())
        if idx:
            pos, rot = pose_errors(np.array([steps[k].pose for k in idx]), poses[idx])
            figures.update(
                position_rmse_m=float(np.sqrt(np.mean(pos**2))),
                position_median_m=float(np.median(pos)),
                position_max_m=float(pos.max()),
                rotation_rmse_deg=float(np.sqrt(np.mean(rot**2))),
            )
    return FusedQuality(**figures)


def _residual_rescale(steps: Sequence[FrameStep]) -> ResidualRescale | None:
    rescaled = [s for s in steps if s.output.residual_factor != 1.0]
    if not rescaled:
        return None
    return ResidualRescale(factor=rescaled[-1].output.residual_factor, since=rescaled[0].timestamp)


def run_metrics(
    steps: Sequence[FrameStep],
    groundtruth: Trajectory | None,
    groundtruth_at_frames: tuple[np.ndarray, np.ndarray] | None,
    estimator: Estimator | None,
    smoothed_evaluation: Evaluation | None = None,
    injected: int | None = None,
    frame_loop: FrameLoop | None = None,
) -> RunMetrics:
    """Every figure of a run from its steps, in frame order (index k is frame k)."""
    return RunMetrics(
        frames=len(steps),
        localized=sum(s.result.full for s in steps),
        partial=sum(s.result.localized and not s.result.full for s in steps),
        semantic=_fix_quality(steps, groundtruth_at_frames),
        timing_ms=_stage_times(steps),
        not_localized_reasons=_reasons(steps),
        frame_loop=frame_loop,
        evaluation=trajectory_evaluation(output_trajectory(steps), groundtruth),
        smoothed_evaluation=smoothed_evaluation,
        fused=_fused_quality(steps, groundtruth_at_frames, injected) if estimator else None,
        residual_rescale=_residual_rescale(steps),
    )

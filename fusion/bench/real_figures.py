"""The real-data section's figures, typed: fr1/rpy's split and its turn splits (the
front-end's and each estimator's figures, the targets and whether they are met), fr3/cabinet.

results.json's ``real`` is a dump of :class:`RealSection`; :mod:`fusion.bench.real` measures
the figures, :mod:`fusion.bench.real_report` renders them.
"""

from __future__ import annotations

import numpy as np

from fusion.bench.record import Record, Skipped
from fusion.pipeline.metrics import RunMetrics


class RpyTargets(Record):
    """The issue's targets on the fr1/rpy split (shares of frames, metres, degrees, frames per
    second, MB per 10 minutes of sequence; the last absent in results before it)."""

    frontend_localized_min: float
    frontend_wrong_max: float
    frontend_median_m_max: float
    frontend_median_deg_max: float
    fused_ate_m_max: float
    fused_rotation_deg_max: float
    frames_per_second_min: float
    recording_mb_per_10_min_max: float | None = None


TARGETS = RpyTargets(
    frontend_localized_min=0.75,
    frontend_wrong_max=0.01,
    frontend_median_m_max=0.03,
    frontend_median_deg_max=2.0,
    fused_ate_m_max=0.05,
    fused_rotation_deg_max=2.0,
    frames_per_second_min=30.0,
    recording_mb_per_10_min_max=1000.0,
)


class TurnTargets(Record):
    """What the fast-motion issue asks of the turn splits (metres, degrees, share of fixes)."""

    fast_fused_rotation_deg_max: float
    fast_fused_ate_m_max: float
    slow_frontend_wrong_max: float
    slow_fused_rotation_deg_max: float
    slow_fused_ate_m_max: float
    # the fused rotation's mean NEES on the fast split within these (3 ideal; absent in
    # results before it)
    fast_rotation_nees_range: tuple[float, float] | None = None


TURN_TARGETS = TurnTargets(
    fast_fused_rotation_deg_max=2.0,
    fast_fused_ate_m_max=0.03,
    slow_frontend_wrong_max=0.01,
    slow_fused_rotation_deg_max=2.0,
    slow_fused_ate_m_max=0.03,
    fast_rotation_nees_range=(0.5, 6.0),
)


def _frame_rates(runs: list[RunMetrics]) -> tuple[float | None, list[float]]:
    """The median all-in frame rate over repeated runs, and each run's."""
    loops = [m.frame_loop for m in runs if m.frame_loop is not None]
    rates = [loop.frames_per_second for loop in loops if loop.frames_per_second is not None]
    return (float(np.median(rates)) if rates else None), rates


class FrontendFigures(Record):
    """The front-end alone on a localized sequence: ``localized`` and ``wrong`` (more than 25
    cm or 10 deg off) as shares of its frames, ``wrong_of_fixes`` of its fixes (turn splits
    only); errors of its fixes against ground truth; ``stages_ms``: each stage's median time;
    all-in frames per second, the median over repeated runs and each run's (absent in results
    before them)."""

    frames: int
    localized: float
    wrong: float | None = None
    median_m: float | None = None
    median_deg: float | None = None
    rmse_m: float | None = None
    rmse_deg: float | None = None
    not_localized_reasons: dict[str, int]
    stages_ms: dict[str, float]
    frames_per_second: float | None = None
    frames_per_second_runs: list[float] | None = None
    wrong_of_fixes: float | None = None

    @classmethod
    def of(cls, runs: list[RunMetrics]) -> FrontendFigures:
        """The first run's figures (the runs are deterministic), the frame rate of all."""
        metrics = runs[0]
        sem = metrics.semantic
        rate, rates = _frame_rates(runs)
        return cls(
            frames=metrics.frames,
            localized=sem.localized_fraction if sem is not None else 0.0,
            wrong=sem.wrong_fix_fraction_of_frames if sem is not None else None,
            median_m=sem.position_median_m if sem is not None else None,
            median_deg=sem.rotation_median_deg if sem is not None else None,
            rmse_m=sem.position_rmse_m if sem is not None else None,
            rmse_deg=sem.rotation_rmse_deg if sem is not None else None,
            not_localized_reasons=metrics.not_localized_reasons,
            stages_ms={k: v.median for k, v in metrics.timing_ms.items()},
            frames_per_second=rate,
            frames_per_second_runs=rates,
        )


class FusedFigures(Record):
    """An estimator fusing the front-end's fixes: ``coverage``, the share of frames with an
    estimate; ``estimate_after_init``: one for every frame after initialisation; ATE (RMSE,
    m and deg) and medians against ground truth, online and smoothed (iSAM2 only); frame
    status counts; ``update_ms``: the update's median time; all-in frames per second as for
    :class:`FrontendFigures`; ``color_frames_with_pose``: the share of the colour frames with
    a pose from the first on, and ``rotation_nees`` the mean NEES of the rotation (3 ideal)
    over the frames with ground truth (turn splits only)."""

    coverage: float
    estimate_after_init: bool
    ate_m: float | None = None
    median_m: float | None = None
    rotation_deg: float | None = None
    rotation_median_deg: float | None = None
    status: dict[str, int]
    fixes_rejected: int
    update_ms: float | None = None
    frames_per_second: float | None = None
    frames_per_second_runs: list[float] | None = None
    smoothed_ate_m: float | None = None
    smoothed_median_m: float | None = None
    smoothed_rotation_deg: float | None = None
    color_frames_with_pose: float | None = None
    rotation_nees: float | None = None

    @classmethod
    def of(cls, runs: list[RunMetrics]) -> FusedFigures:
        """The first run's figures (the runs are deterministic), the frame rate of all."""
        metrics = runs[0]
        fused = metrics.fused
        assert fused is not None  # a fused run's
        ate = metrics.evaluation.ate if metrics.evaluation is not None else None
        smoothed = metrics.smoothed_evaluation.ate if metrics.smoothed_evaluation else None
        after_init = fused.frames - fused.status.get("not_initialised", 0)
        rate, rates = _frame_rates(runs)
        return cls(
            coverage=fused.estimated_share,
            estimate_after_init=fused.frames_with_estimate == after_init,
            ate_m=ate.position_m.rmse if ate is not None else None,
            median_m=ate.position_m.median if ate is not None else None,
            rotation_deg=ate.rotation_deg.rmse if ate is not None else None,
            rotation_median_deg=ate.rotation_deg.median if ate is not None else None,
            status=fused.status,
            fixes_rejected=fused.fixes_rejected,
            update_ms=fused.update_ms.median if fused.update_ms is not None else None,
            frames_per_second=rate,
            frames_per_second_runs=rates,
            smoothed_ate_m=smoothed.position_m.rmse if smoothed is not None else None,
            smoothed_median_m=smoothed.position_m.median if smoothed is not None else None,
            smoothed_rotation_deg=smoothed.rotation_deg.rmse if smoothed is not None else None,
        )

    def within(self, ate_m_max: float, rotation_deg_max: float) -> bool:
        """Its ATE and rotation error at most these (m, deg)."""
        return self.rotation_deg <= rotation_deg_max and self.ate_m <= ate_m_max


class RpySplit(Record):
    """fr1/rpy mapped from its first 60 % (``mapping_frames``) and localized over the rest:
    the map's landmarks and ICP ``residual_model`` (scale on the Kinect's depth noise, floor
    m, and the share of it shared per 1 m cube: absent in results before it), then the
    front-end and both estimators; ``recording_mb_per_10_min``: each run's run.rrd per 10
    minutes of sequence (absent in results before it)."""

    mapping_frames: int
    landmarks: int
    landmark_classes: list[str]
    residual_model: list[float]
    frontend: FrontendFigures
    isam2: FusedFigures
    ekf: FusedFigures
    recording_mb_per_10_min: dict[str, float] | None = None
    targets: RpyTargets

    @property
    def residual_terms(self) -> tuple[float, float, float]:
        """(scale, floor m, shared) of the residual model, the shared term 0 where absent."""
        scale, floor, shared = (*self.residual_model, 0.0)[:3]
        return scale, floor, shared

    @property
    def targets_met(self) -> dict[str, bool]:
        """Each target of the split, met or not."""
        fe, isam2, ekf, t = self.frontend, self.isam2, self.ekf, self.targets
        rate = min(r.frames_per_second for r in (fe, isam2, ekf))
        sizes = self.recording_mb_per_10_min
        size_max = t.recording_mb_per_10_min_max
        return {
            "front-end localized": fe.localized >= t.frontend_localized_min,
            "front-end wrong fixes": fe.wrong <= t.frontend_wrong_max,
            "front-end median": fe.median_m <= t.frontend_median_m_max
            and fe.median_deg <= t.frontend_median_deg_max,
            "iSAM2 estimate every frame after initialisation": isam2.estimate_after_init,
            "iSAM2 ATE and rotation": isam2.within(t.fused_ate_m_max, t.fused_rotation_deg_max),
            "iSAM2 better than the front-end (RMSE and median)": isam2.ate_m < fe.rmse_m
            and isam2.median_m < fe.median_m,
            "iSAM2 better than the EKF": isam2.ate_m < ekf.ate_m,
            "all-in frame rate (default run, recording on)": rate >= t.frames_per_second_min,
            "recording under 1 GB per 10 minutes": (
                max(sizes.values()) if sizes is not None else float("inf")
            )
            <= (1000.0 if size_max is None else size_max),
        }


class TurnRate(Record):
    """The camera's turn rate over one side of a turn split (deg/s)."""

    median: float
    p90: float


class TurnSplit(Record):
    """One turn split: its map's landmarks, the front-end and both estimators on its
    localized frames, and the turn rates of its map's and localized frames."""

    landmarks: int
    frontend: FrontendFigures
    isam2: FusedFigures
    ekf: FusedFigures
    map_turn_deg_s: TurnRate
    localized_turn_deg_s: TurnRate


class TurnSplits(Record):
    """fr1/rpy's fastest-turning ``fraction`` of frames localized against a map of the rest
    (fast), and its slowest against a map of the rest (slow)."""

    fast: TurnSplit
    slow: TurnSplit
    fraction: float
    targets: TurnTargets

    @property
    def targets_met(self) -> dict[str, bool]:
        """Each target of the fast-motion issue, met or not."""
        t, fast, slow = self.targets, self.fast, self.slow
        fused = [f for split in (fast, slow) for f in (split.isam2, split.ekf)]
        wrong = slow.frontend.wrong_of_fixes
        met = {
            "fast turns localized: iSAM2 rotation and position": fast.isam2.within(
                t.fast_fused_ate_m_max, t.fast_fused_rotation_deg_max
            ),
            "map of fast views: front-end wrong fixes": wrong is not None
            and wrong <= t.slow_frontend_wrong_max,
            "map of fast views: iSAM2 rotation and position": slow.isam2.within(
                t.slow_fused_ate_m_max, t.slow_fused_rotation_deg_max
            ),
            "a pose for every paired frame after initialisation": all(
                f.estimate_after_init for f in fused
            ),
        }
        # results before these were measured have none
        if fast.isam2.color_frames_with_pose is not None:
            met["a pose for every colour frame after initialisation"] = all(
                f.color_frames_with_pose >= 1.0 for f in fused
            )
        nees, bounds = fast.isam2.rotation_nees, t.fast_rotation_nees_range
        if nees is not None and bounds is not None:
            lo, hi = bounds
            met[f"fast turns localized: iSAM2 rotation NEES in {lo:g}-{hi:g}"] = lo <= nees <= hi
        return met


class Cabinet(Record):
    """fr3/cabinet's odd keyframes localized against a map of its even ones: the map's
    landmark classes, frames and how many were localized, why the others were not."""

    landmarks: list[str]
    frames: int
    localized: int
    not_localized_reasons: dict[str, int]
    note: str


class RealSection(Record):
    """The real-data section: fr1/rpy's split, its turn splits (absent in results before
    them) and fr3/cabinet, each skipped where its data is absent; or all of it skipped."""

    rpy: RpySplit | Skipped | None = None
    turns: TurnSplits | Skipped | None = None
    cabinet: Cabinet | Skipped | None = None
    skipped: str | None = None

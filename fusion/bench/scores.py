"""One run's figures per estimator, and their median and range over seeds.

Shared by the accuracy, live and worlds sections: a run's :class:`RunScores` (ATE, RPE,
recall, start delay, covariance consistency), summarised over seeds into an
:class:`EstimatorSummary` of :class:`Spread` cells.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Self

import numpy as np
from pydantic import Field

from fusion.bench.record import Record
from fusion.evaluation import THRESHOLDS, Evaluation
from fusion.pipeline.metrics import Timing


class Spread(Record):
    """Median and min-max of one figure over ``n`` runs (min, max and n absent: one share)."""

    median: float
    min: float | None = None
    max: float | None = None
    n: int | None = None

    @classmethod
    def of(cls, values: Sequence[float]) -> Spread:
        return cls(
            median=float(np.median(values)),
            min=float(np.min(values)),
            max=float(np.max(values)),
            n=len(values),
        )

    def cell(self, scale: float = 1.0, digits: int = 2) -> str:
        """'median [min-max]', scaled (e.g. 100: m to cm); the median alone for one run."""
        med = scale * self.median
        if self.n in (None, 1) or self.min is None or self.max is None:
            return f"{med:.{digits}f}"
        return f"{med:.{digits}f} [{scale * self.min:.{digits}f}-{scale * self.max:.{digits}f}]"


def cell(spread: Spread | None, scale: float = 1.0, digits: int = 2) -> str:
    """A table cell of a summarised figure: '-' where it was never measured."""
    return "-" if spread is None else spread.cell(scale, digits)


class RunScores(Record):
    """One estimator's figures on one run (None: not measured for this estimator or run).

    ``recall``: the share of frames within each threshold (keys: metres, e.g. "0.1");
    ``localized`` and ``wrong_fix_rate``: the front-end's shares (semantic only, or a live
    run's localized frames); ``init_s``: the first estimate's delay after the first frame;
    ``nees`` and ``within_3sigma``: mean position NEES and share of frames inside 3 sigma;
    ``with_estimate``: the share of frames with an estimate after the first; ``update_ms``:
    the estimator's update time."""

    ate_m: float | None = None
    ate_deg: float | None = None
    rpe_m: float | None = None
    rpe_deg: float | None = None
    recall: dict[str, float] | None = None
    localized: float | None = None
    wrong_fix_rate: float | None = None
    init_s: float | None = None
    nees: float | None = None
    within_3sigma: float | None = None
    with_estimate: float | None = None
    update_ms: Timing | None = None

    @classmethod
    def of_errors(cls, pos: np.ndarray, rot: np.ndarray, **figures: object) -> Self:
        """ATE as the RMSE of per-pose position (N,) m and rotation (N,) deg errors."""
        return cls(
            ate_m=float(np.sqrt(np.mean(pos**2))),
            ate_deg=float(np.sqrt(np.mean(rot**2))),
            **figures,
        )

    @classmethod
    def of(cls, evaluation: Evaluation | None) -> RunScores:
        """The trajectory figures of an evaluation (none where there is nothing to score)."""
        if evaluation is None or evaluation.ate is None or evaluation.recall is None:
            return cls()
        rpe, recall = evaluation.rpe, evaluation.recall
        return cls(
            ate_m=evaluation.ate.position_m.rmse,
            ate_deg=evaluation.ate.rotation_deg.rmse,
            rpe_m=rpe.translation_m.rmse if rpe is not None else None,
            rpe_deg=rpe.rotation_deg.rmse if rpe is not None else None,
            recall=dict(
                zip((f"{x:g}" for x in recall.thresholds_m), recall.fractions, strict=True)
            ),
        )


class LiveScores(RunScores):
    """A live run's figures, read from its result folder: ``localized_frames`` and
    ``partial_frames`` count frames (localized by the front-end, and of them by a partial
    fix); ``samples``: (seconds since the first frame, status, position error m, position
    1-sigma m) about once a second."""

    localized_frames: int | None = None
    partial_frames: int | None = None
    samples: list[tuple[float, str, float, float]] | None = None


class EstimatorSummary(Record):
    """Median and range over seeds of each of one estimator's figures (absent: never
    measured in any run)."""

    ate_m: Spread | None = None
    ate_deg: Spread | None = None
    rpe_m: Spread | None = None
    rpe_deg: Spread | None = None
    localized: Spread | None = None
    wrong_fix_rate: Spread | None = None
    init_s: Spread | None = None
    nees: Spread | None = None
    within_3sigma: Spread | None = None
    recall_10cm: Spread | None = Field(None, alias="recall_0.1")
    recall_25cm: Spread | None = Field(None, alias="recall_0.25")
    with_estimate: Spread | None = None

    @property
    def share(self) -> Spread | None:
        """The localized share (front-end) or else the share of frames with an estimate."""
        return self.localized or self.with_estimate


_SPREAD_FIGURES = (
    "ate_m",
    "ate_deg",
    "rpe_m",
    "rpe_deg",
    "localized",
    "wrong_fix_rate",
    "init_s",
    "nees",
    "within_3sigma",
)
# The evaluation's recall thresholds (m) as EstimatorSummary's fields, checked at import.
_RECALLS = {f"{x:g}": f"recall_{round(100 * x)}cm" for x in THRESHOLDS}
assert set(_RECALLS.values()) <= set(EstimatorSummary.model_fields), _RECALLS


def summarise(runs: Sequence[dict[str, RunScores]]) -> dict[str, EstimatorSummary]:
    """Median and min-max over seeds of every figure, per estimator (each run keyed by
    estimator name, as the first run names them)."""
    out: dict[str, EstimatorSummary] = {}
    for name in runs[0]:
        scores = [r[name] for r in runs]
        fields: dict[str, Spread] = {}
        for key in _SPREAD_FIGURES:
            values = [v for s in scores if (v := getattr(s, key)) is not None]
            if values:
                fields[key] = Spread.of(values)
        recalls = [s.recall for s in scores if s.recall]
        for threshold, field in _RECALLS.items():
            values = [rc[threshold] for rc in recalls if threshold in rc]
            if values:
                fields[field] = Spread.of(values)
        shares = [s.with_estimate for s in scores if s.with_estimate is not None]
        if shares:
            fields["with_estimate"] = Spread(median=float(np.median(shares)))
        out[name] = EstimatorSummary(**fields)
    return out

"""The objective of a trial: replay its fusion settings over the passes and score each replay.

A sequence scores ``ATE RMSE + rpe_weight * RPE(1 s) translation RMSE`` in metres; one the
estimator gives no usable evaluation for (never initialised, too short for the RPE interval)
scores :data:`PENALTY_M`, and an exception fails the trial with its message.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from fusion.estimator.config import FusionConfig
from fusion.pipeline.replay import FrontendPass, Replay, replay

PENALTY_M = 100.0  # objective of a sequence without a usable estimate: worse than any indoor error


@dataclass
class SequenceScore:
    """One sequence of a trial."""

    sequence: str
    objective: float  # ATE + rpe_weight * RPE, or PENALTY_M (m)
    ate: float | None  # ATE position RMSE (m)
    rpe: float | None  # RPE(1 s) translation RMSE (m)
    note: str = ""  # why the sequence was penalised


def score_replay(name: str, run: Replay, rpe_weight: float) -> SequenceScore:
    """The objective of one replay; a penalty (with the reason) when it cannot be evaluated."""
    evaluation = run.metrics.evaluation
    if evaluation is None:
        poses = sum(e.T_world_camera is not None for e in run.estimates)
        return _penalty(name, f"{poses} poses estimated (the estimator did not initialise)")
    if evaluation.ate is None:
        return _penalty(name, evaluation.error or "not evaluated")
    if evaluation.rpe is None:
        return _penalty(name, "estimate shorter than the RPE interval")
    ate = evaluation.ate.position_m.rmse
    rpe = evaluation.rpe.translation_m.rmse
    objective = ate + rpe_weight * rpe
    if not math.isfinite(objective):
        return _penalty(name, "non-finite error")
    return SequenceScore(name, objective, ate, rpe)


def _penalty(name: str, note: str) -> SequenceScore:
    return SequenceScore(name, PENALTY_M, None, None, note)


@dataclass
class TrialOutcome:
    """What evaluating one trial gave: the sequences done, and whether it stopped early."""

    scores: list[SequenceScore] = field(default_factory=list)
    pruned: bool = False
    error: str | None = None

    @property
    def running_means(self) -> list[float]:
        objectives = np.array([s.objective for s in self.scores])
        return list(np.cumsum(objectives) / np.arange(1, len(objectives) + 1))


StopRule = Callable[[int, list[float]], bool]  # (step, running means so far) -> stop now


def evaluate_trial(
    passes: list[FrontendPass], fusion: FusionConfig, rpe_weight: float, stop: StopRule
) -> TrialOutcome:
    """Replay ``fusion`` over the passes in order, asking ``stop`` after each; never raises."""
    outcome = TrialOutcome()
    try:
        for step, run in enumerate(passes):
            outcome.scores.append(score_replay(run.name, replay(run, fusion), rpe_weight))
            if stop(step, outcome.running_means):
                outcome.pruned = True
                break
    except Exception as exc:  # any failure is the trial's, not the study's
        outcome.error = error_text(exc)
    return outcome


def error_text(exc: BaseException) -> str:
    """How a trial's failure is recorded: the exception's type and its message."""
    return f"{type(exc).__name__}: {exc}"

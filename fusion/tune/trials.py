"""The ask-and-tell steps both drivers share: a trial's settings, its outcome told, progress."""

from __future__ import annotations

from dataclasses import asdict

import optuna
from optuna.trial import Trial, TrialState
from tqdm import tqdm

from fusion.estimator.config import FusionConfig
from fusion.tune.objective import TrialOutcome, error_text
from fusion.tune.space import SearchSpace


def ask(
    study: optuna.Study, space: SearchSpace, base: FusionConfig
) -> tuple[Trial, FusionConfig | TrialOutcome]:
    """A new trial and its settings, or the failed outcome when they are not valid."""
    trial = study.ask()
    try:
        return trial, space.suggest(trial, base)
    except Exception as exc:  # e.g. a resumed study whose space has changed
        return trial, TrialOutcome(error=error_text(exc))


def tell(study: optuna.Study, trial: Trial, outcome: TrialOutcome, bar: tqdm) -> None:
    """Record the outcome's scores on the trial, finish it and advance the progress bar."""
    trial.set_user_attr("sequences", [asdict(s) for s in outcome.scores])
    if outcome.error is not None:
        trial.set_user_attr("error", outcome.error)
        study.tell(trial, state=TrialState.FAIL)
    elif outcome.pruned:
        study.tell(trial, state=TrialState.PRUNED)  # its value: the last reported running mean
    else:
        study.tell(trial, outcome.running_means[-1])
    completed = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    if completed:
        best = min(t.value for t in completed if t.value is not None)
        bar.set_postfix(best=f"{best:.4g} m")
    bar.update()

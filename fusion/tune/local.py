"""The local driver: trials one after another in this process, pruned by Optuna itself.

A trial's sequences are evaluated in order and its running mean objective is reported after
each (``trial.report`` / ``trial.should_prune`` with the study's ``MedianPruner``). With the
seeded TPE sampler a local run is reproducible.
"""

from __future__ import annotations

import optuna
from optuna.trial import Trial
from tqdm import tqdm

from fusion.pipeline.replay import FrontendPass
from fusion.tune.objective import StopRule, TrialOutcome, evaluate_trial
from fusion.tune.options import TuneOptions
from fusion.tune.trials import ask, tell


def run_local(
    study: optuna.Study, passes: list[FrontendPass], options: TuneOptions, bar: tqdm
) -> None:
    """Run ``options.trials`` trials of ``study`` over the passes."""
    for _ in range(options.trials):
        trial, fusion = ask(study, options.space, options.config.fusion)
        if isinstance(fusion, TrialOutcome):
            outcome = fusion
        else:
            outcome = evaluate_trial(passes, fusion, options.rpe_weight, _report_and_prune(trial))
        tell(study, trial, outcome, bar)


def _report_and_prune(trial: Trial) -> StopRule:
    def stop(step: int, running: list[float]) -> bool:
        trial.report(running[-1], step)
        return trial.should_prune()

    return stop

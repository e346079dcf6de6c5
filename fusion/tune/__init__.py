"""Search of the fusion noise settings with Optuna, over a set of sequences (``semfuse tune``).

The front-end runs once per sequence (:mod:`~fusion.tune.sequences`); each trial replays the
estimator with sampled ``fusion.*`` settings (:mod:`~fusion.tune.space`) over every pass and
scores it (:mod:`~fusion.tune.objective`): the mean over sequences of
``ATE RMSE + rpe_weight * RPE(1 s) translation RMSE`` in metres. Trials run in this process
(:mod:`~fusion.tune.local`) or as Ray tasks (:mod:`~fusion.tune.ray`), as
:class:`~fusion.tune.options.TuneOptions` says; :mod:`~fusion.tune.report` writes the table and
the best configuration.

Pruning (``pruning`` in the search space, Optuna's median rule): a trial's sequences are
evaluated one after another and the running mean objective is compared, after each sequence,
with the median of the completed trials at the same step.
"""

from fusion.tune.objective import (
    PENALTY_M,
    SequenceScore,
    TrialOutcome,
    evaluate_trial,
    score_replay,
)
from fusion.tune.options import TuneOptions
from fusion.tune.ray import StopAbove
from fusion.tune.report import (
    TrialRecord,
    TuneResult,
    best_config_text,
    format_table,
    write_results,
)
from fusion.tune.run import tune, tune_passes
from fusion.tune.sequences import frontend_passes, sequence_pairs
from fusion.tune.space import DEFAULT_SPACE, Parameter, Pruning, SearchSpace, load_space

__all__ = [
    "DEFAULT_SPACE",
    "PENALTY_M",
    "Parameter",
    "Pruning",
    "SearchSpace",
    "SequenceScore",
    "StopAbove",
    "TrialOutcome",
    "TrialRecord",
    "TuneOptions",
    "TuneResult",
    "best_config_text",
    "evaluate_trial",
    "format_table",
    "frontend_passes",
    "load_space",
    "score_replay",
    "sequence_pairs",
    "tune",
    "tune_passes",
    "write_results",
]

"""The two entry points: the front-end passes then the search, or the search over given passes.

The study minimises the mean objective over the sequences with a seeded TPE sampler and the
space's pruner; trial 0 is the given configuration (its values that lie in the search space),
so the table shows what tuning gained.
"""

from __future__ import annotations

from pathlib import Path

import optuna
from tqdm import tqdm

from fusion.pipeline.replay import FrontendPass
from fusion.tune.local import run_local
from fusion.tune.options import TuneOptions
from fusion.tune.ray import run_ray
from fusion.tune.report import TuneResult
from fusion.tune.sequences import frontend_passes
from semantic.errors import ConfigError, SemfuseError
from semantic.progress import bar_disabled

STUDY_NAME = "semfuse-tune"  # the study's name in a persistent storage (resumed when it exists)


def tune(sequences: list[tuple[Path, Path]], options: TuneOptions) -> TuneResult:
    """Run the front-end over each (sequence, map) once, then search (see :func:`tune_passes`)."""
    passes = frontend_passes(sequences, options.config, options.progress)
    return tune_passes(passes, options)


def tune_passes(passes: list[FrontendPass], options: TuneOptions) -> TuneResult:
    """Search ``options.space`` around ``options.config.fusion`` over the passes.

    Locally (:mod:`fusion.tune.local`), or as Ray tasks (:mod:`fusion.tune.ray`) when
    ``options.ray_address`` is set.
    """
    if not passes:
        raise SemfuseError("tuning needs at least one sequence")
    from sqlalchemy.exc import SQLAlchemyError

    try:
        study = optuna.create_study(
            storage=options.storage,
            study_name=STUDY_NAME,
            load_if_exists=True,
            direction="minimize",
            sampler=optuna.samplers.TPESampler(seed=options.seed),
            pruner=options.space.pruning.pruner(),
        )
    except (SQLAlchemyError, ValueError, OSError) as exc:  # the database's own words, first line
        reason = str(getattr(exc, "orig", None) or exc).splitlines()[0]
        message = f"cannot open {options.storage}: {reason}"
        raise ConfigError("--storage", "storage", message) from None
    baseline = options.space.baseline(options.config.fusion)
    if baseline:
        study.enqueue_trial(baseline, skip_if_exists=True)
    driver = run_local if options.ray_address is None else run_ray
    bar = tqdm(
        total=options.trials, desc="trials", unit="trial", disable=bar_disabled(options.progress)
    )
    with bar:
        driver(study, passes, options, bar)
    return TuneResult.from_study(study, options, [p.name for p in passes])

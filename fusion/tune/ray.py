"""The Ray driver: one trial per Ray task, up to the cluster's CPU count in flight (ask/tell).

Ray is imported only here, when a run asks for it: it is an optional dependency (the ``ray``
extra). The workers import this module, so semfuse must be installed on every node.

A task cannot ask the study, so it gets the medians of the trials completed when it was
dispatched (:meth:`~fusion.tune.space.Pruning.thresholds`) and stops at the first sequence
where its best running mean exceeds them; the driver then reports its values and tells it
pruned. Trials in flight together do not see each other, so a Ray run prunes a little later
than a local one and is not reproducible (the sampler's suggestions depend on the order in
which tasks finish).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import optuna
from optuna.trial import Trial
from tqdm import tqdm

from fusion.estimator.config import FusionConfig
from fusion.pipeline.replay import FrontendPass
from fusion.tune.objective import TrialOutcome, error_text, evaluate_trial
from fusion.tune.options import TuneOptions
from fusion.tune.trials import ask, tell
from semantic.errors import SemfuseError


@dataclass
class StopAbove:
    """The stop rule of a Ray task: best running mean above the step's threshold."""

    thresholds: list[float | None]

    def __call__(self, step: int, running: list[float]) -> bool:
        limit = self.thresholds[step]
        return limit is not None and min(running) > limit


def remote_trial(
    fusion: FusionConfig, rpe_weight: float, stop: StopAbove, *passes: FrontendPass
) -> TrialOutcome:
    """The body of a Ray task: one trial over the passes."""
    # Ray resolves the passes' object refs (top-level arguments) before the call.
    return evaluate_trial(list(passes), fusion, rpe_weight, stop)


def run_ray(
    study: optuna.Study, passes: list[FrontendPass], options: TuneOptions, bar: tqdm
) -> None:
    """Run ``options.trials`` trials of ``study`` as Ray tasks at ``options.ray_address``."""
    try:
        import ray
    except ImportError:
        raise SemfuseError("--ray needs Ray: pip install 'semfuse[ray]'") from None
    address = options.ray_address
    started = not ray.is_initialized()
    if started:
        try:
            ray.init(address=address)
        except ConnectionError as exc:
            raise SemfuseError(f"cannot connect to Ray at {address!r}: {exc}") from None
    try:
        refs = [ray.put(run) for run in passes]  # shipped once, shared by every task
        task = ray.remote(num_cpus=1)(remote_trial)
        slots = max(1, int(ray.cluster_resources().get("CPU", 1)))
        pending: dict[Any, Trial] = {}
        asked = 0
        while asked < options.trials or pending:
            while asked < options.trials and len(pending) < slots:
                trial, fusion = ask(study, options.space, options.config.fusion)
                asked += 1
                if isinstance(fusion, TrialOutcome):
                    tell(study, trial, fusion, bar)
                    continue
                stop = StopAbove(options.space.pruning.thresholds(study, len(passes)))
                pending[task.remote(fusion, options.rpe_weight, stop, *refs)] = trial
            if not pending:
                continue
            (ref,), _ = ray.wait(list(pending), num_returns=1)
            trial = pending.pop(ref)
            try:
                outcome = ray.get(ref)
            except Exception as exc:  # a lost worker fails its trial, not the study
                outcome = TrialOutcome(error=error_text(exc))
            for step, value in enumerate(outcome.running_means):
                trial.report(value, step)
            tell(study, trial, outcome, bar)
    finally:
        if started:
            ray.shutdown()

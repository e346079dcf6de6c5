"""How a study runs: one options object for :func:`~fusion.tune.run.tune` and
:func:`~fusion.tune.run.tune_passes`, checked once when it is made."""

from __future__ import annotations

from dataclasses import dataclass

from fusion.config import Config
from fusion.tune.space import SearchSpace
from semantic.errors import SemfuseError


@dataclass(frozen=True)
class TuneOptions:
    """The search around ``config.fusion``: what is tuned, how many trials, where they run.

    ``ray_address`` (an address, ``"auto"`` or ``"local"``) runs the trials as Ray tasks; when
    Ray is already initialised in this process that connection is used and left open.
    ``storage`` (an Optuna storage URL) keeps the study, and resumes it when it exists.
    """

    space: SearchSpace
    config: Config  # the configuration searched around; trial 0 is its values in the space
    trials: int
    rpe_weight: float = 1.0  # objective: ATE RMSE + rpe_weight * RPE(1 s) RMSE (m)
    seed: int = 0  # of the TPE sampler: a local run is reproducible
    ray_address: str | None = None
    storage: str | None = None
    progress: bool = False  # progress bars of the front-end passes and of the trials

    def __post_init__(self) -> None:
        # before the expensive front-end passes
        self.space.check("search space")
        if self.trials < 1 or self.rpe_weight < 0:
            raise SemfuseError("tuning needs trials >= 1 and rpe_weight >= 0")

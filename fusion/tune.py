"""Search of the fusion noise settings with Optuna, over a set of sequences.

The front-end runs once per sequence (:func:`~fusion.pipeline.replay.frontend_pass`); each trial
replays the estimator with sampled ``fusion.*`` settings over every pass. The objective, in
metres, is the mean over sequences of ``ATE RMSE + rpe_weight * RPE(1 s) translation RMSE``; a
sequence the estimator gives no usable evaluation for (never initialised, too short for the RPE
interval) scores :data:`PENALTY_M`, and an exception marks the trial failed with its message.

Trial 0 is the configuration given (its values that lie in the search space), so the table shows
what tuning gained. The TPE sampler is seeded: a local run is reproducible.

Pruning (``pruning`` in the search space, Optuna's median rule): a trial's sequences are
evaluated one after another and the running mean objective is compared, after each sequence,
with the median of the completed trials at the same step.

- Local: ``trial.report`` / ``trial.should_prune`` with a ``MedianPruner``.
- Ray (``ray_address``): one trial per Ray task, up to the cluster's CPU count in flight
  (ask/tell). A task cannot ask the study, so it gets the medians of the trials completed when it
  was dispatched and stops at the first sequence where its best running mean exceeds them; the
  driver then reports its values and tells it pruned. Trials in flight together do not see each
  other, so a Ray run prunes a little later than a local one and is not reproducible (the
  sampler's suggestions depend on the order in which tasks finish).
"""

from __future__ import annotations

import json
import math
import types
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal, Union, get_args, get_origin

import numpy as np
import optuna
from optuna.trial import FrozenTrial, Trial, TrialState
from pydantic import BaseModel, Field, model_validator
from tqdm import tqdm

from fusion.config import Config
from fusion.estimator.config import FusionConfig
from fusion.pipeline.replay import FrontendPass, Replay, frontend_pass, replay
from semantic.config import StrictModel, dump_yaml, load_yaml_model, validate
from semantic.errors import ConfigError, InputError, SemfuseError
from semantic.resources import config_path

DEFAULT_SPACE = config_path("tune", "space.yaml")  # shipped: configs/tune/space.yaml
PENALTY_M = 100.0  # objective of a sequence without a usable estimate: worse than any indoor error
STUDY_NAME = "semfuse-tune"  # the study's name in a persistent storage (resumed when it exists)

Choice = bool | int | float | str | None  # what Optuna accepts as a categorical choice


class Parameter(StrictModel):
    """One tuned setting: a float or int range, or a list of choices."""

    type: Literal["float", "int", "categorical"] = Field(description="kind of search")
    low: int | float | None = Field(None, description="float/int: lower bound (inclusive)")
    high: int | float | None = Field(None, description="float/int: upper bound (inclusive)")
    log: bool = Field(False, description="float/int: sample uniformly in log space")
    choices: list[Choice] | None = Field(None, min_length=1, description="categorical: values")

    @model_validator(mode="after")
    def _consistent(self) -> Parameter:
        if self.type == "categorical":
            if self.choices is None:
                raise ValueError("a categorical parameter needs choices")
            if self.low is not None or self.high is not None or self.log:
                raise ValueError("a categorical parameter takes choices, not low/high/log")
            return self
        if self.choices is not None:
            raise ValueError(f"a {self.type} parameter takes low/high, not choices")
        if self.low is None or self.high is None:
            raise ValueError(f"a {self.type} parameter needs low and high")
        if not self.low < self.high:
            raise ValueError(f"low ({self.low}) must be below high ({self.high})")
        if self.log and self.low <= 0:
            raise ValueError(f"log sampling needs low > 0 (got {self.low})")
        if self.type == "int" and not (
            float(self.low).is_integer() and float(self.high).is_integer()
        ):
            raise ValueError("an int parameter needs integer low and high")
        return self

    @property
    def bounds(self) -> tuple[float, float]:
        assert self.low is not None and self.high is not None, "only ranges have bounds"
        return float(self.low), float(self.high)

    def suggest(self, trial: Trial, name: str) -> Any:
        if self.type == "categorical":
            return trial.suggest_categorical(name, self.choices or [])
        low, high = self.bounds
        if self.type == "int":
            return trial.suggest_int(name, int(low), int(high), log=self.log)
        return trial.suggest_float(name, low, high, log=self.log)

    def contains(self, value: Any) -> bool:
        if self.type == "categorical":
            return value in (self.choices or [])
        low, high = self.bounds
        return isinstance(value, int | float) and low <= value <= high

    def values_to_check(self) -> list[Any]:
        """The values that must all be valid settings: the bounds, or every choice."""
        if self.type == "categorical":
            return list(self.choices or [])
        low, high = self.bounds
        return [int(low), int(high)] if self.type == "int" else [low, high]


class Pruning(StrictModel):
    """Median pruning: stop a trial whose running mean is worse than the completed trials'."""

    enabled: bool = Field(True, description="prune trials that fall behind")
    startup_trials: int = Field(5, ge=0, description="completed trials before any is pruned")
    warmup_steps: int = Field(0, ge=0, description="sequences evaluated before pruning starts")

    def pruner(self) -> optuna.pruners.BasePruner:
        if not self.enabled:
            return optuna.pruners.NopPruner()
        return optuna.pruners.MedianPruner(self.startup_trials, self.warmup_steps)

    def thresholds(self, study: optuna.Study, steps: int) -> list[float | None]:
        """Per sequence step, the running mean above which a trial is pruned (None: never).

        The MedianPruner's rule taken on the completed trials at the time of the call, for Ray
        tasks that cannot ask the study themselves.
        """
        completed = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
        if not self.enabled or not completed or len(completed) < self.startup_trials:
            return [None] * steps
        out: list[float | None] = []
        for step in range(steps):
            values = [
                t.intermediate_values[step] for t in completed if step in t.intermediate_values
            ]
            keep = step >= self.warmup_steps and values
            out.append(float(np.nanmedian(values)) if keep else None)
        return out


class SearchSpace(StrictModel):
    """The YAML file given to ``semfuse tune --space``."""

    parameters: dict[str, Parameter] = Field(
        min_length=1, description="dotted fusion.* setting -> its search"
    )
    pruning: Pruning = Pruning()

    def check(self, source: str | Path) -> None:
        """Every key a tunable fusion setting, every bound and choice a valid value of it."""
        for name, param in self.parameters.items():
            key = f"parameters.{name}"
            _check_kind(source, key, param, _setting_annotation(source, key, name))
            for value in param.values_to_check():
                try:
                    self.fusion_config({name: value}, FusionConfig())
                except ConfigError as exc:
                    raise ConfigError(
                        source, key, f"{value!r} is not valid: {exc.reason}"
                    ) from None

    def fusion_config(self, params: dict[str, Any], base: FusionConfig) -> FusionConfig:
        """``base`` with the dotted ``fusion.*`` values of ``params`` set."""
        data = base.model_dump()
        for name, value in params.items():
            *sections, leaf = name.split(".")[1:]
            node = data
            for section in sections:
                node = node[section]
            node[leaf] = value
        return validate(FusionConfig, data, "fusion settings of the trial")

    def suggest(self, trial: Trial, base: FusionConfig) -> FusionConfig:
        params = {name: p.suggest(trial, name) for name, p in self.parameters.items()}
        return self.fusion_config(params, base)

    def baseline(self, base: FusionConfig) -> dict[str, Any]:
        """The values of ``base`` for the tuned settings, those that lie in the space."""
        current = {name: _value_at(base, name) for name in self.parameters}
        return {n: v for n, v in current.items() if self.parameters[n].contains(v)}


def load_space(path: Path) -> SearchSpace:
    """Read and check a search-space YAML; errors name the file and the key."""
    space = load_yaml_model(SearchSpace, path)
    space.check(path)
    return space


def _setting_annotation(source: str | Path, key: str, name: str) -> Any:
    """The type annotation of the dotted ``fusion.*`` setting ``name``."""
    section, *parts = name.split(".")
    if section != "fusion" or not parts:
        raise ConfigError(
            source,
            key,
            "only fusion.* settings can be tuned (the front-end runs once per sequence)",
        )
    *sections, leaf = parts
    model: type[BaseModel] = FusionConfig
    for part in sections:
        section_model = _annotation(model, part)
        if not _is_section(section_model):
            raise ConfigError(source, key, "unknown fusion setting")
        model = section_model
    annotation = _annotation(model, leaf)
    if annotation is None:
        raise ConfigError(source, key, "unknown fusion setting")
    if _is_section(annotation):
        raise ConfigError(source, key, "a section, not a setting")
    return annotation


def _annotation(model: type[BaseModel], name: str) -> Any:
    info = model.model_fields.get(name)
    return None if info is None else info.annotation


def _is_section(annotation: Any) -> bool:
    return isinstance(annotation, type) and issubclass(annotation, BaseModel)


def _check_kind(source: str | Path, key: str, param: Parameter, annotation: Any) -> None:
    """A float range needs a float setting, an int range a number setting."""
    is_union = get_origin(annotation) in (Union, types.UnionType)
    kinds = set(get_args(annotation)) if is_union else {annotation}
    if param.type == "float" and float not in kinds:
        hint = "use type: int" if int in kinds else "use type: categorical"
        raise ConfigError(source, key, f"not a float setting ({hint})")
    if param.type == "int" and not kinds & {int, float}:
        raise ConfigError(source, key, "not a number setting (use type: categorical)")


def _value_at(model: BaseModel, name: str) -> Any:
    value: Any = model
    for part in name.split(".")[1:]:
        value = getattr(value, part)
    return value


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
        outcome.error = _error_text(exc)
    return outcome


def _error_text(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}"


@dataclass
class StopAbove:
    """The stop rule of a Ray task: best running mean above the step's threshold."""

    thresholds: list[float | None]

    def __call__(self, step: int, running: list[float]) -> bool:
        limit = self.thresholds[step]
        return limit is not None and min(running) > limit


def _report_and_prune(trial: Trial) -> StopRule:
    def stop(step: int, running: list[float]) -> bool:
        trial.report(running[-1], step)
        return trial.should_prune()

    return stop


def _remote_trial(
    fusion: FusionConfig, rpe_weight: float, stop: StopAbove, *passes: FrontendPass
) -> TrialOutcome:
    # Ray resolves the passes' object refs (top-level arguments) before the call.
    return evaluate_trial(list(passes), fusion, rpe_weight, stop)


def _finish(study: optuna.Study, trial: Trial, outcome: TrialOutcome) -> None:
    trial.set_user_attr("sequences", [asdict(s) for s in outcome.scores])
    if outcome.error is not None:
        trial.set_user_attr("error", outcome.error)
        study.tell(trial, state=TrialState.FAIL)
    elif outcome.pruned:
        study.tell(trial, state=TrialState.PRUNED)  # its value: the last reported running mean
    else:
        study.tell(trial, outcome.running_means[-1])


@dataclass
class TrialRecord:
    """One row of the results table."""

    number: int
    state: str  # COMPLETE, PRUNED, FAIL (RUNNING for a trial left over in a storage)
    params: dict[str, Any]
    objective: float | None  # of a pruned trial: the running mean where it stopped (m)
    scores: list[SequenceScore]
    error: str | None

    @property
    def ate(self) -> float | None:
        """Mean ATE RMSE over the sequences evaluated without penalty (m)."""
        return _mean([s.ate for s in self.scores])

    @property
    def rpe(self) -> float | None:
        """Mean RPE(1 s) RMSE over the sequences evaluated without penalty (m)."""
        return _mean([s.rpe for s in self.scores])

    @property
    def note(self) -> str:
        notes = [f"{s.sequence}: {s.note}" for s in self.scores if s.note]
        return "; ".join([self.error] if self.error else notes)

    def summary(self) -> str:
        return (
            f"trial {self.number}: objective {_cell(self.objective)} m "
            f"(ATE {_cell(self.ate)} m, RPE {_cell(self.rpe)} m)"
        )

    def to_json(self) -> dict[str, Any]:
        return {**asdict(self), "ate": self.ate, "rpe": self.rpe}


def _mean(values: list[float | None]) -> float | None:
    known = [v for v in values if v is not None]
    return float(np.mean(known)) if known else None


def _record(trial: FrozenTrial) -> TrialRecord:
    objective = trial.value if trial.state in (TrialState.COMPLETE, TrialState.PRUNED) else None
    return TrialRecord(
        trial.number,
        trial.state.name,
        dict(trial.params),
        objective,
        [SequenceScore(**s) for s in trial.user_attrs.get("sequences", [])],
        trial.user_attrs.get("error"),
    )


@dataclass
class TuneResult:
    """The study, its table and the best configuration (None when no trial completed)."""

    study: optuna.Study
    trials: list[TrialRecord]
    best: TrialRecord | None
    best_config: Config | None
    sequences: list[str]
    rpe_weight: float

    def to_json(self) -> dict[str, Any]:
        return {
            "objective": "mean over sequences of ATE RMSE + rpe_weight * RPE(1 s) RMSE (m)",
            "rpe_weight": self.rpe_weight,
            "penalty_m": PENALTY_M,
            "sequences": self.sequences,
            "best_trial": self.best.number if self.best else None,
            "trials": [t.to_json() for t in self.trials],
        }


def sequence_pairs(items: list[str], default_map: Path | None) -> list[tuple[Path, Path]]:
    """``SEQ:MAP`` arguments, or ``SEQ`` with ``default_map``, as (sequence, map) paths."""
    pairs = []
    for item in items:
        sequence, sep, map_path = item.rpartition(":")
        if sep:
            pairs.append((Path(sequence), Path(map_path)))
        elif default_map is not None:
            pairs.append((Path(item), default_map))
        else:
            raise SemfuseError(f"{item}: give the map as SEQ:MAP or with --map")
    return pairs


def frontend_passes(
    sequences: list[tuple[Path, Path]], cfg: Config, progress: bool = False
) -> list[FrontendPass]:
    """The front-end pass of each (sequence, map); each sequence needs ground truth."""
    if not sequences:
        raise SemfuseError("tuning needs at least one sequence")
    passes = []
    for sequence, map_path in sequences:
        run = frontend_pass(sequence, map_path, cfg, progress)
        if run.groundtruth is None:
            raise InputError(sequence, "no ground truth: tuning scores estimates against it")
        passes.append(run)
    return passes


def tune(
    sequences: list[tuple[Path, Path]],
    space: SearchSpace,
    cfg: Config,
    n_trials: int,
    rpe_weight: float = 1.0,
    seed: int = 0,
    ray_address: str | None = None,
    storage: str | None = None,
    progress: bool = False,
) -> TuneResult:
    """Run the front-end over each (sequence, map) once, then search (see :func:`tune_passes`)."""
    space.check("search space")  # before the expensive front-end
    passes = frontend_passes(sequences, cfg, progress)
    return tune_passes(
        passes, space, cfg, n_trials, rpe_weight, seed, ray_address, storage, progress
    )


def tune_passes(
    passes: list[FrontendPass],
    space: SearchSpace,
    cfg: Config,
    n_trials: int,
    rpe_weight: float = 1.0,
    seed: int = 0,
    ray_address: str | None = None,
    storage: str | None = None,
    progress: bool = False,
) -> TuneResult:
    """Search ``space`` around ``cfg.fusion`` for ``n_trials`` trials over the passes.

    ``ray_address`` (an address, ``"auto"`` or ``"local"``) runs the trials as Ray tasks; when
    Ray is already initialised in this process that connection is used and left open. The
    workers import this module: semfuse must be installed on every node of the cluster.
    ``storage`` (an Optuna storage URL) keeps the study, and resumes it when it exists.
    """
    space.check("search space")
    if not passes:
        raise SemfuseError("tuning needs at least one sequence")
    if n_trials < 1 or rpe_weight < 0:
        raise SemfuseError("tuning needs n_trials >= 1 and rpe_weight >= 0")
    study = optuna.create_study(
        storage=storage,
        study_name=STUDY_NAME,
        load_if_exists=True,
        direction="minimize",
        sampler=optuna.samplers.TPESampler(seed=seed),
        pruner=space.pruning.pruner(),
    )
    baseline = space.baseline(cfg.fusion)
    if baseline:
        study.enqueue_trial(baseline, skip_if_exists=True)
    with tqdm(total=n_trials, desc="trials", unit="trial", disable=not progress) as bar:
        if ray_address is None:
            _run_local(study, passes, space, cfg.fusion, rpe_weight, n_trials, bar)
        else:
            _run_ray(study, passes, space, cfg.fusion, rpe_weight, n_trials, ray_address, bar)
    return _result(study, space, cfg, [p.name for p in passes], rpe_weight)


def _ask(
    study: optuna.Study, space: SearchSpace, base: FusionConfig
) -> tuple[Trial, FusionConfig | TrialOutcome]:
    """A new trial and its settings, or the failed outcome when they are not valid."""
    trial = study.ask()
    try:
        return trial, space.suggest(trial, base)
    except Exception as exc:  # e.g. a resumed study whose space has changed
        return trial, TrialOutcome(error=_error_text(exc))


def _run_local(
    study: optuna.Study,
    passes: list[FrontendPass],
    space: SearchSpace,
    base: FusionConfig,
    rpe_weight: float,
    n_trials: int,
    bar: tqdm,
) -> None:
    for _ in range(n_trials):
        trial, fusion = _ask(study, space, base)
        if isinstance(fusion, TrialOutcome):
            outcome = fusion
        else:
            outcome = evaluate_trial(passes, fusion, rpe_weight, _report_and_prune(trial))
        _finish(study, trial, outcome)
        _advance(bar, study)


def _run_ray(
    study: optuna.Study,
    passes: list[FrontendPass],
    space: SearchSpace,
    base: FusionConfig,
    rpe_weight: float,
    n_trials: int,
    address: str,
    bar: tqdm,
) -> None:
    try:
        import ray
    except ImportError:
        raise SemfuseError("--ray needs Ray: pip install 'semfuse[ray]'") from None
    started = not ray.is_initialized()
    if started:
        try:
            ray.init(address=address)
        except ConnectionError as exc:
            raise SemfuseError(f"cannot connect to Ray at {address!r}: {exc}") from None
    try:
        refs = [ray.put(run) for run in passes]  # shipped once, shared by every task
        task = ray.remote(num_cpus=1)(_remote_trial)
        slots = max(1, int(ray.cluster_resources().get("CPU", 1)))
        pending: dict[Any, Trial] = {}
        asked = 0
        while asked < n_trials or pending:
            while asked < n_trials and len(pending) < slots:
                trial, fusion = _ask(study, space, base)
                asked += 1
                if isinstance(fusion, TrialOutcome):
                    _finish(study, trial, fusion)
                    _advance(bar, study)
                    continue
                stop = StopAbove(space.pruning.thresholds(study, len(passes)))
                pending[task.remote(fusion, rpe_weight, stop, *refs)] = trial
            if not pending:
                continue
            (ref,), _ = ray.wait(list(pending), num_returns=1)
            trial = pending.pop(ref)
            try:
                outcome = ray.get(ref)
            except Exception as exc:  # a lost worker fails its trial, not the study
                outcome = TrialOutcome(error=_error_text(exc))
            for step, value in enumerate(outcome.running_means):
                trial.report(value, step)
            _finish(study, trial, outcome)
            _advance(bar, study)
    finally:
        if started:
            ray.shutdown()


def _advance(bar: tqdm, study: optuna.Study) -> None:
    completed = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    if completed:
        best = min(t.value for t in completed if t.value is not None)
        bar.set_postfix(best=f"{best:.4g} m")
    bar.update()


def _result(
    study: optuna.Study, space: SearchSpace, cfg: Config, names: list[str], rpe_weight: float
) -> TuneResult:
    records = [_record(t) for t in study.get_trials(deepcopy=False)]
    completed = [r for r in records if r.state == "COMPLETE"]
    best = min(
        completed, key=lambda r: math.inf if r.objective is None else r.objective, default=None
    )
    best_config = None
    if best is not None:
        fusion = space.fusion_config(best.params, cfg.fusion)
        best_config = cfg.model_copy(update={"fusion": fusion})
    return TuneResult(study, records, best, best_config, names, rpe_weight)


def _cell(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def format_table(result: TuneResult) -> str:
    """The trials as a plain-text table, the best marked with ``*``; objectives in metres."""
    names = list(dict.fromkeys(n for t in result.trials for n in t.params))
    header = ["trial", "state", "objective", "ATE [m]", "RPE [m]", "seqs"]
    header += [n.removeprefix("fusion.") for n in names] + ["note"]
    rows = []
    for t in result.trials:
        mark = "*" if result.best is not None and t.number == result.best.number else " "
        rows.append(
            [f"{mark}{t.number}", t.state, _cell(t.objective), _cell(t.ate), _cell(t.rpe)]
            + [f"{len(t.scores)}/{len(result.sequences)}"]
            + [_cell(t.params.get(n)) for n in names]
            + [t.note]
        )
    cells = [header, *rows]
    widths = [max(len(r[k]) for r in cells) for k in range(len(header) - 1)]  # note: ragged
    return "\n".join(
        ("  ".join(c.rjust(w) for c, w in zip(r, widths, strict=False)) + "  " + r[-1]).rstrip()
        for r in cells
    )


def best_config_text(result: TuneResult) -> str:
    """The best configuration as a full, commented YAML config for ``--config``."""
    if result.best is None or result.best_config is None:
        raise SemfuseError("no trial completed: no best configuration")
    best = result.best
    tuned = "".join(f"#   {k}: {v!r}\n" for k, v in best.params.items())
    header = (
        f"# semfuse tune: best of {len(result.trials)} trials (trial {best.number}), objective "
        f"{best.objective:.6g} m\n"
        f"# = mean over {', '.join(result.sequences)} of ATE RMSE + {result.rpe_weight:g} * "
        "RPE(1 s) RMSE\n"
        f"# tuned settings:\n{tuned}"
    )
    return header + dump_yaml(result.best_config)


def write_results(result: TuneResult, out_dir: Path) -> list[Path]:
    """Write trials.txt (table), trials.json and, when a trial completed, best.yaml."""
    out_dir.mkdir(parents=True, exist_ok=True)
    table = out_dir / "trials.txt"
    table.write_text(format_table(result) + "\n", encoding="utf-8")
    data = out_dir / "trials.json"
    data.write_text(json.dumps(result.to_json(), indent=2) + "\n", encoding="utf-8")
    written = [table, data]
    if result.best is not None:
        best = out_dir / "best.yaml"
        best.write_text(best_config_text(result), encoding="utf-8")
        written.append(best)
    return written

"""The search space: which ``fusion.*`` settings a study tunes, over what, and its pruning rule.

Only fusion settings can be tuned: the front-end runs once per sequence and every trial replays
the estimator alone. A space is checked against :class:`~fusion.estimator.config.FusionConfig`
when it is read, so a typo or an invalid bound fails before the expensive front-end.
"""

from __future__ import annotations

import types
from pathlib import Path
from typing import Any, Literal, Union, get_args, get_origin

import numpy as np
import optuna
from optuna.trial import Trial, TrialState
from pydantic import BaseModel, Field, model_validator

from fusion.estimator.config import FusionConfig
from semantic.config import StrictModel, load_yaml_model, validate
from semantic.errors import ConfigError
from semantic.resources import config_path

DEFAULT_SPACE = config_path("tune", "space.yaml")  # shipped: configs/tune/space.yaml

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

"""Validated configuration: pydantic models, YAML loading and ``section.key=value`` overrides.

Errors name the file and the dotted key, never a bare pydantic traceback.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, TypeVar

import yaml
from pydantic import BaseModel, ConfigDict, ValidationError

from semantic.errors import ConfigError

M = TypeVar("M", bound=BaseModel)


class StrictModel(BaseModel):
    """Base of every config section: unknown keys are errors, values are re-validated on set."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True, frozen=False)


def read_yaml(path: Path) -> Any:
    """Parse a YAML file; a missing file or a syntax error names the file (and line)."""
    if not path.is_file():
        raise ConfigError(path, "-", "file not found")
    try:
        return yaml.safe_load(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}" if mark is not None else "-"
        raise ConfigError(path, where, f"invalid YAML ({getattr(exc, 'problem', exc)})") from None


def validate(model: type[M], data: Any, source: str | Path) -> M:
    """Validate data into ``model``; the first problem becomes a ConfigError naming the key."""
    try:
        return model.model_validate({} if data is None else data)
    except ValidationError as exc:
        err = exc.errors()[0]
        key = ".".join(str(p) for p in err["loc"]) or "-"
        message = err["msg"]
        if err["type"] == "extra_forbidden":
            message = "unknown key"
        elif "input" in err and not isinstance(err["input"], dict | list):
            message = f"{message} (got {err['input']!r})"
        raise ConfigError(source, key, message) from None


def load_yaml_model(model: type[M], path: Path) -> M:
    return validate(model, read_yaml(path), path)


def apply_overrides(data: dict[str, Any], overrides: list[str]) -> dict[str, Any]:
    """Apply ``section.key=value`` strings (values parsed as YAML scalars/lists) to nested dicts."""
    for item in overrides:
        key, sep, raw = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ConfigError("--set", item, "expected the form section.key=value")
        try:
            value = yaml.safe_load(raw)
        except yaml.YAMLError:
            raise ConfigError("--set", key, f"cannot parse value {raw!r}") from None
        node = data
        parts = key.split(".")
        for part in parts[:-1]:
            child = node.setdefault(part, {})
            if not isinstance(child, dict):
                raise ConfigError("--set", key, f"{part!r} is a value, not a section")
            node = child
        node[parts[-1]] = value
    return data


def dump_yaml(model: BaseModel) -> str:
    """The full model as YAML (every field, defaults included), for result folders."""
    return yaml.safe_dump(model.model_dump(mode="json"), sort_keys=False)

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
    path = Path(path)
    if not path.is_file():
        raise ConfigError(path, "-", "file not found")
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(path, "-", f"cannot read ({exc})") from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None) or getattr(exc, "context_mark", None)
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
    """Read and validate a YAML file into ``model``; errors name the file and dotted key."""
    return validate(model, read_yaml(Path(path)), path)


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
        parts = key.split(".")
        if not all(parts):
            raise ConfigError("--set", item, "empty key part (expected section.key=value)")
        node = data
        for part in parts[:-1]:
            child = node.get(part)
            if child is None:  # absent, or an empty section ("imu:" with nothing under it)
                child = node[part] = {}
            if not isinstance(child, dict):
                raise ConfigError("--set", key, f"{part!r} is a value, not a section")
            node = child
        node[parts[-1]] = value
    return data


def dump_yaml(model: BaseModel, indent: int = 0) -> str:
    """The full model as YAML, every field with its description as a comment."""
    lines = []
    pad = " " * indent
    for name, info in type(model).model_fields.items():
        key = info.alias or name
        value = getattr(model, name)
        comment = f"  # {info.description}" if info.description else ""
        if isinstance(value, BaseModel):
            lines.append(f"{pad}{key}:{comment}")
            lines.append(dump_yaml(value, indent + 2).rstrip("\n"))
        else:
            text = yaml.safe_dump(_plain(value), default_flow_style=True, width=10_000)
            text = text.strip().removesuffix("...").strip()
            lines.append(f"{pad}{key}: {text}{comment}")
    return "\n".join(lines) + "\n"


def _plain(value: Any) -> Any:
    """Tuples, paths and models as YAML-safe lists, strings and dicts."""
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, BaseModel):
        return value.model_dump(mode="json")
    if isinstance(value, tuple | list):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    return value

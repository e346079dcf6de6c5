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

    # NaN and inf are refused everywhere: no setting or calibration value means them, and
    # they pass every gt/le bound unnoticed
    model_config = ConfigDict(
        extra="forbid", validate_assignment=True, frozen=False, allow_inf_nan=False
    )


# Config, calibration and world files are a few kB; the limits keep a hostile file from
# taking long or overflowing the recursive composer. libyaml's loader: 10x PyYAML's speed.
_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
MAX_YAML_BYTES = 1 << 20
MAX_YAML_DEPTH = 32


def read_yaml(path: Path) -> Any:
    """Parse a YAML file; a missing, oversized or too deeply nested file or a syntax error
    names the file (and line)."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(path, "-", "file not found")
    try:
        size = path.stat().st_size
        if size > MAX_YAML_BYTES:
            raise ConfigError(path, "-", f"{size} bytes, more than a config holds (1 MiB)")
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(path, "-", f"cannot read ({exc})") from None
    try:
        return parse_yaml(text, path)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None) or getattr(exc, "context_mark", None)
        where = f"line {mark.line + 1}" if mark is not None else "-"
        raise ConfigError(path, where, f"invalid YAML ({getattr(exc, 'problem', exc)})") from None


def parse_yaml(text: str, source: str | Path, key: str = "-") -> Any:
    """YAML text (safe: no tags that build objects), nested at most MAX_YAML_DEPTH; a syntax
    error is the caller's yaml.YAMLError to word."""
    depth = _nesting(text)
    if depth > MAX_YAML_DEPTH:
        raise ConfigError(source, key, f"nested more than {MAX_YAML_DEPTH} levels deep")
    return yaml.load(text, Loader=_LOADER)  # noqa: S506 (a safe loader)


def _nesting(text: str) -> int:
    """How deep the YAML's collections nest, from its events (the parser is not recursive,
    the composer that builds the data is)."""
    depth = deepest = 0
    try:
        for event in yaml.parse(text, Loader=_LOADER):
            if isinstance(event, yaml.CollectionStartEvent):
                depth += 1
                deepest = max(deepest, depth)
                if deepest > MAX_YAML_DEPTH:
                    break
            elif isinstance(event, yaml.CollectionEndEvent):
                depth -= 1
    except yaml.YAMLError:
        pass  # loading it again raises the syntax error, with its line
    return deepest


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
            value = parse_yaml(raw, "--set", key)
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


def load_model(model: type[M], path: Path | None, overrides: list[str] | None) -> M:
    """Defaults of ``model``, then the YAML file (if any), then ``section.key=value``
    overrides."""
    data: Any = {}
    source = "defaults"
    if path is not None:
        data = read_yaml(path)
        if data is None:
            data = {}
        if not isinstance(data, dict):
            raise ConfigError(path, "-", "the top level must be a mapping of sections")
        source = str(path)
    if overrides:
        data = apply_overrides(data, overrides)
        source += " with --set"
    return validate(model, data, source)

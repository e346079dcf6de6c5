"""Class names of a detector: from a names file (one a line) or the model's 'names' metadata."""

from __future__ import annotations

import ast
from pathlib import Path

from semantic.detect.base import ModelFormatError
from semantic.detect.onnx_model import OnnxModel
from semantic.errors import InputError


def read_names_file(path: Path) -> list[str]:
    """One class name a line; blank lines are only allowed at the end."""
    if not path.is_file():
        raise InputError(path, "class names file does not exist")
    lines = path.read_text(encoding="utf-8").rstrip().splitlines()
    names = [line.strip() for line in lines]
    for number, name in enumerate(names, start=1):
        if not name:
            raise InputError(path, "empty class name", line=number)
    return names


def parse_names_metadata(text: str, model_path: Path) -> list[str]:
    """Ultralytics' ``names`` metadata, a dict literal like "{0: 'person', 1: 'bicycle'}"."""
    try:
        value = ast.literal_eval(text)  # a literal parser: the metadata string is never executed
    except (ValueError, SyntaxError) as exc:
        raise ModelFormatError(model_path, f"'names' metadata is not a literal: {exc}") from exc
    if isinstance(value, dict) and sorted(value) == list(range(len(value))):
        names = [value[i] for i in range(len(value))]
    elif isinstance(value, list):
        names = value
    else:
        raise ModelFormatError(
            model_path, "'names' metadata is neither a list nor a dict keyed 0..C-1"
        )
    if not all(isinstance(n, str) and n for n in names):
        raise ModelFormatError(model_path, "'names' metadata holds a non-string or empty name")
    return names


def resolve_class_names(
    model: OnnxModel,
    names_path: Path | None,
    num_classes: int,
    default_names_file: Path | None = None,
) -> list[str]:
    """Names from ``names_path``, else ``default_names_file`` if it exists, else the metadata.

    The count must equal ``num_classes``, the number of class scores the model outputs.
    """
    if names_path is None and default_names_file is not None and default_names_file.is_file():
        names_path = default_names_file
    if names_path is not None:
        names = read_names_file(Path(names_path))
        if len(names) != num_classes:
            raise InputError(
                names_path,
                f"{len(names)} class names, but model {model.path} outputs {num_classes} classes",
            )
        return names
    text = model.metadata.get("names")
    if text is None:
        raise ModelFormatError(
            model.path, "has no 'names' metadata; give a class names file (one name a line)"
        )
    names = parse_names_metadata(text, model.path)
    if len(names) != num_classes:
        raise ModelFormatError(
            model.path,
            f"'names' metadata lists {len(names)} classes, but the output has {num_classes}",
        )
    return names

"""The FastestDet model shipped inside the package (BSD-3-Clause, its LICENSE.md beside it), so
a sequence without detections.txt runs with no model setting at all."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from importlib.resources import as_file, files
from importlib.resources.abc import Traversable
from pathlib import Path

MODEL_FILE = "FastestDet.onnx"
NAMES_FILE = "coco.names"


def shipped_model_dir() -> Traversable:
    """The package-data folder of the shipped model (a zip member in a zipped install)."""
    return files("semantic.detect") / "models" / "fastestdet"


@contextmanager
def shipped_fastestdet() -> Iterator[tuple[Path, Path]]:
    """Real paths of the shipped model and its class names, valid inside the block:
    onnxruntime and the names reader need files, which a zipped install only gives as
    temporary copies."""
    folder = shipped_model_dir()
    with as_file(folder / MODEL_FILE) as model, as_file(folder / NAMES_FILE) as names:
        yield model, names

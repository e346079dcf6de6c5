"""The detector interface every front-end stage consumes, and the model-format error."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

from semantic.errors import SemfuseError
from semantic.types import Detection


@runtime_checkable
class Detector(Protocol):
    """Turns one colour frame into boxes; ``class_names`` lists every class it can report."""

    class_names: list[str]

    def detect(self, color_bgr: np.ndarray, timestamp: float) -> list[Detection]:
        """Boxes in ``color_bgr`` ((H, W, 3) uint8 BGR) pixels, by decreasing score."""
        ...


def format_shape(shape: Sequence[int | None]) -> str:
    """'1x84x8400' style text of a tensor shape, '?' for a dynamic dimension."""
    return "x".join("?" if d is None else str(d) for d in shape)


class ModelFormatError(SemfuseError):
    """A model file that loads but whose tensors or metadata fit no supported detector layout."""

    def __init__(
        self, path: str | Path, message: str, shape: Sequence[int | None] | None = None
    ) -> None:
        self.path = Path(path)
        self.shape = None if shape is None else tuple(shape)
        self.reason = message
        super().__init__(f"{self.path}: {message}")

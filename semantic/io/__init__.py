"""Readers and writer of sequence formats, behind one interface.

Every reader yields typed :class:`semantic.types.Frame` objects lazily.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Protocol

import numpy as np

from semantic.io.trajectory import Trajectory, read_tum_trajectory, write_tum_trajectory
from semantic.io.tum import TumSequence
from semantic.io.writer import SequenceWriter
from semantic.types import Calibration, Detection, Frame


class SequenceReader(Protocol):
    """What the pipeline needs of a recorded sequence, whatever its format."""

    name: str
    path: Path
    calibration: Calibration
    timestamps: np.ndarray  # (N,) frame times, s
    groundtruth: Trajectory | None
    detections: dict[float, list[Detection]] | None

    def __len__(self) -> int: ...

    def __iter__(self) -> Iterator[Frame]: ...


def open_sequence(
    path: Path,
    max_association_dt: float = 0.02,
    groundtruth_max_gap: float = 0.1,
    camera: str | None = None,
) -> SequenceReader:
    """Open a sequence by its format (for now: the TUM RGB-D folder layout)."""
    return TumSequence(path, max_association_dt, groundtruth_max_gap, camera)


__all__ = [
    "SequenceReader",
    "SequenceWriter",
    "Trajectory",
    "TumSequence",
    "open_sequence",
    "read_tum_trajectory",
    "write_tum_trajectory",
]

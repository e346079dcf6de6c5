"""Readers and writer of sequence formats, behind one interface.

Every reader yields typed :class:`semantic.types.Frame` objects lazily; the readers share
their frame assembly (:class:`semantic.io.sequence.FrameSequence`).
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Protocol

import numpy as np

from semantic.io.rosbag_config import BagTopics
from semantic.io.trajectory import Trajectory, read_tum_trajectory, write_tum_trajectory
from semantic.io.tum import TumSequence
from semantic.io.writer import SequenceWriter
from semantic.types import AccelSamples, Calibration, Detection, Frame, ImuSamples, RangeSamples

BAG_SUFFIXES = (".db3", ".mcap", ".bag")  # ROS 2 storages, ROS 1


class SequenceReader(Protocol):
    """What the pipeline needs of a recorded sequence, whatever its format."""

    name: str
    path: Path
    calibration: Calibration
    timestamps: np.ndarray  # (N,) frame times, s
    groundtruth: Trajectory | None
    detections: dict[float, list[Detection]] | None
    imu: ImuSamples | None  # every sample; frames carry the slice since the previous frame
    accel: AccelSamples | None
    ranges: RangeSamples | None

    @property
    def groundtruth_at_frames(self) -> tuple[np.ndarray, np.ndarray] | None:
        """(N, 4, 4) ground truth at frame times and its (N,) validity mask."""
        ...

    def __len__(self) -> int: ...

    def __iter__(self) -> Iterator[Frame]: ...

    def frame(self, index: int, since: float | None = None) -> Frame:
        """Frame ``index``; sensor samples are those after ``since`` (default: previous frame)."""
        ...


def is_rosbag(path: Path) -> bool:
    """A ROS bag: a .db3/.mcap (ROS 2) or .bag (ROS 1) file, or a folder holding
    metadata.yaml or such files."""
    path = Path(path)
    if path.is_dir():
        return (path / "metadata.yaml").is_file() or any(
            p.suffix in BAG_SUFFIXES for p in path.iterdir()
        )
    return path.suffix in BAG_SUFFIXES


def open_sequence(
    path: Path,
    max_association_dt: float = 0.02,
    groundtruth_max_gap: float = 0.1,
    camera: str | None = None,
    topics: BagTopics | None = None,
) -> SequenceReader:
    """Open a sequence by its format: a ROS 2 or ROS 1 bag (``topics`` names its topics, else
    they are guessed from message types) or the TUM RGB-D folder layout."""
    if is_rosbag(path):
        # rosbags is imported only for bags
        from semantic.io.rosbag import RosbagSequence

        return RosbagSequence(path, max_association_dt, groundtruth_max_gap, camera, topics)
    return TumSequence(path, max_association_dt, groundtruth_max_gap, camera)


__all__ = [
    "BagTopics",
    "SequenceReader",
    "SequenceWriter",
    "Trajectory",
    "TumSequence",
    "is_rosbag",
    "open_sequence",
    "read_tum_trajectory",
    "write_tum_trajectory",
]

"""The frame assembly the sequence readers share, written once.

A reader (TUM folder, ROS 2 bag) says how to read colour image ``i`` and depth image ``j``,
how to word an image size that does not fit, and sets its sample arrays; pairing, sensor
slices since the previous frame, ground truth at the frames and building each
:class:`semantic.types.Frame` are here.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Iterator
from contextlib import AbstractContextManager
from dataclasses import fields
from typing import Generic, TypeVar

import numpy as np

from semantic.errors import InputError
from semantic.io.associate import associate
from semantic.io.trajectory import Trajectory
from semantic.types import (
    AccelSamples,
    Calibration,
    Detection,
    Frame,
    ImuSamples,
    RangeSamples,
)

S = TypeVar("S", ImuSamples, AccelSamples, RangeSamples)
Source = TypeVar("Source")  # what reading images needs while frames are read (an open bag)


# A file in a sequence folder that its writer has not finished (interrupted, failed, or still
# writing): the folder holds fewer frames than it was meant to, and says so when read.
INCOMPLETE = ".incomplete"


def slice_samples(samples: S, since: float, until: float) -> S:
    """The samples with since < t <= until (every array field sliced alike)."""
    w = slice(
        np.searchsorted(samples.t, since, side="right"),
        np.searchsorted(samples.t, until, side="right"),
    )
    return type(samples)(*(getattr(samples, f.name)[w] for f in fields(samples)))


def color_stamps(t_color: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(M,) the colour image time each of the (M,) stamps ``t`` is (within 1 us), NaN where it
    is none's: detections belong to the colour image they were made on."""
    i = np.clip(np.searchsorted(t_color, t - 1e-6), 0, len(t_color) - 1)
    return np.where(np.abs(t_color[i] - t) > 1e-6, np.nan, t_color[i])


class FrameSequence(ABC, Generic[Source]):
    """A sequence read lazily: a frame's images are read and decoded only when it is yielded.

    The reader's ``__init__`` sets ``calibration`` first (its latencies shift the frame
    times) and the sample attributes below, and calls ``_pair_frames`` and
    ``_set_groundtruth``.
    """

    calibration: Calibration
    detections: dict[float, list[Detection]] | None  # by colour image (frame) time
    imu: ImuSamples | None  # every sample; frames carry the slice since the previous frame
    accel: AccelSamples | None
    ranges: RangeSamples | None

    def _pair_frames(self, t_color: np.ndarray, t_depth: np.ndarray, max_dt: float) -> None:
        """Frames: each (N,) colour stamp paired with the nearest (M,) depth stamp within
        ``max_dt`` s; the reader says why when none pairs (``len(self) == 0``). Frame times
        are capture times: the stamps less the calibration's latencies."""
        self._pairs = associate(t_color, t_depth, max_dt)  # (K, 2) colour, depth indices
        color, depth = self.calibration.color_latency, self.calibration.depth_latency
        self.timestamps: np.ndarray = t_color[self._pairs[:, 0]] - color  # (K,) s
        self._depth_timestamps = t_depth[self._pairs[:, 1]] - depth  # (K,) s
        # (N - K,) s: colour images without a depth partner, given to the next frame
        self.unpaired_timestamps: np.ndarray = np.delete(t_color, self._pairs[:, 0]) - color

    def _at_capture_times(
        self, by_stamp: dict[float, list[Detection]] | None
    ) -> dict[float, list[Detection]] | None:
        """Detections keyed by their colour image's stamp, keyed instead by its frame time."""
        if by_stamp is None:
            return None
        latency = self.calibration.color_latency
        return {t - latency: dets for t, dets in by_stamp.items()}

    def _set_groundtruth(self, groundtruth: Trajectory | None, max_gap: float) -> None:
        """The trajectory, interpolated once at the frame times (``max_gap`` s at most)."""
        self.groundtruth = groundtruth
        self._gt_poses, self._gt_valid = (
            groundtruth.interpolate(self.timestamps, max_gap)
            if groundtruth is not None
            else (None, None)
        )

    @abstractmethod
    def _image_source(self) -> AbstractContextManager[Source]:
        """What ``_read_color`` and ``_read_depth`` read from, open for a run of frames."""

    @abstractmethod
    def _read_color(self, source: Source, i: int) -> np.ndarray:
        """(H, W, 3) uint8 BGR colour image ``i``."""

    @abstractmethod
    def _read_depth(self, source: Source, i: int) -> np.ndarray:
        """(H, W) float32 metres of depth image ``i``, 0 where there is no measurement."""

    @abstractmethod
    def _depth_size_error(
        self, i_color: int, i_depth: int, color: tuple[int, int], depth: tuple[int, int]
    ) -> InputError:
        """The error for a depth image whose (width, height) is not its colour image's."""

    @abstractmethod
    def _calibration_size_error(self, i_color: int, color: tuple[int, int]) -> InputError:
        """The error for a colour image whose (width, height) is not the calibration's."""

    def __len__(self) -> int:
        return len(self._pairs)

    @property
    def groundtruth_at_frames(self) -> tuple[np.ndarray, np.ndarray] | None:
        """(N, 4, 4) interpolated ground truth at frame times and its (N,) validity mask."""
        return None if self._gt_poses is None else (self._gt_poses, self._gt_valid)

    def __iter__(self) -> Iterator[Frame]:
        with self._image_source() as source:
            prev = -np.inf
            for index in range(len(self)):
                frame = self._frame(source, index, prev)
                prev = frame.timestamp
                yield frame

    def frame(self, index: int, since: float | None = None) -> Frame:
        """Frame ``index``; sensor samples are those after ``since`` (default: previous frame)."""
        if not -len(self) <= index < len(self):
            raise IndexError(f"frame {index} of a {len(self)}-frame sequence")
        index = int(index) % len(self)
        if since is None:
            since = float(self.timestamps[index - 1]) if index > 0 else -np.inf
        with self._image_source() as source:
            return self._frame(source, index, since)

    def _frame(self, source: Source, index: int, since: float) -> Frame:
        i_color, i_depth = (int(i) for i in self._pairs[index])
        t = float(self.timestamps[index])
        color = self._read_color(source, i_color)
        depth = self._read_depth(source, i_depth)
        color_size = (color.shape[1], color.shape[0])
        depth_size = (depth.shape[1], depth.shape[0])
        if depth_size != color_size:
            raise self._depth_size_error(i_color, i_depth, color_size, depth_size)
        cam = self.calibration.camera
        if (cam.width, cam.height) != color_size:
            raise self._calibration_size_error(i_color, color_size)
        gt = None
        if self._gt_poses is not None and self._gt_valid[index]:
            gt = self._gt_poses[index]
        unpaired = self.unpaired_timestamps  # sorted: a slice, not a scan of them all
        between = unpaired[
            np.searchsorted(unpaired, since, side="right") : np.searchsorted(unpaired, t)
        ]
        return Frame(
            index=index,
            timestamp=t,
            color=color,
            depth=depth,
            depth_timestamp=t
            if self.calibration.depth_with_color
            else float(self._depth_timestamps[index]),
            detections=None if self.detections is None else self.detections.get(t, []),
            imu=None if self.imu is None else slice_samples(self.imu, since, t),
            accel=None if self.accel is None else slice_samples(self.accel, since, t),
            ranges=None if self.ranges is None else slice_samples(self.ranges, since, t),
            groundtruth=gt,
            unpaired_before=tuple(float(u) for u in between),
        )

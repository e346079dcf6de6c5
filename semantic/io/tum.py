"""Reader of the TUM RGB-D sequence layout with semfuse's extensions (imu, range, detections)."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, fields
from pathlib import Path
from typing import TypeVar

import cv2
import numpy as np

from semantic.errors import InputError
from semantic.io.associate import associate
from semantic.io.calibration import load_calibration
from semantic.io.textfile import Table, read_table, timestamps
from semantic.io.trajectory import Trajectory, read_tum_trajectory
from semantic.types import (
    AccelSamples,
    Calibration,
    Detection,
    Frame,
    ImuSamples,
    RangeSamples,
)

S = TypeVar("S", ImuSamples, AccelSamples, RangeSamples)


@dataclass(frozen=True)
class _ImageList:
    t: np.ndarray  # (N,)
    paths: list[Path]
    table: Table  # for error lines


def _read_image_list(folder: Path, name: str) -> _ImageList:
    table = read_table(folder / name, 2)
    t = timestamps(table)
    paths = [folder / p for p in table.column(1)]
    for row, path in enumerate(paths):
        if not path.is_file():
            raise InputError(table.path, f"image {path} not found", table.line_of(row))
    return _ImageList(t, paths, table)


class TumSequence:
    """A sequence folder, read lazily: images are decoded only when their frame is yielded.

    Options: ``max_association_dt`` (s) pairs colour and depth; ``groundtruth_max_gap`` (s) is
    the longest ground-truth gap interpolated across; ``camera`` forces TUM intrinsics.
    """

    def __init__(
        self,
        folder: Path,
        max_association_dt: float = 0.02,
        groundtruth_max_gap: float = 0.1,
        camera: str | None = None,
    ) -> None:
        self.path = Path(folder)
        if not self.path.is_dir():
            raise InputError(self.path, "sequence folder not found")
        self.name = self.path.resolve().name
        self.calibration: Calibration = load_calibration(self.path, camera)
        self._rgb = _read_image_list(self.path, "rgb.txt")
        self._depth = _read_image_list(self.path, "depth.txt")
        self._pairs = associate(self._rgb.t, self._depth.t, max_association_dt)
        if len(self._pairs) == 0:
            raise InputError(
                self.path / "depth.txt",
                f"no depth image within {max_association_dt} s of any colour image in rgb.txt",
            )
        self.timestamps = self._rgb.t[self._pairs[:, 0]]
        self.groundtruth: Trajectory | None = self._optional(read_tum_trajectory, "groundtruth.txt")
        self._gt_poses, self._gt_valid = (
            self.groundtruth.interpolate(self.timestamps, groundtruth_max_gap)
            if self.groundtruth is not None
            else (None, None)
        )
        self.imu: ImuSamples | None = self._optional(_read_imu, "imu.txt")
        self.accel: AccelSamples | None = self._optional(
            lambda p: _read_accel(p, self.calibration.R_camera_accelerometer), "accelerometer.txt"
        )
        self.ranges: RangeSamples | None = self._optional(_read_ranges, "range.txt")
        self.detections: dict[float, list[Detection]] | None = self._optional(
            lambda p: _read_detections(p, self._rgb.t), "detections.txt"
        )

    def _optional(self, read, name: str):
        path = self.path / name
        return read(path) if path.exists() else None

    def __len__(self) -> int:
        return len(self._pairs)

    @property
    def groundtruth_at_frames(self) -> tuple[np.ndarray, np.ndarray] | None:
        """(N, 4, 4) interpolated ground truth at frame times and its (N,) validity mask."""
        return None if self._gt_poses is None else (self._gt_poses, self._gt_valid)

    def __iter__(self) -> Iterator[Frame]:
        prev = -np.inf
        for index in range(len(self)):
            frame = self.frame(index, since=prev)
            prev = frame.timestamp
            yield frame

    def frame(self, index: int, since: float | None = None) -> Frame:
        """Frame ``index``; sensor samples are those after ``since`` (default: previous frame)."""
        if not -len(self) <= index < len(self):
            raise IndexError(f"frame {index} of a {len(self)}-frame sequence")
        index = int(index) % len(self)
        i_rgb, i_depth = self._pairs[index]
        t = float(self._rgb.t[i_rgb])
        if since is None:
            since = float(self.timestamps[index - 1]) if index > 0 else -np.inf
        color = self._load_color(i_rgb)
        depth = self._load_depth(i_depth)
        if depth.shape != color.shape[:2]:
            raise InputError(
                self._depth.table.path,
                f"depth image {self._depth.paths[i_depth]} is {depth.shape[1]}x{depth.shape[0]}, "
                f"its colour image {self._rgb.paths[i_rgb]} "
                f"({self._rgb.table.path.name}:{self._rgb.table.line_of(i_rgb)}) is "
                f"{color.shape[1]}x{color.shape[0]}",
                self._depth.table.line_of(i_depth),
            )
        cam = self.calibration.camera
        if (cam.width, cam.height) != (color.shape[1], color.shape[0]):
            raise InputError(
                self._rgb.table.path,
                f"image {self._rgb.paths[i_rgb]} is {color.shape[1]}x{color.shape[0]}, "
                f"the calibration says {cam.width}x{cam.height}",
                self._rgb.table.line_of(i_rgb),
            )
        gt = None
        if self._gt_poses is not None and self._gt_valid[index]:
            gt = self._gt_poses[index]
        return Frame(
            index=index,
            timestamp=t,
            color=color,
            depth=depth,
            depth_timestamp=float(self._depth.t[i_depth]),
            detections=None if self.detections is None else self.detections.get(t, []),
            imu=None if self.imu is None else _slice(self.imu, since, t),
            accel=None if self.accel is None else _slice(self.accel, since, t),
            ranges=None if self.ranges is None else _slice(self.ranges, since, t),
            T_world_camera=gt,
        )

    def _load_color(self, i: int) -> np.ndarray:
        path = self._rgb.paths[i]
        # ANYDEPTH: without it OpenCV silently scales a 16-bit PNG (say, a depth map listed in
        # rgb.txt by mistake) down to 8 bits, and the check below could never fire
        image = cv2.imread(str(path), cv2.IMREAD_COLOR | cv2.IMREAD_ANYDEPTH)
        if image is None or image.dtype != np.uint8:
            what = "unreadable" if image is None else f"{image.dtype} pixels"
            raise InputError(
                self._rgb.table.path,
                f"image {path}: {what}, need an 8-bit colour PNG or JPEG",
                self._rgb.table.line_of(i),
            )
        return image

    def _load_depth(self, i: int) -> np.ndarray:
        path = self._depth.paths[i]
        line = self._depth.table.line_of(i)
        raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if raw is None:
            raise InputError(self._depth.table.path, f"depth image {path}: unreadable", line)
        if raw.dtype != np.uint16 or raw.ndim != 2:
            raise InputError(
                self._depth.table.path,
                f"depth image {path}: must be a 16-bit single-channel PNG, got {raw.dtype} "
                f"with shape {raw.shape}",
                line,
            )
        return raw.astype(np.float32) / np.float32(self.calibration.camera.depth_scale)


def _slice(samples: S, since: float, until: float) -> S:
    """The samples with since < t <= until (every array field sliced alike)."""
    w = slice(
        np.searchsorted(samples.t, since, side="right"),
        np.searchsorted(samples.t, until, side="right"),
    )
    return type(samples)(*(getattr(samples, f.name)[w] for f in fields(samples)))


def _read_imu(path: Path) -> ImuSamples:
    table = read_table(path, 7)
    values = table.floats(slice(1, 7))
    return ImuSamples(timestamps(table), values[:, :3], values[:, 3:])


def _read_accel(path: Path, R_camera_accelerometer: np.ndarray) -> AccelSamples:
    """The file's samples (sensor axes), turned once into the camera optical frame."""
    table = read_table(path, 4)
    return AccelSamples(timestamps(table), table.floats(slice(1, 4)) @ R_camera_accelerometer.T)


def _read_ranges(path: Path) -> RangeSamples:
    table = read_table(path, 2)
    r = table.floats(slice(1, 2))[:, 0]
    if (r < 0).any():
        raise InputError(path, "negative range", table.line_of(int(np.argmax(r < 0))))
    return RangeSamples(timestamps(table), r)


def _read_detections(path: Path, rgb_t: np.ndarray) -> dict[float, list[Detection]]:
    """Detections keyed by the colour timestamp they belong to (exact match, within 1 us)."""
    table = read_table(path, 7)
    t = timestamps(table, strictly_increasing=False)
    values = table.floats(slice(2, 7))
    names = table.column(1)
    idx = np.clip(np.searchsorted(rgb_t, t - 1e-6), 0, len(rgb_t) - 1)
    out: dict[float, list[Detection]] = {}
    for row in range(len(table)):
        score, x1, y1, x2, y2 = values[row]
        if abs(rgb_t[idx[row]] - t[row]) > 1e-6:
            message = f"timestamp {t[row]:.6f} is no colour image's"
            raise InputError(path, message, table.line_of(row))
        if not 0.0 <= score <= 1.0:
            raise InputError(path, f"score {score} outside [0, 1]", table.line_of(row))
        if x2 < x1 or y2 < y1:
            raise InputError(
                path, "box corners out of order (need x1<=x2, y1<=y2)", table.line_of(row)
            )
        key = float(rgb_t[idx[row]])
        out.setdefault(key, []).append(Detection(names[row], float(score), values[row, 1:].copy()))
    return out

"""Reader of the TUM RGB-D sequence layout with semfuse's extensions (imu, range, detections)."""

from __future__ import annotations

import os
import warnings
from collections.abc import Callable
from contextlib import AbstractContextManager, nullcontext
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from semantic.errors import InputError
from semantic.io.calibration import load_calibration
from semantic.io.images import decode_image, image_size
from semantic.io.sequence import INCOMPLETE, FrameSequence, color_stamps
from semantic.io.textfile import (
    MAX_ACCEL,
    MAX_GYRO,
    MAX_RANGE,
    Table,
    bounded,
    read_numbers,
    read_table,
    timestamps,
)
from semantic.io.trajectory import read_tum_trajectory
from semantic.types import (
    AccelSamples,
    Calibration,
    Detection,
    ImuSamples,
    RangeSamples,
)


@dataclass(frozen=True)
class _ImageList:
    t: np.ndarray  # (N,)
    paths: list[Path]
    table: Table  # for error lines


def _read_image_list(folder: Path, name: str) -> _ImageList:
    """The listed images, each a file named relative to the sequence folder and inside it:
    no absolute or ``../`` path reaches elsewhere (a symbolic link in the folder, a deliberate
    choice, may)."""
    table = read_table(folder / name, 2)
    if len(table) == 0:
        raise InputError(table.path, "lists no image")
    t = timestamps(table)
    for row, text in enumerate(table.column(1)):
        if os.path.isabs(text) or os.path.normpath(text).split(os.sep)[0] == os.pardir:
            raise InputError(table.path, f"image {text} lies outside {folder}", table.line_of(row))
    paths = [folder / p for p in table.column(1)]
    for row, path in enumerate(paths):
        if not path.is_file():
            raise InputError(table.path, f"image {path} not found", table.line_of(row))
    return _ImageList(t, paths, table)


class TumSequence(FrameSequence[None]):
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
        if (self.path / INCOMPLETE).is_file():
            warnings.warn(
                f"{self.path}: partial sequence, its writer did not finish ({INCOMPLETE})",
                stacklevel=2,
            )
        self.calibration: Calibration = load_calibration(self.path, camera)
        self._rgb = _read_image_list(self.path, "rgb.txt")
        self._depth = _read_image_list(self.path, "depth.txt")
        self._pair_frames(self._rgb.t, self._depth.t, max_association_dt)
        if len(self) == 0:
            raise InputError(
                self.path / "depth.txt",
                f"no depth image within {max_association_dt} s of any colour image in rgb.txt",
            )
        self._set_groundtruth(
            self._optional(read_tum_trajectory, "groundtruth.txt"), groundtruth_max_gap
        )
        self.imu: ImuSamples | None = self._optional(_read_imu, "imu.txt")
        self.accel: AccelSamples | None = self._optional(
            lambda p: _read_accel(p, self.calibration.R_camera_accelerometer), "accelerometer.txt"
        )
        self.ranges: RangeSamples | None = self._optional(_read_ranges, "range.txt")
        self.detections: dict[float, list[Detection]] | None = self._at_capture_times(
            self._optional(lambda p: _read_detections(p, self._rgb.t), "detections.txt")
        )

    def _optional(self, read, name: str):
        path = self.path / name
        return read(path) if path.exists() else None

    def _image_source(self) -> AbstractContextManager[None]:
        return nullcontext()  # each image is a file of its own, opened when read

    def _read_color(self, source: None, i: int) -> np.ndarray:
        # ANYDEPTH: without it OpenCV silently scales a 16-bit PNG (say, a depth map listed in
        # rgb.txt by mistake) down to 8 bits, and the check below could never fire
        image = self._decode(
            self._rgb,
            i,
            cv2.IMREAD_COLOR | cv2.IMREAD_ANYDEPTH,
            lambda size: self._calibration_size_error(i, size),
        )
        if image.dtype != np.uint8:
            raise InputError(
                self._rgb.table.path,
                f"image {self._rgb.paths[i]}: {image.dtype} pixels, need an 8-bit colour PNG "
                "or JPEG",
                self._rgb.table.line_of(i),
            )
        return image

    def _read_depth(self, source: None, i: int) -> np.ndarray:
        raw = self._decode(
            self._depth,
            i,
            cv2.IMREAD_UNCHANGED,
            lambda size: self._not_calibrated_size(self._depth, "depth image", i, size),
        )
        if raw.dtype != np.uint16 or raw.ndim != 2:
            raise InputError(
                self._depth.table.path,
                f"depth image {self._depth.paths[i]}: must be a 16-bit single-channel PNG, got "
                f"{raw.dtype} with shape {raw.shape}",
                self._depth.table.line_of(i),
            )
        return raw.astype(np.float32) / np.float32(self.calibration.camera.depth_scale)

    def _decode(
        self,
        images: _ImageList,
        i: int,
        flags: int,
        size_error: Callable[[tuple[int, int]], InputError],
    ) -> np.ndarray:
        """Image ``i`` of a list, its header's (width, height) checked against the
        calibration before its pixels are decoded (a huge image costs nothing then)."""
        path, line = images.paths[i], images.table.line_of(i)
        try:
            data = path.read_bytes()
            size = image_size(data)
        except (OSError, ValueError) as exc:
            raise InputError(images.table.path, f"image {path}: unreadable ({exc})", line) from None
        cam = self.calibration.camera
        if size != (cam.width, cam.height):
            raise size_error(size)
        try:
            return decode_image(data, flags)
        except ValueError as exc:
            raise InputError(images.table.path, f"image {path}: {exc}", line) from None

    def _depth_size_error(
        self, i_color: int, i_depth: int, color: tuple[int, int], depth: tuple[int, int]
    ) -> InputError:
        return InputError(
            self._depth.table.path,
            f"depth image {self._depth.paths[i_depth]} is {depth[0]}x{depth[1]}, "
            f"its colour image {self._rgb.paths[i_color]} "
            f"({self._rgb.table.path.name}:{self._rgb.table.line_of(i_color)}) is "
            f"{color[0]}x{color[1]}",
            self._depth.table.line_of(i_depth),
        )

    def _calibration_size_error(self, i_color: int, color: tuple[int, int]) -> InputError:
        return self._not_calibrated_size(self._rgb, "image", i_color, color)

    def _not_calibrated_size(
        self, images: _ImageList, what: str, i: int, size: tuple[int, int]
    ) -> InputError:
        """Image ``i`` of a list is (width, height) ``size``, not the calibration's."""
        cam = self.calibration.camera
        return InputError(
            images.table.path,
            f"{what} {images.paths[i]} is {size[0]}x{size[1]}, "
            f"the calibration says {cam.width}x{cam.height}",
            images.table.line_of(i),
        )


def _read_imu(path: Path) -> ImuSamples:
    table = read_numbers(path, 7)
    values = table.floats(slice(1, 7))
    gyro = bounded(table, values[:, :3], MAX_GYRO, "angular rate (rad/s)")
    accel = bounded(table, values[:, 3:], MAX_ACCEL, "acceleration (m/s^2)")
    return ImuSamples(timestamps(table), gyro, accel)


def _read_accel(path: Path, R_camera_accelerometer: np.ndarray) -> AccelSamples:
    """The file's samples (sensor axes), turned once into the camera optical frame."""
    table = read_numbers(path, 4)
    accel = bounded(table, table.floats(slice(1, 4)), MAX_ACCEL, "acceleration (m/s^2)")
    return AccelSamples(timestamps(table), accel @ R_camera_accelerometer.T)


def _read_ranges(path: Path) -> RangeSamples:
    table = read_numbers(path, 2)
    r = bounded(table, table.floats(slice(1, 2)), MAX_RANGE, "range (m)")[:, 0]
    if (r < 0).any():
        raise InputError(path, "negative range", table.line_of(int(np.argmax(r < 0))))
    return RangeSamples(timestamps(table), r)


def _read_detections(path: Path, rgb_t: np.ndarray) -> dict[float, list[Detection]]:
    """Detections keyed by the colour timestamp they belong to (exact match, within 1 us)."""
    table = read_table(path, 7)
    t = timestamps(table, strictly_increasing=False)
    values = table.floats(slice(2, 7))
    names = table.column(1)
    keys = color_stamps(rgb_t, t)
    out: dict[float, list[Detection]] = {}
    for row in range(len(table)):
        score, x1, y1, x2, y2 = values[row]
        if np.isnan(keys[row]):
            message = f"timestamp {t[row]:.6f} is no colour image's"
            raise InputError(path, message, table.line_of(row))
        if not 0.0 <= score <= 1.0:
            raise InputError(path, f"score {score} outside [0, 1]", table.line_of(row))
        if x2 < x1 or y2 < y1:
            raise InputError(
                path, "box corners out of order (need x1<=x2, y1<=y2)", table.line_of(row)
            )
        key = float(keys[row])
        out.setdefault(key, []).append(Detection(names[row], float(score), values[row, 1:].copy()))
    return out

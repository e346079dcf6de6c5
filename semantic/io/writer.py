"""Writer of the sequence format, streaming: every record is on disk once its call returns.

A run that dies late leaves a valid, shorter sequence (lists only name images already written).
"""

from __future__ import annotations

import os
from contextlib import AbstractContextManager
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import TextIO

import cv2
import numpy as np

from semantic.errors import InputError
from semantic.geometry import poses_to_tum
from semantic.io.calibration import save_calibration
from semantic.io.sequence import INCOMPLETE
from semantic.types import Calibration, Detection

_HEADERS = {
    "rgb.txt": "color images\ntimestamp filename",
    "depth.txt": "depth maps\ntimestamp filename",
    "groundtruth.txt": "ground truth trajectory (camera optical frame in world)\n"
    "timestamp tx ty tz qx qy qz qw",
    "imu.txt": "imu (body frame)\ntimestamp wx wy wz ax ay az",
    "accelerometer.txt": "accelerometer (sensor axes; calibration.yaml's R_camera_accelerometer"
    " maps them to the camera optical frame)\ntimestamp ax ay az",
    "range.txt": "downward rangefinder\ntimestamp range",
    "detections.txt": "detections\ntimestamp class score x1 y1 x2 y2",
}


@dataclass(frozen=True)
class EncodedFrame:
    """A frame's images as file bytes, so encoding can happen in another process."""

    color: bytes
    depth: bytes


@dataclass(frozen=True)
class FrameEncoder:
    """Encodes colour (PNG or JPEG) and depth (16-bit PNG in ``depth_scale`` units per metre)."""

    depth_scale: float = 5000.0
    color_format: str = "png"
    jpeg_quality: int = 95
    png_compression: int = 1

    def __post_init__(self) -> None:
        if self.color_format not in ("png", "jpg"):
            raise ValueError(f"color_format must be 'png' or 'jpg', got {self.color_format!r}")

    def encode(self, color: np.ndarray, depth_m: np.ndarray) -> EncodedFrame:
        """Colour (H, W, 3) uint8 BGR and depth (H, W) metres (0 or NaN = none)."""
        color = np.asarray(color)
        depth_m = np.asarray(depth_m, dtype=np.float64)
        if color.dtype != np.uint8 or color.ndim != 3 or color.shape[2] != 3:
            raise ValueError(f"colour must be (H, W, 3) uint8, got {color.dtype} {color.shape}")
        if depth_m.shape != color.shape[:2]:
            raise ValueError(f"depth {depth_m.shape} and colour {color.shape[:2]} sizes differ")
        color_params = (
            [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality]
            if self.color_format == "jpg"
            else [cv2.IMWRITE_PNG_COMPRESSION, self.png_compression]
        )
        units = np.round(np.nan_to_num(depth_m, nan=0.0) * self.depth_scale)
        depth_u16 = np.where((units > 0) & (units <= 65535), units, 0).astype(np.uint16)
        ok_c, color_bytes = cv2.imencode(f".{self.color_format}", color, color_params)
        ok_d, depth_bytes = cv2.imencode(
            ".png",
            depth_u16,
            # Huffman-only: noisy depth compresses as well as with LZ matching, twice as fast
            [cv2.IMWRITE_PNG_COMPRESSION, self.png_compression, cv2.IMWRITE_PNG_STRATEGY, 2],
        )
        if not (ok_c and ok_d):
            raise ValueError("image encoding failed")
        return EncodedFrame(color_bytes.tobytes(), depth_bytes.tobytes())


class SequenceWriter(AbstractContextManager["SequenceWriter"]):
    """Writes one sequence folder; use as a context manager. The folder is claimed by an
    ``.incomplete`` marker (:data:`~semantic.io.sequence.INCOMPLETE`) until the context ends
    without an error: a second writer into it is refused, and a folder left by an interrupted
    or failed one says it is partial when read."""

    def __init__(
        self, folder: Path, calibration: Calibration, encoder: FrameEncoder | None = None
    ) -> None:
        self.folder = Path(folder)
        self.calibration = calibration
        self.encoder = encoder or FrameEncoder(calibration.camera.depth_scale)
        if self.encoder.depth_scale != calibration.camera.depth_scale:
            raise ValueError("encoder and calibration disagree on depth_scale")
        self.folder.mkdir(parents=True, exist_ok=True)
        try:
            with (self.folder / INCOMPLETE).open("x", encoding="utf-8") as marker:
                marker.write(f"pid {os.getpid()} has not finished writing this sequence\n")
        except FileExistsError:
            raise InputError(self.folder, "another writer is writing this sequence") from None
        # Claimed, but another writer may have finished here a moment ago (its marker gone):
        # a sequence is written into an empty folder only, never over one.
        if any(p.name != INCOMPLETE for p in self.folder.iterdir()):
            (self.folder / INCOMPLETE).unlink()
            raise InputError(
                self.folder, "is not empty: a sequence is written into an empty folder"
            )
        (self.folder / "rgb").mkdir(exist_ok=True)
        (self.folder / "depth").mkdir(exist_ok=True)
        save_calibration(self.folder / "calibration.yaml", calibration)
        self._files: dict[str, TextIO] = {}
        self._last_stamp = -np.inf  # previous frame's time as written (whole microseconds)

    def _file(self, name: str) -> TextIO:
        f = self._files.get(name)
        if f is None:
            f = open(self.folder / name, "w", encoding="utf-8")  # noqa: SIM115 (kept open)
            f.write("".join(f"# {h}\n" for h in _HEADERS[name].splitlines()))
            self._files[name] = f
        return f

    def add_frame(
        self,
        t: float,
        color: np.ndarray,
        depth_m: np.ndarray,
        detections: list[Detection] | None = None,
        T_world_camera: np.ndarray | None = None,
    ) -> None:
        """One frame: colour (H, W, 3) uint8 BGR, depth (H, W) metres (0 = none), same time."""
        self.add_encoded(t, self.encoder.encode(color, depth_m), detections, T_world_camera)

    def add_encoded(
        self,
        t: float,
        images: EncodedFrame,
        detections: list[Detection] | None = None,
        T_world_camera: np.ndarray | None = None,
        t_depth: float | None = None,
    ) -> None:
        """As :meth:`add_frame`, with images already encoded by a matching FrameEncoder; the
        depth image stamped ``t_depth`` when its stream is not the colour's (None: ``t``).

        Frame times are written to 1 us (the image files are named by them); the ground-truth
        line carries that same rounded time, so a reader's frame and its pose meet exactly.
        """
        stamp = f"{t:.6f}"
        depth_stamp = stamp if t_depth is None else f"{t_depth:.6f}"
        t_written = float(stamp)
        if not t_written > self._last_stamp:  # same stamp would overwrite the images
            raise ValueError(f"frame time {stamp} is not after the previous frame's")
        for d in detections or []:
            if not d.class_name or any(c.isspace() for c in d.class_name):
                raise ValueError(f"class name {d.class_name!r} is empty or has white space")
        rgb_name = f"rgb/{stamp}.{self.encoder.color_format}"
        depth_name = f"depth/{depth_stamp}.png"
        for name, data in ((rgb_name, images.color), (depth_name, images.depth)):
            try:
                (self.folder / name).write_bytes(data)
            except OSError as exc:
                raise InputError(self.folder / name, f"cannot write image ({exc})") from None
        self._file("rgb.txt").write(f"{stamp} {rgb_name}\n")
        self._file("depth.txt").write(f"{depth_stamp} {depth_name}\n")
        if detections is not None:
            lines = self._file("detections.txt")
            for d in detections:
                x1, y1, x2, y2 = d.box
                lines.write(
                    f"{stamp} {d.class_name} {d.score:.4f} {x1:.2f} {y1:.2f} {x2:.2f} {y2:.2f}\n"
                )
        if T_world_camera is not None:
            row = " ".join(f"{v:.9f}" for v in poses_to_tum(T_world_camera)[0])
            self._file("groundtruth.txt").write(f"{t_written:.9f} {row}\n")
        self._last_stamp = t_written
        self.flush()

    def add_imu(self, t: np.ndarray, gyro: np.ndarray, accel: np.ndarray) -> None:
        """IMU samples: t (N,), gyro (N, 3) rad/s, accel (N, 3) m/s^2, body frame."""
        f = self._file("imu.txt")
        for ti, w, a in zip(t, gyro, accel, strict=True):
            f.write(f"{ti:.6f} {w[0]:.9f} {w[1]:.9f} {w[2]:.9f} {a[0]:.9f} {a[1]:.9f} {a[2]:.9f}\n")
        f.flush()

    def add_accel(self, t: np.ndarray, accel: np.ndarray) -> None:
        """Accelerometer-only samples (TUM's accelerometer.txt): t (N,), accel (N, 3) m/s^2 in
        the camera optical frame, as a reader's AccelSamples hold them.

        They are written in the sensor's axes, as the calibration's R_camera_accelerometer has
        them, so the file reads back to the same samples and a TUM sequence keeps its raw axes.
        """
        f = self._file("accelerometer.txt")
        sensor = np.asarray(accel) @ self.calibration.R_camera_accelerometer  # rows R^T f_camera
        for ti, a in zip(t, sensor, strict=True):
            f.write(f"{ti:.6f} {a[0]:.9f} {a[1]:.9f} {a[2]:.9f}\n")
        f.flush()

    def add_ranges(self, t: np.ndarray, ranges: np.ndarray) -> None:
        """Rangefinder readings: t (N,), ranges (N,) m."""
        f = self._file("range.txt")
        for ti, r in zip(t, ranges, strict=True):
            f.write(f"{ti:.6f} {r:.6f}\n")
        f.flush()

    def ensure_lists(self, names: tuple[str, ...]) -> None:
        """Create (empty, with header) lists that a sensor may not have filled, e.g. detections."""
        for name in names:
            self._file(name)

    def flush(self) -> None:
        for f in self._files.values():
            f.flush()

    def close(self) -> None:
        for f in self._files.values():
            f.close()
        self._files.clear()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
        if exc_type is None:  # whole: only an interrupted or failed writer leaves the marker
            (self.folder / INCOMPLETE).unlink()

"""Writer of the sequence format, streaming: every record is on disk once its call returns.

A run that dies late leaves a valid, shorter sequence (lists only name images already written).
"""

from __future__ import annotations

from pathlib import Path
from types import TracebackType
from typing import TextIO

import cv2
import numpy as np

from semantic.errors import InputError
from semantic.geometry import poses_to_tum
from semantic.io.calibration import save_calibration
from semantic.types import Calibration, Detection

_HEADERS = {
    "rgb.txt": "color images\ntimestamp filename",
    "depth.txt": "depth maps\ntimestamp filename",
    "groundtruth.txt": "ground truth trajectory (camera optical frame in world)\n"
    "timestamp tx ty tz qx qy qz qw",
    "imu.txt": "imu (body frame)\ntimestamp wx wy wz ax ay az",
    "range.txt": "downward rangefinder\ntimestamp range",
    "detections.txt": "detections\ntimestamp class score x1 y1 x2 y2",
}


class SequenceWriter:
    """Writes one sequence folder; use as a context manager.

    ``color_format`` is 'png' (lossless) or 'jpg' (quality ``jpeg_quality``).
    """

    def __init__(
        self,
        folder: Path,
        calibration: Calibration,
        color_format: str = "png",
        jpeg_quality: int = 95,
        png_compression: int = 1,
    ) -> None:
        if color_format not in ("png", "jpg"):
            raise ValueError(f"color_format must be 'png' or 'jpg', got {color_format!r}")
        self.folder = Path(folder)
        self.calibration = calibration
        self._ext = color_format
        self._color_params = (
            [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality]
            if color_format == "jpg"
            else [cv2.IMWRITE_PNG_COMPRESSION, png_compression]
        )
        self._depth_params = [cv2.IMWRITE_PNG_COMPRESSION, png_compression]
        (self.folder / "rgb").mkdir(parents=True, exist_ok=True)
        (self.folder / "depth").mkdir(exist_ok=True)
        save_calibration(self.folder / "calibration.yaml", calibration)
        self._files: dict[str, TextIO] = {}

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
        stamp = f"{t:.6f}"
        rgb_name = f"rgb/{stamp}.{self._ext}"
        depth_name = f"depth/{stamp}.png"
        scale = self.calibration.camera.depth_scale
        units = np.round(np.nan_to_num(depth_m, nan=0.0) * scale)
        depth_u16 = np.where((units > 0) & (units <= 65535), units, 0).astype(np.uint16)
        for name, image, params in (
            (rgb_name, color, self._color_params),
            (depth_name, depth_u16, self._depth_params),
        ):
            if not cv2.imwrite(str(self.folder / name), image, params):
                raise InputError(self.folder / name, "cannot write image")
        self._file("rgb.txt").write(f"{stamp} {rgb_name}\n")
        self._file("depth.txt").write(f"{stamp} {depth_name}\n")
        if detections is not None:
            lines = self._file("detections.txt")
            for d in detections:
                x1, y1, x2, y2 = d.box
                lines.write(
                    f"{stamp} {d.class_name} {d.score:.4f} {x1:.2f} {y1:.2f} {x2:.2f} {y2:.2f}\n"
                )
        if T_world_camera is not None:
            row = " ".join(f"{v:.9f}" for v in poses_to_tum(T_world_camera)[0])
            self._file("groundtruth.txt").write(f"{t:.9f} {row}\n")
        self.flush()

    def add_imu(self, t: np.ndarray, gyro: np.ndarray, accel: np.ndarray) -> None:
        """IMU samples: t (N,), gyro (N, 3) rad/s, accel (N, 3) m/s^2, body frame."""
        f = self._file("imu.txt")
        for ti, w, a in zip(t, gyro, accel, strict=True):
            f.write(f"{ti:.6f} {w[0]:.9f} {w[1]:.9f} {w[2]:.9f} {a[0]:.9f} {a[1]:.9f} {a[2]:.9f}\n")

    def add_ranges(self, t: np.ndarray, ranges: np.ndarray) -> None:
        """Rangefinder readings: t (N,), ranges (N,) m."""
        f = self._file("range.txt")
        for ti, r in zip(t, ranges, strict=True):
            f.write(f"{ti:.6f} {r:.6f}\n")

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

    def __enter__(self) -> SequenceWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

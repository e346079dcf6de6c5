"""What a sequence folder holds, as a plain report (the library side of ``semfuse info``)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fusion.config import ReaderConfig
from semantic.io import open_sequence


def _rate(t: np.ndarray) -> float | None:
    return float(1.0 / np.median(np.diff(t))) if len(t) > 1 else None


@dataclass
class SequenceReport:
    name: str
    path: Path
    frames: int
    start: float
    end: float
    frame_rate: float | None
    camera: str
    sensors: dict[str, str] = field(default_factory=dict)

    def format(self) -> str:
        span = self.end - self.start
        rate = f"{self.frame_rate:.1f} Hz" if self.frame_rate else "-"
        lines = [
            f"sequence    {self.name} ({self.path})",
            f"frames      {self.frames} colour/depth pairs at {rate}",
            f"time        {self.start:.6f} .. {self.end:.6f} ({span:.2f} s)",
            f"camera      {self.camera}",
        ]
        lines += [f"{name:<11} {text}" for name, text in self.sensors.items()]
        return "\n".join(lines)


def describe_sequence(path: Path, reader: ReaderConfig | None = None) -> SequenceReport:
    reader = reader or ReaderConfig()
    seq = open_sequence(path, reader.max_association_dt, reader.groundtruth_max_gap, reader.camera)
    t = seq.timestamps
    cal = seq.calibration
    cam = cal.camera
    camera = (
        f"{cam.width}x{cam.height} fx {cam.fx:.1f} fy {cam.fy:.1f} cx {cam.cx:.1f} "
        f"cy {cam.cy:.1f}, depth scale {cam.depth_scale:g}/m"
        + (", distortion " + " ".join(f"{d:g}" for d in cam.distortion) if cam.is_distorted else "")
    )
    sensors: dict[str, str] = {}

    def stream(name: str, times: np.ndarray, extra: str = "") -> None:
        rate = _rate(times)
        text = f"{len(times)} samples" + (f" at {rate:.1f} Hz" if rate else "")
        sensors[name] = text + extra

    if seq.groundtruth is not None:
        gt_frames = seq.groundtruth_at_frames
        covered = int(gt_frames[1].sum()) if gt_frames is not None else 0
        stream("groundtruth", seq.groundtruth.t, f", covers {covered}/{len(t)} frames")
    if seq.imu is not None:
        extra = ""
        if cal.imu is not None:
            extra = (
                f", noise gyro {cal.imu.gyro_noise_density:g} rad/s/rtHz, "
                f"accel {cal.imu.accel_noise_density:g} m/s^2/rtHz"
            )
        stream("imu", seq.imu.t, extra)
    if seq.accel is not None:
        stream("accel", seq.accel.t)
    if seq.ranges is not None:
        extra = ""
        if cal.rangefinder is not None:
            extra = f", limits {cal.rangefinder.min_range:g}..{cal.rangefinder.max_range:g} m"
        stream("range", seq.ranges.t, extra)
    if seq.detections is not None:
        boxes = [d for dets in seq.detections.values() for d in dets]
        classes = sorted({d.class_name for d in boxes})
        sensors["detections"] = (
            f"{len(boxes)} boxes in {len(seq.detections)} frames, {len(classes)} classes: "
            + ", ".join(classes)
        )
    return SequenceReport(
        seq.name, Path(path), len(seq), float(t[0]), float(t[-1]), _rate(t), camera, sensors
    )

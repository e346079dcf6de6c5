"""What a sequence folder or ROS 2 bag holds, as a plain report (the side of ``semfuse info``)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from fusion.config import ReaderConfig
from semantic.io import is_rosbag

if TYPE_CHECKING:
    from semantic.io.rosbag import TopicInfo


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
    topics: list[TopicInfo] = field(default_factory=list)  # a bag's, with the role of each
    notes: list[str] = field(default_factory=list)  # what the reader had to assume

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
        lines += _topic_lines(self.topics)
        lines += [f"note        {note}" for note in self.notes]
        return "\n".join(lines)


def _topic_lines(topics: list[TopicInfo]) -> list[str]:
    if not topics:
        return []
    width = max(len(t.name) for t in topics)
    type_width = max(len(t.msgtype) for t in topics)
    lines = []
    for k, t in enumerate(topics):
        rate = f"{t.rate_hz:7.1f} Hz" if t.rate_hz else " " * 10
        role = f"  -> {t.role}" if t.role else ""
        head = "topics" if k == 0 else ""
        line = f"{head:<11} {t.name:<{width}}  {t.msgtype:<{type_width}}  {t.count:6d} {rate}{role}"
        lines.append(line.rstrip())
    return lines


def describe_sequence(path: Path, reader: ReaderConfig | None = None) -> SequenceReport:
    reader = reader or ReaderConfig()
    seq = reader.open(path)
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
    topics = []
    if is_rosbag(path):
        from semantic.io.rosbag import list_topics

        topics = list_topics(path, reader.bag)
    return SequenceReport(
        seq.name,
        Path(path),
        len(seq),
        float(t[0]),
        float(t[-1]),
        _rate(t),
        camera,
        sensors,
        topics,
        list(getattr(seq, "notes", [])),  # a bag reader says what it had to assume
    )

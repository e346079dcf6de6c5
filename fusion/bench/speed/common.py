"""Shared by the speed section's parts: the goals, the sizes of each sub-measurement, the
per-frame time summary, a skipped measurement and where the real TUM frames and the
FastestDet model are."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import ConfigDict

from fusion.bench.record import Record

GOALS = {
    "fps_detector_run": 30.0,  # frames/s, end to end with FastestDet run, 640x480, 2 cores
    "fps_detector_replayed": 60.0,  # frames/s, end to end with recorded boxes
    "match_ms_100k": 5.0,  # ms per frame at 100,000 landmarks
}
GOAL_MAP_SIZE = 100_000
DESK = "tum_fr1_desk_9"
MB = 1024.0 * 1024.0


class SpeedSizes(Record):
    """How much each sub-measurement does; tests pass tiny ones."""

    model_config = ConfigDict(frozen=True)

    map_sizes: tuple[int, ...] = (100, 1_000, 10_000, 100_000)  # landmarks
    match_frames: int = 100  # frame graphs timed per map size and case
    objects_per_frame: int = 6
    descriptors_per_landmark: int = 16
    descriptors_per_object: int = 64  # a frame's keypoints in one box
    checkpoints: tuple[int, ...] = (100, 1_000, 10_000)  # keyframes
    batch_budget_s: float = 20.0  # largest batch solve attempted (predicted seconds)
    memory_minutes: float = 10.0
    detector_repeats: int = 5  # passes over the real TUM frames

    @classmethod
    def for_mode(cls, quick: bool) -> SpeedSizes:
        if not quick:
            return cls()
        return cls(match_frames=50, checkpoints=(100, 1_000), memory_minutes=2.0)


class FrameTimes(Record):
    """Median, 95th percentile, mean and max (ms) of ``n`` per-frame times (None: no frames).
    The mean is what sets a frame rate; the median is the typical frame."""

    n: int
    median_ms: float | None = None
    p95_ms: float | None = None
    mean_ms: float | None = None
    max_ms: float | None = None

    @classmethod
    def of(cls, seconds: Sequence[float], **figures: Any) -> FrameTimes:
        """The summary of per-frame times (s); ``figures``: a subclass's own fields."""
        ms = 1e3 * np.asarray(seconds, dtype=float)
        if len(ms) == 0:
            return cls(n=0, **figures)
        return cls(
            n=int(len(ms)),
            median_ms=float(np.median(ms)),
            p95_ms=float(np.percentile(ms, 95)),
            mean_ms=float(ms.mean()),
            max_ms=float(ms.max()),
            **figures,
        )


def shared_paths(shared: Path | None) -> tuple[Path | None, Path | None]:
    """The real TUM fr1/desk colour folder and the FastestDet model, each None when absent.

    ``shared`` may be the shared folder (``../shared``) or its data folder (``../shared/data``).
    """
    if shared is None:
        return None, None
    shared = Path(shared)
    roots = [shared, shared.parent] if shared.name == "data" else [shared]
    rgb = next((r / "data" / DESK / "rgb" for r in roots if (r / "data" / DESK).is_dir()), None)
    if rgb is None and (shared / DESK / "rgb").is_dir():
        rgb = shared / DESK / "rgb"
    model = next(
        (
            r / "models" / "fastestdet" / "FastestDet.onnx"
            for r in roots
            if (r / "models" / "fastestdet" / "FastestDet.onnx").is_file()
        ),
        None,
    )
    return rgb, model

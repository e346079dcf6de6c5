"""vision_msgs detections (Humble's 4.x Detection2DArray) as Detections, by colour image."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from semantic.errors import InputError
from semantic.io.rosbag.bag import stamp
from semantic.io.sequence import color_stamps
from semantic.types import Detection


def _detection(msg: Any) -> Detection | None:
    """A vision_msgs Detection2D as a Detection (None: no hypothesis); ValueError if invalid."""
    if not msg.results:
        return None
    best = max(msg.results, key=lambda r: r.hypothesis.score)
    name, score = best.hypothesis.class_id, float(best.hypothesis.score)
    box = msg.bbox
    center = box.center.position
    if not 0.0 <= score <= 1.0:
        raise ValueError(f"score {score} of {name!r} outside [0, 1]")
    if box.size_x < 0 or box.size_y < 0:
        raise ValueError(f"negative box size for {name!r}")
    half = np.array([box.size_x, box.size_y]) / 2.0
    c = np.array([center.x, center.y])
    return Detection(name, score, np.concatenate([c - half, c + half]))


def detection_list(msg: Any, path: Path, topic: str) -> list[Detection]:
    """The detections of a Detection2DArray (those with a hypothesis); errors name the message."""
    try:
        found = [_detection(d) for d in msg.detections]
    except ValueError as exc:
        raise InputError(
            path,
            f"topic {topic} (reader.bag.detections), stamp {stamp(msg.header):.9f}: {exc}",
        ) from None
    return [d for d in found if d is not None]


def detections_by_image(
    rows: list[tuple[float, list[Detection]]], t_color: np.ndarray, path: Path, topic: str
) -> dict[float, list[Detection]]:
    """Each message's detections under the (N,) colour image time it is stamped with."""
    keys = color_stamps(t_color, np.array([t for t, _ in rows], dtype=np.float64))
    out: dict[float, list[Detection]] = {}
    for (t, detections), key in zip(rows, keys, strict=True):
        if np.isnan(key):
            raise InputError(
                path,
                f"topic {topic} (reader.bag.detections): stamp {t:.9f} is no colour image's",
            )
        out.setdefault(float(key), []).extend(detections)
    return out

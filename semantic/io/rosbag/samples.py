"""A scan's rows as the reader's arrays: where each image is, IMU and range samples."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from semantic.errors import InputError
from semantic.io.rosbag.scan import Scan
from semantic.types import ImuSamples, RangeSamples


@dataclass(frozen=True)
class ImageIndex:
    """Where the messages of an image topic are: header stamps and log times, by stamp."""

    topic: str
    msgtype: str
    t: np.ndarray  # (N,) s
    log_ns: np.ndarray  # (N,) int64, what finds the message again


def _sorted_unique(t: np.ndarray, path: Path, topic: str, key: str) -> np.ndarray:
    """Order of ``t`` by time; two messages with one stamp are an error."""
    order = np.argsort(t, kind="stable")
    dup = np.flatnonzero(np.diff(t[order]) <= 0)
    if len(dup):
        raise InputError(
            path, f"topic {topic} (reader.bag.{key}): two messages stamped {t[order][dup[0]]:.9f}"
        )
    return order


def image_index(scan: Scan, role: str) -> ImageIndex:
    """The images of ``role`` ('color' or 'depth') in stamp order; the topic must have some."""
    topic = scan.topics[role]
    rows = scan.rows.get(role, [])
    if not rows:
        raise InputError(scan.path, f"topic {topic} (reader.bag.{role}) has no messages")
    t = np.array([r[0] for r in rows], dtype=np.float64)
    ns = np.array([r[1] for r in rows], dtype=np.int64)
    order = _sorted_unique(t, scan.path, topic, role)
    return ImageIndex(topic, scan.types[role], t[order], ns[order])


def imu_samples(scan: Scan) -> ImuSamples | None:
    """The IMU messages in stamp order (None: no IMU topic)."""
    if "imu" not in scan.topics:
        return None
    rows = np.array(scan.rows.get("imu", []), dtype=np.float64).reshape(-1, 7)
    rows = rows[np.argsort(rows[:, 0], kind="stable")]
    return ImuSamples(rows[:, 0], rows[:, 1:4], rows[:, 4:7])


def range_samples(scan: Scan) -> RangeSamples | None:
    """The finite ranges in stamp order (None: no rangefinder topic)."""
    if "range" not in scan.topics:
        return None
    rows = np.array(scan.rows.get("range", []), dtype=np.float64).reshape(-1, 2)
    rows = rows[np.argsort(rows[:, 0], kind="stable")]
    rows = rows[np.isfinite(rows[:, 1])]  # +-inf: no return or too close (REP 117)
    if (rows[:, 1] < 0).any():
        at = rows[np.argmax(rows[:, 1] < 0), 0]
        raise InputError(
            scan.path,
            f"topic {scan.topics['range']} (reader.bag.range): negative range at {at:.9f}",
        )
    return RangeSamples(rows[:, 0], rows[:, 1])

"""Opening a bag and reading its messages; every read error becomes one line naming the bag."""

from __future__ import annotations

import sqlite3
import struct
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import apsw
import numpy as np
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.rosbag2 import ReaderError

from semantic.errors import InputError
from semantic.io.rosbag.typestore import humble_typestore

# what rosbags and its storages raise on a bag they cannot read
BAG_ERRORS = (
    AnyReaderError,
    ReaderError,
    sqlite3.Error,
    apsw.Error,  # the sqlite3 storage's driver
    OSError,
    ValueError,
    KeyError,
    struct.error,
)


def one_line(exc: BaseException) -> str:
    """An exception's text on one line (YAML errors span several)."""
    return " ".join(str(exc).split())


def _check_layout(path: Path) -> Path:
    """What AnyReader opens: the path, or the one ROS 1 .bag file of a folder."""
    if not path.exists():
        raise InputError(path, "bag not found")
    if path.is_dir() and not (path / "metadata.yaml").is_file():
        ros1 = sorted(path.glob("*.bag"))
        if len(ros1) == 1:
            return ros1[0]
        raise InputError(
            path / "metadata.yaml",
            "not found: a ROS 2 bag folder needs it (rebuild it with `ros2 bag reindex`, or "
            "open the .db3/.mcap/.bag file itself)",
        )
    return path


@contextmanager
def open_bag(path: Path) -> Iterator[AnyReader]:
    """The bag open for reading: a ROS 2 folder with metadata.yaml, a .db3/.mcap file, a ROS 1
    .bag file or a folder holding one."""
    bag = _check_layout(path)
    try:
        reader = AnyReader([bag], default_typestore=humble_typestore())
        reader.open()
    except BAG_ERRORS as exc:
        kind = "ROS 1" if bag.suffix == ".bag" else "ROS 2"
        raise InputError(path, f"not a readable {kind} bag ({one_line(exc)})") from None
    try:
        yield reader
    finally:
        reader.close()


def messages(
    reader: AnyReader,
    path: Path,
    topics: list[str],
    start: int | None = None,
    stop: int | None = None,
) -> Iterator[tuple[str, int, Any]]:
    """(topic, log time ns, message) of ``topics`` in log-time order; read errors name the bag."""
    by_topic = reader.topics
    connections = [c for t in topics for c in by_topic[t].connections]
    try:
        for conn, log_ns, raw in reader.messages(connections, start, stop):
            yield conn.topic, log_ns, reader.deserialize(raw, conn.msgtype)
    except BAG_ERRORS as exc:
        raise InputError(
            path, f"cannot read messages of {', '.join(topics)} ({one_line(exc)})"
        ) from None


def stamp(header: Any) -> float:
    """A header's stamp in seconds."""
    # integer nanoseconds first: one rounding, so a stamp written from a float reads back equal
    return (header.stamp.sec * 1_000_000_000 + header.stamp.nanosec) / 1_000_000_000


def float32(value: float) -> float:
    """A float32 field as the shortest decimal that rounds to it: 0.05, not 0.0500000007."""
    return float(str(np.float32(value)))


def frame_id(name: str) -> str:
    """A TF frame name as the bag's other messages spell it."""
    return name.lstrip("/")  # ROS 1 style "/base_link" names the same frame

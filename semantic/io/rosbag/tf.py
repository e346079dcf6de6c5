"""Poses in messages as TUM rows, and the /tf_static tree that links frames."""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np

from semantic.geometry import poses_from_tum
from semantic.io.rosbag.bag import frame_id


def pose_row(position: Any, orientation: Any) -> list[float]:
    """[tx, ty, tz, qx, qy, qz, qw] of a position and orientation."""
    o = orientation
    return [position.x, position.y, position.z, o.x, o.y, o.z, o.w]


def transform_row(transform: Any) -> list[float]:
    """[tx, ty, tz, qx, qy, qz, qw] of a geometry_msgs Transform."""
    return pose_row(transform.translation, transform.rotation)


class StaticTf:
    """The /tf_static tree: T_a_b between any two frames it links, either direction."""

    def __init__(self) -> None:
        self.edges: dict[str, dict[str, np.ndarray]] = {}

    def add(self, parent: str, child: str, T_parent_child: np.ndarray) -> None:
        self.edges.setdefault(parent, {})[child] = T_parent_child
        self.edges.setdefault(child, {})[parent] = np.linalg.inv(T_parent_child)

    def add_message(self, msg: Any) -> None:
        """Every transform of a TFMessage."""
        for tr in msg.transforms:
            T = poses_from_tum(np.array(transform_row(tr.transform)))[0]
            self.add(frame_id(tr.header.frame_id), frame_id(tr.child_frame_id), T)

    def lookup(self, a: str, b: str) -> np.ndarray | None:
        """(4, 4) T_a_b, or None when no chain of static transforms links the frames."""
        found = {a: np.eye(4)}
        queue = deque([a])
        while queue:
            frame = queue.popleft()
            for other, T in self.edges.get(frame, {}).items():
                if other not in found:
                    found[other] = found[frame] @ T
                    queue.append(other)
        return found.get(b)

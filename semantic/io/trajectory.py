"""TUM trajectory files (``timestamp tx ty tz qx qy qz qw``) and their interpolation."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from semantic.errors import InputError
from semantic.geometry import interpolate_poses, poses_from_tum, poses_to_tum
from semantic.io.textfile import read_numbers, timestamps, write_table


@dataclass(frozen=True)
class Trajectory:
    """Time-stamped poses: t (N,) s strictly increasing, poses (N, 4, 4) T_world_frame."""

    t: np.ndarray
    poses: np.ndarray

    def __len__(self) -> int:
        return len(self.t)

    def interpolate(self, t_query: np.ndarray, max_gap: float) -> tuple[np.ndarray, np.ndarray]:
        """Poses at ``t_query`` (M,) and a (M,) validity mask.

        A query is valid when it falls on a sample (within 1 us) or between two samples at most
        ``max_gap`` seconds apart (within 1 us: 10 Hz stamps are 0.1 s apart only to rounding);
        invalid entries hold the identity.
        """
        t_query = np.asarray(t_query, dtype=float)
        out = np.tile(np.eye(4), (len(t_query), 1, 1))
        n = len(self.t)
        if n == 0:
            return out, np.zeros(len(t_query), bool)
        idx = np.searchsorted(self.t, t_query)  # first sample at or after the query
        hi = np.clip(idx, 0, n - 1)
        lo = np.clip(idx - 1, 0, n - 1)
        exact = (np.abs(self.t[hi] - t_query) <= 1e-6) | (np.abs(self.t[lo] - t_query) <= 1e-6)
        bracketed = (idx > 0) & (idx < n) & (self.t[hi] - self.t[lo] <= max_gap + 1e-6)
        valid = exact | bracketed
        if n == 1:
            out[valid] = self.poses[0]
        elif valid.any():
            tq = np.clip(t_query[valid], self.t[0], self.t[-1])
            out[valid] = interpolate_poses(self.t, self.poses, tq)
        return out, valid


def read_tum_trajectory(path: Path) -> Trajectory:
    table = read_numbers(path, 8)
    t = timestamps(table)
    rows = table.floats(slice(1, 8))
    norms = np.linalg.norm(rows[:, 3:7], axis=1)
    bad = np.abs(norms - 1.0) > 1e-2
    if bad.any():
        row = int(np.argmax(bad))
        raise InputError(path, f"quaternion norm {norms[row]:.4f} is not 1", table.line_of(row))
    return Trajectory(t, poses_from_tum(rows))


def write_tum_trajectory(path: Path, traj: Trajectory, header: str = "") -> None:
    """Write TUM rows with 9-decimal timestamps (ns precision survives the round trip)."""
    rows = [
        f"{t:.9f} " + " ".join(f"{v:.9f}" for v in r)
        for t, r in zip(traj.t, poses_to_tum(traj.poses), strict=True)
    ]
    head = (header + "\n" if header else "") + "timestamp tx ty tz qx qy qz qw"
    write_table(path, head, rows)

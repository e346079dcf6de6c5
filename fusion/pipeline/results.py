"""A run's result folder: ``results/<sequence>_<YYYYmmdd-HHMMSS>/`` and a ``latest`` link.

Files are written line by line as the run goes, so a run that fails late keeps what it wrote.
"""

from __future__ import annotations

import json
import os
from datetime import datetime
from pathlib import Path
from types import TracebackType
from typing import TextIO

import numpy as np
from pydantic import BaseModel

from semantic.config import dump_yaml
from semantic.geometry import poses_to_tum
from semantic.measurement import FrameResult


def make_result_folder(root: Path, sequence_name: str) -> Path:
    """A new timestamped folder under ``root``; ``root/latest`` points to it."""
    root.mkdir(parents=True, exist_ok=True)
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    folder = root / f"{sequence_name}_{stamp}"
    n = 1
    while folder.exists():
        n += 1
        folder = root / f"{sequence_name}_{stamp}-{n}"
    folder.mkdir()
    latest = root / "latest"
    tmp = root / ".latest.tmp"
    if tmp.is_symlink() or tmp.exists():
        tmp.unlink()
    os.symlink(folder.name, tmp)
    tmp.replace(latest)
    return folder


MEASUREMENT_HEADER = (
    "semantic fixes, one line per frame\n"
    "timestamp status accepted n_objects n_inliers tx ty tz qx qy qz qw "
    "sigma_xyz_m sigma_rot_deg icp_fitness icp_rmse reason"
)


class ResultWriter:
    """Streams trajectory.txt and measurements.txt; writes config.yaml and metrics.json."""

    def __init__(self, folder: Path, config: BaseModel) -> None:
        self.folder = folder
        (folder / "config.yaml").write_text(dump_yaml(config), encoding="utf-8")
        self._trajectory = self._open(
            "trajectory.txt", "camera poses (TUM)\ntimestamp tx ty tz qx qy qz qw"
        )
        self._measurements = self._open("measurements.txt", MEASUREMENT_HEADER)

    def _open(self, name: str, header: str) -> TextIO:
        f = open(self.folder / name, "w", encoding="utf-8")  # noqa: SIM115 (kept open)
        f.write("".join(f"# {h}\n" for h in header.splitlines()))
        f.flush()
        return f

    def pose(self, t: float, T_world_camera: np.ndarray) -> None:
        row = " ".join(f"{v:.9f}" for v in poses_to_tum(T_world_camera)[0])
        self._trajectory.write(f"{t:.9f} {row}\n")
        self._trajectory.flush()

    def measurement(self, result: FrameResult, accepted: bool) -> None:
        if result.localized:
            row = " ".join(f"{v:.6f}" for v in poses_to_tum(result.T_world_camera)[0])
            sd = np.sqrt(np.clip(np.diag(result.covariance), 0, None))
            fitness = f"{result.icp_fitness:.3f}" if result.icp_fitness is not None else "nan"
            rmse = f"{result.icp_rmse:.4f}" if result.icp_rmse is not None else "nan"
            line = (
                f"{result.timestamp:.9f} fix {int(accepted)} {result.n_objects} "
                f"{result.n_inliers} {row} {np.linalg.norm(sd[3:]):.4f} "
                f"{np.rad2deg(np.linalg.norm(sd[:3])):.3f} {fitness} {rmse} -"
            )
        else:
            nan7 = " ".join(["nan"] * 7)
            reason = result.reason.replace(" ", "_")
            line = (
                f"{result.timestamp:.9f} none 0 {result.n_objects} 0 {nan7} nan nan nan nan "
                f"{reason}"
            )
        self._measurements.write(line + "\n")
        self._measurements.flush()

    def metrics(self, values: dict) -> None:
        path = self.folder / "metrics.json"
        path.write_text(json.dumps(values, indent=2, sort_keys=True) + "\n", encoding="utf-8")

    def close(self) -> None:
        self._trajectory.close()
        self._measurements.close()

    def __enter__(self) -> ResultWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

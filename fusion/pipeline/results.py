"""A run's result folder: ``results/<sequence>_<YYYYmmdd-HHMMSS>/`` and a ``latest`` link.

Files are written line by line as the run goes, so a run that fails late keeps what it wrote.
"""

from __future__ import annotations

import json
import os
from contextlib import AbstractContextManager, ExitStack
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

import numpy as np
from pydantic import BaseModel, ValidationError

from fusion.estimator.base import Estimate
from fusion.pipeline.frame_step import FrameStep
from fusion.pipeline.metrics import RunMetrics
from fusion.pipeline.odom import OdomChain, OdomPose
from semantic.config import dump_yaml, read_yaml
from semantic.errors import InputError
from semantic.frontend.measurement import FrameResult
from semantic.geometry import poses_from_tum, poses_to_tum
from semantic.io.textfile import LineFile, read_table, timestamps, write_text_atomic
from semantic.io.trajectory import Trajectory, read_tum_trajectory

_NAME_BYTES = 200  # of a result folder's name taken from the sequence's (255 at most in all)
COMPLETE = "complete"
INTERRUPTED = "interrupted"


def make_result_folder(root: Path, sequence_name: str) -> Path:
    """A new timestamped folder under ``root``, made in one step (``-2``, ``-3``.. appended
    when another run took the name first); ``latest`` moves only when the run completes."""
    root.mkdir(parents=True, exist_ok=True)
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    # a file name holds 255 bytes: a long sequence name is cut (its start says which it is)
    base = sequence_name.encode()[:_NAME_BYTES].decode(errors="ignore")
    name = f"{base}_{stamp}"
    n = 1
    while True:
        folder = root / (name if n == 1 else f"{name}-{n}")
        try:
            folder.mkdir()
            return folder
        except FileExistsError:
            n += 1


def mark_latest(folder: Path) -> None:
    """Point ``latest`` beside ``folder`` to it (through a temporary link: never dangling)."""
    root = folder.parent
    tmp = root / f".latest.{os.getpid()}.tmp"  # one per process: runs may finish together
    tmp.unlink(missing_ok=True)
    os.symlink(folder.name, tmp)
    tmp.replace(root / "latest")


def failure_status(exc: BaseException) -> str:
    """The status a run ended by ``exc`` leaves: interrupted, or failed with the reason."""
    if isinstance(exc, KeyboardInterrupt):
        return INTERRUPTED
    reason = " ".join(str(exc).split()) or type(exc).__name__
    return f"failed: {reason}"


def incomplete_note(folder: Path) -> str | None:
    """Why a result folder holds a partial run (None when the run completed, or when its
    metrics.json is unreadable: reading the result then says so)."""
    try:
        data = json.loads((Path(folder) / "metrics.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    status = data.get("status") if isinstance(data, dict) else COMPLETE
    if status == COMPLETE:
        return None
    if not isinstance(status, str):
        return f"{folder}: the run has no status (it never finished, or predates run status)"
    return f"{folder}: partial results, the run's status is '{status}'"


MEASUREMENT_HEADER = (
    "semantic fixes, one line per frame; status fix, partial (directions the map's geometry "
    "leaves free are the prediction's) or none\n"
    "timestamp status accepted n_objects n_inliers tx ty tz qx qy qz qw "
    "sigma_xyz_m sigma_rot_deg icp_fitness icp_rmse reason"
)


ESTIMATE_HEADER = (
    "fused estimates, one line per frame after initialisation\n"
    "timestamp status tx ty tz qx qy qz qw covariance(36, row-major)\n"
    "covariance: marginal 6x6 of T_world_camera, GTSAM order [rotation (rad), translation (m)]"
    " for a right (camera-frame) perturbation"
)


ODOM_HEADER = (
    "the camera in REP 105's odom frame, one line per frame after initialisation: the\n"
    "front-end's RGB-D odometry chained from the first estimate (where it failed, the\n"
    "estimate's motion over the frame); continuous, map -> odom carries the corrections\n"
    "timestamp tx ty tz qx qy qz qw step_covariance(36, row-major; NaN: bridged)\n"
    "step_covariance: of the motion since the previous line, GTSAM order [rotation (rad),"
    " translation (m)] for a right (camera-frame) perturbation"
)


class ResultWriter(AbstractContextManager["ResultWriter"]):
    """Streams trajectory.txt, measurements.txt, estimates.txt and odom.txt (fused runs);
    writes config.yaml and metrics.json."""

    def __init__(self, folder: Path, config: BaseModel) -> None:
        self.folder = folder
        write_text_atomic(folder / "config.yaml", dump_yaml(config))
        self._files = ExitStack()  # the line files opened so far, closed together
        self._trajectory = self._open(
            "trajectory.txt", "camera poses (TUM)\ntimestamp tx ty tz qx qy qz qw"
        )
        self._measurements = self._open("measurements.txt", MEASUREMENT_HEADER)
        self._estimates: LineFile | None = None
        self._odom: LineFile | None = None
        self._odom_chain = OdomChain()

    def _open(self, name: str, header: str) -> LineFile:
        f = LineFile(self.folder / name, header)
        self._files.callback(f.close)
        return f

    def pose(self, t: float, T_world_camera: np.ndarray) -> None:
        row = " ".join(f"{v:.9f}" for v in poses_to_tum(T_world_camera)[0])
        self._trajectory.write(f"{t:.9f} {row}\n")

    def measurement(self, result: FrameResult, accepted: bool) -> None:
        if result.localized:
            row = " ".join(f"{v:.6f}" for v in poses_to_tum(result.T_world_camera)[0])
            sd = np.sqrt(np.clip(np.diag(result.covariance), 0, None))
            fitness = f"{result.icp_fitness:.3f}" if result.icp_fitness is not None else "nan"
            rmse = f"{result.icp_rmse:.4f}" if result.icp_rmse is not None else "nan"
            line = (
                f"{result.timestamp:.9f} {'fix' if result.full else 'partial'} {int(accepted)} "
                f"{result.n_objects} "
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

    def estimate(self, estimate: Estimate) -> None:
        """A fused estimate with its status and covariance (skipped while not initialised)."""
        if estimate.T_world_camera is None:
            return
        if self._estimates is None:
            self._estimates = self._open("estimates.txt", ESTIMATE_HEADER)
        pose = " ".join(f"{v:.9f}" for v in poses_to_tum(estimate.T_world_camera)[0])
        cov = estimate.covariance if estimate.covariance is not None else np.full((6, 6), np.nan)
        cov_text = " ".join(f"{v:.6e}" for v in np.asarray(cov).ravel())
        self._estimates.write(
            f"{estimate.timestamp:.9f} {estimate.status.value} {pose} {cov_text}\n"
        )

    def odom(self, pose: OdomPose) -> None:
        if self._odom is None:
            self._odom = self._open("odom.txt", ODOM_HEADER)
        row = " ".join(f"{v:.9f}" for v in poses_to_tum(pose.T_odom_camera)[0])
        cov = pose.step_covariance if pose.step_covariance is not None else np.full(36, np.nan)
        cov_text = " ".join(f"{v:.6e}" for v in np.asarray(cov).ravel())
        self._odom.write(f"{pose.t:.9f} {row} {cov_text}\n")

    def on_step(self, step: FrameStep) -> None:
        """A step as observer: its estimate and odom pose, its fix (as the estimator judged
        it: an injected false one in place of the front-end's) and the run's output pose, after
        the predictions at the colour frames without depth before it."""
        for prediction in step.predictions:
            if prediction.T_world_camera is not None:
                self.estimate(prediction)
                self.pose(prediction.timestamp, prediction.T_world_camera)
        if step.estimate is not None:
            self.estimate(step.estimate)
            e = step.estimate
            odom = self._odom_chain.step(
                step.timestamp, e.T_world_camera, e.covariance, step.output.odometry
            )
            if odom is not None:
                self.odom(odom)
        fed = step.fed.fix if step.fed.fix is not None and not step.fed.start else None
        self.measurement(fed if fed is not None else step.result, step.accepted)
        if step.pose is not None:
            self.pose(step.timestamp, step.pose)

    def metrics(self, values: dict, status: str) -> None:
        """metrics.json with the run's ``status``: complete, interrupted or failed: reason."""
        path = self.folder / "metrics.json"
        text = json.dumps({**values, "status": status}, indent=2, sort_keys=True) + "\n"
        write_text_atomic(path, text)

    def close(self) -> None:
        self._files.close()

    def __exit__(self, *exc_info: object) -> None:
        self.close()


@dataclass(frozen=True)
class FusedTrack:
    """estimates.txt: t (N,), status (N,) str, poses (N, 4, 4), covariance (N, 6, 6)."""

    t: np.ndarray
    status: np.ndarray
    poses: np.ndarray
    covariance: np.ndarray


@dataclass(frozen=True)
class FixTrack:
    """measurements.txt rows that hold a fix, full or partial: t (K,), accepted (K,) bool,
    poses (K, 4, 4), full (K,) bool (False: partial);
    ``t_all`` (N,) and ``reason`` (N,) cover every frame ('-' where a fix was made)."""

    t: np.ndarray
    accepted: np.ndarray
    poses: np.ndarray
    n_inliers: np.ndarray
    t_all: np.ndarray
    reason: np.ndarray
    full: np.ndarray


@dataclass(frozen=True)
class RunResult:
    """What a result folder holds, read back."""

    folder: Path
    trajectory: Trajectory
    fixes: FixTrack
    fused: FusedTrack | None  # None: a semantic-only run
    metrics: RunMetrics
    config: dict
    odom: OdomTrack | None = None  # None: a semantic-only run, or one written before odom.txt


def read_estimates(path: Path) -> FusedTrack:
    table = read_table(path, 45)
    t = timestamps(table)
    pose_rows = table.floats(slice(2, 9))
    cov_values = np.array(
        [[float(v) for v in row[9:45]] for row in table.fields], dtype=np.float64
    ).reshape(-1, 6, 6)  # NaN allowed: an estimate without a covariance
    return FusedTrack(
        t,
        np.array(table.column(1), dtype=object),
        poses_from_tum(pose_rows).reshape(-1, 4, 4),
        cov_values,
    )


@dataclass(frozen=True)
class OdomTrack:
    """odom.txt: t (N,), poses (N, 4, 4) T_odom_camera, step_covariance (N, 6, 6) (NaN where
    the estimate bridged the frame)."""

    t: np.ndarray
    poses: np.ndarray
    step_covariance: np.ndarray


def read_odom(path: Path) -> OdomTrack:
    table = read_table(path, 44)
    cov = np.array([[float(v) for v in row[8:44]] for row in table.fields], dtype=np.float64)
    return OdomTrack(
        timestamps(table),
        poses_from_tum(table.floats(slice(1, 8))).reshape(-1, 4, 4),
        cov.reshape(-1, 6, 6),
    )


def read_measurements(path: Path) -> FixTrack:
    table = read_table(path, 17)
    t_all = timestamps(table)
    status = np.array(table.column(1))
    rows = np.flatnonzero((status == "fix") | (status == "partial"))
    fix_fields = [table.fields[k] for k in rows]
    values = np.array([[float(v) for v in f[2:12]] for f in fix_fields]).reshape(-1, 10)
    for k, row in zip(rows, values, strict=True):
        if not np.isfinite(row).all():
            raise InputError(path, "NaN in a fix's pose", table.line_of(int(k)))
    return FixTrack(
        t_all[rows],
        values[:, 0].astype(bool),
        poses_from_tum(values[:, 3:10]).reshape(-1, 4, 4),
        values[:, 2].astype(int),
        t_all,
        np.array(table.column(16), dtype=object),
        status[rows] == "fix",
    )


def read_result(folder: Path) -> RunResult:
    """Read a result folder written by ``semfuse run`` (a missing file is an InputError)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(folder, "result folder not found")
    metrics_path = folder / "metrics.json"
    try:
        metrics = json.loads(metrics_path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(metrics_path, "file not found") from None
    except json.JSONDecodeError as exc:
        raise InputError(metrics_path, f"not JSON ({exc.msg})", exc.lineno) from None
    if isinstance(metrics, dict):
        metrics.pop("status", None)  # the run's, not a figure (see incomplete_note)
    try:
        metrics = RunMetrics.from_json(metrics)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first["loc"])
        raise InputError(metrics_path, f"not a run's metrics ({where}: {first['msg']})") from None
    estimates, odom = folder / "estimates.txt", folder / "odom.txt"
    return RunResult(
        folder,
        read_tum_trajectory(folder / "trajectory.txt"),
        read_measurements(folder / "measurements.txt"),
        read_estimates(estimates) if estimates.exists() else None,
        metrics,
        read_yaml(folder / "config.yaml") or {},
        read_odom(odom) if odom.exists() else None,
    )

"""evo's interface beside its numbers: pose relations, RPE pairs by frames, path or angle (all
pairs or consecutive ones), and result zips that ``evo_res`` reads. Written from evo's
definitions (evo is GPL-3: the tests cross-check against it, nothing here imports it).

- APE error pose ``E = est^-1 gt``; RPE ``E = (gt_i^-1 gt_j)^-1 (est_i^-1 est_j)``.
- Relations: ``full`` ||E - I||_F, ``trans_part`` |t_E| (APE: |p_est - p_gt|), ``rot_part``
  ||R_E - I||_F, ``angle_deg`` / ``angle_rad`` the angle of R_E, ``point_distance`` (APE: as
  trans_part; RPE: | |gt_j - gt_i| - |est_j - est_i| |).
- Pairs (of the estimate's poses, as evo's ``pairs_from_reference=False``): ``f`` every
  delta-th pose, or with ``all_pairs`` each pose and the one delta after it; ``m`` / ``d`` /
  ``r`` successive anchors where the path length or the accumulated rotation angle since the
  last reaches delta, or with ``all_pairs`` each pose and the first one whose path or direct
  angle from it is within ``rel_tol`` x delta of delta.
"""

from __future__ import annotations

import io
import json
import zipfile
from collections.abc import Sequence
from pathlib import Path
from typing import Literal

import numpy as np

from semantic.geometry import invert, rotation_angle

PoseRelation = Literal["full", "trans_part", "rot_part", "angle_deg", "angle_rad", "point_distance"]
POSE_RELATIONS: dict[str, tuple[str, str]] = {  # evo's name of each, and its errors' unit
    "full": ("full transformation", "unit-less"),
    "trans_part": ("translation part", "m"),
    "rot_part": ("rotation part", "unit-less"),
    "angle_deg": ("rotation angle in degrees", "deg"),
    "angle_rad": ("rotation angle in radians", "rad"),
    "point_distance": ("point distance", "m"),
}
EVO_REL_TOL = 0.1  # evo's rel_delta_tol: all-pairs matches within 10 % of delta


def _of_error_poses(E: np.ndarray, relation: PoseRelation) -> np.ndarray:
    """(K,) errors of the (K, 4, 4) error poses under ``relation``."""
    if relation == "full":
        return np.linalg.norm(E - np.eye(4), axis=(1, 2))
    if relation in ("trans_part", "point_distance"):
        return np.linalg.norm(E[:, :3, 3], axis=1)
    if relation == "rot_part":
        return np.linalg.norm(E[:, :3, :3] - np.eye(3), axis=(1, 2))
    angle = rotation_angle(E[:, :3, :3])
    return np.rad2deg(angle) if relation == "angle_deg" else angle


def ape_errors(T_est: np.ndarray, T_gt: np.ndarray, relation: PoseRelation) -> np.ndarray:
    """(K,) APE of associated (K, 4, 4) poses under ``relation``."""
    if relation in ("trans_part", "point_distance"):
        return np.linalg.norm(T_est[:, :3, 3] - T_gt[:, :3, 3], axis=1)
    return _of_error_poses(invert(T_est) @ T_gt, relation)


def rpe_error_poses(T_est: np.ndarray, T_gt: np.ndarray, pairs: np.ndarray) -> np.ndarray:
    """(P, 4, 4) RPE error poses of associated (K, 4, 4) poses over index ``pairs`` (P, 2)."""
    i, j = pairs[:, 0], pairs[:, 1]
    return invert(invert(T_gt[i]) @ T_gt[j]) @ (invert(T_est[i]) @ T_est[j])


def rpe_errors(
    T_est: np.ndarray, T_gt: np.ndarray, pairs: np.ndarray, E: np.ndarray, relation: PoseRelation
) -> np.ndarray:
    """(P,) RPE over ``pairs`` (P, 2) under ``relation``, from their error poses ``E``."""
    if relation == "point_distance":
        i, j = pairs[:, 0], pairs[:, 1]
        gt = np.linalg.norm(T_gt[j, :3, 3] - T_gt[i, :3, 3], axis=1)
        est = np.linalg.norm(T_est[j, :3, 3] - T_est[i, :3, 3], axis=1)
        return np.abs(gt - est)
    return _of_error_poses(E, relation)


def successive_pairs(anchors: Sequence[int] | np.ndarray) -> np.ndarray:
    """(P, 2) pairs of successive anchors."""
    a = [int(k) for k in anchors]
    return np.array(list(zip(a, a[1:], strict=False)), np.int64).reshape(-1, 2)


def frame_pairs(n: int, delta: int, all_pairs: bool) -> np.ndarray:
    """(P, 2) pairs of ``n`` poses ``delta`` frames apart."""
    if all_pairs:
        i = np.arange(max(n - delta, 0))
        return np.stack([i, i + delta], axis=1).astype(np.int64)
    return successive_pairs(list(range(0, n, delta)))


def accumulated_pairs(steps: np.ndarray, delta: float) -> np.ndarray:
    """(P, 2) successive anchors where the sum of ``steps`` (N - 1,) (path lengths or angles
    between neighbouring poses) since the previous anchor reaches ``delta``."""
    anchors, since = [0], 0.0
    for k, step in enumerate(steps, start=1):
        since += float(step)
        if since >= delta:
            anchors.append(k)
            since = 0.0
    return successive_pairs(anchors)


def path_pairs_all(positions: np.ndarray, delta: float, rel_tol: float) -> np.ndarray:
    """(P, 2) each pose and the later one whose path from it is nearest ``delta`` metres, if
    within ``rel_tol`` x delta of it (evo's all-pairs path filter)."""
    path = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(positions, axis=0), axis=1))])
    pairs = []
    for i in range(len(path) - 1):
        ahead = path[i + 1 :] - path[i]
        k = int(np.argmin(np.abs(ahead - delta)))
        if abs(ahead[k] - delta) <= delta * rel_tol:
            pairs.append((i, i + 1 + k))
    return np.array(pairs, dtype=np.int64).reshape(-1, 2)


def angle_pairs_all(rotations: np.ndarray, delta: float, rel_tol: float) -> np.ndarray:
    """(P, 2) every pair (i < j) whose direct rotation angle is within ``rel_tol`` x delta of
    ``delta`` radians (evo's all-pairs angle filter)."""
    pairs = []
    for i in range(len(rotations) - 1):
        angles = rotation_angle(rotations[i].T @ rotations[i + 1 :])
        near = np.flatnonzero(np.abs(angles - delta) <= delta * rel_tol)
        pairs += [(i, i + 1 + int(k)) for k in near]
    return np.array(pairs, dtype=np.int64).reshape(-1, 2)


def stats(errors: np.ndarray) -> dict[str, float]:
    """evo's statistics of an error array: rmse, mean, median, std, min, max, sse."""
    e = np.asarray(errors, dtype=np.float64)
    return {
        "rmse": float(np.sqrt(np.mean(e**2))),
        "mean": float(np.mean(e)),
        "median": float(np.median(e)),
        "std": float(np.std(e)),
        "min": float(np.min(e)),
        "max": float(np.max(e)),
        "sse": float(np.sum(e**2)),
    }


def write_result_zip(
    path: Path,
    metric: Literal["APE", "RPE"],
    relation: PoseRelation,
    title: str,
    names: tuple[str, str],
    errors: np.ndarray,
    timestamps: np.ndarray,
) -> Path:
    """An evo result zip (``evo_res`` reads it): info.json, stats.json, error_array.npy and,
    with ``timestamps`` (K,) of the errors, timestamps.npy and seconds_from_start.npy."""
    name, unit = POSE_RELATIONS[relation]
    info = {
        "title": f"{metric} w.r.t. {name}\n{title}",
        "ref_name": names[0],
        "est_name": names[1],
        "label": f"{metric} ({unit})",
    }
    arrays = {"error_array": np.asarray(errors, dtype=np.float64)}
    if len(timestamps):
        arrays["timestamps"] = np.asarray(timestamps, dtype=np.float64)
        arrays["seconds_from_start"] = arrays["timestamps"] - arrays["timestamps"][0]
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("info.json", json.dumps(info))
        archive.writestr("stats.json", json.dumps(stats(errors)))
        for name, array in arrays.items():
            buffer = io.BytesIO()
            np.save(buffer, array)
            archive.writestr(f"{name}.npy", buffer.getvalue())
    return path

"""Accuracy of estimates against ground truth."""

from __future__ import annotations

import numpy as np

from semantic.geometry import rotation_angle


def pose_errors(T_est: np.ndarray, T_gt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position error (N,) in m and rotation error (N,) in deg of (N, 4, 4) pose pairs."""
    pos = np.linalg.norm(T_est[:, :3, 3] - T_gt[:, :3, 3], axis=1)
    rot = np.rad2deg(rotation_angle(np.swapaxes(T_gt[:, :3, :3], 1, 2) @ T_est[:, :3, :3]))
    return pos, rot


def fix_metrics(
    T_fix: np.ndarray,
    T_gt: np.ndarray,
    n_frames: int,
    wrong_position: float = 0.25,
    wrong_rotation_deg: float = 10.0,
) -> dict[str, float]:
    """Semantic-fix quality: localized fraction, error statistics, fraction of wrong fixes.

    ``T_fix`` and ``T_gt`` are (N, 4, 4) for the N localized frames that have ground truth;
    ``n_frames`` counts all frames with ground truth.
    """
    out: dict[str, float] = {
        "frames": n_frames,
        "localized": len(T_fix),
        "localized_fraction": len(T_fix) / n_frames if n_frames else 0.0,
    }
    if len(T_fix) == 0:
        return out
    pos, rot = pose_errors(T_fix, T_gt)
    wrong = (pos > wrong_position) | (rot > wrong_rotation_deg)
    good_pos, good_rot = pos[~wrong], rot[~wrong]
    out.update(
        position_median_m=float(np.median(pos)),
        position_rmse_m=float(np.sqrt(np.mean(pos**2))),
        rotation_median_deg=float(np.median(rot)),
        rotation_rmse_deg=float(np.sqrt(np.mean(rot**2))),
        wrong_fixes=int(wrong.sum()),
        wrong_fix_fraction=float(wrong.mean()),
        wrong_fix_fraction_of_frames=float(wrong.sum() / n_frames),
    )
    if len(good_pos):
        out.update(
            correct_position_rmse_m=float(np.sqrt(np.mean(good_pos**2))),
            correct_rotation_rmse_deg=float(np.sqrt(np.mean(good_rot**2))),
        )
    return out

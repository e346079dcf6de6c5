"""Rolling-shutter de-skew of a depth cloud. No I/O.

A rolling-shutter sensor exposes its rows one after another over its readout time, so a
turning camera sees each row from its own pose: at 80 deg/s and a 33 ms readout the top and
bottom rows are 2.6 deg apart, which bends every surface ICP aligns. Each point is moved into
the camera's frame at the middle row's time, which is taken as the image's stamp.
"""

from __future__ import annotations

import numpy as np

from semantic.geometry import skew
from semantic.types import CameraIntrinsics


def row_offsets(points: np.ndarray, camera: CameraIntrinsics, readout: float) -> np.ndarray:
    """(N,) s: when each camera-frame point (N, 3) was exposed, relative to the middle row,
    for rows read top to bottom over ``readout`` s. The row is the undistorted projection's:
    a strong lens (TUM fr1) moves corner rows a few pixels, under 0.3 ms of readout."""
    rows = camera.fy * points[:, 1] / points[:, 2] + camera.cy
    return (np.clip(rows / camera.height, 0.0, 1.0) - 0.5) * readout


def deskew(
    points: np.ndarray, camera: CameraIntrinsics, twist: np.ndarray, readout: float
) -> np.ndarray:
    """(N, 3) the camera-frame points (N, 3) of a rolling-shutter depth image in the camera's
    frame at its middle row's time, for a camera moving at ``twist`` (6,): [angular (rad/s),
    linear (m/s)], both in the camera frame (T(t + dt) = T(t) Exp(dt twist)). A point exposed
    dt after the middle row is Exp(dt twist) applied to it: the rotation to second order
    (off by a sixth of the angle cubed: 0.01 mm at 3 m for 2 deg), the translation to first
    (a 2 deg turn bends it by 2 %, of millimetres). Unchanged without a readout or a motion.
    """
    twist = np.asarray(twist, dtype=np.float64)
    if readout == 0.0 or len(points) == 0 or not np.any(twist):
        return points
    dt = row_offsets(points, camera, readout)[:, None]
    W = skew(twist[:3])
    # R(dt) p = p + dt W p + dt^2 / 2 W^2 p + O(dt^3): two small products, not N Rodrigues
    return points + dt * (points @ W.T + twist[3:]) + 0.5 * dt * dt * (points @ (W @ W).T)

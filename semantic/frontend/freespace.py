"""Free space: a pose is wrong where it puts the map's surfaces in front of what the camera saw.

ICP judges a pose by the source points it pairs; a wrong basin can pair as many as the right
one where the map misses part of the view. The map's own surfaces, seen from the pose, say
more: wherever the depth image reads clearly farther than a map point at its pixel, the camera
saw through a surface the pose puts there. At the right pose that happens only at edges and
holes of the map; a pose decimetres off sees through walls.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from semantic.types import CameraIntrinsics, DepthNoise

_MIN_POINTS = 50  # map points with a depth reading below which nothing is judged
_MARGIN_BASE, _MARGIN_RELATIVE = 0.05, 0.03  # m, and per metre of range: edges, pose error


@dataclass(frozen=True)
class FreeSpace:
    """The map's surface points (world frame, thinned) and the sensor that looks at them."""

    points: np.ndarray  # (M, 3)
    camera: CameraIntrinsics
    noise: DepthNoise
    max_depth: float  # m

    def see_through(self, T_world_camera: np.ndarray, depth: np.ndarray) -> float | None:
        """Of the map points in view (within ``max_depth``, with a depth reading at their
        pixel), the fraction the (H, W) depth image (m, 0 = none) reads farther than by more
        than 3 std of its noise, 5 cm and 3 % of the range; None when fewer than 50 are."""
        R, t = T_world_camera[:3, :3], T_world_camera[:3, 3]
        p = (self.points - t) @ R
        z = p[:, 2]
        near = (z > 0.1) & (z <= self.max_depth)
        p, z = p[near], z[near]
        in_view, u, v = self.camera.in_image(p)
        z = z[in_view]
        u, v = np.round(u).astype(np.intp), np.round(v).astype(np.intp)
        measured = depth[v, u].astype(np.float64)
        read = (measured > 0) & np.isfinite(measured)
        if read.sum() < _MIN_POINTS:
            return None
        z, measured = z[read], measured[read]
        margin = 3.0 * self.noise.sigma(z) + _MARGIN_BASE + _MARGIN_RELATIVE * z
        return float(np.mean(measured > z + margin))

"""Rolling-shutter de-skew: a depth image rendered row by row through a turn, de-skewed by
the camera's motion, is the image a global shutter takes at the middle row's time."""

import gtsam
import numpy as np
import pytest
from scipy.spatial import cKDTree

from semantic.frontend.icp import depth_to_cloud
from semantic.frontend.rolling_shutter import deskew, row_offsets
from semantic.geometry import look_at
from semantic.sim.renderer import Renderer
from semantic.sim.world import load_world
from semantic.types import CameraIntrinsics

CAMERA = CameraIntrinsics(320, 240, 262.5, 262.5, 159.5, 119.5)
READOUT = 1.0 / 30.0


def _rolling_view(
    renderer: Renderer, T_mid: np.ndarray, twist: np.ndarray, readout: float
) -> np.ndarray:
    """(H, W) depth of rows each taken at T_mid Exp(dt twist), dt its time after the middle
    row's."""
    rows = (np.arange(CAMERA.height) / CAMERA.height - 0.5) * readout
    T_rows = np.stack([T_mid @ gtsam.Pose3.Expmap(dt * twist).matrix() for dt in rows])
    return renderer.render(T_rows).depth


@pytest.mark.parametrize(
    "twist",
    [
        np.r_[np.deg2rad([0.0, 90.0, 0.0]), 0.0, 0.0, 0.0],  # panning at 90 deg/s
        np.r_[np.deg2rad([40.0, -30.0, 70.0]), 0.3, -0.2, 0.5],  # all axes, moving 0.6 m/s
    ],
)
def test_a_rolling_shutter_cloud_deskewed_lies_on_the_global_shutter_one(twist: np.ndarray):
    renderer = Renderer(load_world("office"), CAMERA)
    T_mid = look_at([4.0, 3.0, 1.4], [8.0, 3.5, 0.8])
    still = depth_to_cloud(renderer.render(T_mid).depth, CAMERA, 2)
    skewed = depth_to_cloud(_rolling_view(renderer, T_mid, twist, READOUT), CAMERA, 2)

    # how far the points lie from the true surfaces: the 90th percentile of the distance to
    # the nearest pixel's point, whose floor is the spacing of block centroids from pixels
    surfaces = cKDTree(depth_to_cloud(renderer.render(T_mid).depth, CAMERA, 1))

    def off(points: np.ndarray) -> float:
        return float(np.percentile(surfaces.query(points)[0], 90))

    before, after = off(skewed), off(deskew(skewed, CAMERA, twist, READOUT))
    assert after < 0.4 * before, (after, before)  # 3.3 and 2.9 cm -> 1.0 and 0.9
    assert after < off(still), (after, off(still))  # 1.3 cm
    assert off(deskew(skewed, CAMERA, -twist, READOUT)) > before  # the other way round


def test_deskew_leaves_the_middle_row_and_a_still_camera_alone():
    rng = np.random.default_rng(0)
    points = rng.uniform([-1.0, -0.8, 1.0], [1.0, 0.8, 4.0], (200, 3))
    twist = np.r_[np.deg2rad([10.0, 80.0, -20.0]), 0.2, 0.0, 0.1]
    assert deskew(points, CAMERA, np.zeros(6), READOUT) is points
    assert deskew(points, CAMERA, twist, 0.0) is points
    middle = points.copy()
    middle[:, 1] = (CAMERA.height / 2 - CAMERA.cy) / CAMERA.fy * middle[:, 2]
    np.testing.assert_allclose(deskew(middle, CAMERA, twist, READOUT), middle, atol=1e-12)
    # Each point moves as its row's pose says: Exp(dt twist)'s rotation, within 0.01 mm.
    dt = row_offsets(points, CAMERA, READOUT)
    assert dt.min() < -0.4 * READOUT and dt.max() > 0.4 * READOUT
    turned = deskew(points, CAMERA, np.r_[twist[:3], 0.0, 0.0, 0.0], READOUT)
    for p, q, d in zip(points, turned, dt, strict=True):
        R = gtsam.Rot3.Expmap(d * twist[:3]).matrix()
        np.testing.assert_allclose(q, R @ p, atol=1e-5)

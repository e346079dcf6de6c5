"""The free-space check of a pose: the map's surfaces seen from it against the depth image."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from semantic.frontend.freespace import FreeSpace
from semantic.frontend.icp import depth_to_cloud
from semantic.geometry import look_at, make_pose
from semantic.sim.renderer import Renderer
from semantic.sim.world import load_world
from semantic.types import CameraIntrinsics, DepthNoise

CAMERA = CameraIntrinsics(320, 240, 262.5, 262.5, 159.5, 119.5)


@pytest.fixture(scope="module")
def office_view():
    """The office's south wall and desks from 3 m, and the map made of that view."""
    renderer = Renderer(load_world("office"), CAMERA)
    T = look_at([4.0, 3.0, 1.4], [4.0, 0.0, 0.8])
    depth = renderer.render(T).depth
    depth = np.where(np.isfinite(depth), depth, 0.0).astype(np.float32)
    cloud = depth_to_cloud(depth, CAMERA, 2)
    return T, depth, FreeSpace(cloud @ T[:3, :3].T + T[:3, 3], CAMERA, DepthNoise(), 4.0)


def test_the_right_pose_sees_through_nothing_and_a_wrong_one_through_walls(office_view):
    T, depth, free = office_view
    assert free.see_through(T, depth) < 0.01
    forward = T @ make_pose(np.eye(3), [0.0, 0.0, 0.5])  # the map's surfaces put 50 cm nearer
    assert free.see_through(forward, depth) > 0.5
    back = T @ make_pose(np.eye(3), [0.0, 0.0, -0.5])  # in front of what it sees: no evidence
    assert free.see_through(back, depth) < 0.05
    yaw = T @ make_pose(cv2.Rodrigues(np.array([0.0, np.deg2rad(15.0), 0.0]))[0], np.zeros(3))
    assert free.see_through(yaw, depth) > 0.15
    # a map with too little in view tells nothing
    assert free.see_through(T @ make_pose(np.eye(3), [0.0, 0.0, -10.0]), depth) is None

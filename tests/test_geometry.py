"""Rigid-body helpers: inverse, TUM rows <-> poses, pose interpolation, rotation angle; the
camera's lens model."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from semantic.geometry import (
    interpolate_poses,
    invert,
    is_rigid,
    make_pose,
    poses_from_tum,
    poses_to_tum,
    rotation_angle,
    skew,
)
from semantic.types import CameraIntrinsics


def random_poses(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = Rotation.random(n, random_state=seed).as_matrix()
    T[:, :3, 3] = rng.normal(0, 5, (n, 3))
    return T


def test_invert_batch_and_single() -> None:
    T = random_poses(20)
    Ti = invert(T)
    np.testing.assert_allclose(T @ Ti, np.tile(np.eye(4), (20, 1, 1)), atol=1e-12)
    np.testing.assert_allclose(Ti, np.linalg.inv(T), atol=1e-12)
    np.testing.assert_allclose(invert(T[3]), np.linalg.inv(T[3]), atol=1e-12)
    np.testing.assert_allclose(invert(invert(T)), T, atol=1e-12)
    # accepts nested lists and integer matrices
    np.testing.assert_array_equal(invert(np.eye(4, dtype=int).tolist()), np.eye(4))
    assert all(is_rigid(t) for t in Ti)


def test_tum_rows_round_trip() -> None:
    T = random_poses(30, seed=1)
    rows = poses_to_tum(T)
    assert rows.shape == (30, 7) and np.all(rows[:, 6] >= 0)
    np.testing.assert_allclose(np.linalg.norm(rows[:, 3:], axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(poses_from_tum(rows), T, atol=1e-12)
    np.testing.assert_allclose(poses_to_tum(poses_from_tum(rows)), rows, atol=1e-12)
    # a single pose, and q / -q being the same rotation
    row = rows[0].copy()
    flipped = row.copy()
    flipped[3:] *= -1
    np.testing.assert_allclose(poses_from_tum(flipped)[0], T[0], atol=1e-12)
    np.testing.assert_allclose(poses_to_tum(poses_from_tum(flipped)[0])[0], row, atol=1e-12)
    # a quaternion with a slightly wrong norm (4-decimal TUM files) still makes a rotation
    assert is_rigid(poses_from_tum(np.array([0, 0, 0, 0.7907, 0.4393, -0.1770, -0.3879]))[0])


def test_tum_rows_known_values() -> None:
    # 90 degrees about z: q = (0, 0, sin 45, cos 45)
    T = poses_from_tum(np.array([1.0, 2.0, 3.0, 0.0, 0.0, np.sqrt(0.5), np.sqrt(0.5)]))[0]
    np.testing.assert_allclose(T[:3, :3], [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-12)
    np.testing.assert_array_equal(T[:3, 3], [1, 2, 3])
    np.testing.assert_array_equal(T[3], [0, 0, 0, 1])


def test_interpolate_at_samples_and_midpoints() -> None:
    t = np.array([0.0, 0.1, 0.3, 0.7])
    T = random_poses(4, seed=2)
    np.testing.assert_allclose(interpolate_poses(t, T, t), T, atol=1e-12)
    mid = (t[:-1] + t[1:]) / 2
    out = interpolate_poses(t, T, mid)
    for k in range(3):
        np.testing.assert_allclose(out[k, :3, 3], (T[k, :3, 3] + T[k + 1, :3, 3]) / 2, atol=1e-12)
        # slerp midpoint: half the relative rotation, on the same geodesic
        half = rotation_angle(T[k, :3, :3].T @ out[k, :3, :3])
        rest = rotation_angle(out[k, :3, :3].T @ T[k + 1, :3, :3])
        whole = rotation_angle(T[k, :3, :3].T @ T[k + 1, :3, :3])
        assert half == pytest.approx(whole / 2, abs=1e-9)
        assert rest == pytest.approx(whole / 2, abs=1e-9)
        assert is_rigid(out[k])


def test_interpolate_quarter_known_rotation() -> None:
    R0, R1 = np.eye(3), Rotation.from_euler("z", 100, degrees=True).as_matrix()
    T = np.stack([make_pose(R0, [0, 0, 0]), make_pose(R1, [4, 0, -4])])
    out = interpolate_poses(np.array([10.0, 12.0]), T, np.array([10.5]))[0]
    np.testing.assert_allclose(out[:3, 3], [1, 0, -1], atol=1e-12)
    yaw = Rotation.from_matrix(out[:3, :3]).as_euler("zyx", degrees=True)[0]
    assert yaw == pytest.approx(25.0)


def test_interpolate_takes_short_arc() -> None:
    # 170 deg -> -170 deg about z is a 20 degree turn through 180, not 340 through 0
    R = Rotation.from_euler("z", [[170], [-170]], degrees=True).as_matrix()
    T = np.stack([make_pose(R[0], np.zeros(3)), make_pose(R[1], np.zeros(3))])
    out = interpolate_poses(np.array([0.0, 1.0]), T, np.array([0.5]))[0]
    assert rotation_angle(out[:3, :3]) == pytest.approx(np.pi)


def test_rotation_angle_small_and_near_pi() -> None:
    for angle in [0.0, 1e-12, 1e-9, 1e-6, 0.3, 2.0, np.pi - 1e-6, np.pi - 1e-9, np.pi]:
        R = Rotation.from_rotvec(angle * np.array([0.6, 0.0, 0.8])).as_matrix()
        assert rotation_angle(R) == pytest.approx(angle, rel=1e-6, abs=1e-15)
    batch = Rotation.from_rotvec([[0, 0, 0.1], [0.2, 0, 0]]).as_matrix()
    np.testing.assert_allclose(rotation_angle(batch), [0.1, 0.2])


def test_is_rigid_and_skew() -> None:
    assert is_rigid(random_poses(1)[0])
    assert not is_rigid(np.diag([1.0, 1.0, -1.0, 1.0]))  # reflection
    assert not is_rigid(np.diag([1.1, 1.0, 1.0, 1.0]))
    assert not is_rigid(np.eye(3))
    bad = np.eye(4)
    bad[3, 2] = 0.1
    assert not is_rigid(bad)
    bad = np.eye(4)
    bad[0, 3] = np.nan
    assert not is_rigid(bad)
    v, w = np.array([1.0, -2.0, 0.5]), np.array([0.3, 0.1, -4.0])
    np.testing.assert_allclose(skew(v) @ w, np.cross(v, w))


def test_the_camera_projects_through_opencvs_lens_model():
    camera = CameraIntrinsics(
        640, 480, 517.3, 516.5, 318.6, 255.3, (0.2624, -0.9531, -0.0054, 0.0026, 1.1633)
    )  # TUM freiburg1's
    rng = np.random.default_rng(3)
    p = np.c_[rng.uniform(-0.6, 0.6, (400, 2)), np.ones(400)] * rng.uniform(0.5, 4.0, (400, 1))
    uv, _ = cv2.projectPoints(p, np.zeros(3), np.zeros(3), camera.K, np.array(camera.distortion))
    np.testing.assert_allclose(np.c_[camera.project(p)], uv.reshape(-1, 2), atol=1e-9)
    pinhole = CameraIntrinsics(640, 480, 525.0, 525.0, 319.5, 239.5)
    u, v = pinhole.project(np.array([[0.2, -0.1, 2.0]]))
    assert (u[0], v[0]) == pytest.approx((319.5 + 52.5, 239.5 - 26.25))

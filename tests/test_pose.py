"""Pose from 3D-3D correspondences: Kabsch, RANSAC, failure reasons, covariance convention."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from semantic.frontend.pose import (
    PoseConfig,
    PoseFailure,
    PoseHypothesis,
    ransac_rigid,
    two_point_pose,
    weighted_rigid_transform,
)
from semantic.geometry import invert, make_pose, rotation_angle


def random_pose(rng: np.random.Generator) -> np.ndarray:
    return make_pose(Rotation.random(random_state=rng).as_matrix(), rng.normal(0.0, 2.0, 3))


def apply(T: np.ndarray, p: np.ndarray) -> np.ndarray:
    return p @ T[:3, :3].T + T[:3, 3]


def pose_error(T_est: np.ndarray, T_true: np.ndarray) -> tuple[float, float]:
    """Translation (m) and rotation (deg) of T_true^-1 T_est."""
    E = invert(T_true) @ T_est
    return float(np.linalg.norm(E[:3, 3])), float(np.degrees(rotation_angle(E[:3, :3])))


def random_covariances(rng: np.random.Generator, n: int, sigmas: tuple[float, float]) -> np.ndarray:
    """(n, 3, 3) anisotropic covariances: random axes, stds drawn from ``sigmas``."""
    R = Rotation.random(n, random_state=rng).as_matrix()
    s = rng.uniform(*sigmas, (n, 3))
    return np.einsum("nij,nj,nkj->nik", R, s**2, R)


def sample(cov: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """(n, 3) zero-mean draws with covariances (n, 3, 3)."""
    return np.einsum("nij,nj->ni", np.linalg.cholesky(cov), rng.standard_normal(cov.shape[:2]))


def test_exact_recovery_without_noise():
    rng = np.random.default_rng(0)
    for _ in range(20):
        T = random_pose(rng)
        src = rng.uniform(-3.0, 3.0, (8, 3))
        dst = apply(T, src)
        assert np.allclose(weighted_rigid_transform(src, dst), T, atol=1e-10)
        assert np.allclose(
            weighted_rigid_transform(src, dst, rng.uniform(0.1, 2, 8)), T, atol=1e-10
        )
        res = ransac_rigid(src, dst)
        assert isinstance(res, PoseHypothesis)
        assert np.allclose(res.T, T, atol=1e-10) and res.inliers.all() and res.rmse < 1e-10


def test_weighted_fit_matches_direct_least_squares():
    rng = np.random.default_rng(1)
    T = random_pose(rng)
    src = rng.uniform(-2.0, 2.0, (15, 3))
    dst = apply(T, src) + rng.normal(0.0, 0.05, (15, 3))
    w = rng.uniform(0.05, 3.0, 15)

    def residuals(x: np.ndarray) -> np.ndarray:
        R = Rotation.from_rotvec(x[:3]).as_matrix()
        return (np.sqrt(w)[:, None] * (src @ R.T + x[3:] - dst)).ravel()

    x0 = np.concatenate([Rotation.from_matrix(T[:3, :3]).as_rotvec(), T[:3, 3]])
    x = least_squares(residuals, x0, xtol=1e-15, ftol=1e-15, gtol=1e-15).x
    direct = make_pose(Rotation.from_rotvec(x[:3]).as_matrix(), x[3:])
    assert np.allclose(weighted_rigid_transform(src, dst, w), direct, atol=1e-8)
    # Zero weights drop points: the same as fitting the others alone.
    w[:5] = 0.0
    assert np.allclose(
        weighted_rigid_transform(src, dst, w), weighted_rigid_transform(src[5:], dst[5:], w[5:])
    )
    with pytest.raises(ValueError, match="weights"):
        weighted_rigid_transform(src, dst, np.zeros(15))


def test_reflections_never_returned():
    rng = np.random.default_rng(2)
    # Coplanar points: the cross-covariance has rank 2 and V U^T can come out as a reflection.
    T = random_pose(rng)
    src = np.c_[rng.uniform(-1, 1, (10, 2)), np.zeros(10)]
    got = weighted_rigid_transform(src, apply(T, src))
    assert np.allclose(got, T, atol=1e-10)
    # A mirrored point set is best matched by a reflection; a proper rotation must come back.
    src = rng.uniform(-1, 1, (10, 3))
    mirrored = src * [1.0, 1.0, -1.0]
    got = weighted_rigid_transform(src, mirrored)
    assert np.isclose(np.linalg.det(got[:3, :3]), 1.0)
    assert np.allclose(got[:3, :3].T @ got[:3, :3], np.eye(3), atol=1e-12)


@pytest.mark.parametrize("with_cov", [False, True])
def test_ransac_with_40_percent_outliers(with_cov: bool):
    rng = np.random.default_rng(3)
    cfg = PoseConfig()
    worst_t, worst_r = 0.0, 0.0
    for _ in range(30):
        T = random_pose(rng)
        n, n_out = 15, 6
        src = rng.uniform(-3.0, 3.0, (n, 3))
        dst = apply(T, src) + rng.normal(0.0, 0.002, (n, 3))
        dst[:n_out] += rng.uniform(0.3, 1.5, (n_out, 3)) * rng.choice([-1, 1], (n_out, 3))
        cov = np.tile(np.eye(3) * 0.002**2 / 2, (n, 1, 1)) if with_cov else None
        res = ransac_rigid(src, dst, cov, cov, cfg, rng)
        assert isinstance(res, PoseHypothesis), res
        # A chi-square 0.99 gate drops a true inlier now and then.
        assert not res.inliers[:n_out].any() and res.n_inliers >= n - n_out - (1 if with_cov else 0)
        dt, dr = pose_error(res.T, T)
        worst_t, worst_r = max(worst_t, dt), max(worst_r, dr)
        assert 0.001 < res.rmse < 0.006
    assert worst_t < 0.01 and worst_r < 0.5, (worst_t, worst_r)  # over 30 trials (m, deg)


def test_ransac_samples_when_triplets_are_many():
    """30 points have 4060 triplets; 200 random ones still find the pose with 40 % outliers."""
    rng = np.random.default_rng(4)
    T = random_pose(rng)
    src = rng.uniform(-3.0, 3.0, (30, 3))
    dst = apply(T, src) + rng.normal(0.0, 0.002, (30, 3))
    dst[:12] = rng.uniform(-3.0, 3.0, (12, 3))
    res = ransac_rigid(src, dst, cfg=PoseConfig(ransac_iterations=200), rng=rng)
    assert isinstance(res, PoseHypothesis) and res.n_inliers == 18
    dt, dr = pose_error(res.T, T)
    assert dt < 0.01 and dr < 0.5


def test_failures_have_reasons():
    rng = np.random.default_rng(5)
    T = random_pose(rng)
    src = rng.uniform(-2.0, 2.0, (10, 3))
    res = ransac_rigid(src[:2], apply(T, src[:2]))
    assert isinstance(res, PoseFailure) and "2 correspondences < min_inliers 3" in res.reason
    # Points on a line leave the rotation about it free.
    line = np.outer(np.linspace(-1.0, 1.0, 10), [0.3, 0.9, -0.2]) + rng.normal(0, 0.001, (10, 3))
    res = ransac_rigid(line, apply(T, line))
    assert isinstance(res, PoseFailure) and "collinear" in res.reason
    # An elongated cloud: some triplets are well spread, the whole inlier set is not.
    rod = rng.uniform(-1.0, 1.0, (12, 3)) * [1.0, 0.15, 0.15]
    res = ransac_rigid(rod, apply(T, rod), cfg=PoseConfig(collinearity_ratio=0.3))
    assert isinstance(res, PoseFailure) and "inliers nearly collinear" in res.reason
    # No rigid motion explains more than a couple of random pairs.
    res = ransac_rigid(src, rng.uniform(-2.0, 2.0, (10, 3)), cfg=PoseConfig(min_inliers=4))
    assert isinstance(res, PoseFailure)
    assert "< min_inliers 4" in res.reason or "consistent with a rigid motion" in res.reason


def test_mahalanobis_refit_is_the_maximum_likelihood_pose():
    """With anisotropic covariances the result minimises sum r_i^T (D_i + R S_i R^T)^-1 r_i."""
    rng = np.random.default_rng(6)
    T = random_pose(rng)
    src = rng.uniform(-2.0, 2.0, (12, 3))
    S = random_covariances(rng, 12, (0.002, 0.03))
    D = random_covariances(rng, 12, (0.002, 0.03))
    dst = apply(T, src + sample(S, rng)) + sample(D, rng)
    res = ransac_rigid(src, dst, S, D)
    assert isinstance(res, PoseHypothesis) and res.inliers.all()

    def cost(T_: np.ndarray) -> float:
        R = T_[:3, :3]
        r = apply(T_, src) - dst
        return float(np.einsum("ni,nij,nj->", r, np.linalg.inv(D + R @ S @ R.T), r))

    best = cost(res.T)
    for xi in rng.normal(0.0, 1e-4, (50, 6)):
        assert cost(gtsam.Pose3(res.T).retract(xi).matrix()) >= best - 1e-9


def test_gtsam_retract_is_right_multiplication_by_expmap():
    rng = np.random.default_rng(7)
    T = random_pose(rng)
    xi = rng.normal(0.0, 0.3, 6)
    expected = T @ gtsam.Pose3.Expmap(xi).matrix()
    assert np.allclose(gtsam.Pose3(T).retract(xi).matrix(), expected)
    assert np.allclose(gtsam.Pose3(T).localCoordinates(gtsam.Pose3(expected)), xi)
    # [rotation, translation]: a pure translation tangent moves the origin along R v.
    v = np.array([0.0, 0.0, 0.0, 1.0, 2.0, 3.0])
    assert np.allclose(gtsam.Pose3(T).retract(v).translation(), T[:3, 3] + T[:3, :3] @ v[3:])


def covariance_ratio(empirical: np.ndarray, reported: np.ndarray) -> np.ndarray:
    """Eigenvalues of L^-1 C_emp L^-T for reported = L L^T: all 1 when they agree."""
    L_inv = np.linalg.inv(np.linalg.cholesky(reported))
    return np.linalg.eigvalsh(L_inv @ empirical @ L_inv.T)


@pytest.mark.parametrize("with_cov", [True, False])
def test_covariance_matches_monte_carlo(with_cov: bool):
    """Empirical covariance of Log(T_true^-1 T_est) (right perturbation) vs the reported one."""
    rng = np.random.default_rng(8)
    # Far from the origin and rotated, so left vs right and rot/trans order all differ clearly.
    T = make_pose(Rotation.from_rotvec([0.4, -1.1, 0.7]).as_matrix(), [3.0, -4.0, 2.0])
    n = 12
    src = rng.uniform(-1.5, 1.5, (n, 3)) + [0.0, 0.0, 3.0]
    if with_cov:
        S = random_covariances(rng, n, (0.003, 0.02))
        D = random_covariances(rng, n, (0.003, 0.02))
    else:
        S = D = np.tile(np.eye(3) * 0.01**2 / 2, (n, 1, 1))
    # Wide gates: a dropped true inlier would truncate the noise distribution under test.
    cfg = PoseConfig(chi2_threshold=50.0, inlier_threshold=0.1)
    pose = gtsam.Pose3(T)
    right, left, reported = [], [], []
    for _ in range(2000):
        dst = apply(T, src + sample(S, rng)) + sample(D, rng)
        res = ransac_rigid(src, dst, S if with_cov else None, D if with_cov else None, cfg)
        assert isinstance(res, PoseHypothesis) and res.inliers.all()
        right.append(pose.localCoordinates(gtsam.Pose3(res.T)))
        left.append(gtsam.Pose3.Logmap(gtsam.Pose3(res.T @ invert(T))))
        reported.append(res.covariance)
    right_cov = np.cov(np.array(right).T)
    cov = np.mean(reported, axis=0)
    ratio = covariance_ratio(right_cov, cov)
    assert np.all((ratio > 0.8) & (ratio < 1.2)), ratio
    assert np.all(np.abs(np.mean(right, axis=0)) < 3 * np.sqrt(np.diag(cov) / len(right)) + 1e-4)
    # The test can tell conventions apart: left perturbation or [trans, rot] order would fail.
    swap = np.r_[3:6, 0:3]
    for wrong in (np.cov(np.array(left).T), right_cov[np.ix_(swap, swap)]):
        ratio = covariance_ratio(wrong, cov)
        assert ratio.min() < 0.5 or ratio.max() > 2.0


def _pair_scene(rng: np.random.Generator, vertical: bool = False):
    T = gtsam.Pose3(gtsam.Rot3.Ypr(1.1, 0.15, -0.1), np.array([2.0, 1.0, 1.5])).matrix()
    world = np.array([[4.0, 2.0, 0.5], [4.0, 2.0, 1.4] if vertical else [3.5, -0.5, 0.2]])
    camera = (world - T[:3, 3]) @ T[:3, :3]
    cov = np.repeat((np.eye(3) * 0.01**2)[None], 2, axis=0)
    down = T[:3, :3].T @ np.array([0.0, 0.0, -1.0])
    return T, camera + rng.normal(0, 0.01, (2, 3)), world, cov, down


def test_two_points_and_gravity_give_the_pose_with_a_covariance_that_covers_it():
    rng = np.random.default_rng(3)
    nees = []
    for _ in range(200):
        T, camera, world, cov, down = _pair_scene(rng)
        noisy_down = down + rng.normal(0, np.deg2rad(2.0) / np.sqrt(2), 3)
        hyp = two_point_pose(camera, world, cov, cov * 0.0 + 1e-8 * np.eye(3), noisy_down)
        assert not isinstance(hyp, PoseFailure), hyp
        xi = gtsam.Pose3.Logmap(gtsam.Pose3(T).between(gtsam.Pose3(hyp.T)))
        nees.append(xi @ np.linalg.solve(hyp.covariance, xi))
    assert 3.0 < np.mean(nees) < 9.0  # 6 dof; the closed form is not the least-squares optimum


def test_a_vertical_pair_gives_no_heading():
    T, camera, world, cov, down = _pair_scene(np.random.default_rng(0), vertical=True)
    result = two_point_pose(camera, world, cov, cov, down)
    assert isinstance(result, PoseFailure) and "no heading" in result.reason


def test_a_pair_that_does_not_fit_one_motion_is_rejected():
    T, camera, world, cov, down = _pair_scene(np.random.default_rng(0))
    result = two_point_pose(camera, world + [[0.0, 0.0, 0.0], [0.0, 0.0, 0.5]], cov, cov, down)
    assert isinstance(result, PoseFailure) and "disagree" in result.reason


def test_a_rangefinder_height_sharpens_a_pair_pose_and_an_object_under_the_beam_is_left_out():
    """Objects lifted from depth are poor along their rays (5 cm std there) and gravity is
    2 deg sure, which at 2.5 m is 9 cm of height. The camera's height, 3 cm sure, makes its
    z error smaller and its z std honest; a height 70 cm short (the beam on a desk) is left
    out, so the pose is the one without it."""
    rng = np.random.default_rng(5)
    cfg = PoseConfig()
    errors = {"without": [], "with": []}
    d2 = []
    for _ in range(200):
        T = gtsam.Pose3(gtsam.Rot3.Ypr(1.1, 0.15, -0.1), np.array([2.0, 1.0, 1.5])).matrix()
        world = np.array([[4.0, 2.0, 0.5], [3.5, -0.5, 0.2]])
        camera = (world - T[:3, 3]) @ T[:3, :3]
        rays = camera / np.linalg.norm(camera, axis=1, keepdims=True)
        cov = np.eye(3) * 0.01**2 + 0.05**2 * np.einsum("mi,mj->mij", rays, rays)
        noisy = camera + np.stack([rng.multivariate_normal(np.zeros(3), c) for c in cov])
        down = T[:3, :3].T @ np.array([0.0, 0.0, -1.0])
        down += rng.normal(0.0, np.deg2rad(cfg.gravity_sigma_deg) / np.sqrt(2), 3)
        height = T[2, 3] + rng.normal(0.0, cfg.height_sigma)
        exact = 1e-8 * np.repeat(np.eye(3)[None], 2, axis=0)
        without = two_point_pose(noisy, world, cov, exact, down, cfg)
        with_height = two_point_pose(noisy, world, cov, exact, down, cfg, height)
        assert not isinstance(without, PoseFailure) and not isinstance(with_height, PoseFailure)
        errors["without"].append(without.T[2, 3] - T[2, 3])
        errors["with"].append(with_height.T[2, 3] - T[2, 3])
        # z std of the result, in the world: the z row of R on the translation block.
        J = np.r_[np.zeros(3), with_height.T[2, :3]]
        d2.append((with_height.T[2, 3] - T[2, 3]) ** 2 / (J @ with_height.covariance @ J))
        on_desk = two_point_pose(noisy, world, cov, exact, down, cfg, T[2, 3] - 0.7)
        np.testing.assert_allclose(on_desk.T, without.T, atol=1e-12)
    rms = {k: float(np.sqrt(np.mean(np.square(v)))) for k, v in errors.items()}
    assert rms["with"] < 0.7 * rms["without"], rms
    assert 0.5 < np.mean(d2) < 1.5, np.mean(d2)

"""Factors of the estimator: Jacobians vs central differences, geometry, robustness, a solve."""

from __future__ import annotations

import math

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import X
from scipy.spatial.transform import Rotation

from fusion.estimator.factors import (
    INVALID_RANGE_ERROR,
    attitude_factor,
    body_to_camera_covariance,
    body_to_camera_pose,
    camera_to_body_covariance,
    camera_to_body_pose,
    pose_prior_factor,
    predicted_range,
    predicted_range_jacobian,
    range_factor,
    robust,
    tilt_cos,
)
from semantic.geometry import invert, make_pose

RNG_SEED = 7
# Rangefinder 5 cm below and behind the IMU, pointing down and slightly tilted (x forward).
T_BR = make_pose(
    Rotation.from_euler("xyz", [180.0, 4.0, 0.0], degrees=True).as_matrix(),
    np.array([-0.05, 0.02, -0.05]),
)
# TUM-like camera: optical frame (z forward, y down) in a body with x forward, z up.
T_BC = make_pose(
    np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]), np.array([0.1, 0.0, 0.05])
)


def random_pose(rng: np.random.Generator, max_tilt_deg: float = 30.0) -> gtsam.Pose3:
    """Any yaw, tilt up to ``max_tilt_deg``, height 0.3..3 m."""
    axis = np.array([math.cos(a := rng.uniform(0, 2 * math.pi)), math.sin(a), 0.0])
    tilt = Rotation.from_rotvec(axis * math.radians(rng.uniform(0.0, max_tilt_deg)))
    R = (tilt * Rotation.from_euler("z", rng.uniform(-math.pi, math.pi))).as_matrix()
    t = np.array([rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(0.3, 3.0)])
    return gtsam.Pose3(gtsam.Rot3(R), t)


def unwhitened(factor: gtsam.NoiseModelFactor, pose: gtsam.Pose3) -> np.ndarray:
    values = gtsam.Values()
    values.insert(X(0), pose)
    return np.asarray(factor.unwhitenedError(values))


def numerical_jacobian(factor: gtsam.NoiseModelFactor, pose: gtsam.Pose3) -> np.ndarray:
    """Central differences of the unwhitened error through ``pose.retract``."""
    h = 1e-5
    cols = []
    for i in range(6):
        d = np.zeros(6)
        d[i] = h
        cols.append(
            (unwhitened(factor, pose.retract(d)) - unwhitened(factor, pose.retract(-d))) / (2 * h)
        )
    return np.column_stack(cols)


def analytic_jacobian(factor: gtsam.NoiseModelFactor, pose: gtsam.Pose3) -> np.ndarray:
    """A of the linearised factor; the tests use sigma 1 and no active robust loss, so A = J."""
    values = gtsam.Values()
    values.insert(X(0), pose)
    A, _ = factor.linearize(values).jacobian()
    return A


def relative_jacobian_error(factor: gtsam.NoiseModelFactor, pose: gtsam.Pose3) -> float:
    J = analytic_jacobian(factor, pose)
    return float(np.linalg.norm(J - numerical_jacobian(factor, pose)) / np.linalg.norm(J))


# --- rangefinder ------------------------------------------------------------------------------


def test_range_jacobian_matches_central_differences() -> None:
    rng = np.random.default_rng(RNG_SEED)
    worst = 0.0
    for _ in range(20):
        pose = random_pose(rng)
        # Residual ~0 and a huge Huber threshold: the robust weight is 1, so A is the raw J.
        r = predicted_range(pose.matrix(), T_BR)
        factor = range_factor(X(0), r + 0.01, T_BR, sigma=1.0, huber_k=1e9)
        worst = max(worst, relative_jacobian_error(factor, pose))
        np.testing.assert_allclose(
            analytic_jacobian(factor, pose),
            predicted_range_jacobian(pose.matrix(), T_BR),
            atol=1e-12,
        )
        np.testing.assert_allclose(unwhitened(factor, pose), [-0.01], atol=1e-12)
    assert worst < 1e-6


def test_range_is_sensor_height_over_tilt_cosine() -> None:
    T_down = make_pose(np.diag([1.0, -1.0, -1.0]), np.array([0.0, 0.0, -0.05]))
    level = make_pose(np.eye(3), np.array([0.3, -0.2, 1.25]))
    assert predicted_range(level, T_down) == pytest.approx(1.2, abs=1e-12)
    assert tilt_cos(level, T_down) == pytest.approx(1.0, abs=1e-12)
    for theta_deg in (5.0, 20.0, 45.0, 70.0):
        theta = math.radians(theta_deg)
        for axis in ("x", "y"):
            # Tilt about the sensor's origin so its height stays 1.2 m.
            R = Rotation.from_euler(axis, theta).as_matrix()
            T_wb = make_pose(R, np.array([0.0, 0.0, 1.2]) - R @ T_down[:3, 3])
            assert predicted_range(T_wb, T_down) == pytest.approx(1.2 / math.cos(theta), rel=1e-12)
            assert tilt_cos(T_wb, T_down) == pytest.approx(math.cos(theta), abs=1e-12)


def test_range_of_a_mounted_tilted_sensor_matches_ray_casting() -> None:
    rng = np.random.default_rng(RNG_SEED + 1)
    for _ in range(10):
        T_wr = random_pose(rng).matrix() @ T_BR
        o, d = T_wr[:3, 3], T_wr[:3, 2]
        r = predicted_range(T_wr @ invert(T_BR), T_BR)
        assert (o + r * d)[2] == pytest.approx(0.0, abs=1e-12)
        assert r > 0


def test_invalid_beam_gives_finite_error_and_zero_jacobian() -> None:
    # Body rolled 85 deg: the beam is almost horizontal.
    pose = gtsam.Pose3(gtsam.Rot3.Roll(math.radians(85.0)), np.array([0.0, 0.0, 1.0]))
    factor = range_factor(X(0), 1.0, T_BR, sigma=0.03, huber_k=2.0)
    np.testing.assert_array_equal(unwhitened(factor, pose), [INVALID_RANGE_ERROR])
    np.testing.assert_array_equal(analytic_jacobian(factor, pose), np.zeros((1, 6)))
    assert predicted_range(pose.matrix(), T_BR) == math.inf
    np.testing.assert_array_equal(predicted_range_jacobian(pose.matrix(), T_BR), np.zeros((1, 6)))


def test_huber_down_weights_a_gross_range_error() -> None:
    sigma, k = 0.03, 2.0
    pose = gtsam.Pose3(gtsam.Rot3(), np.array([0.0, 0.0, 1.0]))
    true_range = predicted_range(pose.matrix(), T_BR)
    values = gtsam.Values()
    values.insert(X(0), pose)

    def whitened_b_and_cost(residual: float) -> tuple[float, float]:
        factor = range_factor(X(0), true_range - residual, T_BR, sigma, k)
        _, b = factor.linearize(values).jacobian()
        return float(b[0]), factor.error(values)

    small, huge = 0.5 * sigma, 1.0  # 0.5 sigma, and ~33 sigma (a beam hitting a table)
    b_small, cost_small = whitened_b_and_cost(small)
    b_huge, cost_huge = whitened_b_and_cost(huge)
    assert b_small == pytest.approx(-small / sigma)  # inside the threshold: plain Gaussian
    assert cost_small == pytest.approx(0.5 * (small / sigma) ** 2)
    x = huge / sigma
    assert b_huge == pytest.approx(-x * math.sqrt(k / x))  # IRLS weight k / |x|
    assert cost_huge == pytest.approx(k * (x - k / 2))  # linear, not quadratic, growth
    assert cost_huge < 0.2 * 0.5 * x**2  # vs the Gaussian cost


# --- attitude ---------------------------------------------------------------------------------


def test_attitude_jacobian_matches_central_differences() -> None:
    rng = np.random.default_rng(RNG_SEED + 2)
    worst = 0.0
    for _ in range(20):
        pose = random_pose(rng)
        up = pose.rotation().matrix()[2] + rng.normal(0.0, 0.05, 3)
        factor = attitude_factor(X(0), up, sigma_rad=1.0)
        worst = max(worst, relative_jacobian_error(factor, pose))
    assert worst < 1e-6


def test_attitude_is_zero_at_truth_for_any_yaw_and_grows_with_tilt() -> None:
    tilt = Rotation.from_euler("xy", [12.0, -7.0], degrees=True)
    for yaw in np.linspace(-math.pi, math.pi, 7):
        R = (Rotation.from_euler("z", yaw) * tilt).as_matrix()
        pose = gtsam.Pose3(gtsam.Rot3(R), np.array([1.0, 2.0, 1.5]))
        factor = attitude_factor(X(0), 9.81 * R[2], sigma_rad=0.02)  # specific force at rest
        np.testing.assert_allclose(unwhitened(factor, pose), np.zeros(2), atol=1e-12)

    level_up = np.array([0.0, 0.0, 1.0])
    for axis in ("x", "y"):
        norms = []
        for angle_deg in (0.0, 2.0, 5.0, 10.0, 20.0):
            R = Rotation.from_euler(axis, angle_deg, degrees=True).as_matrix()
            pose = gtsam.Pose3(gtsam.Rot3(R), np.zeros(3))
            norms.append(np.linalg.norm(unwhitened(attitude_factor(X(0), level_up, 0.02), pose)))
        np.testing.assert_allclose(norms, np.sin(np.radians([0.0, 2.0, 5.0, 10.0, 20.0])))
        assert np.all(np.diff(norms) > 0)


def test_attitude_cost_ignores_yaw_and_translation() -> None:
    rng = np.random.default_rng(RNG_SEED + 3)
    for _ in range(10):
        pose = random_pose(rng)
        up = pose.rotation().matrix()[2] + rng.normal(0.0, 0.1, 3)
        factor = attitude_factor(X(0), up, 1.0)
        J = analytic_jacobian(factor, pose)
        e = unwhitened(factor, pose)
        # World yaw as a right perturbation: omega along world z seen in the body, R^T e_z.
        # It turns the error vector (world tangent plane at e_z) but keeps its norm: zero
        # cost gradient e^T J along it.
        yaw = np.concatenate([pose.rotation().matrix()[2], np.zeros(3)])
        assert e @ J @ yaw == pytest.approx(0.0, abs=1e-12)
        np.testing.assert_array_equal(J[:, 3:], np.zeros((2, 3)))
        for angle in (0.3, -2.0):
            yawed = gtsam.Pose3(
                gtsam.Rot3.Rz(angle) * pose.rotation(), pose.translation() + rng.normal(size=3)
            )
            assert np.linalg.norm(unwhitened(factor, yawed)) == pytest.approx(np.linalg.norm(e))


def test_attitude_in_the_sensor_frame_is_the_body_frame_measurement() -> None:
    rng = np.random.default_rng(RNG_SEED + 4)
    for _ in range(10):
        pose = random_pose(rng)
        up_body = pose.rotation().matrix()[2] + rng.normal(0.0, 0.1, 3)
        up_camera = T_BC[:3, :3].T @ up_body
        in_camera = attitude_factor(X(0), up_camera, 0.05, T_body_sensor=T_BC)
        in_body = attitude_factor(X(0), 3.0 * up_body, 0.05)  # any norm
        np.testing.assert_allclose(
            unwhitened(in_camera, pose), unwhitened(in_body, pose), atol=1e-12
        )
        assert relative_jacobian_error(attitude_factor(X(0), up_camera, 1.0, T_BC), pose) < 1e-6


def test_attitude_rejects_a_zero_measurement() -> None:
    with pytest.raises(ValueError, match="non-zero"):
        attitude_factor(X(0), np.zeros(3), 0.02)


# --- a small solve ----------------------------------------------------------------------------


def test_attitude_and_ranges_recover_roll_pitch_and_height() -> None:
    rng = np.random.default_rng(RNG_SEED + 5)
    R_true = Rotation.from_euler("zyx", [40.0, 8.0, -12.0], degrees=True).as_matrix()
    truth = gtsam.Pose3(gtsam.Rot3(R_true), np.array([1.0, -0.5, 1.4]))
    sigma_range, sigma_att = 0.01, 0.005

    graph = gtsam.NonlinearFactorGraph()
    # Weak prior 15 deg / 1 m off the truth: it only pins yaw and x, y.
    guess = truth.retract(np.array([0.15, -0.2, 0.1, 0.5, -0.5, 0.6]))
    weak = gtsam.noiseModel.Isotropic.Sigma(6, 10.0)
    graph.add(gtsam.PriorFactorPose3(X(0), guess, weak))
    up = R_true[2] + rng.normal(0.0, sigma_att, 3)
    graph.add(attitude_factor(X(0), up, sigma_att))
    mounts = [
        make_pose(Rotation.from_euler("xy", [180.0 + a, b], degrees=True).as_matrix(), off)
        for a, b, off in [
            (0.0, 0.0, np.array([0.0, 0.0, -0.05])),
            (15.0, 0.0, np.array([0.1, 0.0, -0.05])),
            (0.0, -15.0, np.array([0.0, 0.1, -0.05])),
            (-10.0, 10.0, np.array([-0.1, -0.1, -0.05])),
        ]
    ]
    for T_br in mounts:
        for _ in range(3):
            r = predicted_range(truth.matrix(), T_br) + rng.normal(0.0, sigma_range)
            graph.add(range_factor(X(0), r, T_br, sigma_range, huber_k=2.0))
    # One reading off a 0.7 m table: Huber must keep it from dragging the height.
    graph.add(
        range_factor(
            X(0),
            predicted_range(truth.matrix(), mounts[0]) - 0.7,
            mounts[0],
            sigma_range,
            huber_k=2.0,
        )
    )

    initial = gtsam.Values()
    initial.insert(X(0), guess)
    result = gtsam.LevenbergMarquardtOptimizer(graph, initial).optimize()
    est = result.atPose3(X(0))

    up_err = math.degrees(math.acos(np.clip(est.rotation().matrix()[2] @ R_true[2], -1.0, 1.0)))
    assert up_err < 3 * math.degrees(sigma_att) * math.sqrt(2)
    assert est.translation()[2] == pytest.approx(truth.translation()[2], abs=0.1)
    # Tighter than the outlier's pull (0.7 m / 13 readings ~ 5 cm): ~ noise level.
    assert est.translation()[2] == pytest.approx(truth.translation()[2], abs=4 * sigma_range)


# --- pose priors ------------------------------------------------------------------------------


def random_covariance(rng: np.random.Generator) -> np.ndarray:
    L = np.tril(rng.normal(0.0, 1.0, (6, 6)))
    L[np.diag_indices(6)] = np.abs(L[np.diag_indices(6)]) + 0.5
    scale = np.diag([0.02, 0.02, 0.02, 0.05, 0.05, 0.05])
    return scale @ L @ L.T @ scale


@pytest.mark.parametrize("loss", ["none", "huber", "cauchy", "tukey", "geman_mcclure"])
def test_pose_prior_factor_constructs_with_every_loss(loss: str) -> None:
    rng = np.random.default_rng(RNG_SEED + 6)
    T = random_pose(rng).matrix()
    factor = pose_prior_factor(X(0), T, random_covariance(rng), loss, 2.5)  # type: ignore[arg-type]
    assert isinstance(factor, gtsam.PriorFactorPose3)
    values = gtsam.Values()
    values.insert(X(0), gtsam.Pose3(T))
    assert factor.error(values) == pytest.approx(0.0, abs=1e-12)
    values.update(X(0), gtsam.Pose3(T).retract(np.full(6, 0.5)))
    assert factor.error(values) > 0.0


def test_robust_rejects_an_unknown_loss() -> None:
    with pytest.raises(ValueError, match="unknown robust loss"):
        robust("l1", 1.0, gtsam.noiseModel.Unit.Create(6))  # type: ignore[arg-type]


def test_prior_whitening_uses_the_full_covariance() -> None:
    rng = np.random.default_rng(RNG_SEED + 7)
    T = random_pose(rng)
    cov = random_covariance(rng)
    xi = rng.normal(0.0, 0.01, 6)
    values = gtsam.Values()
    values.insert(X(0), T.retract(xi))
    factor = pose_prior_factor(X(0), T.matrix(), cov, "none", 1.0)
    e = T.localCoordinates(T.retract(xi))
    assert factor.error(values) == pytest.approx(0.5 * e @ np.linalg.solve(cov, e), rel=1e-9)


def test_camera_to_body_covariance_matches_sampling() -> None:
    rng = np.random.default_rng(RNG_SEED + 8)
    T_wb = random_pose(rng).matrix()
    T_wc = body_to_camera_pose(T_wb, T_BC)
    np.testing.assert_allclose(camera_to_body_pose(T_wc, T_BC), T_wb, atol=1e-12)
    cov_c = random_covariance(rng)
    cov_b = camera_to_body_covariance(cov_c, T_BC)

    Ad = gtsam.Pose3(T_BC).AdjointMap()
    np.testing.assert_allclose(cov_b, Ad @ cov_c @ Ad.T, atol=1e-15)
    np.testing.assert_allclose(body_to_camera_covariance(cov_b, T_BC), cov_c, atol=1e-12)

    n = 20000
    xi_c = rng.multivariate_normal(np.zeros(6), cov_c, size=n)
    P_wc = gtsam.Pose3(T_wc)
    P_wb_inv = gtsam.Pose3(T_wb).inverse()
    xi_b = np.array(
        [
            gtsam.Pose3.Logmap(
                P_wb_inv * gtsam.Pose3(camera_to_body_pose(P_wc.retract(x).matrix(), T_BC))
            )
            for x in xi_c
        ]
    )
    # The adjoint map is exact per sample, not only to first order.
    np.testing.assert_allclose(xi_b, xi_c @ Ad.T, atol=1e-9)
    sample = np.cov(xi_b, rowvar=False)
    scale = np.sqrt(np.outer(np.diag(cov_b), np.diag(cov_b)))
    assert np.max(np.abs(sample - cov_b) / scale) < 0.05  # ~1/sqrt(n) sampling noise

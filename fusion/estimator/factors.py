"""Factors of the estimator: downward rangefinder, accelerometer attitude, robust pose priors,
iSAM2's constant-velocity factor (no gyroscope) and the Hessian prior a restart carries, and the
camera/body conversions of poses and their covariances.

Conventions: world z up, the floor is the plane z = 0, the state is the body (IMU) pose
T_world_body. Jacobians are 6-column, in GTSAM's Pose3 tangent order [omega, v] for the right
perturbation ``T_world_body.retract(xi) = T_world_body * Exp(xi)``.

The rangefinder factor is a ``gtsam.CustomFactor`` with a Python callback (no built-in
factor measures the distance to a plane along a tilted beam): it reads one row of the pose
matrix and does scalar arithmetic, 5.3 us a linearization against 0.7-0.9 us for the
built-in attitude and prior factors. ``predicted_range`` and ``predicted_range_jacobian``
are its model for the EKF too.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Literal

import gtsam
import numpy as np
from gtsam.symbol_shorthand import V, X

from semantic.geometry import invert

RobustLoss = Literal["none", "huber", "cauchy", "tukey", "geman_mcclure"]

MIN_BEAM_DOWN = 0.2
"""A beam is valid while its world direction has d_z < -MIN_BEAM_DOWN (tilt below ~78 deg)."""

INVALID_RANGE_ERROR = 1.0e3
"""Range error (m) of a factor evaluated where its beam misses the floor (zero Jacobian)."""

_M_ESTIMATORS: dict[str, Callable[[float], gtsam.noiseModel.mEstimator.Base]] = {
    "huber": gtsam.noiseModel.mEstimator.Huber.Create,
    "cauchy": gtsam.noiseModel.mEstimator.Cauchy.Create,
    "tukey": gtsam.noiseModel.mEstimator.Tukey.Create,
    "geman_mcclure": gtsam.noiseModel.mEstimator.GemanMcClure.Create,
}

_Vec3 = tuple[float, float, float]


# --- rangefinder ------------------------------------------------------------------------------


def _mount(T_body_rangefinder: np.ndarray) -> tuple[_Vec3, _Vec3]:
    """Sensor origin t_br (body) and unit beam direction u = R_br e_z (body), as floats."""
    T = np.asarray(T_body_rangefinder, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"T_body_rangefinder must be (4, 4), got {T.shape}")
    t = T[:3, 3].tolist()
    u = (T[:3, 2] / np.linalg.norm(T[:3, 2])).tolist()
    return (t[0], t[1], t[2]), (u[0], u[1], u[2])


def _beam(row: list[float], t: _Vec3, u: _Vec3) -> tuple[float, float]:
    """Sensor height o_z and beam d_z from the pose matrix's third row [g, t_z], g = R^T e_z."""
    g0, g1, g2, tz = row[0], row[1], row[2], row[3]
    return tz + g0 * t[0] + g1 * t[1] + g2 * t[2], g0 * u[0] + g1 * u[1] + g2 * u[2]


def _range_jacobian(row: list[float], t: _Vec3, u: _Vec3, o_z: float, d_z: float) -> np.ndarray:
    """(1, 6) d r / d [omega, v] of r = -o_z / d_z.

    d o_z = (t x g) . omega + g . v and d d_z = (u x g) . omega, with g = R^T e_z.
    """
    g0, g1, g2 = row[0], row[1], row[2]
    a = -1.0 / d_z
    b = o_z / (d_z * d_z)
    return np.array(
        [
            [
                a * (t[1] * g2 - t[2] * g1) + b * (u[1] * g2 - u[2] * g1),
                a * (t[2] * g0 - t[0] * g2) + b * (u[2] * g0 - u[0] * g2),
                a * (t[0] * g1 - t[1] * g0) + b * (u[0] * g1 - u[1] * g0),
                a * g0,
                a * g1,
                a * g2,
            ]
        ]
    )


def tilt_cos(T_world_body: np.ndarray, T_body_rangefinder: np.ndarray) -> float:
    """Cosine of the angle between the beam and straight down (1: vertical, <= 0: not down).

    ``T_world_body``, ``T_body_rangefinder``: (4, 4).
    """
    t, u = _mount(T_body_rangefinder)
    return -_beam(np.asarray(T_world_body)[2].tolist(), t, u)[1]


def predicted_range(T_world_body: np.ndarray, T_body_rangefinder: np.ndarray) -> float:
    """Distance (m) along the beam from the sensor to the floor z = 0.

    ``T_world_body``, ``T_body_rangefinder``: (4, 4). Returns ``math.inf`` when the beam is
    not valid (``tilt_cos <= MIN_BEAM_DOWN``). Negative when the sensor is below the floor.
    """
    t, u = _mount(T_body_rangefinder)
    o_z, d_z = _beam(np.asarray(T_world_body)[2].tolist(), t, u)
    return -o_z / d_z if d_z < -MIN_BEAM_DOWN else math.inf


def predicted_range_jacobian(
    T_world_body: np.ndarray, T_body_rangefinder: np.ndarray
) -> np.ndarray:
    """(1, 6) Jacobian of ``predicted_range`` w.r.t. [omega, v]; zeros for an invalid beam."""
    t, u = _mount(T_body_rangefinder)
    row = np.asarray(T_world_body)[2].tolist()
    o_z, d_z = _beam(row, t, u)
    if d_z >= -MIN_BEAM_DOWN:
        return np.zeros((1, 6))
    return _range_jacobian(row, t, u, o_z, d_z)


def range_factor(
    key: int,
    measured_range: float,
    T_body_rangefinder: np.ndarray,
    sigma: float,
    huber_k: float,
) -> gtsam.CustomFactor:
    """1-D factor ``predicted_range(X(key)) - measured_range`` (m), Huber-robust.

    ``T_body_rangefinder``: (4, 4), the beam is its +z axis. ``sigma`` (m) is the noise std;
    ``huber_k`` the Huber threshold in std devs, so readings off objects are down-weighted.
    The caller should gate on ``tilt_cos`` before creating the factor; if the optimiser still
    tilts the beam past ``MIN_BEAM_DOWN``, the factor returns the constant error
    ``INVALID_RANGE_ERROR`` with a zero Jacobian: finite, no pull, and a cost barrier that
    makes LM reject steps there.
    """
    t, u = _mount(T_body_rangefinder)
    meas = float(measured_range)
    model = robust("huber", huber_k, gtsam.noiseModel.Isotropic.Sigma(1, sigma))

    def error(
        _: gtsam.CustomFactor, values: gtsam.Values, jacobians: list[np.ndarray] | None
    ) -> np.ndarray:
        row = values.atPose3(key).matrix()[2].tolist()
        o_z, d_z = _beam(row, t, u)
        if d_z >= -MIN_BEAM_DOWN:
            if jacobians is not None:
                jacobians[0] = np.zeros((1, 6))
            return np.array([INVALID_RANGE_ERROR])
        if jacobians is not None:
            jacobians[0] = _range_jacobian(row, t, u, o_z, d_z)
        return np.array([-o_z / d_z - meas])

    return gtsam.CustomFactor(model, [key], error)


# --- attitude ---------------------------------------------------------------------------------


def _up_in_body(measured_up: np.ndarray, T_body_sensor: np.ndarray | None) -> np.ndarray:
    """(3,) unit up direction in the body frame from a (3,) sensor-frame vector of any norm."""
    m = np.asarray(measured_up, dtype=np.float64).reshape(3)
    if T_body_sensor is not None:
        m = np.asarray(T_body_sensor, dtype=np.float64)[:3, :3] @ m
    n = float(np.linalg.norm(m))
    if not n > 0.0 or not math.isfinite(n):
        raise ValueError(f"measured up direction must be finite and non-zero, got {measured_up}")
    return m / n


def attitude_factor(
    key: int,
    measured_up: np.ndarray,
    sigma_rad: float,
    T_body_sensor: np.ndarray | None = None,
    huber: float | None = None,
) -> gtsam.AttitudeFactorPose3:
    """2-D factor on roll and pitch of X(key) from the measured direction of world up:
    GTSAM's C++ ``AttitudeFactorPose3``.

    ``measured_up``: (3,), e.g. the accelerometer's specific force when not accelerating (any
    norm), in the sensor frame of ``T_body_sensor`` (4, 4), or in the body frame when None.
    The error is e_z's tangent-plane coordinates of R_wb m (m the measured up in the body):
    its norm is the sine of the angle (rad) between predicted and measured up, zero for any
    yaw (and upside down, far outside any use). ``sigma_rad``: std (rad). ``huber``: a Huber
    kernel of that width (std devs), for accelerations that do not average away.

    Built-in rather than a Python ``CustomFactor``: a linearization takes 0.67 us, the
    custom factor of the same cost it replaced took 5.1 us.
    """
    m = _up_in_body(measured_up, T_body_sensor)
    noise = gtsam.noiseModel.Isotropic.Sigma(2, sigma_rad)
    if huber is not None:
        noise = robust("huber", huber, noise)
    return gtsam.AttitudeFactorPose3(
        key, gtsam.Unit3(np.array([0.0, 0.0, 1.0])), noise, gtsam.Unit3(m)
    )


# --- pose priors ------------------------------------------------------------------------------


def robust(
    loss: RobustLoss, threshold: float, base_model: gtsam.noiseModel.Base
) -> gtsam.noiseModel.Base:
    """``base_model`` wrapped in the m-estimator ``loss`` (``threshold`` in whitened units)."""
    if loss == "none":
        return base_model
    create = _M_ESTIMATORS.get(loss)
    if create is None:
        raise ValueError(f"unknown robust loss {loss!r}; expected one of {sorted(_M_ESTIMATORS)}")
    return gtsam.noiseModel.Robust.Create(create(threshold), base_model)


def pose_prior_factor(
    key: int,
    T_world_body_measured: np.ndarray,
    covariance: np.ndarray,
    loss: RobustLoss,
    threshold: float,
) -> gtsam.PriorFactorPose3:
    """Built-in prior on X(key): (4, 4) pose, (6, 6) [rotation, translation] covariance."""
    cov = np.asarray(covariance, dtype=np.float64)
    if cov.shape != (6, 6):
        raise ValueError(f"covariance must be (6, 6), got {cov.shape}")
    # Symmetrise: adjoint-transformed covariances are asymmetric at round-off level.
    base = gtsam.noiseModel.Gaussian.Covariance(0.5 * (cov + cov.T))
    return gtsam.PriorFactorPose3(
        key, gtsam.Pose3(np.asarray(T_world_body_measured)), robust(loss, threshold, base)
    )


def camera_to_body_pose(T_world_camera: np.ndarray, T_body_camera: np.ndarray) -> np.ndarray:
    """(4, 4) T_world_body = T_world_camera T_body_camera^-1."""
    return np.asarray(T_world_camera) @ invert(T_body_camera)


def body_to_camera_pose(T_world_body: np.ndarray, T_body_camera: np.ndarray) -> np.ndarray:
    """(4, 4) T_world_camera = T_world_body T_body_camera."""
    return np.asarray(T_world_body) @ np.asarray(T_body_camera)


def camera_to_body_covariance(cov_camera: np.ndarray, T_body_camera: np.ndarray) -> np.ndarray:
    """(6, 6) covariance of T_world_body from that of T_world_camera (right perturbations).

    T_wc Exp(xi_c) T_cb = T_wb Exp(Ad(T_bc) xi_c) exactly, so cov_b = Ad cov_c Ad^T.
    """
    Ad = gtsam.Pose3(np.asarray(T_body_camera)).AdjointMap()
    return Ad @ np.asarray(cov_camera) @ Ad.T


def body_to_camera_covariance(cov_body: np.ndarray, T_body_camera: np.ndarray) -> np.ndarray:
    """(6, 6) covariance of T_world_camera from that of T_world_body (right perturbations)."""
    Ad = gtsam.Pose3(invert(T_body_camera)).AdjointMap()
    return Ad @ np.asarray(cov_body) @ Ad.T


def hessian_prior(keys: list[int], information: np.ndarray) -> gtsam.HessianFactor:
    """A zero-mean Gaussian on the tangent deltas of ``keys`` with the given joint information
    (blocks in key order: pose 6, velocity 3, bias 6)."""
    sizes = [6, 3, 6][: len(keys)]
    edges = np.cumsum([0, *sizes])
    G = [
        [information[edges[a] : edges[a + 1], edges[b] : edges[b + 1]] for b in range(len(keys))]
        for a in range(len(keys))
    ]
    g = [np.zeros((n, 1)) for n in sizes]
    if len(keys) == 2:
        return gtsam.HessianFactor(*keys, G[0][0], G[0][1], g[0], G[1][1], g[1], 0.0)
    return gtsam.HessianFactor(
        *keys, G[0][0], G[0][1], G[0][2], g[0], G[1][1], G[1][2], g[1], G[2][2], g[2], 0.0
    )


def constant_velocity_factor(i: int, j: int, dt: float, sigma: float) -> gtsam.CustomFactor:
    """3-D error t_j - t_i - v_i dt (world frame) between poses X(i), X(j) and velocity V(i).

    Jacobians for right perturbations: d t = R dv_body, so -R_i and R_j on the translation
    columns, and -dt I on the velocity.
    """

    def error(
        _: gtsam.CustomFactor, values: gtsam.Values, jacobians: list[np.ndarray] | None
    ) -> np.ndarray:
        Xi, Xj = values.atPose3(X(i)), values.atPose3(X(j))
        v = values.atVector(V(i))
        if jacobians is not None:
            zeros = np.zeros((3, 3))
            jacobians[0] = np.hstack([zeros, -Xi.rotation().matrix()])
            jacobians[1] = np.hstack([zeros, Xj.rotation().matrix()])
            jacobians[2] = -dt * np.eye(3)
        return Xj.translation() - Xi.translation() - v * dt

    model = gtsam.noiseModel.Isotropic.Sigma(3, max(sigma, 1e-4))
    return gtsam.CustomFactor(model, [X(i), X(j), V(i)], error)

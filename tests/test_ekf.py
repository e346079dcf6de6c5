"""The error-state EKF on synthetic office flights (no rendering): IMU and true poses from the
simulator's trajectory, pose fixes synthesised from the truth with known noise, rangefinder
readings against the floor."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import gtsam
import numpy as np
import pytest

from fusion.estimator.base import Estimate, Status
from fusion.estimator.config import FusionConfig
from fusion.estimator.ekf import (
    CLONE_POS,
    CLONE_ROT,
    DIM,
    DIM_CLONED,
    POS,
    ROT,
    EkfEstimator,
    NominalState,
    body_pose_jacobian,
    imu_step,
    imu_step_jacobian,
    range_prediction,
)
from fusion.estimator.gating import pose_residual
from semantic.frontend.measurement import FrameInput, PoseFix
from semantic.frontend.odometry import OdometryStep
from semantic.geometry import invert, make_pose
from semantic.sim.config import SimulationConfig, TrajectorySim
from semantic.sim.sensors import imu_measurements
from semantic.sim.simulate import build_trajectory, calibration_for
from semantic.sim.trajectory import BodyTrajectory
from semantic.sim.world import World, load_world
from semantic.types import AccelSamples, Calibration, ImuSamples, RangeSamples

SIM = SimulationConfig()
CALIB = calibration_for(SIM)
T0 = 1000.0  # s, timestamps as the simulator writes them
FPS = 30.0
FIX_EVERY = 3  # frames: fixes at 10 Hz
RANGE_HZ = 50.0
FIX_SIGMA_POS = 0.02  # m
FIX_SIGMA_ROT = np.deg2rad(0.5)
FIX_COV = np.diag([FIX_SIGMA_ROT**2] * 3 + [FIX_SIGMA_POS**2] * 3)
# The synthetic fixes' covariance is honest: do not inflate it as for ICP's.
CONFIG = FusionConfig(estimator="ekf", prior_scale=1.0, fix_floor_pos=0.0)  # fixes as given


@pytest.fixture(scope="module")
def office() -> World:
    return load_world("office")


def flight(world: World, duration: float, kidnap_at: float | None = None) -> BodyTrajectory:
    cfg = SimulationConfig(trajectory=TrajectorySim(kidnap_at=kidnap_at))
    return build_trajectory(world, "flight", duration, cfg)


def pose_fix(t: float, T_world_camera: np.ndarray) -> PoseFix:
    return PoseFix(
        timestamp=t,
        T_world_camera=T_world_camera,
        covariance=FIX_COV,
        n_objects=5,
        n_inliers=5,
        correspondences=np.zeros((0, 2), dtype=int),
        T_semantic=T_world_camera,
        icp_fitness=None,
        icp_rmse=None,
    )


def outlier(T: np.ndarray, rng: np.random.Generator, kind: int) -> np.ndarray:
    """A wrong fix: 1-3 m off (kind 0), 20-90 deg off (kind 1), or both (kind 2)."""
    T = T.copy()
    if kind in (0, 2):
        direction = rng.normal(size=3)
        T[:3, 3] += rng.uniform(1.0, 3.0) * direction / np.linalg.norm(direction)
    if kind in (1, 2):
        axis = rng.normal(size=3)
        angle = np.deg2rad(rng.uniform(20.0, 90.0))
        T[:3, :3] = T[:3, :3] @ gtsam.Rot3.Expmap(angle * axis / np.linalg.norm(axis)).matrix()
    return T


def floor_ranges(traj: BodyTrajectory, t: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """(M,) ranges along the tilted beam to the floor z = 0, 1 cm noise."""
    T = traj.pose(t) @ CALIB.rangefinder.T_body_rangefinder
    return -T[:, 2, 3] / T[:, 2, 2] + rng.normal(0.0, 0.01, len(t))


@dataclass(frozen=True)
class Run:
    t: np.ndarray  # (N,) frame times
    truth: np.ndarray  # (N, 4, 4) true T_world_camera
    frames: list[FrameInput]
    outliers: np.ndarray  # (N,) bool: the frame's fix is an outlier


def sensor_run(
    traj: BodyTrajectory,
    duration: float,
    seed: int = 0,
    fix_at: Callable[[float], bool] = lambda t: True,
    outlier_fraction: float = 0.0,
    ranges: bool = True,
    accel_only: bool = False,
    calib: Calibration = CALIB,
) -> Run:
    """Frames at 30 Hz with the IMU (or camera-frame accelerometer) and range data since the
    previous frame, and a fix every third frame where ``fix_at(t - T0)``."""
    rng = np.random.default_rng(seed)
    t_imu = np.arange(0.0, duration, 1.0 / SIM.imu.rate_hz)
    gyro, accel, _, _ = imu_measurements(traj, t_imu, SIM.imu, rng)
    t_range = np.arange(0.0, duration, 1.0 / RANGE_HZ)
    r = floor_ranges(traj, t_range, rng)
    t = np.arange(0.0, duration, 1.0 / FPS)
    truth = traj.pose(t) @ calib.T_body_camera
    frames, is_outlier = [], np.zeros(len(t), dtype=bool)
    R_cb = calib.T_body_camera[:3, :3].T
    i_imu = i_range = 0
    for i, ti in enumerate(t):
        j_imu = np.searchsorted(t_imu, ti, side="right")
        j_range = np.searchsorted(t_range, ti, side="right")
        s_imu = slice(i_imu, j_imu)
        fix = None
        if i % FIX_EVERY == 0 and fix_at(float(ti)):
            T = (
                truth[i]
                @ gtsam.Pose3.Expmap(rng.multivariate_normal(np.zeros(6), FIX_COV)).matrix()
            )
            if rng.random() < outlier_fraction:
                T, is_outlier[i] = outlier(T, rng, i // FIX_EVERY % 3), True
            fix = pose_fix(T0 + ti, T)
        t_s, imu, acc = T0 + t_imu[s_imu], None, None
        if accel_only:
            acc = AccelSamples(t_s, accel[s_imu] @ R_cb.T)
        else:
            imu = ImuSamples(t_s, gyro[s_imu], accel[s_imu])
        rf = RangeSamples(T0 + t_range[i_range:j_range], r[i_range:j_range]) if ranges else None
        frames.append(FrameInput(T0 + ti, imu, acc, rf, fix))
        i_imu, i_range = j_imu, j_range
    return Run(T0 + t, truth, frames, is_outlier)


def run_ekf(run: Run, calib: Calibration = CALIB) -> list[Estimate]:
    ekf = EkfEstimator(calib, CONFIG)
    return [ekf.process(f) for f in run.frames]


def position_errors(run: Run, estimates: list[Estimate]) -> np.ndarray:
    """(N, 3) estimated minus true camera position; NaN where there is no estimate."""
    out = np.full((len(estimates), 3), np.nan)
    for i, e in enumerate(estimates):
        if e.T_world_camera is not None:
            out[i] = e.T_world_camera[:3, 3] - run.truth[i][:3, 3]
    return out


def rmse(errors: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum(errors**2, axis=1))))


# ---- accuracy on simulated flights ---------------------------------------------------------


def test_initialises_from_the_first_precise_fix_then_tracks_within_3cm(office):
    run = sensor_run(flight(office, 20.0), 20.0, seed=1)
    est = run_ekf(run)
    init = next(i for i, e in enumerate(est) if e.event == "initialised")
    assert init == FIX_EVERY  # the second fix, precise, agrees with the first: no more waited for
    assert est[init].fix_accepted is True and est[init + 1].fix_accepted is None
    # Camera -> body -> error state and back: the first covariance is the fix's.
    np.testing.assert_allclose(est[init].covariance, FIX_COV, rtol=1e-9, atol=1e-15)
    after = est[init:]
    assert all(e.status is Status.FUSED for e in after)
    assert all(e.fix_accepted for e in after if e.innovation is not None)
    err = position_errors(run, est)[init:]
    assert rmse(err) < 0.03, rmse(err)
    # The reported covariance is consistent: position errors (camera frame) of about 1 sigma.
    nees = [
        d
        @ e.T_world_camera[:3, :3]
        @ np.linalg.solve(e.covariance[3:, 3:], e.T_world_camera[:3, :3].T @ d)
        for d, e in zip(err, after, strict=True)
    ]
    assert 0.1 < np.mean(nees) / 3.0 < 3.0, np.mean(nees)
    seconds = np.array([e.update_seconds for e in after])
    assert np.median(seconds) < 0.01  # generous: about 0.7 ms on a desktop


def test_outliers_are_rejected_and_rmse_stays_low(office):
    run = sensor_run(flight(office, 20.0), 20.0, seed=2, outlier_fraction=0.3)
    est = run_ekf(run)
    fixed = [i for i, e in enumerate(est) if e.innovation is not None]
    assert run.outliers.sum() > 40
    assert not any(est[i].fix_accepted for i in fixed if run.outliers[i])
    inliers = [i for i in fixed if not run.outliers[i]]
    assert np.mean([est[i].fix_accepted for i in inliers]) > 0.97
    assert not any(e.event == "re-localized" for e in est)
    init = next(i for i, e in enumerate(est) if e.event == "initialised")
    err = position_errors(run, est)[init:]
    assert rmse(err) < 0.03, rmse(err)


def test_gap_without_fixes_grows_covariance_and_dead_reckons(office):
    gap = (12.0, 14.0)
    run = sensor_run(flight(office, 17.0), 17.0, seed=3, fix_at=lambda t: not gap[0] <= t < gap[1])
    est = run_ekf(run)
    inside = [i for i, t in enumerate(run.t - T0) if gap[0] <= t < gap[1]]
    trace = np.array([np.trace(est[i].covariance[3:, 3:]) for i in inside])
    assert np.all(np.diff(trace[1:]) > 0)  # from the first frame after the last fix
    assert trace[-1] > 4.0 * trace[0]
    late = [i for i in inside if run.t[i] - T0 > gap[0] + 0.5]
    assert all(est[i].status is Status.DEAD_RECKONING for i in late)
    err = position_errors(run, est)
    assert np.max(np.linalg.norm(err[inside], axis=1)) < 0.3
    resumed = [i for i, t in enumerate(run.t - T0) if t >= gap[1]]
    assert est[resumed[0]].fix_accepted and est[resumed[0]].status is Status.FUSED
    assert rmse(err[resumed[30:]]) < 0.03


def test_kidnap_is_relocalized_within_2s(office):
    kidnap_at = 10.0
    run = sensor_run(flight(office, 16.0, kidnap_at=kidnap_at), 16.0, seed=4)
    est = run_ekf(run)
    relocalized = [i for i, e in enumerate(est) if e.event == "re-localized"]
    assert len(relocalized) == 1
    t_reloc = run.t[relocalized[0]] - T0
    assert kidnap_at < t_reloc < kidnap_at + 2.0
    err = position_errors(run, est)
    settled = (run.t - T0) > t_reloc + 1.0
    assert rmse(err[settled]) < 0.03, rmse(err[settled])


def test_a_wrong_start_is_recovered(office):
    """The first three fixes agree with each other but are 30 deg off, and the filter starts
    from them: the IMU drives the state away from every later fix too fast for the
    gate's agreement test, so the lost filter re-initialises from later consistent fixes."""
    run = sensor_run(flight(office, 10.0), 10.0, seed=9)
    wrong = make_pose(gtsam.Rot3.Expmap(np.deg2rad([20.0, 20.0, 10.0])).matrix(), np.zeros(3))
    for i in range(0, 3 * FIX_EVERY, FIX_EVERY):
        fix = run.frames[i].fix
        bad = replace(fix, T_world_camera=fix.T_world_camera @ wrong)
        run.frames[i] = replace(run.frames[i], fix=bad)
    est = run_ekf(run)
    assert est[FIX_EVERY].event == "initialised"  # from the second, which agrees with the first
    recovered = [i for i, e in enumerate(est) if e.event in ("re-localized", "re-initialised")]
    assert recovered and run.t[recovered[0]] - T0 < 3.0
    err = position_errors(run, est)
    assert rmse(err[recovered[-1] + 30 :]) < 0.03


def test_rangefinder_alone_holds_altitude_while_xy_drifts(office):
    def early(t: float) -> bool:
        return t < 2.0

    traj = flight(office, 10.0)
    with_range = sensor_run(traj, 10.0, seed=5, fix_at=early)
    without = sensor_run(traj, 10.0, seed=5, fix_at=early, ranges=False)
    err = position_errors(with_range, run_ekf(with_range))
    err_free = position_errors(without, run_ekf(without))
    blind = (with_range.t - T0) > 2.0
    z_err = np.abs(err[blind, 2])
    assert np.max(z_err) < 0.05, np.max(z_err)
    assert np.linalg.norm(err[-1, :2]) > 3.0 * z_err[-1]
    assert abs(err_free[-1, 2]) > 3.0 * np.max(z_err)


def test_accelerometer_only_tracks(office):
    # TUM style: no gyro, accelerometer in the camera frame, body = camera. The first 7 s of
    # the flight, before its aggressive spin, which a constant-velocity model cannot follow.
    calib = Calibration(camera=CALIB.camera, gravity=SIM.gravity)
    traj = flight(office, 20.0)
    run = sensor_run(traj, 7.0, seed=6, accel_only=True, ranges=False, calib=calib)
    est = run_ekf(run, calib)
    init = next(i for i, e in enumerate(est) if e.event == "initialised")
    assert all(e.fix_accepted for e in est[init:] if e.innovation is not None)
    err = position_errors(run, est)[init:]
    assert rmse(err) < 0.05, rmse(err)  # raw fixes: 2 cm per axis, 3.5 cm 3D


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_accelerometer_levels_a_wrong_roll_and_ignores_a_flipped_one(sign: float):
    """A still camera initialised 4 deg rolled: the specific force (up) levels it; readings of
    the opposite sign convention (down) fail the tilt gate instead of turning it over."""
    calib = Calibration(camera=CALIB.camera, gravity=SIM.gravity)
    T_true = make_pose(
        gtsam.Rot3.Expmap(np.array([-np.pi / 2, 0.0, 0.0])).matrix(), np.array([1.0, 2.0, 1.5])
    )
    rolled = T_true @ make_pose(
        gtsam.Rot3.Expmap(np.deg2rad([0.0, 0.0, 4.0])).matrix(), np.zeros(3)
    )
    up_camera = T_true[:3, :3].T @ np.array([0.0, 0.0, 1.0])
    rng = np.random.default_rng(7)
    ekf = EkfEstimator(calib, CONFIG)
    tilt = []
    for i in range(90):
        t = T0 + i / FPS
        accel = sign * SIM.gravity * up_camera + rng.normal(0.0, 0.05, (3, 3))
        fix = pose_fix(t, rolled) if i < 3 else None
        frame = FrameInput(t, None, AccelSamples(t - np.array([0.02, 0.01, 0.0]), accel), None, fix)
        R = ekf.process(frame).T_world_camera
        if R is not None:
            tilt.append(np.rad2deg(np.arccos(np.clip(R[2, :3] @ up_camera, -1.0, 1.0))))
    assert tilt[0] == pytest.approx(4.0, abs=0.1)
    if sign > 0:
        assert tilt[-1] < 1.0
    else:
        assert tilt[-1] == pytest.approx(4.0, abs=0.1)


# ---- robustness ----------------------------------------------------------------------------


def test_non_finite_covariance_resets_to_the_last_good_state(office):
    run = sensor_run(flight(office, 3.0), 3.0, seed=8)
    ekf = EkfEstimator(CALIB, CONFIG)
    est = [ekf.process(f) for f in run.frames[:40]]
    ekf.P[0, 0] = np.nan
    e = ekf.process(run.frames[40])
    assert e.event == "reset after numerical failure"
    assert np.all(np.isfinite(e.covariance)) and np.all(np.isfinite(e.T_world_camera))
    est += [e] + [ekf.process(f) for f in run.frames[41:]]
    assert np.linalg.norm(position_errors(run, est)[-1]) < 0.05


def test_frames_without_fix_before_initialisation_say_nothing():
    ekf = EkfEstimator(CALIB, CONFIG)
    e = ekf.process(FrameInput(T0, None, None, None, None))
    assert e.status is Status.NOT_INITIALISED and e.fix_accepted is None and e.covariance is None


# ---- Jacobians against finite differences --------------------------------------------------


def random_state(rng: np.random.Generator) -> NominalState:
    """A level-ish pose 1.2 m above the floor with random yaw, and random motion and biases."""
    R = (
        gtsam.Rot3.Expmap(np.array([0.0, 0.0, rng.uniform(-np.pi, np.pi)])).matrix()
        @ gtsam.Rot3.Expmap(rng.normal(0.0, 0.2, 3)).matrix()
    )
    p = np.array([rng.uniform(0, 5), rng.uniform(0, 5), 1.2])
    return NominalState(R, p, rng.normal(size=3), rng.normal(0, 0.01, 3), rng.normal(0, 0.1, 3))


def error_between(a: NominalState, b: NominalState) -> np.ndarray:
    """(15,) the error state that takes nominal ``a`` to ``b``."""
    return np.concatenate(
        [
            gtsam.Rot3.Logmap(gtsam.Rot3(a.R.T @ b.R)),
            b.p - a.p,
            b.v - a.v,
            b.bg - a.bg,
            b.ba - a.ba,
        ]
    )


def numeric_jacobian(f: Callable[[np.ndarray], np.ndarray], eps: float = 1e-6) -> np.ndarray:
    """(m, 15) central differences of f (15,) -> (m,) at zero."""
    cols = []
    for k in range(DIM):
        dx = np.zeros(DIM)
        dx[k] = eps
        cols.append((f(dx) - f(-dx)) / (2 * eps))
    return np.stack(cols, axis=1)


def test_range_jacobian_matches_finite_differences():
    rng = np.random.default_rng(10)
    T_br = CALIB.rangefinder.T_body_rangefinder
    for _ in range(5):
        s = random_state(rng)
        _, tilt, H = range_prediction(s.R, s.p, T_br)
        assert tilt < np.deg2rad(60)

        def h(dx: np.ndarray, s: NominalState = s) -> np.ndarray:
            t = s.inject(dx)
            return np.array([range_prediction(t.R, t.p, T_br)[0]])

        np.testing.assert_allclose(H[None], numeric_jacobian(h), atol=1e-6)


def test_range_prediction_is_the_distance_to_the_floor():
    R = gtsam.Rot3.Expmap(np.array([0.3, 0.0, 0.0])).matrix()  # body rolled by 0.3 rad
    down = make_pose(np.diag([1.0, -1.0, -1.0]), np.zeros(3))  # sensor +z along body -z
    r, tilt, _ = range_prediction(R, np.array([0.0, 0.0, 1.0]), down)
    assert tilt == pytest.approx(0.3)
    assert r == pytest.approx(1.0 / np.cos(0.3))


def test_pose_jacobian_matches_finite_differences():
    rng = np.random.default_rng(11)
    for _ in range(5):
        s = random_state(rng)

        def h(dx: np.ndarray, s: NominalState = s) -> np.ndarray:
            return pose_residual(s.T_world_body, s.inject(dx).T_world_body)

        np.testing.assert_allclose(body_pose_jacobian(s.R), numeric_jacobian(h), atol=1e-6)


def test_imu_step_jacobian_matches_finite_differences():
    rng = np.random.default_rng(12)
    gravity = np.array([0.0, 0.0, -SIM.gravity])
    dt = 0.005
    for _ in range(5):
        s = random_state(rng)
        gyro, accel = rng.normal(0.0, 2.0, 3), rng.normal(0.0, 3.0, 3) + [0, 0, SIM.gravity]
        nominal = imu_step(s, gyro, accel, dt, gravity)

        def f(
            dx: np.ndarray,
            s: NominalState = s,
            imu: tuple[np.ndarray, np.ndarray] = (gyro, accel),
            nominal: NominalState = nominal,
        ) -> np.ndarray:
            return error_between(nominal, imu_step(s.inject(dx), *imu, dt, gravity))

        F = imu_step_jacobian(s.R, gyro - s.bg, accel - s.ba, dt)
        # The first-order bias-to-rotation term (Jr ~ I) leaves an O(|omega| dt^2) error.
        np.testing.assert_allclose(F, numeric_jacobian(f), atol=1e-4)


def test_fix_covariance_maps_to_the_body_by_the_adjoint():
    """T_wc Exp(xi_c) T_cb = T_wb Exp(Ad(T_bc) xi_c), exactly."""
    rng = np.random.default_rng(13)
    T_bc = CALIB.T_body_camera
    T_wb = random_state(rng).T_world_body
    Ad_bc = gtsam.Pose3(T_bc).AdjointMap()
    for _ in range(5):
        xi_c = rng.normal(0.0, 0.3, 6)
        T_wb_perturbed = T_wb @ T_bc @ gtsam.Pose3.Expmap(xi_c).matrix() @ np.linalg.inv(T_bc)
        np.testing.assert_allclose(pose_residual(T_wb, T_wb_perturbed), Ad_bc @ xi_c, atol=1e-9)


# ---- odometry: stochastic cloning --------------------------------------------------------

# What the front-end reports on real frames: about half a millimetre and half a milliradian.
ODO_COV = np.diag([0.0005**2] * 3 + [0.0005**2] * 3)


def odometry_step(t0: float, t1: float, T: np.ndarray, cov: np.ndarray = ODO_COV) -> OdometryStep:
    return OdometryStep(t0, t1, T, cov, 0.8, 0.002, 4, 0, True, "")


def with_odometry(run: Run, start: int, odometry: bool = True, fixes: bool = False):
    """The run's frames from ``start`` on: a known start (the true pose) there, then each
    frame's exact camera motion since the previous one; the run's later fixes if ``fixes``."""
    frames = []
    for i in range(start, len(run.frames)):
        f = run.frames[i]
        step = None
        if odometry and i > start:
            step = odometry_step(run.t[i - 1], run.t[i], invert(run.truth[i - 1]) @ run.truth[i])
        fix = f.fix if fixes and i > start else None
        if i == start:
            fix = pose_fix(run.t[i], run.truth[i])
        frames.append(replace(f, fix=fix, start=i == start, odometry=step))
    return frames


def random_spd(rng: np.random.Generator, scale: float) -> np.ndarray:
    A = rng.normal(0.0, scale, (6, 6))
    return A @ A.T + scale**2 * np.eye(6)


def clone_inject(c: NominalState, dx: np.ndarray) -> NominalState:
    """The clone corrected as _correct does: rotation right-multiplied, position added."""
    return replace(c, R=c.R @ gtsam.Rot3.Expmap(dx[CLONE_ROT]).matrix(), p=c.p + dx[CLONE_POS])


def numeric_jacobian_cloned(f: Callable[[np.ndarray], np.ndarray], eps: float = 1e-6):
    """(m, 21) central differences over the cloned error state."""
    cols = []
    for k in range(DIM_CLONED):
        dx = np.zeros(DIM_CLONED)
        dx[k] = eps
        cols.append((f(dx) - f(-dx)) / (2 * eps))
    return np.stack(cols, axis=1)


def started_ekf(rng: np.random.Generator) -> EkfEstimator:
    ekf = EkfEstimator(CALIB, CONFIG)
    T = random_state(rng).T_world_body @ CALIB.T_body_camera
    assert ekf.process(FrameInput(T0, None, None, None, pose_fix(T0, T), True)).event
    return ekf


def test_odometry_jacobian_matches_finite_differences():
    """H of the odometry update over [state (15), clone (6)] against numerical derivatives of
    the predicted body motion B = T_clone^-1 T, both errors injected as _correct does; and its
    noise is the camera motion's scaled covariance carried to the body by the adjoint."""
    rng = np.random.default_rng(20)
    ekf = started_ekf(rng)
    captured = []
    ekf._correct = lambda y, H, R: captured.append((y, H, R))
    T_bc, T_cb = CALIB.T_body_camera, invert(CALIB.T_body_camera)
    for _ in range(5):
        s, c = random_state(rng), random_state(rng)
        ekf._state, ekf._clone = s, c
        B_pred = invert(c.T_world_body) @ s.T_world_body
        cov_cam = random_spd(rng, 1e-3)
        ekf._odometry_update(odometry_step(T0, T0 + 1 / FPS, T_cb @ B_pred @ T_bc, cov_cam))
        y, H, R_meas = captured[-1]
        np.testing.assert_allclose(y, 0.0, atol=1e-9)  # the measurement is the prediction

        def h(dx: np.ndarray, s: NominalState = s, c: NominalState = c, B=B_pred) -> np.ndarray:
            moved = invert(clone_inject(c, dx).T_world_body) @ s.inject(dx[:DIM]).T_world_body
            return pose_residual(B, moved)

        assert H.shape == (6, DIM_CLONED)
        np.testing.assert_allclose(H, numeric_jacobian_cloned(h), atol=1e-6)

        # C Exp(xi_c) as a body motion is B Exp(J xi_c): the noise must be J cov J^T.
        C = T_cb @ B_pred @ T_bc

        def body(xi: np.ndarray, C=C, B=B_pred) -> np.ndarray:
            return pose_residual(B, T_bc @ C @ gtsam.Pose3.Expmap(xi).matrix() @ T_cb)

        J = np.stack([(body(e * 1e-6) - body(-e * 1e-6)) / 2e-6 for e in np.eye(6)], axis=1)
        expected = J @ (CONFIG.odometry_scale**2 * cov_cam) @ J.T
        np.testing.assert_allclose(R_meas, expected, rtol=1e-5, atol=1e-12)


def test_odometry_update_moves_both_poses_towards_the_measured_motion():
    """State and clone independent and loose, the odometry precise: after the update the
    predicted motion is the measured one (a sign error in H or y would move it away)."""
    rng = np.random.default_rng(21)
    ekf = started_ekf(rng)
    s, c = random_state(rng), random_state(rng)
    ekf._state, ekf._clone = s, c
    P = np.eye(DIM_CLONED) * 1e-4
    P[ROT, ROT] = P[CLONE_ROT, CLONE_ROT] = np.eye(3) * np.deg2rad(2.0) ** 2
    P[POS, POS] = P[CLONE_POS, CLONE_POS] = np.eye(3) * 0.05**2
    ekf._kf.P = P
    T_bc, T_cb = CALIB.T_body_camera, invert(CALIB.T_body_camera)
    B_pred = invert(c.T_world_body) @ s.T_world_body
    delta = np.r_[np.deg2rad([0.5, -0.3, 0.4]), 0.01, 0.02, -0.015]
    B_meas = B_pred @ gtsam.Pose3.Expmap(delta).matrix()
    tiny = np.eye(6) * 1e-5**2  # scaled by 10: 0.1 mm
    ekf._odometry_update(odometry_step(T0, T0 + 1 / FPS, T_cb @ B_meas @ T_bc, tiny))
    assert ekf.odometry_rejected == 0
    B_new = invert(ekf._clone.T_world_body) @ ekf.state.T_world_body
    left = pose_residual(B_new, B_meas)
    assert np.linalg.norm(left) < 0.02 * np.linalg.norm(delta), left
    # Equal uncertainty on both ends: each pose takes about half the correction.
    moved = pose_residual(s.T_world_body, ekf.state.T_world_body)
    assert 0.3 < np.linalg.norm(moved[3:]) / np.linalg.norm(delta[3:]) < 0.7


@pytest.mark.parametrize("sensor", ["imu", "accelerometer"])
def test_odometry_alone_follows_the_trajectory(office, sensor: str):
    """A known start 1.5 s into the flight (at 0.4 m/s, the velocity unknown: zero with its
    0.5 m/s prior), then no fixes, through the aggressive segment: with each frame's exact
    motion the EKF stays on the trajectory; without it, it dead-reckons far away."""
    accel_only = sensor == "accelerometer"
    calib = Calibration(camera=CALIB.camera, gravity=SIM.gravity) if accel_only else CALIB
    traj = flight(office, 7.0)
    run = sensor_run(traj, 7.0, seed=14, fix_at=lambda t: False, accel_only=accel_only, calib=calib)
    start = int(1.5 * FPS)
    err = {}
    for odometry in (True, False):
        ekf = EkfEstimator(calib, CONFIG)
        est = [ekf.process(f) for f in with_odometry(run, start, odometry)]
        assert est[0].event == "initialised"
        assert all(e.status is Status.DEAD_RECKONING for e in est[20:])
        err[odometry] = np.linalg.norm(
            position_errors(replace(run, truth=run.truth[start:]), est), axis=1
        )
        assert ekf.odometry_rejected == 0
    # Measured 2.2 cm with the IMU; 12.8 cm with the constant-velocity model, whose
    # straight-line prior resists the odometry through the 500 deg/s spin.
    bound = 0.06 if sensor == "imu" else 0.25
    assert err[True].max() < bound, err[True].max()
    assert err[False][-1] > 10.0 * err[True][-1]  # measured 2.9 m and 1.4 m
    assert err[False][-1] > 1.0


def test_a_far_off_odometry_step_is_gated_and_leaves_the_estimate(office):
    """A 1 m jump in one frame's odometry, fixes every third frame otherwise: the gate
    rejects it, counts it, and the frame's estimate is exactly that of the frame without
    odometry."""
    run = sensor_run(flight(office, 5.0), 5.0, seed=15)
    clean = with_odometry(run, 0, fixes=True)
    k = 100  # not a fix frame: only the odometry could move it
    assert clean[k].fix is None
    step = clean[k].odometry
    jump = make_pose(np.eye(3), np.array([1.0, 0.0, 0.0]))
    bad = list(clean)
    bad[k] = replace(
        clean[k], odometry=replace(step, T_previous_current=step.T_previous_current @ jump)
    )
    skipped = list(clean)
    skipped[k] = replace(clean[k], odometry=None)
    out, ekfs = {}, {}
    for name, frames in (("clean", clean), ("bad", bad), ("skipped", skipped)):
        ekfs[name] = EkfEstimator(CALIB, CONFIG)
        out[name] = [ekfs[name].process(f) for f in frames[: k + 1]]
    assert ekfs["clean"].odometry_rejected == 0 and ekfs["skipped"].odometry_rejected == 0
    assert ekfs["bad"].odometry_rejected == 1
    np.testing.assert_allclose(out["bad"][k].T_world_camera, out["skipped"][k].T_world_camera)
    np.testing.assert_allclose(out["bad"][k].covariance, out["skipped"][k].covariance)
    err = np.linalg.norm(position_errors(run, out["bad"])[k])
    assert err < 0.03, err


def test_successive_range_readings_count_as_correlated():
    """Fifty readings of the height 20 ms apart, each exactly as predicted: independent
    (correlation time 0) they shrink the height's variance fifty readings' worth; with the
    0.1 s correlation time (rho 0.82 between neighbours) each adds (1 - rho) / (1 + rho) of
    one, and the variance ends about ten times larger. Their noise grows with the range."""
    variance = {}
    for tau in (0.0, 0.1):
        cfg = CONFIG.model_copy(update={"range_correlation_s": tau})
        ekf = EkfEstimator(CALIB, cfg)
        T = make_pose(np.eye(3), np.array([2.0, 2.0, 1.2])) @ CALIB.T_body_camera  # level
        assert ekf.process(FrameInput(T0, None, None, None, pose_fix(T0, T), True)).event
        spec = CALIB.rangefinder
        for k in range(50):
            h, _, _ = range_prediction(ekf._state.R, ekf._state.p, spec.T_body_rangefinder)
            ekf._range_update(T0 + 0.02 * k, h)
        variance[tau] = ekf._kf.P[5, 5]
    sigma = CONFIG.range_std(1.2)
    assert sigma > CONFIG.range_sigma
    independent = 1.0 / (1.0 / FIX_SIGMA_POS**2 + 50 / sigma**2)
    assert variance[0.0] == pytest.approx(independent, rel=0.2)
    assert 5.0 < variance[0.1] / variance[0.0] < 15.0, variance

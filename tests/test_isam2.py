"""The iSAM2 estimator on synthetic inputs (true IMU and rangefinder, noisy fixes)."""

from __future__ import annotations

from dataclasses import replace

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import V, X
from scipy.stats import chi2

from fusion.consistency import rotation_nees
from fusion.estimator.base import Estimator, Status
from fusion.estimator.config import FusionConfig
from fusion.estimator.ekf import EkfEstimator
from fusion.estimator.factors import constant_velocity_factor, predicted_range
from fusion.estimator.isam2 import Isam2Estimator, _Chain, _no_motion
from fusion.evaluation import pose_errors
from semantic.frontend.measurement import FrameInput, PoseFix
from semantic.frontend.odometry import OdometryStep
from semantic.geometry import invert, make_pose
from semantic.sim.synthetic import SyntheticRun, synthetic_run
from semantic.types import AccelSamples, Calibration


def run(data: SyntheticRun, cfg: FusionConfig | None = None):
    est = Isam2Estimator(data.calibration, cfg or FusionConfig())
    return [est.process(f) for f in data.inputs]


def errors(data: SyntheticRun, out, since: float = 0.0):
    idx = [k for k, e in enumerate(out) if e.T_world_camera is not None and e.timestamp >= since]
    return pose_errors(np.array([out[k].T_world_camera for k in idx]), data.truth[idx]), idx


def test_initialises_from_the_first_precise_fix_then_tracks_every_frame():
    data = synthetic_run(duration=10.0)
    out = run(data)
    # a 2 cm fix on the first frame, the next agreeing with it: IMU, rangefinder and later
    # fixes carry it from there
    first = next(k for k, e in enumerate(out) if e.T_world_camera is not None)
    assert out[first].event == "initialised"
    assert (
        data.inputs[first].timestamp - data.inputs[0].timestamp <= FusionConfig().init.confirm_wait
    )
    assert all(e.T_world_camera is not None for e in out[first:])
    (pos, rot), idx = errors(data, out, since=1.0)
    assert np.sqrt(np.mean(pos**2)) < 0.03
    assert np.sqrt(np.mean(rot**2)) < 1.0
    # the reported covariance is in the right range: errors mostly within 3 sigma
    sig = np.array([np.sqrt(np.trace(out[k].covariance[3:, 3:])) for k in idx])
    assert np.mean(pos < 3 * sig) > 0.9


def test_outlier_fixes_are_rejected():
    data = synthetic_run(duration=12.0, outlier_rate=0.3, seed=1)
    out = run(data)
    (pos, _), _ = errors(data, out, since=2.0)
    assert np.sqrt(np.mean(pos**2)) < 0.08
    rejected = [k for k, e in enumerate(out) if e.fix_accepted is False]
    planted = set(np.flatnonzero(data.outlier))
    assert len(planted & set(rejected)) >= 0.9 * len(planted)


def test_gap_without_fixes_grows_the_covariance():
    data = synthetic_run(duration=10.0, gap=(5.0, 7.0), seed=2)
    out = run(data)
    during = [e for e in out if 5.6 <= e.timestamp < 7.0]
    assert all(e.status == Status.DEAD_RECKONING for e in during)
    sig = [np.trace(e.covariance[3:, 3:]) for e in during]
    assert sig[-1] > 2 * sig[0]
    (pos, _), idx = errors(data, out)
    in_gap = [i for i, k in enumerate(idx) if 5.0 <= out[k].timestamp < 7.0]
    assert pos[in_gap].max() < 0.5  # IMU and rangefinder carry it through


def test_kidnap_is_recovered():
    data = synthetic_run(duration=14.0, kidnap_at=8.0, seed=3)
    out = run(data)
    assert any(e.event == "re-localized" for e in out if e.timestamp >= 8.0)
    (pos, _), idx = errors(data, out)
    after = [i for i, k in enumerate(idx) if out[k].timestamp >= 10.0]
    assert pos[after].max() < 0.25


@pytest.mark.parametrize("loss", ["none", "huber", "cauchy", "tukey", "geman_mcclure"])
def test_robust_losses_all_run(loss: str):
    data = synthetic_run(duration=4.0, outlier_rate=0.2, seed=4)
    out = run(data, FusionConfig(robust_loss=loss))
    assert out[-1].T_world_camera is not None


def test_accelerometer_only_sequences_use_attitude_and_motion_model():
    """TUM-style input: no gyroscope, a camera-frame accelerometer, fixes every third frame."""
    # Without a gyro a 400 deg/s spin cannot be followed between fixes: fly without it.
    data = synthetic_run(duration=7.0, seed=5, aggressive=False)
    R_cb = data.calibration.T_body_camera[:3, :3].T
    inputs = [
        replace(f, imu=None, accel=AccelSamples(f.imu.t, f.imu.accel @ R_cb.T)) for f in data.inputs
    ]
    calibration = replace(data.calibration, imu=None)
    est = Isam2Estimator(calibration, FusionConfig())
    out = [est.process(f) for f in inputs]
    (pos, _), _ = errors(data, out, since=1.0)
    assert np.sqrt(np.mean(pos**2)) < 0.05
    assert all(e.T_world_camera is not None for e in out[10:])


def test_gravity_from_the_accelerometer_when_the_map_is_tilted():
    """A map frame tilted 8 deg from gravity: with gravity_from=accelerometer the estimator
    finds gravity at start-up (hovering) and tracks; assuming z up it would not. (No
    rangefinder: its floor is the plane z = 0, which a tilted map does not have.)"""
    data = synthetic_run(duration=6.0, seed=6, aggressive=False)
    c, s = np.cos(np.deg2rad(8.0)), np.sin(np.deg2rad(8.0))
    tilt = np.eye(4)
    tilt[:3, :3] = [[1, 0, 0], [0, c, -s], [0, s, c]]
    tilted = [
        replace(
            f,
            ranges=None,
            fix=None
            if f.fix is None
            else replace(f.fix, T_world_camera=tilt @ f.fix.T_world_camera),
        )
        for f in data.inputs
    ]
    truth = tilt @ data.truth
    rmse = {}
    for source in ("map", "accelerometer"):
        est = Isam2Estimator(data.calibration, FusionConfig(gravity_from=source))
        out = [est.process(f) for f in tilted]
        idx = [k for k, e in enumerate(out) if e.T_world_camera is not None and e.timestamp > 1]
        pos, _ = pose_errors(np.array([out[k].T_world_camera for k in idx]), truth[idx])
        rmse[source] = float(np.sqrt(np.mean(pos**2)))
    assert rmse["accelerometer"] < 0.03
    assert rmse["map"] > rmse["accelerometer"]


# ---- odometry: between-factors ---------------------------------------------------------------

ODO_SD = 0.0005  # m and rad: what the front-end reports on real frames (fr1_rpy)
JUMP = make_pose(np.eye(3), np.array([1.0, 0.0, 0.0]))


def odometry_step(t0: float, t1: float, T: np.ndarray, sd: float = ODO_SD) -> OdometryStep:
    return OdometryStep(t0, t1, T, np.eye(6) * sd**2, 0.8, 0.002, 4, 0, True, "")


def known_start(
    data: SyntheticRun, start: int = 0, odometry: bool = True, fixes: bool = False, sd=ODO_SD
) -> list[FrameInput]:
    """Frames from ``start`` on: the true pose as a known start there, then each frame's exact
    camera motion (``odometry``) and, with ``fixes``, the run's own fixes."""
    out = []
    for k in range(start, len(data.inputs)):
        f = data.inputs[k]
        step = None
        if odometry and k > start:
            T = invert(data.truth[k - 1]) @ data.truth[k]
            step = odometry_step(data.inputs[k - 1].timestamp, f.timestamp, T, sd)
        fix = f.fix if fixes else None
        if k == start:
            cov = np.eye(6) * 0.01**2
            T = data.truth[k]
            fix = PoseFix(f.timestamp, T, cov, 5, 5, np.zeros((0, 2), int), T, None, None)
        out.append(replace(f, fix=fix, start=k == start, odometry=step))
    return out


def without_gyro(inputs: list[FrameInput], calibration: Calibration):
    """TUM-style: the camera-frame accelerometer instead of the IMU."""
    R_cb = calibration.T_body_camera[:3, :3].T
    frames = [
        replace(f, imu=None, accel=AccelSamples(f.imu.t, f.imu.accel @ R_cb.T)) for f in inputs
    ]
    return frames, replace(calibration, imu=None)


def sensor_inputs(data: SyntheticRun, inputs: list[FrameInput], sensor: str):
    if sensor == "imu":
        return inputs, data.calibration
    return without_gyro(inputs, data.calibration)


def position_errors(data: SyntheticRun, out, start: int = 0) -> np.ndarray:
    pos, _ = pose_errors(np.array([e.T_world_camera for e in out]), data.truth[start:])
    return pos


@pytest.fixture(scope="module")
def calm() -> SyntheticRun:
    """6 s of flight without the aggressive segment (a constant-velocity model cannot fly
    a 400 deg/s spin), from a hover."""
    return synthetic_run(duration=6.0, seed=5, aggressive=False)


@pytest.mark.parametrize("sensor", ["imu", "accelerometer"])
def test_odometry_alone_follows_the_trajectory(calm: SyntheticRun, sensor: str):
    """A known start, then no fixes: with each frame's exact motion the estimate stays on
    the trajectory (about 2 cm, from the start's own uncertainty); without it, it drifts."""
    err, rejected = {}, {}
    for odometry in (True, False):
        inputs, calibration = sensor_inputs(calm, known_start(calm, odometry=odometry), sensor)
        est = Isam2Estimator(calibration, FusionConfig())
        out = [est.process(f) for f in inputs]
        assert out[0].event == "initialised"
        assert all(e.status == Status.DEAD_RECKONING for e in out[30:])
        err[odometry], rejected[odometry] = position_errors(calm, out), est.odometry_rejected
    assert rejected[True] == 0
    assert err[True].max() < 0.05, err[True].max()
    assert err[False][-1] > 0.3 and err[False][-1] > 10.0 * err[True][-1], err[False][-1]


def test_odometry_is_not_locked_out_after_a_start_in_motion(calm: SyntheticRun):
    """A known start 1.5 s in, at 0.4 m/s (the velocity unknown: zero with its 0.5 m/s prior,
    so within one sigma), odometry as precise as fr1_desk's (0.3 mm): the IMU's predicted
    motion is 4 cm off per keyframe until the velocity is learnt, which the gate's 0.1 mm
    std does not allow: measured all 44 keyframes' odometry rejected and 4.5 m of drift (the
    EKF on the same input: none rejected, 2 cm)."""
    start = 45
    est = Isam2Estimator(calm.calibration, FusionConfig())
    out = [est.process(f) for f in known_start(calm, start, sd=0.0003)]
    assert est.odometry_rejected <= 2, est.odometry_rejected
    assert position_errors(calm, out, start).max() < 0.1


@pytest.mark.parametrize("sensor", ["imu", "accelerometer"])
def test_a_corrupted_odometry_step_is_gated(calm: SyntheticRun, sensor: str):
    """One frame's odometry 1 m off: its keyframe's chain fails the gate (counted), and no
    frame's estimate jumps; afterwards the run is the clean one's."""
    k = 100
    clean, calibration = sensor_inputs(calm, known_start(calm), sensor)
    bad = list(clean)
    step = clean[k].odometry
    bad[k] = replace(
        clean[k], odometry=replace(step, T_previous_current=step.T_previous_current @ JUMP)
    )
    runs = {}
    for name, inputs in (("clean", clean), ("bad", bad)):
        est = Isam2Estimator(calibration, FusionConfig())
        runs[name] = (position_errors(calm, [est.process(f) for f in inputs]), est)
    assert runs["clean"][1].odometry_rejected == 0
    assert runs["bad"][1].odometry_rejected == 1
    err_bad, err_clean = runs["bad"][0], runs["clean"][0]
    assert err_bad.max() < 0.05, err_bad.max()
    assert np.abs(err_bad[k + 5 :] - err_clean[k + 5 :]).max() < 0.01


def test_a_correct_fix_beside_a_corrupted_odometry_step_is_accepted(calm: SyntheticRun):
    """Accelerometer only (every frame a keyframe), fixes every third frame: a frame whose
    odometry is 1 m off but whose fix is right. The odometry is rejected as it should be;
    the fix must not be (the EKF, which gates the odometry first, accepts it)."""
    k = 99
    inputs, calibration = without_gyro(known_start(calm, fixes=True), calm.calibration)
    assert inputs[k].fix is not None
    step = inputs[k].odometry
    inputs[k] = replace(
        inputs[k], odometry=replace(step, T_previous_current=step.T_previous_current @ JUMP)
    )
    est = Isam2Estimator(calibration, FusionConfig())
    out = [est.process(f) for f in inputs[: k + 1]]
    assert est.odometry_rejected == 1
    assert out[k].fix_accepted, out[k].innovation


@pytest.mark.parametrize("sensor", ["imu", "accelerometer"])
def test_covariance_grows_with_odometry_and_no_fixes(calm: SyntheticRun, sensor: str):
    """Relative motion alone cannot hold the horizontal position nor the heading: their
    reported variances grow frame after frame, less than without odometry."""
    final = {}
    for odometry in (True, False):
        inputs, calibration = sensor_inputs(calm, known_start(calm, odometry=odometry), sensor)
        est = Isam2Estimator(calibration, FusionConfig())
        out = [est.process(f) for f in inputs]
        R = np.array([e.T_world_camera[:3, :3] for e in out])
        pos = np.einsum("nij,njk,nlk->nil", R, np.array([e.covariance[3:, 3:] for e in out]), R)
        rot = np.einsum("nij,njk,nlk->nil", R, np.array([e.covariance[:3, :3] for e in out]), R)
        xy = pos[:, 0, 0] + pos[:, 1, 1]
        yaw = rot[:, 2, 2]
        final[odometry] = xy[-1]
        if not odometry:
            continue
        settled = np.array([e.timestamp for e in out]) >= out[0].timestamp + 0.5
        assert np.all(np.diff(xy[settled]) >= -1e-5 * xy[settled][1:])
        assert xy[-1] > 3.0 * xy[settled][0], (xy[settled][0], xy[-1])
        # (between keyframes the body turns under an anisotropic covariance: 1e-5 wobbles)
        assert np.all(np.diff(yaw[settled]) >= -1e-4 * yaw[settled][1:])
        assert yaw[-1] > 2.0 * yaw[0], (yaw[0], yaw[-1])
    assert final[True] < final[False]


def numeric_right_jacobian(f, eps: float = 1e-6) -> np.ndarray:
    return np.stack([(f(e * eps) - f(-e * eps)) / (2 * eps) for e in np.eye(6)], axis=1)


def test_odometry_chain_composes_motions_and_covariances(calm: SyntheticRun):
    """_Chain.then: T_a Exp(x) T_b Exp(y) = T_a T_b Exp(J_x x + J_y y), so the covariance is
    J_x cov_a J_x^T + J_y cov_b J_y^T; and _odometry_body carries it to the body frame."""
    rng = np.random.default_rng(30)

    def random_pose() -> np.ndarray:
        return gtsam.Pose3.Expmap(rng.normal(0.0, 0.3, 6)).matrix()

    def random_cov() -> np.ndarray:
        A = rng.normal(0.0, 1e-2, (6, 6))
        return A @ A.T + 1e-6 * np.eye(6)

    Ta, Tb, cov_a, cov_b = random_pose(), random_pose(), random_cov(), random_cov()
    chain = _Chain(Ta, cov_a, 0.0).then(Tb, cov_b, 0.033)
    np.testing.assert_allclose(chain.T_keyframe_camera, Ta @ Tb, atol=1e-12)
    T = Ta @ Tb

    def composed(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        moved = Ta @ gtsam.Pose3.Expmap(x).matrix() @ Tb @ gtsam.Pose3.Expmap(y).matrix()
        return gtsam.Pose3.Logmap(gtsam.Pose3(T).between(gtsam.Pose3(moved)))

    Jx = numeric_right_jacobian(lambda x: composed(x, np.zeros(6)))
    Jy = numeric_right_jacobian(lambda y: composed(np.zeros(6), y))
    np.testing.assert_allclose(Jy, np.eye(6), atol=1e-6)
    expected = Jx @ cov_a @ Jx.T + Jy @ cov_b @ Jy.T
    np.testing.assert_allclose(chain.covariance, expected, rtol=1e-5, atol=1e-12)

    est = Isam2Estimator(calm.calibration, FusionConfig())
    T_bc = est.T_body_camera
    T_cb = invert(T_bc)
    assert not np.allclose(T_bc, np.eye(4))
    est._odometry = chain
    B, cov_body = est._odometry_body()
    np.testing.assert_allclose(B, T_bc @ T @ T_cb, atol=1e-12)

    def body(xi: np.ndarray) -> np.ndarray:
        moved = T_bc @ T @ gtsam.Pose3.Expmap(xi).matrix() @ T_cb
        return gtsam.Pose3.Logmap(gtsam.Pose3(B).between(gtsam.Pose3(moved)))

    J = numeric_right_jacobian(body)
    np.testing.assert_allclose(cov_body, J @ chain.covariance @ J.T, rtol=1e-5, atol=1e-12)

    # _chain scales each step's covariance, composes, and breaks for good on a missing one
    # (its gate, which needs a keyframe, is tested by the runs above).
    scale = FusionConfig().odometry_scale
    est._odometry_agrees = lambda *_: True
    est._odometry = _no_motion(0.0)
    step = odometry_step(0.0, 0.033, Tb)
    est._chain(FrameInput(0.033, None, None, None, None, odometry=step))
    est._chain(FrameInput(0.066, None, None, None, None, odometry=step))
    np.testing.assert_allclose(est._odometry.T_keyframe_camera, Tb @ Tb, atol=1e-12)
    twice = _Chain(Tb, scale**2 * step.covariance, 0.033).then(
        Tb, scale**2 * step.covariance, 0.066
    )
    np.testing.assert_allclose(est._odometry.covariance, twice.covariance, atol=1e-15)
    est._chain(FrameInput(0.1, None, None, None, None))
    assert est._odometry is None
    est._chain(FrameInput(0.133, None, None, None, None, odometry=step))
    assert est._odometry is None and est._odometry_body() is None


def test_constant_velocity_factor_jacobians_match_central_differences():
    """The motion model's custom factor t_j - t_i - v_i dt: its Jacobians over X(i), X(j)
    (right perturbations) and V(i) against central differences, GTSAM style."""
    rng = np.random.default_rng(31)
    dt = 0.1
    factor = constant_velocity_factor(0, 1, dt, 1.0)  # sigma 1: whitened = unwhitened
    for _ in range(5):
        Xi = gtsam.Pose3.Expmap(rng.normal(0.0, 1.0, 6))
        Xj = gtsam.Pose3.Expmap(rng.normal(0.0, 1.0, 6))
        v = rng.normal(0.0, 1.0, 3)

        def error(d: np.ndarray, Xi=Xi, Xj=Xj, v=v) -> np.ndarray:
            values = gtsam.Values()
            values.insert(X(0), Xi.retract(d[:6]))
            values.insert(X(1), Xj.retract(d[6:12]))
            values.insert(V(0), v + d[12:])
            return np.asarray(factor.unwhitenedError(values))

        eps = 1e-6
        numeric = np.stack(
            [(error(e * eps) - error(-e * eps)) / (2 * eps) for e in np.eye(15)], axis=1
        )
        values = gtsam.Values()
        values.insert(X(0), Xi)
        values.insert(X(1), Xj)
        values.insert(V(0), v)
        A, b = factor.linearize(values).jacobian()
        np.testing.assert_allclose(A, numeric, atol=1e-6)
        np.testing.assert_allclose(-b, error(np.zeros(15)), atol=1e-12)


def test_range_factors_on_close_keyframes_count_as_correlated(calm: SyntheticRun):
    """A fix every frame makes a keyframe every 33 ms, each with a range factor: with the
    0.1 s correlation time (rho 0.72 between neighbours) the second factor's std is widened
    by sqrt((1 + rho) / (1 - rho)), as the EKF widens its updates; the first is not, and
    with correlation time 0 neither is."""
    spec = calm.calibration.rangefinder
    sigmas = {}
    for tau in (0.0, 0.1):
        est = Isam2Estimator(calm.calibration, FusionConfig(range_correlation_s=tau))
        est.process(known_start(calm)[0])
        T_wb = est._kf.state.pose().matrix()
        h = predicted_range(T_wb, spec.T_body_rangefinder)
        sigmas[tau] = []
        for t in est._kf.t + np.array([0.1, 0.1 + 1.0 / 30.0]):
            est._pending_ranges = [(t, h)]  # read at the keyframe's time: no climb to add
            graph = gtsam.NonlinearFactorGraph()
            est._add_ranges(graph, 1, t, T_wb, np.zeros(3))
            assert graph.size() == 1
            sigmas[tau].append(graph.at(0).noiseModel().noise().sigmas()[0])
    base = FusionConfig().range_std(h)
    assert sigmas[0.0] == pytest.approx([base, base])
    rho = np.exp(-1.0 / 3.0)
    assert sigmas[0.1] == pytest.approx([base, base * np.sqrt((1 + rho) / (1 - rho))])


def _turn_in_a_gap(calm: SyntheticRun, last: int) -> tuple[list[FrameInput], Calibration]:
    """Frames up to ``last`` without a gyroscope: precise fixes and the odometry, except
    between 1.4 and 2.0 s, where neither comes while the camera turns (the first frame after
    the gap has its fix, and no odometry: its previous frame had no depth match)."""
    t = np.array([f.timestamp for f in calm.inputs])
    gap = _gap_frames(t)
    inputs = known_start(calm, odometry=True, fixes=False)
    precise = np.diag([np.deg2rad(0.3)] * 3 + [0.01] * 3) ** 2
    for k in range(1, last + 1):
        if gap[k]:
            inputs[k] = replace(inputs[k], odometry=None)
        else:
            T = calm.truth[k]
            fix = PoseFix(t[k], T, precise, 5, 5, np.zeros((0, 2), int), T, None, None)
            odometry = None if gap[k - 1] else inputs[k].odometry
            inputs[k] = replace(inputs[k], fix=fix, odometry=odometry)
    return without_gyro(inputs[: last + 1], calm.calibration)


def _gap_frames(t: np.ndarray) -> np.ndarray:
    """(N,) bool: the frames of frame times ``t`` (N,) in the gap, 1.4 to 2.0 s in."""
    return (t >= t[0] + 1.4) & (t < t[0] + 2.0)


def test_the_first_fix_after_a_gap_is_reached_at_its_own_frame(calm: SyntheticRun):
    """No gyroscope, and no fix or odometry while the camera turns 22 deg in 0.6 s: the motion
    model follows only part of the turn, so the fix after the gap lies beyond the robust
    kernel's scale.
    The estimate must be at that fix in its own frame (one iSAM2 step, linearised at the
    prediction, would weigh it next to nothing and take several frames to get there)."""
    gap = _gap_frames(np.array([f.timestamp for f in calm.inputs]))
    after = int(np.flatnonzero(gap)[-1]) + 1
    frames, calibration = _turn_in_a_gap(calm, after)
    est = Isam2Estimator(calibration, FusionConfig())
    out = [est.process(f) for f in frames]
    assert out[after].fix_accepted
    before = int(np.flatnonzero(gap)[0]) - 1
    turned = pose_errors(calm.truth[before][None], calm.truth[after][None])[1][0]
    pos, rot = pose_errors(out[after].T_world_camera[None], calm.truth[after][None])
    assert turned > 10.0 and rot[0] < 0.3 and pos[0] < 0.02, (turned, pos, rot)


@pytest.mark.parametrize("estimator", [Isam2Estimator, EkfEstimator])
def test_without_gyro_or_odometry_the_prediction_turns_on_at_the_last_rate(
    calm: SyntheticRun, estimator: type[Estimator]
):
    """No gyroscope, and no fix or odometry while the camera turns (as in the first-fix-after-
    a-gap case): the motion model carries the odometry's last turn rate on, so the estimate at
    the end of the gap is off by a fraction of the turn, not by all of it. Both back-ends."""
    gap = _gap_frames(np.array([f.timestamp for f in calm.inputs]))
    last = int(np.flatnonzero(gap)[-1])
    frames, calibration = _turn_in_a_gap(calm, last)
    est = estimator(calibration, FusionConfig())
    out = [est.process(f) for f in frames]
    before = int(np.flatnonzero(gap)[0]) - 1
    turned = pose_errors(calm.truth[before][None], calm.truth[last][None])[1][0]
    _, rot = pose_errors(out[last].T_world_camera[None], calm.truth[last][None])
    assert turned > 10.0 and rot[0] < 0.6 * turned, (turned, rot)  # all of it: 1.0


@pytest.mark.parametrize("estimator", [Isam2Estimator, EkfEstimator])
def test_a_prediction_past_the_last_frame_grows_with_the_time_beyond_it(
    calm: SyntheticRun, estimator: type[Estimator]
):
    """No gyroscope: the prediction at the first frame after the gap, asked for before that
    frame is processed (the prior the front-end matches and seeds ICP from), is carried on by
    the motion model from the last frame, its covariance grown by the motion model's walk over
    the gap; the turn it missed lies within it (a prediction held at the last frame, with
    that frame's covariance, would be 10 deg off at a few tenths of a degree's std)."""
    gap = _gap_frames(np.array([f.timestamp for f in calm.inputs]))
    before, after = int(np.flatnonzero(gap)[0]) - 1, int(np.flatnonzero(gap)[-1]) + 1
    frames, calibration = _turn_in_a_gap(calm, before)
    est = estimator(calibration, FusionConfig())
    for f in frames:
        est.process(f)
    predicted = est.predict(calm.inputs[after].timestamp, None)
    _, rot = pose_errors(predicted.T_world_camera[None], calm.truth[after][None])
    turned = pose_errors(calm.truth[before][None], calm.truth[after][None])[1][0]
    nees = rotation_nees(
        predicted.T_world_camera[None], predicted.covariance[None], calm.truth[after][None]
    )
    assert turned > 10.0 and rot[0] > 2.0, (turned, rot)
    assert nees[0] < chi2.ppf(0.999, 3), nees


def test_after_a_gap_between_frames_the_estimate_is_at_the_first_fix(calm: SyntheticRun):
    """No gyroscope, and no frame at all for 0.6 s while the camera turns and tips 25 deg
    forward and back: the first frame after the gap carries the accelerometer's samples of
    the whole gap and a precise fix. The estimate must be at the fix, neither held back by
    the robust prior linearised at the prediction nor tilted by the gravity direction
    averaged over the gap."""
    gap = _gap_frames(np.array([f.timestamp for f in calm.inputs]))
    after = int(np.flatnonzero(gap)[-1]) + 1
    frames, calibration = _turn_in_a_gap(calm, after)
    first = int(np.flatnonzero(gap)[0])
    t = np.concatenate([f.accel.t for f in frames[first : after + 1]])
    accel = np.concatenate([f.accel.accel for f in frames[first : after + 1]])
    tipped = t < t[-1] - 0.15  # the camera is level again for the gap's last 0.15 s
    accel[tipped] = accel[tipped] @ gtsam.Rot3.Rx(np.deg2rad(25.0)).matrix().T
    merged = AccelSamples(t, accel)
    frames = frames[:first] + [replace(frames[after], accel=merged)]
    est = Isam2Estimator(calibration, FusionConfig())
    out = [est.process(f) for f in frames]
    assert out[-1].fix_accepted
    pos, rot = pose_errors(out[-1].T_world_camera[None], calm.truth[after][None])
    assert rot[0] < 0.3 and pos[0] < 0.02, (pos, rot)

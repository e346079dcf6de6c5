"""Error-state EKF: the baseline the factor graph must beat.

Nominal state: R = R_world_body (3, 3), p, v (world, m and m/s), gyro bias bg (rad/s), accel
bias ba (m/s^2). Error state (15,): [dtheta, dp, dv, dbg, dba] with R_true = R Exp(dtheta)
(right, body-frame rotation error) and additive errors for the rest. filterpy's KalmanFilter
keeps the error covariance; its mean is injected into the nominal state after every update and
reset to zero.

Inputs per camera frame: body-frame IMU samples (propagated sample by sample, midpoint rule),
or, for accelerometer-only sequences, a constant-velocity model plus a tilt update from the
mean accelerometer direction; downward rangefinder readings against the floor z = 0; the
front-end's camera pose fix, gated by the same FixGate as the factor graph; the front-end's
frame-to-frame odometry as a relative-pose update by stochastic cloning (Roumeliotis and
Burdick, ICRA 2002): the previous frame's pose error rides along in the state, so the motion
between the two is a measurement of both.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import gtsam
import numpy as np
from filterpy.kalman import KalmanFilter

from fusion.estimator.base import Estimate, Estimator, Status
from fusion.estimator.config import FusionConfig
from fusion.estimator.factors import (
    body_to_camera_covariance,
    body_to_camera_pose,
    camera_to_body_covariance,
    camera_to_body_pose,
    predicted_range,
    predicted_range_jacobian,
    tilt_cos,
)
from fusion.estimator.gating import (
    fix_covariance,
    pose_residual,
    widening_since,
)
from fusion.estimator.imu_noise import NO_IMU_NOISE, imu_densities
from fusion.estimator.objects import decorrelated, gate_objects, predicted_in_body
from fusion.estimator.turning import TurnMemory
from semantic.errors import ConfigError
from semantic.frontend.measurement import FrameInput, ObjectMatches, PoseFix
from semantic.frontend.odometry import OdometryStep
from semantic.geometry import invert, make_pose, skew
from semantic.types import AccelSamples, Calibration, ImuSamples, RangeSamples

# Error-state blocks; the filter's state adds the clone of the previous frame's pose error.
ROT, POS, VEL, BG, BA = (slice(3 * i, 3 * i + 3) for i in range(5))
DIM = 15
CLONE_ROT, CLONE_POS = slice(DIM, DIM + 3), slice(DIM + 3, DIM + 6)
DIM_CLONED = DIM + 6
_E_Z = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class NominalState:
    """The nominal state: R_world_body (3, 3), p (3,), v (3,), gyro bias (3,), accel bias (3,)."""

    R: np.ndarray
    p: np.ndarray
    v: np.ndarray
    bg: np.ndarray
    ba: np.ndarray

    @property
    def T_world_body(self) -> np.ndarray:
        return make_pose(self.R, self.p)

    def inject(self, dx: np.ndarray) -> NominalState:
        """The state corrected by an error estimate ``dx`` (15,)."""
        return NominalState(
            self.R @ gtsam.Rot3.Expmap(dx[ROT]).matrix(),
            self.p + dx[POS],
            self.v + dx[VEL],
            self.bg + dx[BG],
            self.ba + dx[BA],
        )

    def is_finite(self) -> bool:
        return all(np.all(np.isfinite(a)) for a in (self.R, self.p, self.v, self.bg, self.ba))


def body_pose_jacobian(R: np.ndarray) -> np.ndarray:
    """(6, 15) d[rotation, translation] of the body pose's right perturbation w.r.t. the error.

    T_true = (R Exp(dtheta), p + dp) = T Exp([dtheta, R^T dp]) to first order: rotation I,
    translation R^T because dp is in the world frame and the pose's translation error in the body.
    """
    H = np.zeros((6, DIM))
    H[0:3, ROT] = np.eye(3)
    H[3:6, POS] = R.T
    return H


def range_prediction(
    R: np.ndarray, p: np.ndarray, T_body_rangefinder: np.ndarray
) -> tuple[float, float, np.ndarray]:
    """Predicted range to the floor z = 0 along the beam, its tilt (rad) and H (15,).

    The range model is the factor graph's (``factors.predicted_range``); H is its Jacobian
    in the pose tangent space carried to the error state by ``body_pose_jacobian``. The range
    is inf, H zero, when the beam does not point down (``factors.MIN_BEAM_DOWN``); callers skip
    such readings by their tilt first.
    """
    T_wb = make_pose(R, p)
    tilt = float(np.arccos(np.clip(tilt_cos(T_wb, T_body_rangefinder), -1.0, 1.0)))
    H = predicted_range_jacobian(T_wb, T_body_rangefinder) @ body_pose_jacobian(R)
    return predicted_range(T_wb, T_body_rangefinder), tilt, H[0]


def imu_step(
    s: NominalState, gyro: np.ndarray, accel: np.ndarray, dt: float, gravity: np.ndarray
) -> NominalState:
    """One Euler step of the nominal state with raw ``gyro``, ``accel`` (3,) and gravity (3,)."""
    acc_world = s.R @ (accel - s.ba) + gravity
    return NominalState(
        s.R @ gtsam.Rot3.Expmap((gyro - s.bg) * dt).matrix(),
        s.p + s.v * dt + 0.5 * acc_world * dt**2,
        s.v + acc_world * dt,
        s.bg,
        s.ba,
    )


def imu_step_jacobian(R: np.ndarray, omega: np.ndarray, accel: np.ndarray, dt: float) -> np.ndarray:
    """(15, 15) error transition of one Euler step with bias-corrected rates ``omega``, ``accel``.

    dtheta' = Exp(-omega dt) dtheta - dt dbg; dv' = dv - R [a]x dtheta dt - R dba dt;
    dp' = dp + dv dt + half the velocity terms times dt (R is the rotation before the step).
    """
    F = np.eye(DIM)
    Ra = R @ skew(accel)
    F[ROT, ROT] = gtsam.Rot3.Expmap(omega * dt).matrix().T
    F[ROT, BG] = -dt * np.eye(3)
    F[POS, ROT] = -0.5 * dt**2 * Ra
    F[POS, VEL] = dt * np.eye(3)
    F[POS, BA] = -0.5 * dt**2 * R
    F[VEL, ROT] = -dt * Ra
    F[VEL, BA] = -dt * R
    return F


class EkfEstimator(Estimator):
    """Error-state EKF over IMU (or accelerometer only), rangefinder and semantic pose fixes."""

    def __init__(self, calibration: Calibration, config: FusionConfig) -> None:
        super().__init__(calibration, config)
        self._gravity = np.array([0.0, 0.0, -calibration.gravity])
        self._noise = imu_densities(calibration.imu, config.imu)
        self._kf = KalmanFilter(dim_x=DIM_CLONED, dim_z=6)
        self._state: NominalState | None = None
        self._clone: NominalState | None = None  # the previous frame's nominal pose (R, p)
        self._good: NominalState | None = None  # last state that came out of process() finite
        self._P0 = np.eye(DIM_CLONED)  # covariance of the last (re-)initialisation, for resets
        self._t = 0.0  # time of the nominal state (s)
        self._imu_last: tuple[float, np.ndarray, np.ndarray] | None = None  # t, gyro, accel
        self._turn = TurnMemory()  # without a gyroscope: turning on where no odometry measures

    @property
    def state(self) -> NominalState | None:
        """The nominal state (None before initialisation)."""
        return self._state

    @property
    def P(self) -> np.ndarray:
        """(15, 15) error-state covariance (a view: the clone's rows are left out)."""
        return self._kf.P[:DIM, :DIM]

    # ---- the skeleton's steps -----------------------------------------------------------------

    @property
    def initialised(self) -> bool:
        return self._state is not None

    def _receive(self, frame: FrameInput) -> None:
        if frame.imu is not None and self._noise is None:
            raise ConfigError("calibration", "imu", NO_IMU_NOISE)

    def _wait(self, frame: FrameInput) -> None:
        self._hold_last_imu(frame.imu)

    def _propagate(self, frame: FrameInput) -> None:
        """To the frame (fusing range readings on the way), then its odometry."""
        t_before = self._t
        try:
            self._advance(frame)
            self._kf.P = 0.5 * (self._kf.P + self._kf.P.T)
            measured = frame.odometry is not None and self._odometry_update(frame.odometry)
            if frame.imu is None and not measured:
                self._turn.fade(frame.timestamp - t_before)
        except np.linalg.LinAlgError:
            self._kf.P[:] = np.nan  # reset in _update, as any other numerical failure

    def _predicted_camera(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        assert self._state is not None
        return body_to_camera_pose(self._state.T_world_body, self.T_body_camera), (
            self._camera_covariance()
        )

    def _update(self, frame: FrameInput, fix: PoseFix | None) -> str:
        """The accepted fix, else the frame's gated objects; a state gone non-finite goes back
        to the last good one."""
        try:
            if fix is not None:
                self._fix_update(fix, frame.timestamp)
            elif frame.objects is not None and self.cfg.use_objects:
                self._object_update(frame.objects, frame.timestamp)
        except np.linalg.LinAlgError:
            self._kf.P[:] = np.nan
        event = ""
        if not self._healthy():
            self._reset(frame.timestamp)
            event = "reset after numerical failure"
        self._good = self._state
        self._clone_pose()
        return event

    def predict(self, t: float, imu: ImuSamples | None) -> Estimate:
        """The pose at ``t`` after the last frame: the IMU samples ``imu`` since it propagated
        (no range, tilt or other update), then the state put back as it was."""
        start = time.perf_counter()
        if self._state is None:
            return Estimate(t, Status.NOT_INITIALISED, None, None, None, None, 0.0)
        kept = self._state, self._t, self._imu_last, self._kf.x.copy(), self._kf.P.copy()
        try:
            self._advance(FrameInput(t, imu, None, None, None))
            T = body_to_camera_pose(self._state.T_world_body, self.T_body_camera)
            cov = self._camera_covariance()
        finally:
            self._state, self._t, self._imu_last, self._kf.x, self._kf.P = kept
        return Estimate(t, Status.PREDICTED, T, cov, None, None, time.perf_counter() - start)

    # ---- initialisation and resets -----------------------------------------------------------

    def _initialise(
        self, fix: PoseFix, frame: FrameInput, relocalized_from: np.ndarray | None = None
    ) -> None:
        """State and covariance from a fix: v = 0, biases 0 (or kept, on re-localization)."""
        self._hold_last_imu(frame.imu)
        t = frame.timestamp
        T_wb = camera_to_body_pose(fix.T_world_camera, self.T_body_camera)
        R = T_wb[:3, :3]
        cov_body = self._fix_covariance_body(fix)
        # Body right-perturbation [dtheta, R^T dp] -> error state [dtheta, dp].
        J_inv = np.eye(6)
        J_inv[3:6, 3:6] = R
        P0 = np.zeros((DIM_CLONED, DIM_CLONED))
        P0[0:6, 0:6] = J_inv @ cov_body @ J_inv.T
        P0[VEL, VEL] = self.cfg.initial_velocity_sigma**2 * np.eye(3)
        P0[BG, BG] = self.cfg.initial_gyro_bias_sigma**2 * np.eye(3)
        P0[BA, BA] = self.cfg.initial_accel_bias_sigma**2 * np.eye(3)
        zero = np.zeros(3)
        if relocalized_from is not None and self._state is not None:
            # The IMU did not change because the pose estimate was wrong: keep what it learnt.
            bg, ba = self._state.bg, self._state.ba
            biases = slice(BG.start, BA.stop)
            P0[biases, biases] = self._kf.P[biases, biases]
        else:
            bg, ba = zero, zero
        self._state = NominalState(R.copy(), T_wb[:3, 3].copy(), zero, bg, ba)
        self._turn.forget()
        self._kf.P = P0
        self._kf.x = np.zeros((DIM_CLONED, 1))
        self._t = t
        self._good = self._state
        self._clone_pose()
        self._P0 = self._kf.P.copy()
        self._started(fix, t)

    def _healthy(self) -> bool:
        return bool(
            self._state is not None and self._state.is_finite() and np.all(np.isfinite(self._kf.P))
        )

    def _reset(self, t: float) -> None:
        """Back to the last good state with the initial covariance, at time ``t``."""
        assert self._good is not None
        self._state = self._good
        self._kf.P = self._P0.copy()
        self._kf.x = np.zeros((DIM_CLONED, 1))
        self._t = t
        self._clone_pose()

    # ---- propagation -------------------------------------------------------------------------

    def _hold_last_imu(self, imu: ImuSamples | None) -> None:
        if imu is not None and len(imu):
            self._imu_last = (float(imu.t[-1]), imu.gyro[-1], imu.accel[-1])

    def _advance(self, frame: FrameInput) -> None:
        """To the frame time, applying each range reading at its own time on the way."""
        use = self.calibration.rangefinder is not None and self.cfg.use_rangefinder
        ranges = frame.ranges if use else None
        if frame.imu is not None:
            self._propagate_imu(frame.imu, ranges, frame.timestamp)
        else:
            # the odometry measures the frame's turn; without it the last one carries on
            rate = self._turn.rate if frame.odometry is None else None
            for t, r in self._range_items(ranges):
                self._propagate_cv(t, rate)
                self._range_update(t, r)
            self._propagate_cv(frame.timestamp, rate)
            if frame.accel is not None:
                self._tilt_update(frame.accel.last(self.cfg.attitude.window_s))

    @staticmethod
    def _range_items(ranges: RangeSamples | None) -> list[tuple[float, float]]:
        if ranges is None:
            return []
        return [(float(t), float(r)) for t, r in zip(ranges.t, ranges.range, strict=True)]

    def _propagate_imu(self, imu: ImuSamples, ranges: RangeSamples | None, t_end: float) -> None:
        pending = self._range_items(ranges)
        i = 0
        for t_k, gyro, accel in zip(imu.t, imu.gyro, imu.accel, strict=True):
            t_k = float(t_k)
            while i < len(pending) and pending[i][0] <= t_k:
                self._integrate(pending[i][0], (t_k, gyro, accel))
                self._range_update(*pending[i])
                i += 1
            self._integrate(t_k, (t_k, gyro, accel))
            self._imu_last = (t_k, gyro, accel)
        for t_r, r in pending[i:]:
            self._integrate(t_r, None)
            self._range_update(t_r, r)
        self._integrate(t_end, None)

    def _integrate(self, t: float, upcoming: tuple[float, np.ndarray, np.ndarray] | None) -> None:
        """One step from the state time to ``t`` with the measurement at the interval's middle:
        interpolated towards the ``upcoming`` sample when known, else the last one held."""
        dt = t - self._t
        if dt <= 0.0:
            return
        last = self._imu_last if self._imu_last is not None else upcoming
        if last is None:
            self._propagate_cv(t)  # no IMU sample has arrived yet
            return
        t_last, gyro, accel = last
        if upcoming is not None and upcoming[0] > t_last:
            w = float(np.clip((self._t + 0.5 * dt - t_last) / (upcoming[0] - t_last), 0.0, 1.0))
            gyro = (1.0 - w) * gyro + w * upcoming[1]
            accel = (1.0 - w) * accel + w * upcoming[2]
        s = self._state
        assert s is not None
        n = self._noise
        assert n is not None
        Q = np.zeros((DIM, DIM))
        # White accel noise drives v (dt) and p (dt^3 / 3) with dt^2 / 2 between them.
        qa = n.accel**2
        Q[POS, POS] = qa * dt**3 / 3.0 * np.eye(3)
        Q[POS, VEL] = Q[VEL, POS] = qa * dt**2 / 2.0 * np.eye(3)
        Q[VEL, VEL] = qa * dt * np.eye(3)
        Q[ROT, ROT] = n.gyro**2 * dt * np.eye(3)
        Q[BG, BG] = n.gyro_walk**2 * dt * np.eye(3)
        Q[BA, BA] = n.accel_walk**2 * dt * np.eye(3)
        self._predict(imu_step_jacobian(s.R, gyro - s.bg, accel - s.ba, dt), Q)
        self._state = imu_step(s, gyro, accel, dt, self._gravity)
        self._t = t

    def _propagate_cv(self, t: float, turn_rate: np.ndarray | None = None) -> None:
        """Constant velocity, attitude random walk (about turning on at ``turn_rate`` (3,)
        rad/s in the body frame, if given); biases are left alone (unobserved here)."""
        dt = t - self._t
        if dt <= 0.0:
            return
        s = self._state
        assert s is not None
        F = np.eye(DIM)
        F[POS, VEL] = dt * np.eye(3)
        R = s.R
        if turn_rate is not None:
            turn = gtsam.Rot3.Expmap(turn_rate * dt).matrix()
            F[ROT, ROT] = turn.T
            R = s.R @ turn
        Q = np.zeros((DIM, DIM))
        qa = self.cfg.motion.ekf_accel_density**2
        Q[POS, POS] = qa * dt**3 / 3.0 * np.eye(3)
        Q[POS, VEL] = Q[VEL, POS] = qa * dt**2 / 2.0 * np.eye(3)
        Q[VEL, VEL] = qa * dt * np.eye(3)
        Q[ROT, ROT] = self.cfg.motion.ekf_rotation_walk**2 * dt * np.eye(3)
        self._predict(F, Q)
        self._state = NominalState(R, s.p + s.v * dt, s.v, s.bg, s.ba)
        self._t = t

    def _predict(self, F: np.ndarray, Q: np.ndarray) -> None:
        """Propagate the (15, 15) transition ``F`` and noise ``Q``; the clone stays put."""
        F_c = np.eye(DIM_CLONED)
        F_c[:DIM, :DIM] = F
        Q_c = np.zeros((DIM_CLONED, DIM_CLONED))
        Q_c[:DIM, :DIM] = Q
        self._kf.predict(F=F_c, Q=Q_c)

    def _clone_pose(self) -> None:
        """The current pose error becomes the clone (fully correlated with it): the reference
        of the next frame's odometry."""
        J = np.zeros((DIM_CLONED, DIM_CLONED))
        J[:DIM, :DIM] = np.eye(DIM)
        J[CLONE_ROT, ROT] = np.eye(3)
        J[CLONE_POS, POS] = np.eye(3)
        self._kf.P = J @ self._kf.P @ J.T
        self._clone = self._state

    # ---- updates -----------------------------------------------------------------------------

    def _correct(self, y: np.ndarray, H: np.ndarray, R_meas: np.ndarray) -> None:
        """Kalman update with innovation ``y`` (m,), ``H`` (m, 15) or (m, 21) with the clone,
        noise (m, m); then inject the error estimate into the nominal state and the clone and
        reset it (with the rotation reset Jacobian)."""
        H = np.hstack([H, np.zeros((len(H), DIM_CLONED - H.shape[1]))])
        self._kf.x = np.zeros((DIM_CLONED, 1))
        self._kf.update(y.reshape(-1, 1), R=R_meas, H=H)
        dx = self._kf.x[:, 0]
        assert self._state is not None and self._clone is not None
        self._state = self._state.inject(dx[:DIM])
        c = self._clone
        self._clone = replace(
            c, R=c.R @ gtsam.Rot3.Expmap(dx[CLONE_ROT]).matrix(), p=c.p + dx[CLONE_POS]
        )
        G = np.eye(DIM_CLONED)
        G[ROT, ROT] -= 0.5 * skew(dx[ROT])
        G[CLONE_ROT, CLONE_ROT] -= 0.5 * skew(dx[CLONE_ROT])
        P = G @ self._kf.P @ G.T
        self._kf.P = 0.5 * (P + P.T)
        self._kf.x = np.zeros((DIM_CLONED, 1))

    def _odometry_update(self, step: OdometryStep) -> bool:
        """The camera's motion since the previous frame, as the body's B = T_bc C T_cb, against
        the nominal B^ = T_clone^-1 T: with body right perturbations xi, Log(B^-1 B) =
        xi - Ad(B^-1) xi_clone. Skipped beyond the chi-square gate; whether it was fused."""
        s, c = self._state, self._clone
        assert s is not None and c is not None
        # The camera's pose in the previous body frame, T_bc C, turned into the body's.
        T_bc = self.T_body_camera
        B = camera_to_body_pose(T_bc @ step.T_previous_current, T_bc)
        cov = camera_to_body_covariance(self.cfg.odometry_scale**2 * step.covariance, T_bc)
        B_pred = invert(c.T_world_body) @ s.T_world_body
        y = pose_residual(B_pred, B)
        H = np.zeros((6, DIM_CLONED))
        H[:, :DIM] = body_pose_jacobian(s.R)
        H[:, DIM:] = -gtsam.Pose3(invert(B_pred)).AdjointMap() @ body_pose_jacobian(c.R)[:, :6]
        S = H @ self._kf.P @ H.T + cov
        if float(y @ np.linalg.solve(S, y)) > self.cfg.odometry_gate:
            self.odometry_rejected += 1
            return False
        self._correct(y, H, 0.5 * (cov + cov.T))
        self._turn.measured(B[:3, :3], step.t - step.t_previous)
        return True

    def _object_update(self, objects: ObjectMatches, t: float) -> None:
        """Each object that passes its gate (tested against the state before any of them),
        as a landmark seen in the body frame."""
        s = self._state
        assert s is not None
        J = body_pose_jacobian(s.R)
        gated = gate_objects(
            objects,
            s.T_world_body,
            J @ self.P @ J.T,
            self.T_body_camera,
            self.cfg.object_gate,
            self.cfg.object_floor,
        )
        gated = decorrelated(gated, t, self._object_seen, self.cfg.object_correlation_s)
        for obj in gated:
            predicted, H = predicted_in_body(self._state.T_world_body, obj.world)
            self._correct(
                obj.body - predicted, H @ body_pose_jacobian(self._state.R), obj.covariance
            )
        if gated:
            self._last_accepted = t

    def _range_update(self, t: float, r: float) -> None:
        spec = self.calibration.rangefinder
        assert spec is not None and self._state is not None
        h, tilt, H = range_prediction(self._state.R, self._state.p, spec.T_body_rangefinder)
        if tilt > np.deg2rad(self.cfg.range_max_tilt_deg):
            return
        y = r - h
        if abs(y) > self.cfg.range_gate:  # the beam hit an object, or a spurious echo
            return
        variance = self.cfg.range_std(r) ** 2 * widening_since(
            self._range_fused, "range", t, self.cfg.range_correlation_s
        )
        self._correct(np.array([y]), H.reshape(1, DIM), np.array([[variance]]))

    def _tilt_update(self, accel: AccelSamples) -> None:
        """Attitude from the mean specific force (camera frame) when it is about gravity alone."""
        if not len(accel):
            return
        f = np.mean(accel.accel, axis=0)
        norm = float(np.linalg.norm(f))
        attitude = self.cfg.attitude
        if abs(norm - self.calibration.gravity) > attitude.ekf_norm_tolerance:
            return
        s = self._state
        assert s is not None
        up_body = s.R.T @ _E_Z
        R_cb = self.T_body_camera[:3, :3].T
        h = R_cb @ up_body  # at rest the specific force points up
        H = np.zeros((3, DIM))
        # R^T -> (I - [dtheta]x) R^T, so h -> h + R_cb [up_body]x dtheta.
        H[:, ROT] = R_cb @ skew(up_body)
        y = f / norm - h
        R_meas = attitude.ekf_sigma**2 * np.eye(3)
        S = H @ self.P @ H.T + R_meas
        if float(y @ np.linalg.solve(S, y)) > attitude.ekf_gate:
            return
        self._correct(y, H, R_meas)

    def _fix_covariance_body(self, fix: PoseFix) -> np.ndarray:
        """(6, 6) scaled fix covariance for the body pose (``camera_to_body_covariance``)."""
        return camera_to_body_covariance(fix_covariance(fix, self.cfg), self.T_body_camera)

    def _fix_update(self, fix: PoseFix, t: float) -> None:
        """Fuse an accepted fix, its covariance widened for what it shares with the last."""
        s = self._state
        assert s is not None
        T_bc = self.T_body_camera
        y = pose_residual(s.T_world_body, camera_to_body_pose(fix.T_world_camera, T_bc))
        cov = self._fix_correlation.covariance(fix, self.cfg)
        self._correct(y, body_pose_jacobian(s.R), camera_to_body_covariance(cov, T_bc))
        self._last_accepted = t

    # ---- output ------------------------------------------------------------------------------

    def _camera_covariance(self) -> np.ndarray:
        """(6, 6) marginal of T_world_camera, [rotation, translation], right perturbation."""
        assert self._state is not None
        J = body_pose_jacobian(self._state.R)
        cov = body_to_camera_covariance(J @ self.P @ J.T, self.T_body_camera)
        return 0.5 * (cov + cov.T)

    def smoothed_trajectory(self) -> None:
        """A filter revises no past pose (see :class:`fusion.estimator.base.Estimator`)."""
        return None

    def _estimate(
        self,
        t: float,
        accepted: bool | None,
        d2: float | None,
        start: float,
        event: str,
    ) -> Estimate:
        assert self._state is not None and self._last_accepted is not None
        recent = t - self._last_accepted <= self.cfg.fused_window
        status = Status.FUSED if recent else Status.DEAD_RECKONING
        T = body_to_camera_pose(self._state.T_world_body, self.T_body_camera)
        cov = self._camera_covariance()
        return Estimate(
            timestamp=t,
            status=status,
            T_world_camera=T,
            covariance=cov,
            fix_accepted=accepted,
            innovation=d2,
            update_seconds=time.perf_counter() - start,
            event=event,
        )

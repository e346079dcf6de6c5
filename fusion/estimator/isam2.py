"""The fused estimator: a GTSAM iSAM2 factor graph over keyframe states (pose, velocity, IMU
bias) with preintegrated IMU factors, rangefinder factors, robust semantic pose priors, single
matched objects as known-landmark factors where a frame has no fix, and the front-end's
frame-to-frame odometry as between-factors.

Cost stays bounded: every ``restart_interval`` seconds the graph is restarted from the joint
marginal of its latest state (periodic marginalisation, not a fixed-lag window), so neither
update time nor memory grows with the run; while dead reckoning it waits (up to
``dead_reckoning_window``), since a marginal of unobserved yaw and position, linearized once,
would stop their uncertainty growing as the IMU factors after it are relinearized. Any
numerical failure restarts it around the last good state instead of ending the run.
Each frame's pose is output at once; :meth:`Isam2Estimator.smoothed_trajectory` gives the same
frames as revised by the later data of their window.
"""

from __future__ import annotations

import copy
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, V, X

from fusion.estimator.base import Estimate, Estimator, Status
from fusion.estimator.config import FusionConfig
from fusion.estimator.factors import (
    body_to_camera_covariance,
    body_to_camera_pose,
    camera_to_body_covariance,
    camera_to_body_pose,
    hessian_prior,
    pose_prior_factor,
    range_factor,
    robust,
)
from fusion.estimator.gating import fix_covariance, pose_residual, widening_since
from fusion.estimator.imu_noise import NO_IMU_NOISE, imu_densities
from fusion.estimator.keyframe_factors import (
    gravity_attitude_factor,
    motion_model_factors,
    range_at_keyframe,
)
from fusion.estimator.objects import ObjectObservation, decorrelated, gate_objects
from fusion.estimator.smoothing import SmoothedTrack
from fusion.estimator.turning import TurnMemory
from semantic.errors import ConfigError
from semantic.frontend.measurement import FrameInput, PoseFix
from semantic.geometry import invert
from semantic.types import Calibration, ImuSamples


@dataclass
class _Keyframe:
    index: int
    t: float
    state: gtsam.NavState  # body pose and world velocity
    bias: gtsam.imuBias.ConstantBias
    pose_cov: np.ndarray  # (6, 6) body pose marginal, [rot, trans], right perturbation
    vel_cov: np.ndarray  # (3, 3) world velocity marginal
    bias_cov: np.ndarray  # (6, 6) [accel, gyro]
    joint_information: np.ndarray | None = None  # (15, 15) or (9, 9) over [pose, vel, bias]


@dataclass(frozen=True)
class _Chain:
    """The odometry since the current keyframe: the camera's motion from it (4, 4) and that
    motion's covariance (6, 6), camera frame, right perturbation, scaled for fusion, up to the
    frame at ``t`` (s)."""

    T_keyframe_camera: np.ndarray
    covariance: np.ndarray
    t: float

    def then(self, T: np.ndarray, cov: np.ndarray, t: float) -> _Chain:
        """The chain extended by one more motion T (4, 4) with covariance cov (6, 6) to the
        frame at ``t``: T_a Exp(x) T_b Exp(y) = T_a T_b Exp(Ad(T_b^-1) x + y)."""
        ad = gtsam.Pose3(invert(T)).AdjointMap()
        return _Chain(self.T_keyframe_camera @ T, ad @ self.covariance @ ad.T + cov, t)


def _no_motion(t: float) -> _Chain:
    """The chain of a keyframe at ``t``, before any odometry."""
    return _Chain(np.eye(4), np.zeros((6, 6)), t)


# A far fix's keyframe: up to this many more iSAM2 steps, until its pose moves less than this
# (rad, m) in one.
_MAX_CONVERGE_STEPS = 5
_CONVERGED = 1e-4


class Isam2Estimator(Estimator):
    """Fuses IMU (or accelerometer-only attitude), rangefinder and semantic fixes."""

    def __init__(self, calibration: Calibration, config: FusionConfig) -> None:
        super().__init__(calibration, config)
        self._params = self._imu_params(np.array([0.0, 0.0, -calibration.gravity]))
        self._kf: _Keyframe | None = None
        self._pim: gtsam.PreintegratedCombinedMeasurements | None = None
        self._t_imu: float | None = None  # time integrated up to
        self._held: tuple[np.ndarray, np.ndarray] | None = None  # last accel, gyro sample
        self._pending_ranges: list[tuple[float, float]] = []
        self._pending_accel: list[np.ndarray] = []
        self._odometry: _Chain | None = None  # None: broken since the keyframe, unusable
        # the odometry's last turn between keyframes, what the motion model carries on
        # without a gyroscope where no odometry measures it
        self._turn = TurnMemory()
        # Smoothed output: each keyframe's body pose as the last window holding it saw it,
        # keyed by (epoch, index) since indices restart with each initialisation.
        self._isam: gtsam.ISAM2 | None = None
        self._restart_index = 0
        self._restart_t = -np.inf
        self._epoch = 0
        self._isam_epoch = 0
        self._track = SmoothedTrack()

    # -- set-up -------------------------------------------------------------------------

    def _imu_params(self, n_gravity: np.ndarray) -> gtsam.PreintegrationCombinedParams | None:
        """Preintegration settings for gravity ``n_gravity`` (3,) in the world (m/s^2)."""
        n = imu_densities(self.calibration.imu, self.cfg.imu)
        if n is None:
            return None
        gyro, accel, gyro_rw, accel_rw = n.gyro, n.accel, n.gyro_walk, n.accel_walk
        p = gtsam.PreintegrationCombinedParams(n_gravity)
        # Continuous-time densities squared are what GTSAM expects (it divides by dt).
        p.setGyroscopeCovariance(np.eye(3) * max(gyro, 1e-6) ** 2)
        p.setAccelerometerCovariance(np.eye(3) * max(accel, 1e-5) ** 2)
        p.setBiasOmegaCovariance(np.eye(3) * max(gyro_rw, 1e-7) ** 2)
        p.setBiasAccCovariance(np.eye(3) * max(accel_rw, 1e-6) ** 2)
        p.setIntegrationCovariance(np.eye(3) * 1e-8)
        return p

    # -- the skeleton's steps -------------------------------------------------------------

    @property
    def initialised(self) -> bool:
        return self._kf is not None

    def _receive(self, frame: FrameInput) -> None:
        if frame.imu is not None and self._params is None:
            raise ConfigError("calibration", "imu", NO_IMU_NOISE)
        if frame.ranges is not None and self.cfg.use_rangefinder:
            self._pending_ranges += list(zip(frame.ranges.t, frame.ranges.range, strict=True))
        if frame.accel is not None and len(frame.accel):
            self._pending_accel.append(
                frame.accel.last(self.cfg.attitude.window_s).accel.mean(axis=0)
            )

    def _wait(self, frame: FrameInput) -> None:
        self._pending_ranges.clear()
        self._pending_accel.clear()
        if frame.imu is not None and len(frame.imu):
            self._t_imu = float(frame.imu.t[-1])
            self._held = (frame.imu.accel[-1], frame.imu.gyro[-1])

    def _propagate(self, frame: FrameInput) -> None:
        self._integrate_to(frame.imu, frame.timestamp)
        self._chain(frame)

    def _update(self, frame: FrameInput, fix: PoseFix | None) -> str:
        """A keyframe for an accepted fix, gated objects, or when one is due (always without
        an IMU: the motion model lives between keyframes)."""
        objects = [] if fix is not None else self._gated_objects(frame)
        due = frame.timestamp - self._kf.t >= self.cfg.keyframe_interval - 1e-6
        if not (fix is not None or objects or due or self._params is None):
            return ""
        event = self._guarded(lambda: self._add_keyframe(frame.timestamp, fix, objects))
        if fix is not None or objects:
            self._last_accepted = frame.timestamp
        return event

    def predict(self, t: float, imu: ImuSamples | None) -> Estimate:
        """The pose at ``t`` after the last frame, the IMU samples ``imu`` since it (up to
        ``t``) integrated on a copy: the state is left as it was."""
        started = time.perf_counter()
        if self._kf is None:
            return Estimate(t, Status.NOT_INITIALISED, None, None, None, None, 0.0)
        kept = self._pim, self._t_imu, self._held
        try:
            if self._pim is not None:
                self._pim = copy.copy(self._pim)
            self._integrate_to(imu, t)
            T, cov = self._predicted_camera(t)
        finally:
            self._pim, self._t_imu, self._held = kept
        return Estimate(t, Status.PREDICTED, T, cov, None, None, time.perf_counter() - started)

    def _guarded(self, step: Callable[[], None]) -> str:
        """Run a graph update; a numerical failure restarts around the last good keyframe
        and is reported as the frame's event instead of ending the run."""
        try:
            step()
        except RuntimeError as exc:  # e.g. an indeterminant linear system
            self._restart(self._kf)
            lines = [line for line in str(exc).splitlines() if line.strip()]
            return f"reset after numerical failure ({(lines or ['?'])[0][:80]})"
        return ""

    # -- IMU ------------------------------------------------------------------------------

    def _integrate_to(self, imu: ImuSamples | None, t_end: float) -> None:
        """Preintegrate up to ``t_end`` exactly: between samples with their mean (second
        order: at 400 deg/s a held sample drifts by a degree a second), the last one held to
        ``t_end`` (IMU and camera rates need not divide)."""
        if self._pim is None or imu is None:
            return
        for t, w, a in zip(imu.t, imu.gyro, imu.accel, strict=True):
            if self._t_imu is not None and self._held is not None and t > self._t_imu:
                a_mid = 0.5 * (self._held[0] + a)
                w_mid = 0.5 * (self._held[1] + w)
                self._pim.integrateMeasurement(a_mid, w_mid, t - self._t_imu)
            self._t_imu, self._held = float(t), (a, w)
        if self._held is not None and self._t_imu is not None and t_end > self._t_imu:
            self._pim.integrateMeasurement(self._held[0], self._held[1], t_end - self._t_imu)
            self._t_imu = t_end

    # -- odometry -------------------------------------------------------------------------

    def _chain(self, frame: FrameInput) -> None:
        """Extend the odometry chain by the frame's motion, gated at once (before a fix of the
        same frame is tested against a prediction that would include it); a frame without a
        motion, or with one beyond the gate, breaks the chain until the next keyframe."""
        if self._odometry is None:
            return
        step = frame.odometry
        if step is None:
            self._odometry = None
            return
        cov = self.cfg.odometry_scale**2 * step.covariance
        self._odometry = self._odometry.then(step.T_previous_current, cov, frame.timestamp)
        if not self._odometry_agrees(frame.timestamp, *self._odometry_body()):
            self.odometry_rejected += 1
            self._odometry = None

    def _odometry_body(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The chain as the body's motion since the keyframe (4, 4) and its covariance
        (6, 6): T_bc C T_cb, and xi_b = Ad(T_bc) xi_c (the camera's pose in the keyframe's
        body frame, T_bc C, turned into the body's)."""
        if self._odometry is None:
            return None
        T_bc = self.T_body_camera
        B = camera_to_body_pose(T_bc @ self._odometry.T_keyframe_camera, T_bc)
        return B, camera_to_body_covariance(self._odometry.covariance, T_bc)

    def _motion_without_odometry(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """The body's motion since the keyframe (4, 4) that the IMU, or else the motion model,
        predicts, and its covariance (6, 6), for gating the odometry."""
        kf = self._kf
        dt = t - kf.t
        if self._pim is not None:
            pose = self._pim.predict(kf.state, kf.bias).pose()
            cov = self._pim.preintMeasCov()[:6, :6].copy()
        else:
            pose = self._constant_velocity(t)
            m = self.cfg.motion
            cov = np.diag([m.rotation_walk**2 * dt] * 3 + [m.position_walk**2 * dt] * 3)
        # Either way the position moves on at the keyframe's velocity, known only so well.
        R_kf = kf.state.pose().rotation().matrix()
        cov[3:, 3:] += R_kf.T @ kf.vel_cov @ R_kf * dt**2
        return kf.state.pose().between(pose).matrix(), cov

    def _odometry_agrees(self, t: float, B: np.ndarray, cov_b: np.ndarray) -> bool:
        """The keyframe's odometry passes the chi-square gate around the prediction."""
        B_pred, cov_pred = self._motion_without_odometry(t)
        r = pose_residual(B_pred, B)
        return float(r @ np.linalg.solve(cov_pred + cov_b, r)) <= self.cfg.odometry_gate

    def _constant_velocity(self, t: float) -> gtsam.Pose3:
        """The keyframe's pose moved on at its velocity and turned on at the odometry's last
        rate (no gyroscope)."""
        kf = self._kf
        pose = kf.state.pose()
        turned = pose.rotation().compose(gtsam.Rot3.Expmap(self._turn.rate * (t - kf.t)))
        return gtsam.Pose3(turned, pose.translation() + kf.state.velocity() * (t - kf.t))

    def _predicted_state(self, t: float) -> gtsam.NavState:
        kf = self._kf
        if self._pim is None:
            odometry = self._odometry_body()
            if odometry is None:
                return gtsam.NavState(self._constant_velocity(t), kf.state.velocity())
            pose = kf.state.pose().compose(gtsam.Pose3(odometry[0]))
            rest = self._past_odometry(t)  # on from the last frame it reached
            turned = pose.rotation().compose(gtsam.Rot3.Expmap(self._turn.rate * rest))
            moved = pose.translation() + kf.state.velocity() * rest
            return gtsam.NavState(gtsam.Pose3(turned, moved), kf.state.velocity())
        state = self._pim.predict(kf.state, kf.bias)
        # IMU data may stop short of the frame time: extrapolate the remainder at constant
        # velocity (a few ms at most on a live stream).
        gap = t - (kf.t + self._pim.deltaTij())
        if gap > 1e-4:
            pose = state.pose()
            moved = gtsam.Pose3(pose.rotation(), pose.translation() + state.velocity() * gap)
            state = gtsam.NavState(moved, state.velocity())
        return state

    def _predicted_body_covariance(self, t: float) -> np.ndarray:
        """(6, 6) body pose covariance at ``t``: the keyframe's marginal, grown by the velocity
        uncertainty and the preintegration noise (cross terms neglected; used for gating); with
        odometry and no IMU, carried along the odometry and grown by its covariance."""
        kf = self._kf
        odometry = self._odometry_body() if self._pim is None else None
        if odometry is not None:
            ad = gtsam.Pose3(invert(odometry[0])).AdjointMap()
            cov = ad @ kf.pose_cov @ ad.T + odometry[1]
            rest = self._past_odometry(t)  # the motion model's from the last frame it reached
            if rest > 0.0:  # only a prediction ahead of the frame being processed
                R_now = self._predicted_state(t).pose().rotation().matrix()
                cov[:3, :3] += np.eye(3) * self.cfg.motion.rotation_walk**2 * rest
                walk = np.eye(3) * self.cfg.motion.position_walk**2 * rest + rest**2 * kf.vel_cov
                cov[3:, 3:] += R_now.T @ walk @ R_now
            return cov
        dt = t - kf.t
        R_kf = kf.state.pose().rotation().matrix()
        R_now = self._predicted_state(t).pose().rotation().matrix()
        rot = kf.pose_cov[:3, :3].copy()
        pos_world = R_kf @ kf.pose_cov[3:, 3:] @ R_kf.T + dt**2 * kf.vel_cov
        if self._pim is not None and self._pim.deltaTij() > 0:
            pre = self._pim.preintMeasCov()
            rot += pre[:3, :3]
            pos_world += R_kf @ pre[3:6, 3:6] @ R_kf.T
        else:  # no IMU: the motion model's random walk
            rot += np.eye(3) * (self.cfg.motion.rotation_walk**2) * dt
            pos_world += np.eye(3) * (self.cfg.motion.position_walk**2) * dt
        cov = np.zeros((6, 6))
        cov[:3, :3] = rot
        cov[3:, 3:] = R_now.T @ pos_world @ R_now
        return cov

    def _past_odometry(self, t: float) -> float:
        """How far ``t`` lies beyond the last frame the odometry chain reached (s): a
        prediction ahead of the frame being processed (the next frame's prior)."""
        return 0.0 if self._odometry is None else max(0.0, t - self._odometry.t)

    def _predicted_camera(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        T_wb = self._predicted_state(t).pose().matrix()
        cov_b = self._predicted_body_covariance(t)
        return (
            body_to_camera_pose(T_wb, self.T_body_camera),
            body_to_camera_covariance(cov_b, self.T_body_camera),
        )

    def _gated_objects(self, frame: FrameInput) -> list[ObjectObservation]:
        """The frame's single objects that pass their gate around the prediction, widened
        for what they share with their landmarks' last observations."""
        if frame.objects is None or not len(frame.objects) or not self.cfg.use_objects:
            return []
        gated = gate_objects(
            frame.objects,
            self._predicted_state(frame.timestamp).pose().matrix(),
            self._predicted_body_covariance(frame.timestamp),
            self.T_body_camera,
            self.cfg.object_gate,
            self.cfg.object_floor,
        )
        return decorrelated(
            gated, frame.timestamp, self._object_seen, self.cfg.object_correlation_s
        )

    # -- graph ----------------------------------------------------------------------------

    def _initialise(
        self, fix: PoseFix, frame: FrameInput, relocalized_from: np.ndarray | None = None
    ) -> None:
        """A fresh graph anchored at a trusted fix; velocity zero with the initial sigma
        (differencing two fixes a frame apart would turn centimetres of fix noise into metres
        per second), except after a jump from ``relocalized_from``: the IMU's velocity still
        holds, turned by the same correction, and so do its biases."""
        T_wb = camera_to_body_pose(fix.T_world_camera, self.T_body_camera)
        velocity = np.zeros(3)
        if relocalized_from is not None:
            D = T_wb @ invert(camera_to_body_pose(relocalized_from, self.T_body_camera))
            velocity = D[:3, :3] @ self._predicted_state(frame.timestamp).velocity()
        if self.cfg.gravity_from == "accelerometer" and frame.imu is not None and len(frame.imu):
            # Hovering at start-up, the specific force points up: gravity in the map frame.
            up = T_wb[:3, :3] @ frame.imu.accel.mean(axis=0)
            self._params = self._imu_params(-self.calibration.gravity * up / np.linalg.norm(up))
        vel_sigma = self.cfg.initial_velocity_sigma
        pose_cov = camera_to_body_covariance(fix_covariance(fix, self.cfg), self.T_body_camera)
        bias, bias_cov = (
            gtsam.imuBias.ConstantBias(),
            np.diag(
                [self.cfg.initial_accel_bias_sigma**2] * 3
                + [self.cfg.initial_gyro_bias_sigma**2] * 3
            ),
        )
        if relocalized_from is not None and self._kf is not None:
            bias, bias_cov = self._kf.bias, self._kf.bias_cov
        kf = _Keyframe(
            0,
            fix.timestamp,
            gtsam.NavState(gtsam.Pose3(T_wb), velocity),
            bias,
            pose_cov,
            np.eye(3) * vel_sigma**2,
            bias_cov,
        )
        self._started(fix, fix.timestamp)
        self._turn.forget()
        self._epoch += 1
        self._restart(kf)
        self._odometry = _no_motion(fix.timestamp)
        if frame.imu is not None and len(frame.imu):
            self._held = (frame.imu.accel[-1], frame.imu.gyro[-1])
        self._t_imu = fix.timestamp
        self._pending_ranges = [(t, r) for t, r in self._pending_ranges if t > fix.timestamp]

    def _restart(self, kf: _Keyframe) -> None:
        """A new iSAM2 holding only ``kf``, with priors from its marginals."""
        self._harvest()
        params = gtsam.ISAM2Params()
        params.setRelinearizeThreshold(0.01)
        params.relinearizeSkip = 1
        params.setFactorization("QR")
        self._isam = gtsam.ISAM2(params)
        self._isam_epoch = self._epoch
        self._restart_index = kf.index
        self._restart_t = kf.t
        graph = gtsam.NonlinearFactorGraph()
        values = gtsam.Values()
        k = kf.index
        keys = [X(k), V(k)] + ([B(k)] if self._params is not None else [])
        values.insert(X(k), kf.state.pose())
        values.insert(V(k), kf.state.velocity())
        if self._params is not None:
            values.insert(B(k), kf.bias)
        if kf.joint_information is not None:
            # The window's information on this state, correlations kept (a marginal per
            # variable would forget that pose, velocity and bias errors move together).
            graph.add(
                gtsam.LinearContainerFactor(hessian_prior(keys, kf.joint_information), values)
            )
        else:
            graph.add(
                gtsam.PriorFactorPose3(
                    X(k), kf.state.pose(), gtsam.noiseModel.Gaussian.Covariance(kf.pose_cov)
                )
            )
            graph.add(
                gtsam.PriorFactorVector(
                    V(k), kf.state.velocity(), gtsam.noiseModel.Gaussian.Covariance(kf.vel_cov)
                )
            )
            if self._params is not None:
                graph.add(
                    gtsam.PriorFactorConstantBias(
                        B(k), kf.bias, gtsam.noiseModel.Gaussian.Covariance(kf.bias_cov)
                    )
                )
        self._isam.update(graph, values)
        self._kf = kf
        self._pim = (
            gtsam.PreintegratedCombinedMeasurements(self._params, kf.bias)
            if self._params is not None
            else None
        )

    def _add_keyframe(
        self, t: float, fix: PoseFix | None, objects: list[ObjectObservation] = ()
    ) -> None:
        """A new state at ``t``: IMU (or motion model) and rangefinder factors, and the
        accepted fix as a robust prior on it, or the gated objects as landmark factors."""
        kf = self._kf
        i, j = kf.index, kf.index + 1
        graph = gtsam.NonlinearFactorGraph()
        values = gtsam.Values()
        predicted = self._predicted_state(t)
        values.insert(X(j), predicted.pose())
        values.insert(V(j), predicted.velocity())
        dt = max(t - kf.t, 1e-3)
        odometry = self._odometry_body()  # gated frame by frame as it grew
        if self._pim is not None:
            graph.add(gtsam.CombinedImuFactor(X(i), V(i), X(j), V(j), B(i), B(j), self._pim))
            values.insert(B(j), kf.bias)
        else:
            self._add_motion_model(graph, i, j, dt, turn_freely=odometry is None)
        if odometry is not None:
            noise = gtsam.noiseModel.Gaussian.Covariance(0.5 * (odometry[1] + odometry[1].T))
            graph.add(
                gtsam.BetweenFactorPose3(
                    X(i),
                    X(j),
                    gtsam.Pose3(odometry[0]),
                    robust("huber", self.cfg.robust_threshold, noise),
                )
            )
        self._add_ranges(graph, j, t, predicted.pose().matrix(), predicted.velocity())
        far = False
        if fix is not None:
            T_wb = camera_to_body_pose(fix.T_world_camera, self.T_body_camera)
            cov = self._fix_correlation.covariance(fix, self.cfg)
            cov_b = camera_to_body_covariance(cov, self.T_body_camera)
            graph.add(
                pose_prior_factor(
                    X(j), T_wb, cov_b, self.cfg.robust_loss, self.cfg.robust_threshold
                )
            )
            r = pose_residual(predicted.pose().matrix(), T_wb)
            far = float(r @ np.linalg.solve(cov_b, r)) > self.cfg.robust_threshold**2
        for obj in objects:
            noise = gtsam.noiseModel.Gaussian.Covariance(obj.covariance)
            graph.add(
                gtsam.KnownLandmarkFactorPose3(
                    X(j), obj.world, obj.body, robust("huber", self.cfg.robust_threshold, noise)
                )
            )
        self._isam.update(graph, values)
        if far:
            self._converge(X(j))
        self._kf = self._read_keyframe(j, t, kf)
        if self._pim is None and odometry is not None:  # the odometry measured the turn
            self._turn.measured(odometry[0][:3, :3], dt)
        elif self._pim is None:  # fixes are too noisy a frame apart to give a rate: it fades
            self._turn.fade(dt)
        self._odometry = _no_motion(t)
        if self._pim is not None:
            self._pim.resetIntegrationAndSetBias(self._kf.bias)
        self._marginalise_if_due()

    def _converge(self, key: int) -> None:
        """More iSAM2 steps while the pose ``key`` still moves. One step linearises a fix's
        robust prior at the prediction, where a fix beyond the kernel's scale (the first after
        a gap, a fast turn the motion model missed) weighs next to nothing: the estimate would
        reach the fix over several frames, not at it."""
        before = self._isam.calculateEstimatePose3(key)
        for _ in range(_MAX_CONVERGE_STEPS):
            self._isam.update()
            after = self._isam.calculateEstimatePose3(key)
            if np.abs(gtsam.Pose3.Logmap(before.between(after))).max() < _CONVERGED:
                return
            before = after

    def _read_keyframe(self, j: int, t: float, previous: _Keyframe) -> _Keyframe:
        estimate = self._isam.calculateEstimate()
        imu = self._pim is not None
        return _Keyframe(
            j,
            t,
            gtsam.NavState(estimate.atPose3(X(j)), estimate.atVector(V(j))),
            estimate.atConstantBias(B(j)) if imu else previous.bias,
            self._isam.marginalCovariance(X(j)),
            self._isam.marginalCovariance(V(j)),
            self._isam.marginalCovariance(B(j)) if imu else previous.bias_cov,
        )

    def _marginalise_if_due(self) -> None:
        """Periodic marginalisation: bounded cost and memory."""
        j = self._kf.index
        window = (j - self._restart_index) * self.cfg.keyframe_interval
        if window < self.cfg.restart_interval:
            return
        if self._last_accepted < self._restart_t and window < self.cfg.dead_reckoning_window:
            return
        keys = [X(j), V(j)] + ([B(j)] if self._pim is not None else [])
        marginal = self._isam.jointMarginalInformation(gtsam.KeyVector(keys))
        info = np.block([[marginal.at(a, b) for b in keys] for a in keys])
        self._restart(replace(self._kf, joint_information=info))

    def _add_motion_model(
        self, graph: gtsam.NonlinearFactorGraph, i: int, j: int, dt: float, turn_freely: bool
    ) -> None:
        """Without a gyroscope: constant velocity between keyframes (turning on at the
        odometry's last rate, with ``turn_freely``, when no odometry measured the turn), and an
        attitude factor from the accelerometer's gravity direction."""
        turn_rate = self._turn.rate if turn_freely else None
        for factor in motion_model_factors(i, j, dt, self.cfg.motion, turn_rate):
            graph.add(factor)
        attitude = gravity_attitude_factor(
            j,
            self._pending_accel,
            self.calibration.gravity,
            self.cfg.attitude,
            self.T_body_camera,
        )
        if attitude is not None:
            graph.add(attitude)
        self._pending_accel.clear()

    def _add_ranges(
        self,
        graph: gtsam.NonlinearFactorGraph,
        j: int,
        t: float,
        T_wb: np.ndarray,
        velocity: np.ndarray,
    ) -> None:
        """Readings since the last keyframe as one factor (:func:`range_at_keyframe`), widened
        for the time since the keyframe the last range factor went on (:func:`widening_since`)
        and for the uncertain climb rate that moved them to the keyframe's time."""
        rf = self.calibration.rangefinder
        readings, self._pending_ranges = self._pending_ranges, []
        if rf is None:
            return
        cfg = self.cfg
        reading = range_at_keyframe(
            readings, t, T_wb, velocity, rf, cfg.range_max_tilt_deg, cfg.range_gate
        )
        if reading is None:
            return
        inflation = widening_since(self._range_fused, "range", t, cfg.range_correlation_s)
        sd_climb = np.sqrt(self._kf.vel_cov[2, 2])
        sigma = np.hypot(
            cfg.range_std(reading.range_m) * np.sqrt(inflation),
            sd_climb * reading.age_s / reading.cos_tilt,
        )
        graph.add(
            range_factor(
                X(j), reading.range_m, rf.T_body_rangefinder, sigma, cfg.range_loss_threshold
            )
        )

    # -- output ---------------------------------------------------------------------------

    def _harvest(self) -> None:
        """Keep the current window's keyframe poses: later keyframes' data has refined them."""
        if self._isam is None or self._kf is None:
            return
        try:
            values = self._isam.calculateEstimate()
        except RuntimeError:  # a failed window: its frames keep their online poses
            return
        self._track.keep(self._isam_epoch, values, self._restart_index, self._kf.index)

    def smoothed_trajectory(self) -> tuple[np.ndarray, np.ndarray]:
        """Times (N,) and camera poses (N, 4, 4) of every frame with an estimate, smoothed:
        each frame hangs off its keyframe as estimated at the end of the keyframe's window
        (up to ``restart_interval`` s of later data), so past poses gain from later fixes, as
        a filter's cannot. Frames whose window failed keep their online pose."""
        self._harvest()
        return self._track.trajectory(self.T_body_camera)

    def _estimate(
        self, t: float, accepted: bool | None, d2: float | None, started: float, event: str
    ) -> Estimate:
        T_wb = self._predicted_state(t).pose().matrix()
        cov_b = self._predicted_body_covariance(t)
        T_kf = self._kf.state.pose().matrix()
        self._track.link(t, (self._epoch, self._kf.index), invert(T_kf) @ T_wb, T_wb)
        fused = t - self._last_accepted <= self.cfg.fused_window
        status = Status.FUSED if fused else Status.DEAD_RECKONING
        return Estimate(
            t,
            status,
            body_to_camera_pose(T_wb, self.T_body_camera),
            body_to_camera_covariance(cov_b, self.T_body_camera),
            accepted,
            d2,
            time.perf_counter() - started,
            event,
        )

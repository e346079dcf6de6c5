"""Settings of the fusion back-end (both estimators), with units."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from semantic.config import StrictModel


class ImuNoiseOverride(StrictModel):
    """Overrides of calibration.yaml's IMU noise; unset fields keep the calibration's value."""

    gyro_noise_density: float | None = Field(None, gt=0, description="rad/s/sqrt(Hz)")
    accel_noise_density: float | None = Field(None, gt=0, description="m/s^2/sqrt(Hz)")
    gyro_random_walk: float | None = Field(None, gt=0, description="rad/s^2/sqrt(Hz)")
    accel_random_walk: float | None = Field(None, gt=0, description="m/s^3/sqrt(Hz)")
    noise_scale: float = Field(
        1.5, gt=0, description="multiplies all densities: margin for unmodelled effects (-)"
    )


class GateConfig(StrictModel):
    chi2: float = Field(
        40.0,
        gt=0,
        description="accept a fix below this squared Mahalanobis distance (6 dof; above the "
        "Gaussian 0.999 quantile 22.5: fix errors are correlated in time, so heavier-tailed); "
        "a partial fix against the threshold of the same tail probability for the directions "
        "it holds (32.3 for three)",
    )
    relocalize_fixes: int = Field(
        4, ge=2, description="consistent rejected fixes that trigger a re-localization (-)"
    )
    relocalize_window: float = Field(2.0, gt=0, description="they must fall within (s)")
    relocalize_min_span: float = Field(
        1.0,
        ge=0,
        description="and span at least this long (s): a mismatch repeated over a few frames "
        "must not move a well-supported estimate",
    )
    consistency_position: float = Field(
        0.25,
        gt=0,
        description="rejected fixes agree when their motion-corrected poses differ less (m)",
    )
    consistency_angle: float = Field(10.0, gt=0, description="and less than this (deg)")


class InitConfig(StrictModel):
    fixes: int = Field(
        1,
        ge=1,
        description="mutually consistent fixes needed to initialise: one precise fix starts, "
        "IMU, rangefinder and odometry carry it, and a start the later fixes contradict is "
        "re-localized like a kidnap (-)",
    )
    lost_fixes: int = Field(
        3,
        ge=1,
        description="mutually consistent fixes that restart the EKF when every fix has been "
        "rejected for gate.relocalize_window (-)",
    )
    confirm_wait: float = Field(
        0.3,
        ge=0,
        description="a precise fix waits this long for a second that agrees with it, and "
        "starts alone (the frames since caught up) when none does and none contradicted it "
        "(a contradicted one gives way to the newest): where fixes come every frame a false "
        "one no longer starts the estimate, where they are sparse the start comes this much "
        "later (0: start from the first precise fix at once) (s)",
    )
    max_carry_gap: float = Field(
        0.2,
        gt=0,
        description="a fix some frames back starts the estimate (caught up to now) only if "
        "the frames since it spent no longer than this in all between frames that neither "
        "accepted odometry nor gyroscope samples link: the motion model alone cannot carry a "
        "start across such a gap (s)",
    )
    unconfirmed_window: float = Field(
        0.3,
        gt=0,
        description="a start that no later fix has confirmed (one fix, a re-localization) "
        "gives way to lost_fixes consistent fixes once every fix has been rejected for this "
        "long, instead of gate.relocalize_window: from a false first fix the IMU would carry "
        "the estimate far off within that longer window (s)",
    )
    window: float = Field(1.5, gt=0, description="they must fall within (s)")
    max_speed: float = Field(3.0, gt=0, description="motion allowed between them (m/s)")
    max_rate_deg: float = Field(500.0, gt=0, description="rotation allowed between them (deg/s)")
    tolerance: float = Field(0.15, ge=0, description="position slack on top of the motion (m)")
    precise_sigma: float = Field(
        0.05,
        gt=0,
        description="fixes whose position std is above this (objects alone, ICP holding only "
        "some directions) initialise only after the patience below (m)",
    )
    patience: float = Field(
        1.5,
        ge=0,
        description="how long after the first fix coarse ones may initialise: the wait for a "
        "precise fix, whose error would otherwise take seconds to leave the estimate (s)",
    )


class MotionModelConfig(StrictModel):
    """Motion model without a gyroscope (accelerometer-only sequences such as TUM's, a drone or
    a hand-held camera): constant velocity with random walks on rotation and velocity.

    iSAM2 and the EKF keep their own rotation and acceleration values, as each was set with its
    estimator: iSAM2 applies them once per keyframe as between-factor noise (the rotation walk
    only when no odometry measured the turn), the EKF at every frame's propagation; one value
    for both would change one estimator's results."""

    rotation_walk: float = Field(
        1.0, gt=0, description="iSAM2: attitude random walk, it turns freely (rad/sqrt(s))"
    )
    position_walk: float = Field(
        0.05,
        gt=0,
        description="iSAM2: how far a keyframe may stray from constant velocity, per second (m/s)",
    )
    accel_density: float = Field(
        2.0, gt=0, description="iSAM2: white acceleration driving the velocity (m/s^2/sqrt(Hz))"
    )
    ekf_rotation_walk: float = Field(
        0.5,
        gt=0,
        description="EKF: attitude random walk, about 5 deg per frame at 30 Hz (rad/sqrt(s))",
    )
    ekf_accel_density: float = Field(
        1.0, gt=0, description="EKF: white acceleration driving the velocity (m/s^2/sqrt(Hz))"
    )


class AttitudeConfig(StrictModel):
    """Roll and pitch from the mean accelerometer direction (without a gyroscope), trusted only
    when its norm is close to gravity alone. iSAM2 (an attitude factor per keyframe) and the
    EKF (a tilt update per frame, gated) keep their own noise and tolerance, set with each
    estimator; one value for both would change one estimator's results."""

    sigma_deg: float = Field(
        3.0, gt=0, description="iSAM2: std of the up direction, per keyframe (deg)"
    )
    norm_tolerance: float = Field(
        1.0, gt=0, description="iSAM2: used while | |mean accel| - g | is below (m/s^2)"
    )
    window_s: float = Field(
        0.1,
        gt=0,
        description="both: the accelerometer's samples this long before a frame give its up "
        "direction; after a gap between frames, those over the gap would average the turns "
        "in it (s)",
    )
    ekf_sigma: float = Field(
        0.05,
        gt=0,
        description="EKF: std of the up direction, per frame, mostly unmodelled hand "
        "accelerations (rad)",
    )
    ekf_norm_tolerance: float = Field(
        0.5, gt=0, description="EKF: used while | |mean accel| - g | is at most (m/s^2)"
    )
    ekf_gate: float = Field(
        11.34,
        gt=0,
        description="EKF: squared Mahalanobis distance beyond which a tilt is skipped, not "
        "fused: a wrong sign convention (3 dof, 0.99) (-)",
    )


class FusionConfig(StrictModel):
    estimator: Literal["isam2", "ekf"] = Field("isam2", description="factor graph or EKF")
    gravity_from: Literal["map", "accelerometer"] = Field(
        "map",
        description="world gravity: the map's -z (the format's convention), or the mean "
        "specific force at initialisation, for maps whose z is not up",
    )
    imu: ImuNoiseOverride = ImuNoiseOverride()
    prior_scale: float = Field(
        3.0, gt=0, description="multiplies front-end fix std devs: ICP's are optimistic (-)"
    )
    odometry_scale: float = Field(
        20.0,
        gt=0,
        description="multiplies odometry std devs: its information counts neighbouring "
        "residuals as independent, and consecutive frames' errors are alike (-)",
    )
    odometry_gate: float = Field(
        22.46,
        gt=0,
        description="accept a keyframe's odometry below this squared Mahalanobis distance to "
        "the motion predicted without it (6 dof, 0.999) (-)",
    )
    use_objects: bool = Field(
        True,
        description="a frame without an accepted fix contributes its objects associated with "
        "map landmarks one by one (off: full-pose fixes only)",
    )
    object_gate: float = Field(
        11.34, gt=0, description="chi-square gate of one object (3 dof; 11.34: 99 %)"
    )
    object_correlation_s: float = Field(
        0.4,
        ge=0,
        description="correlation time of one landmark's observation errors, as "
        "fix_correlation_s for fixes: a lifted centre is off by the face in view, which turns "
        "away slowly (s)",
    )
    object_floor: float = Field(
        0.08,
        ge=0,
        description="std added to each object's position: a lifted centre is on the surface "
        "the camera sees, the landmark averages several views (m)",
    )
    fix_floor_pos: float = Field(
        0.008,
        ge=0,
        description="std added to fix positions: the map's own error, which successive fixes "
        "share and no number of them averages away (m)",
    )
    fix_floor_rot_deg: float = Field(0.0, ge=0, description="std added to fix rotations (deg)")
    fix_correlation_s: float = Field(
        0.05,
        ge=0,
        description="correlation time of fix errors: a fix this soon after the one before adds "
        "less than an independent one (s; 0: every fix independent)",
    )
    map_fix_correlation_s: float = Field(
        0.05,
        ge=0,
        description="the same for map-tracking fixes (source map) after the map fix before "
        "them: their error is that of the map's surfaces in view, which a drone leaves "
        "slowly (s)",
    )
    robust_loss: Literal["none", "huber", "cauchy", "tukey", "geman_mcclure"] = Field(
        "cauchy", description="robust loss of semantic priors"
    )
    robust_threshold: float = Field(2.5, gt=0, description="robust loss scale (std devs)")
    gate: GateConfig = GateConfig()
    init: InitConfig = InitConfig()
    use_rangefinder: bool = Field(True, description="fuse the rangefinder (off: for comparison)")
    range_sigma: float = Field(0.01, gt=0, description="rangefinder noise std at zero range (m)")
    range_sigma_relative: float = Field(
        0.01,
        ge=0,
        description="and its growth per metre of range, a time-of-flight ranger's (VL53L1X "
        "class): a tilted drone's beam reads 3.5 m at 2.3 m height, 4.5 cm noisy (-)",
    )
    range_correlation_s: float = Field(
        0.1,
        ge=0,
        description="correlation time of successive readings' errors (the attitude error "
        "they all see through a tilted beam): the EKF widens each update, iSAM2 each "
        "keyframe's factor (the median of its readings), by the Gauss-Markov factor over "
        "the time since the last (s; 0: independent)",
    )
    range_loss_threshold: float = Field(2.0, gt=0, description="Huber threshold (std devs)")
    range_max_tilt_deg: float = Field(35.0, gt=0, le=90, description="beam tilt beyond: unused")
    range_gate: float = Field(
        0.5, gt=0, description="readings this far from prediction: unused (m)"
    )
    keyframe_interval: float = Field(0.1, gt=0, description="time between estimator states (s)")
    restart_interval: float = Field(
        3.0,
        gt=0,
        description="the graph restarts from its latest state's joint marginal this often, so "
        "its cost stays bounded; past poses are revised within it (s)",
    )
    dead_reckoning_window: float = Field(
        60.0,
        gt=0,
        description="without an accepted fix since the last restart, the graph restarts only "
        "after this long: a marginal taken while dead reckoning loses the growth of the "
        "uncertainty of what nothing observes (yaw, position) (s)",
    )
    initial_velocity_sigma: float = Field(
        0.5, gt=0, description="prior std of the first velocity (m/s)"
    )
    initial_gyro_bias_sigma: float = Field(0.01, gt=0, description="prior std of gyro bias (rad/s)")
    initial_accel_bias_sigma: float = Field(
        0.1, gt=0, description="prior std of accel bias (m/s^2)"
    )
    fused_window: float = Field(
        0.5, ge=0, description="a frame is FUSED within this long after an accepted fix (s)"
    )
    motion: MotionModelConfig = Field(
        default_factory=MotionModelConfig,
        description="without a gyroscope: constant velocity and random walks; each estimator "
        "keeps its own walks, set with it (iSAM2 per keyframe, the EKF per frame): one value "
        "for both would change one's results",
    )
    attitude: AttitudeConfig = Field(
        default_factory=AttitudeConfig,
        description="without a gyroscope: roll and pitch from the mean accelerometer "
        "direction; iSAM2's attitude factor per keyframe and the EKF's gated tilt update per "
        "frame keep their own noise and tolerance, set with each",
    )

    def range_std(self, measured: float) -> float:
        """The rangefinder's noise std (m) at a ``measured`` range (m)."""
        return self.range_sigma + self.range_sigma_relative * measured

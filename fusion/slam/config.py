"""Settings of the mapping run's pose estimation (``mapping.slam``), with units."""

from __future__ import annotations

from pydantic import Field, model_validator

from semantic.config import StrictModel


class SlamConfig(StrictModel):
    keyframe_distance: float = Field(
        0.15, gt=0, description="a keyframe every this much travel of the odometry (m)"
    )
    keyframe_angle: float = Field(8.0, gt=0, description="or this much rotation (deg)")
    keyframe_interval: float = Field(1.0, gt=0, description="or this long at most (s)")
    odometry_scale: float = Field(
        10.0,
        gt=0,
        description="multiplies the frame-to-frame odometry's std devs: its information "
        "counts neighbouring residuals as independent, and successive steps' errors are alike "
        "(-)",
    )
    closure_scale: float = Field(
        3.0,
        gt=0,
        description="multiplies the std devs of ICP against a keyframe (tracking and loop "
        "closures), for the same reason (-)",
    )
    corner_min_free: int = Field(
        1,
        ge=1,
        le=6,
        description="image corners join an odometry step whose depth leaves at least this many "
        "directions free: a map needs every direction measured, as "
        "frontend.odometry.corner_min_free (-)",
    )
    corner_min_fitness: float = Field(
        0.8,
        ge=0,
        le=1,
        description="image corners join an odometry step whose depth pairs less than this "
        "fraction of its blocks, as frontend.odometry.corner_min_fitness (-)",
    )
    icp_robust_core: float = Field(
        0.0,
        ge=0,
        description="the mapping tracker's ICP kernel core, as frontend.icp.robust_core (0: a "
        "plain Cauchy kernel, unlike localization's full-weight Gaussian bulk) (-)",
    )
    icp_robust_width: float = Field(
        3.0, ge=0, description="its width, as frontend.icp.robust_width (0: least squares) (-)"
    )
    attitude_sigma_deg: float = Field(
        2.0,
        gt=0,
        description="std of the up direction the accelerometer gives a keyframe, mostly "
        "unmodelled accelerations (deg)",
    )
    attitude_norm_tolerance: float = Field(
        1.0,
        gt=0,
        description="a keyframe's mean specific force since the keyframe before is taken for "
        "gravity while its norm is within this of gravity's (m/s^2)",
    )
    closure_radius: float = Field(
        1.0, gt=0, description="earlier keyframes this close are tried for a loop closure (m)"
    )
    closure_angle: float = Field(
        35.0, gt=0, description="whose view direction differs by at most this (deg)"
    )
    closure_gap: float = Field(
        0.0,
        ge=0,
        description="and that are at least this much earlier (0: the keyframes just before "
        "too, ICP between whole views holding the chain) (s)",
    )
    closure_candidates: int = Field(
        4, ge=1, le=20, description="closures tried per keyframe at most, the nearest first (-)"
    )
    loop_candidates: int = Field(
        2,
        ge=0,
        le=20,
        description="of those, this many the nearest of the keyframes at least loop_gap "
        "earlier: the nearest are otherwise the last few, which cannot undo the chain's drift "
        "(-)",
    )
    loop_gap: float = Field(
        10.0, gt=0, description="a keyframe this much earlier closes a loop (s)"
    )
    closure_gate: float = Field(
        22.46,
        gt=0,
        description="a closure is taken when its squared Mahalanobis distance to the graph's "
        "current relative pose, under both covariances, is below this (6 dof, 0.999) (-)",
    )
    robust_threshold: float = Field(
        3.0,
        gt=0,
        description="Cauchy kernel width of closures and object observations, in std devs: "
        "a false one that passes the gate cannot bend the map (-)",
    )
    landmark_gate: float = Field(
        11.34,
        gt=0,
        description="an object is an earlier landmark within this squared Mahalanobis "
        "distance (3 dof, 0.99) (-)",
    )
    landmark_floor: float = Field(
        0.05,
        ge=0,
        description="std added to an object's position as a landmark observation: a lifted "
        "centre is on the surface in view, the landmark between its views (m)",
    )
    object_closure_min: int = Field(
        3,
        ge=2,
        description="objects matched to earlier landmarks by the graph matcher, from no "
        "prediction, that make a loop closure (-)",
    )
    segment_min_keyframes: int = Field(
        2, ge=1, description="a segment the closures cannot join is left out (-)"
    )

    @model_validator(mode="after")
    def _loops_among_the_candidates(self) -> SlamConfig:
        if self.loop_candidates > self.closure_candidates:
            raise ValueError("loop_candidates must not exceed closure_candidates")
        return self

"""A mapping run's poses estimated frame by frame: the RGB-D odometry chains each frame to the
last keyframe; a keyframe joins the graph (:class:`~fusion.slam.graph.MappingGraph`) with
that chain, the accelerometer's up direction and its objects (as landmarks seen before, or
new ones), then tries to close loops: ICP of its depth against earlier keyframes near where
the graph puts it, and its objects matched to the landmarks mapped so far without any
prediction (a place seen again after the odometry drifted past the landmark gate). A step
the odometry cannot follow breaks the chain: the next keyframe starts a segment that only a
closure can join to the others. No I/O.
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np

from fusion.estimator.config import FusionConfig
from fusion.estimator.factors import predicted_range, tilt_cos
from fusion.slam.config import SlamConfig
from fusion.slam.graph import GraphResult, MappingGraph
from semantic.frontend.freespace import FreeSpace
from semantic.frontend.graph import ObjectGraph, camera_height
from semantic.frontend.icp import (
    IcpConfig,
    IcpTarget,
    TargetViews,
    depth_to_cloud,
    make_target,
    refine,
)
from semantic.frontend.match import (
    MatchConfig,
    candidate_pools,
    compatibility,
    consistent_set,
    rank_candidates,
)
from semantic.frontend.odometry import DepthOdometry, OdometryConfig, OdometryStep
from semantic.frontend.pose import PoseConfig, PoseHypothesis, ransac_rigid
from semantic.frontend.residual import ResidualModel, SourceSampling
from semantic.frontend.rolling_shutter import deskew
from semantic.geometry import invert, rotation_angle
from semantic.mapping.semantic_map import SemanticMap
from semantic.types import Calibration, Frame

_TWO_FRAMES = 2.0  # ICP between two single views: both are noisy (variance ratio)
_LANDMARK_SPREAD = 0.05  # m, std of a landmark's estimate when gating new objects against it
_MIN_CLOUD = 100  # depth points a keyframe needs at least (an ICP target, loop closures)


@dataclass(frozen=True)
class FramePose:
    """Where a frame's pose comes from: keyframe ``keyframe`` (None: the odometry lost it,
    no pose) and the frame's pose in that keyframe's camera frame (4, 4)."""

    keyframe: int | None
    T_keyframe_frame: np.ndarray
    # (6,) the camera's motion [rad/s, m/s] as the odometry measured it into the frame (None:
    # not measured), which a rolling-shutter depth cloud is de-skewed by
    twist: np.ndarray | None = None


@dataclass
class _Keyframe:
    t: float
    frame: int
    cloud: np.ndarray  # (N, 3) camera frame, ICP's source
    target: IcpTarget | None = None  # the cloud as an ICP target, made when first needed
    # taken at a speed not yet known (a segment's first frame): de-skewed by the next step's
    skewed: bool = False


class SlamTracker:
    """Feed frames in time order (:meth:`add`), each with its object graph; :meth:`finish`
    returns the optimised graph and every frame's pose."""

    def __init__(
        self,
        calibration: Calibration,
        cfg: SlamConfig,
        odometry: OdometryConfig,
        icp: IcpConfig,
        matching: MatchConfig,
        pose: PoseConfig,
        max_see_through: float,
        ranges: FusionConfig | None = None,
    ) -> None:
        """``ranges``: the rangefinder's noise model and gates (the estimator's), None to
        leave its readings out."""
        self.calibration = calibration
        self.ranges = ranges
        self.max_see_through = max_see_through
        self.cfg, self.matching, self.pose_cfg = cfg, matching, pose
        kernel = {"robust_core": cfg.icp_robust_core, "robust_width": cfg.icp_robust_width}
        self.icp = icp.model_copy(update=kernel)
        self.graph = MappingGraph(cfg)
        odometry = odometry.model_copy(
            update={
                "corner_min_free": cfg.corner_min_free,
                "corner_min_fitness": cfg.corner_min_fitness,
            }
        )
        self.odometry = DepthOdometry(calibration.camera, calibration.depth_noise, odometry)
        sampling = SourceSampling.of(calibration.camera, icp.pixel_stride, icp.voxel_size)
        self._residual = ResidualModel(calibration.depth_noise, _TWO_FRAMES, sampling=sampling)
        self.keyframes: list[_Keyframe] = []
        self.frames: list[FramePose] = []
        self._chain = np.eye(4)  # this frame in the last keyframe's camera frame
        self._chain_cov = np.zeros((6, 6))
        self._broken = True  # the next frame starts a segment
        self._forces: list[np.ndarray] = []  # (N, 3) specific forces since the last keyframe
        self._rng = np.random.default_rng(pose.seed)

    # -- per frame ----------------------------------------------------------------------------

    def add(self, frame: Frame, objects: ObjectGraph) -> FramePose:
        self._gather(frame)
        step = self.odometry.step(frame.timestamp, frame.depth, color=frame.color)
        twist = step.twist() if step is not None and step.accepted else None
        cloud = self._cloud(frame, twist)
        if step is not None and step.accepted and not self._broken:
            self._deskew_last(twist)
            self._track(cloud, step)
        elif step is not None or self.keyframes:
            self._broken = True
        where = FramePose(None, np.eye(4), twist)
        if (self._broken or self._due(frame.timestamp)) and len(cloud) >= _MIN_CLOUD:
            self._add_keyframe(frame, objects, cloud, twist)  # next to no depth makes none
        if not self._broken:
            where = FramePose(len(self.keyframes) - 1, self._chain.copy(), twist)
        self.frames.append(where)
        return where

    def _cloud(self, frame: Frame, twist: np.ndarray | None) -> np.ndarray:
        """(N, 3) the frame's depth in its camera frame as ICP's source, de-skewed by
        ``twist`` (6,) (None: still) where the sensor has a rolling shutter."""
        camera, icp = self.calibration.camera, self.icp
        points = depth_to_cloud(frame.depth, camera, icp.pixel_stride, icp.max_depth)
        if twist is None:
            return points
        return deskew(points, camera, twist, self.calibration.depth_readout)

    def _deskew_last(self, twist: np.ndarray) -> None:
        """The last keyframe's cloud de-skewed by the first step tracked from it (6,) when no
        motion was known for it (the first frame of a segment): a turn at 80 deg/s skews a
        Kinect cloud by 2.7 deg over its readout, and every closure to it would inherit that."""
        last = self.keyframes[-1]
        if last.skewed:
            cal = self.calibration
            last.cloud = deskew(last.cloud, cal.camera, twist, cal.depth_readout)
            last.target, last.skewed = None, False

    def _track(self, cloud: np.ndarray, step: OdometryStep) -> None:
        """The frame in the last keyframe's camera frame: ICP of its depth against the
        keyframe's, seeded by the odometry's step (no drift within a keyframe's reach, and
        the keyframe's smoothed planes are steadier than the previous frame's blocks); the
        odometry's chain where that ICP fails."""
        Ad = gtsam.Pose3(invert(step.T_previous_current)).AdjointMap()
        seed = self._chain @ step.T_previous_current
        seed_cov = Ad @ self._chain_cov @ Ad.T + step.covariance * self.cfg.odometry_scale**2
        target = self._target(len(self.keyframes) - 1)
        if target is not None:
            result = refine(cloud, target, seed, self._residual, self.icp)
            if result.accepted:
                # Both measure the frame: the odometry's chain (image corners included) and
                # the ICP, each with its information, on the seed's tangent space.
                icp_cov = result.covariance * self.cfg.closure_scale**2
                info_seed, info_icp = np.linalg.inv(seed_cov), np.linalg.inv(icp_cov)
                information = 0.5 * (info_seed + info_seed.T + info_icp + info_icp.T)
                cov = np.linalg.inv(information)
                xi = gtsam.Pose3.Logmap(gtsam.Pose3(seed).between(gtsam.Pose3(result.T)))
                fused = seed @ gtsam.Pose3.Expmap(cov @ info_icp @ xi).matrix()
                self._chain, self._chain_cov = fused, cov
                return
        self._chain, self._chain_cov = seed, seed_cov

    def _due(self, t: float) -> bool:
        moved = float(np.linalg.norm(self._chain[:3, 3]))
        turned = float(np.rad2deg(rotation_angle(self._chain[:3, :3])))
        waited = t - self.keyframes[-1].t
        cfg = self.cfg
        return (
            moved >= cfg.keyframe_distance
            or turned >= cfg.keyframe_angle
            or waited >= cfg.keyframe_interval
        )

    def _add_keyframe(
        self, frame: Frame, objects: ObjectGraph, cloud: np.ndarray, twist: np.ndarray | None
    ) -> None:
        graph = self.graph
        up = self._up()
        if self.keyframes:
            T = graph.pose(len(self.keyframes) - 1) @ self._chain
        else:
            T = _level_start(up)
            T[2, 3] = self._height(frame, up)
        odometry = None if self._broken else (self._chain, self._chain_cov)
        k = graph.add_keyframe(T, odometry, up)
        self.keyframes.append(_Keyframe(frame.timestamp, frame.index, cloud, skewed=twist is None))
        self._chain, self._chain_cov, self._broken = np.eye(4), np.zeros((6, 6)), False
        graph.update()
        self._range(k, frame)
        self._observe(k, objects)
        self._close_by_icp(k, frame)
        graph.update()

    def _gather(self, frame: Frame) -> None:
        """The frame's specific force samples in the camera frame, towards its keyframe's
        (the first frame's only from the keyframe interval before it: it holds every sample
        since the recording began)."""
        cal = self.calibration
        if frame.imu is not None and len(frame.imu):
            t, f = frame.imu.t, frame.imu.accel @ cal.T_body_camera[:3, :3]
        elif frame.accel is not None and len(frame.accel):
            t, f = frame.accel.t, frame.accel.accel
        else:
            return
        if not self.frames:
            f = f[t >= frame.timestamp - self.cfg.keyframe_interval]
        if len(f):
            self._forces.append(f)

    def _up(self) -> np.ndarray | None:
        """(3,) the mean specific force since the last keyframe in the camera frame, when its
        norm says gravity alone (the camera not accelerating on average), else None."""
        if not self._forces:
            return None
        f = np.concatenate(self._forces).mean(axis=0)
        self._forces = []
        if (
            abs(float(np.linalg.norm(f)) - self.calibration.gravity)
            > self.cfg.attitude_norm_tolerance
        ):
            return None
        return f

    def _range(self, k: int, frame: Frame) -> None:
        """The keyframe's height above the floor from the rangefinder readings of its frame
        (their median, as the estimator takes them), when the beam points down within the
        estimator's tilt limit and reads the floor where the graph puts it (within the gate:
        else it hit an object): it holds the map's height and, with gravity, its tilt."""
        cal, cfg = self.calibration, self.ranges
        if cfg is None or cal.rangefinder is None or frame.ranges is None:
            return
        rf = cal.rangefinder
        readings = frame.ranges.range[
            (frame.ranges.range >= rf.min_range) & (frame.ranges.range <= rf.max_range)
        ]
        if not len(readings):
            return
        T_camera_rf = invert(cal.T_body_camera) @ rf.T_body_rangefinder
        T = self.graph.pose(k)
        if tilt_cos(T, T_camera_rf) < np.cos(np.deg2rad(cfg.range_max_tilt_deg)):
            return
        measured = float(np.median(readings))
        if abs(measured - predicted_range(T, T_camera_rf)) > cfg.range_gate:
            return
        self.graph.add_range(
            k, measured, T_camera_rf, cfg.range_std(measured), cfg.range_loss_threshold
        )

    def _height(self, frame: Frame, up: np.ndarray | None) -> float:
        """The first keyframe's height above the floor by the rangefinder, so the world's z = 0
        is the floor, as the estimators' range factors and the matcher's heights take it (0:
        no rangefinder reading, the camera's own height)."""
        cal = self.calibration
        if up is None or frame.ranges is None or cal.rangefinder is None or not len(frame.ranges):
            return 0.0
        rf = cal.rangefinder
        down = -up / np.linalg.norm(up)
        height = camera_height(
            frame.ranges.range[-5:],
            down,
            cal.T_body_camera,
            rf.T_body_rangefinder,
            rf.min_range,
            rf.max_range,
        )
        return 0.0 if height is None else height

    # -- objects ------------------------------------------------------------------------------

    def _observe(self, k: int, objects: ObjectGraph) -> None:
        """The keyframe's objects as observations of landmarks: those the graph's estimate
        puts within the gate of one (each at most once), else, when enough of them match
        landmarks mapped long before (a place seen again), those; else new landmarks."""
        if not len(objects):
            return
        matched = self._by_gate(k, objects)
        if (
            len(matched) < self.cfg.object_closure_min
            and len(objects) >= self.cfg.object_closure_min
        ):
            matched = self._close_by_objects(k, objects) or matched
        for i in range(len(objects)):
            self.graph.observe(
                k,
                matched.get(i),
                str(objects.classes[i]),
                objects.positions[i],
                objects.covariances[i],
            )

    def _by_gate(self, k: int, objects: ObjectGraph) -> dict[int, int]:
        """Object -> landmark for those within the gate of the graph's current estimate."""
        marks = self.graph.landmarks
        if not marks:
            return {}
        T = self.graph.pose(k)
        world = objects.positions @ T[:3, :3].T + T[:3, 3]
        positions = self.graph.landmark_positions()
        classes = np.array([m.class_name for m in marks])
        floor = (self.cfg.landmark_floor**2 + _LANDMARK_SPREAD**2) * np.eye(3)
        options = []
        for i in range(len(objects)):
            same = np.flatnonzero(classes == objects.classes[i])
            if not len(same):
                continue
            S = T[:3, :3] @ objects.covariances[i] @ T[:3, :3].T + floor
            d = positions[same] - world[i]
            d2 = np.einsum("mi,ij,mj->m", d, np.linalg.inv(S), d)
            for m, value in zip(same, d2, strict=True):
                if value <= self.cfg.landmark_gate:
                    options.append((float(value), i, int(m)))
        out: dict[int, int] = {}
        for _, i, m in sorted(options):
            if i not in out and m not in out.values():
                out[i] = m
        return out

    def _close_by_objects(self, k: int, objects: ObjectGraph) -> dict[int, int]:
        """The keyframe's objects matched to the landmarks seen ``closure_gap`` or more before
        it, from no prediction (the localizer's matcher and RANSAC): a consistent set of at
        least ``object_closure_min`` is a loop closure, gated against the graph's estimate of
        the keyframe; its objects are then those landmarks."""
        t = self.keyframes[k].t
        old = [
            m
            for m, mark in enumerate(self.graph.landmarks)
            if t - self.keyframes[min(mark.keyframes)].t >= self.cfg.closure_gap
        ]
        if len(old) < self.cfg.object_closure_min:
            return {}
        smap = _landmark_map(self.graph, old)
        # no descriptors to rank by: every landmark of the class is a candidate
        matching = self.matching.model_copy(update={"max_candidates": 50})
        pools = candidate_pools(objects, smap, matching)
        cands = rank_candidates(objects, smap, pools, matching, None)
        chosen = consistent_set(cands, compatibility(objects, smap, cands, matching), matching)
        if len(chosen) < self.cfg.object_closure_min:
            return {}
        nodes, marks = cands.node[chosen], cands.landmark[chosen]
        hyp = ransac_rigid(
            objects.positions[nodes],
            smap.positions[marks],
            objects.covariances[nodes] + np.eye(3) * self.cfg.landmark_floor**2,
            smap.covariances[marks],
            self.pose_cfg,
            self._rng,
        )
        if not isinstance(hyp, PoseHypothesis) or hyp.n_inliers < self.cfg.object_closure_min:
            return {}
        inl = hyp.inliers
        earlier = min(min(self.graph.landmarks[old[m]].keyframes) for m in marks[inl])
        if not self.graph.place("objects", earlier, k, hyp.T, hyp.covariance).accepted:
            return {}
        return {int(n): old[int(m)] for n, m in zip(nodes[inl], marks[inl], strict=True)}

    # -- depth --------------------------------------------------------------------------------

    def _close_by_icp(self, k: int, frame: Frame) -> None:
        """ICP of the keyframe's depth against earlier keyframes within ``closure_radius`` and
        ``closure_angle`` of where the graph puts it, at least ``closure_gap`` earlier
        (:func:`closure_candidates`); each accepted, free-space-checked alignment is tried as a
        closure."""
        cfg = self.cfg
        here = self.graph.pose(k)
        now = self.keyframes[k]
        options = []
        for j, kf in enumerate(self.keyframes[: k - 1]):  # k - 1's is the tracked motion
            if now.t - kf.t < cfg.closure_gap:
                continue
            there = self.graph.pose(j)
            distance = float(np.linalg.norm(there[:3, 3] - here[:3, 3]))
            angle = float(np.rad2deg(np.arccos(np.clip(there[:3, 2] @ here[:3, 2], -1.0, 1.0))))
            if distance <= cfg.closure_radius and angle <= cfg.closure_angle:
                options.append((distance, j))
        times = np.array([kf.t for kf in self.keyframes])
        for j in closure_candidates(options, now.t - times, cfg):
            target = self._target(j)
            if target is None:
                continue
            T0 = np.linalg.inv(self.graph.pose(j)) @ here
            result = refine(now.cloud, target, T0, self._residual, self.icp)
            if not result.accepted or result.weak_directions:
                continue
            cal = self.calibration
            free = FreeSpace(target.points, cal.camera, cal.depth_noise, self.icp.max_depth)
            seen = free.see_through(result.T, frame.depth)
            if seen is not None and seen > self.max_see_through:
                continue
            T = self._both_ways(j, k, result.T, result.covariance)
            self.graph.close("icp", j, k, T, result.covariance)

    def _both_ways(self, j: int, k: int, T_j_k: np.ndarray, covariance: np.ndarray) -> np.ndarray:
        """(4, 4) T_j_k from ICP of keyframe k's cloud against j's, covariance (6, 6), averaged
        on the manifold with the inverse of ICP the other way (j's cloud against k's, from the
        inverse): a raw source against a smoothed target, each partly overlapping the other,
        biases ICP in directions that turn over when the roles swap (keyframe-like pairs of
        views from their true relative poses: real fr1/rpy median 1.27 -> 1.09 cm, the
        simulated sparse lab 1.01 -> 0.91 cm). Their errors are mostly shared, so the
        covariance stays one ICP's. The first alone where the other way fails or lands
        outside the closure gate of it."""
        target = self._target(k)
        if target is None:
            return T_j_k
        back = refine(self.keyframes[j].cloud, target, invert(T_j_k), self._residual, self.icp)
        if not back.accepted or back.weak_directions:
            return T_j_k
        xi = gtsam.Pose3.Logmap(gtsam.Pose3(T_j_k).between(gtsam.Pose3(invert(back.T))))
        cov = covariance * self.cfg.closure_scale**2
        if float(xi @ np.linalg.solve(cov, xi)) > self.cfg.closure_gate:
            return T_j_k
        return T_j_k @ gtsam.Pose3.Expmap(0.5 * xi).matrix()

    def _target(self, j: int) -> IcpTarget | None:
        kf = self.keyframes[j]
        if kf.target is None:
            views = TargetViews(self.calibration.camera, np.eye(4)[None], self.icp.max_depth)
            try:
                kf.target = make_target(kf.cloud, self.icp, views)
            except ValueError:  # too few points for a target
                return None
        return kf.target

    # -- the end ------------------------------------------------------------------------------

    def finish(self) -> tuple[GraphResult, np.ndarray, np.ndarray]:
        """The optimised graph, and every frame's T_world_camera (N, 4, 4) with a (N,) mask of
        those that have one (their keyframe's segment was joined to the first)."""
        result = self.graph.finish()
        poses = np.tile(np.eye(4), (len(self.frames), 1, 1))
        valid = np.zeros(len(self.frames), dtype=bool)
        for n, where in enumerate(self.frames):
            if where.keyframe is not None and result.kept[where.keyframe]:
                poses[n] = result.poses[where.keyframe] @ where.T_keyframe_frame
                valid[n] = True
        return result, poses, valid


def closure_candidates(
    options: list[tuple[float, int]], age: np.ndarray, cfg: SlamConfig
) -> list[int]:
    """The keyframes to try closures with, of ``options`` (distance (m), keyframe) within
    reach, by each keyframe's ``age`` (K,) (s): ``closure_candidates`` of them, nearest first,
    ``loop_candidates`` of those the nearest at least ``loop_gap`` old. The nearest are
    otherwise the last few keyframes, which hold the chain but cannot undo its drift: on the
    simulated sparse lab the map's error then doubled (0.86 -> 1.92 cm) when the odometry's
    std devs were scaled 5 % up, and the run's last 15 s drifted 4 cm; with old ones reserved
    it is 0.86 and 1.00 cm."""
    ranked = [j for _, j in sorted(options)]
    old = [j for j in ranked if age[j] >= cfg.loop_gap][: cfg.loop_candidates]
    recent = [j for j in ranked if j not in old]
    return old + recent[: cfg.closure_candidates - len(old)]


def _level_start(up: np.ndarray | None) -> np.ndarray:
    """The first keyframe's pose: above the origin, its heading the world's x, tilted as
    gravity says (the camera's z forward, the world's z up)."""
    R = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # level camera
    if up is None:
        return np.r_[np.c_[R, np.zeros(3)], [[0.0, 0.0, 0.0, 1.0]]]
    u = up / np.linalg.norm(up)  # world up in the camera frame: its third row of R_wc
    forward = np.array([0.0, 0.0, 1.0]) - u * u[2]  # the optical axis, levelled
    if np.linalg.norm(forward) < 1e-6:  # looking straight up or down: any heading
        forward = np.array([1.0, 0.0, 0.0]) - u * u[0]
    x = forward / np.linalg.norm(forward)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, np.cross(u, x), u])  # R_world_camera's rows: world axes, in camera
    return T


def _landmark_map(graph: MappingGraph, marks: list[int]) -> SemanticMap:
    """A semantic map of the given landmarks at the graph's estimate (no descriptors)."""
    positions = graph.landmark_positions()[marks]
    n = len(marks)
    return SemanticMap(
        classes=np.array([graph.landmarks[m].class_name for m in marks], dtype=str),
        positions=positions.reshape(-1, 3),
        covariances=np.repeat(np.eye(3)[None] * _LANDMARK_SPREAD**2, n, axis=0),
        observations=np.array([graph.landmarks[m].observations for m in marks], dtype=np.int64),
        descriptors=np.zeros((0, 128), np.uint8),
        descriptor_offsets=np.zeros(n + 1, dtype=np.int64),
        keyframe_poses=np.zeros((0, 4, 4)),
        cloud_points=np.zeros((0, 3), np.float32),
        cloud_offsets=np.zeros(1, dtype=np.int64),
    )

"""The per-frame front-end: detections and depth in, a pose fix or "not localized" out.

Stages: lift objects to 3D, describe them, build the object graph, match it to the map,
estimate the pose by RANSAC, refine by ICP. No I/O; each stage is timed.
"""

from __future__ import annotations

import time
from contextlib import contextmanager
from dataclasses import dataclass, replace
from functools import partial

import cv2
import gtsam
import numpy as np
from scipy.stats import chi2

from semantic.frontend.config import FrontendConfig
from semantic.frontend.describe import Describer, similarity
from semantic.frontend.freespace import FreeSpace
from semantic.frontend.graph import (
    ObjectGraph,
    camera_height,
    down_in_camera,
    gravity_in_camera,
)
from semantic.frontend.icp import IcpResult, depth_to_cloud, make_target, refine
from semantic.frontend.lift import ObjectObservation, lift_detections
from semantic.frontend.match import (
    Candidates,
    candidate_pools,
    compatibility,
    consistent_set,
    nearest_landmarks,
    nodes_needing_descriptors,
    pool_similarity,
    rank_candidates,
)
from semantic.frontend.measurement import FrameResult, NotLocalized, ObjectMatches, PoseFix
from semantic.frontend.pairs import PairEvidence, PairReading, decide_pair
from semantic.frontend.pose import PoseFailure, PoseHypothesis, ransac_rigid, two_point_pose
from semantic.frontend.prior_search import icp_from_prior
from semantic.frontend.residual import OnlineScale, ResidualModel, SourceSampling
from semantic.frontend.rolling_shutter import deskew
from semantic.geometry import rotation_angle
from semantic.mapping.semantic_map import SemanticMap
from semantic.types import Calibration, Detection, Frame

# s of accelerometer samples before a frame its down direction comes from: on fr1/rpy 1.9 deg
# median error, 4.1 at the 90th percentile (every sample since the frame before: 2.0, 7.5)
_ACCEL_WINDOW = 0.05
_FREE_SPACE_POINTS = 20_000  # map points the free-space check projects at most
# A pose from prior-gated matches that fails these is sought once more against the whole map.
_RETRIED = ("ICP rejected", "pose rejected")
# An ICP result agrees with the semantic pose it started from within this squared
# Mahalanobis distance under the pose's covariance (the 0.999 quantile, 6 dof).
_AGREEMENT_CHI2 = float(chi2.ppf(0.999, 6))


class StageTimer:
    """Collects wall time per stage, in seconds."""

    def __init__(self) -> None:
        self.times: dict[str, float] = {}

    @contextmanager
    def __call__(self, stage: str):
        start = time.perf_counter()
        try:
            yield
        finally:
            self.times[stage] = self.times.get(stage, 0.0) + time.perf_counter() - start


@dataclass(frozen=True)
class LiftedObjects:
    """A frame's lifted objects, for its recording: positions (N, 3) and covariances (N, 3, 3)
    in the camera frame, and their classes."""

    positions: np.ndarray
    covariances: np.ndarray
    classes: tuple[str, ...]


def tilt_error(frame: Frame, graph: ObjectGraph, T_world_camera: np.ndarray) -> float | None:
    """Degrees between the down direction a pose (4, 4) gives the frame's camera and the one
    measured: the IMU's (the graph's gravity), else an accelerometer's alone over its last
    samples, too coarse for the matcher's height checks (fr1/rpy: 1.9 deg median, 11 at
    most) but not for a pose upside down. None: not measured."""
    down = graph.gravity
    if down is None and frame.accel is not None:
        # the last samples only: after a gap in the frames the camera turned while the rest
        # were taken (40 deg off on fr1/rpy)
        down = down_in_camera(frame.accel.accel[frame.accel.t > frame.timestamp - _ACCEL_WINDOW])
    if down is None:
        return None
    posed = T_world_camera[:3, :3].T @ np.array([0.0, 0.0, -1.0])
    return float(np.rad2deg(np.arccos(np.clip(posed @ down, -1.0, 1.0))))


class ObjectGraphBuilder:
    """Lifts, describes and assembles a frame's objects (shared by mapping and localization)."""

    def __init__(
        self, calibration: Calibration, cfg: FrontendConfig, drop_truncated: bool = False
    ) -> None:
        self.calibration = calibration
        self.cfg = cfg
        self.drop_truncated = drop_truncated
        self.describer = Describer(cfg.descriptors)
        self.similarity = partial(
            similarity, kind=cfg.descriptors.kind, ratio=cfg.descriptors.ratio
        )

    def build(
        self, frame: Frame, detections: list[Detection], timer: StageTimer, describe: bool = True
    ) -> ObjectGraph:
        """The frame's graph; with ``describe`` False descriptors are left empty, for
        :meth:`describe` to fill only where the matcher needs them."""
        class_map = self.cfg.detector.class_map
        dets = [
            Detection(class_map.get(d.class_name, d.class_name), d.score, d.box) for d in detections
        ]
        ignored = set(self.cfg.ignore_classes)  # things that move make no landmarks
        dets = [d for d in dets if d.class_name not in ignored]
        if self.drop_truncated:
            dets = [d for d in dets if not self.truncated(d.box).any()]
        with timer("lift"):
            cal = self.calibration
            obs = lift_detections(dets, frame.depth, cal.camera, self.cfg.lift, cal.depth_noise)
            covariances = np.array([self._truncation_covariance(o) for o in obs])
        boxes = np.array([o.detection.box for o in obs]).reshape(-1, 4)
        descriptors = [np.zeros((0, self.describer.width), np.uint8) for _ in obs]
        if describe and obs:
            descriptors = self._descriptors(frame, boxes, timer)
        with timer("graph"):
            gravity, height = self._gravity_and_height(frame)
            return ObjectGraph(
                timestamp=frame.timestamp,
                classes=np.array([o.detection.class_name for o in obs], dtype=str),
                scores=np.array([o.detection.score for o in obs]),
                positions=np.array([o.position for o in obs]).reshape(-1, 3),
                covariances=covariances.reshape(-1, 3, 3),
                descriptors=descriptors,
                boxes=boxes,
                gravity=gravity,
                height=height,
            )

    def describe(
        self, frame: Frame, graph: ObjectGraph, nodes: list[int], timer: StageTimer
    ) -> ObjectGraph:
        """``graph`` with descriptors computed for ``nodes``."""
        if not nodes:
            return graph
        found = self._descriptors(frame, graph.boxes[nodes], timer)
        descriptors = list(graph.descriptors)
        for i, d in zip(nodes, found, strict=True):
            descriptors[i] = d
        return replace(graph, descriptors=descriptors)

    def _descriptors(self, frame: Frame, boxes: np.ndarray, timer: StageTimer) -> list:
        with timer("describe"):
            gray = cv2.cvtColor(frame.color, cv2.COLOR_BGR2GRAY)
            return self.describer.describe(gray, boxes)

    def truncated(self, box: np.ndarray) -> np.ndarray:
        """(2,) bool: the box is cut by the image's left/right, top/bottom edge."""
        cam, m = self.calibration.camera, self.cfg.border_margin
        return np.array(
            [box[0] < m or box[2] > cam.width - m, box[1] < m or box[3] > cam.height - m]
        )

    def _truncation_covariance(self, obs: ObjectObservation) -> np.ndarray:
        """A box cut by the image edge centres on the visible part only: widen the object's
        lateral uncertainty by half the box side along each cut axis (as metres at its depth)."""
        cut = self.truncated(obs.detection.box)
        if not cut.any():
            return obs.covariance
        cam = self.calibration.camera
        box, z = obs.detection.box, obs.position[2]
        extra = np.zeros(3)
        extra[0] = (0.5 * (box[2] - box[0]) * z / cam.fx) ** 2 if cut[0] else 0.0
        extra[1] = (0.5 * (box[3] - box[1]) * z / cam.fy) ** 2 if cut[1] else 0.0
        return obs.covariance + np.diag(extra)

    def _gravity_and_height(self, frame: Frame) -> tuple[np.ndarray | None, float | None]:
        cal = self.calibration
        if frame.imu is None or len(frame.imu) == 0:
            return None, None
        gravity = gravity_in_camera(frame.imu.accel, frame.imu.gyro, cal.T_body_camera)
        height = None
        if gravity is not None and frame.ranges is not None and cal.rangefinder is not None:
            rf = cal.rangefinder
            height = camera_height(
                frame.ranges.range,
                gravity,
                cal.T_body_camera,
                rf.T_body_rangefinder,
                rf.min_range,
                rf.max_range,
            )
        return gravity, height


class SemanticLocalizer:
    """Localizes frames against one semantic map. Keeps the last fix to gate candidates."""

    def __init__(self, smap: SemanticMap, calibration: Calibration, cfg: FrontendConfig) -> None:
        self.map = smap
        self.cfg = cfg
        self.calibration = calibration
        self.graphs = ObjectGraphBuilder(calibration, cfg)
        self.lifted: LiftedObjects | None = None  # the last frame's objects
        self._target = None
        self._free_space = None
        if cfg.use_icp and len(smap.cloud_points):
            self._target = make_target(smap.cloud_points, cfg.icp)
            points = self._target.points
            step = max(1, len(points) // _FREE_SPACE_POINTS)
            self._free_space = FreeSpace(
                points[::step], calibration.camera, calibration.depth_noise, cfg.icp.max_depth
            )
        self._residual = ResidualModel(
            calibration.depth_noise,
            smap.residual_scale,
            smap.residual_floor,
            smap.residual_shared,
            SourceSampling.of(calibration.camera, cfg.icp.pixel_stride, cfg.icp.voxel_size),
        )
        self.online_scale = OnlineScale(cfg.icp.online_scale)
        self._pool_similarity = partial(
            pool_similarity, kind=cfg.descriptors.kind, ratio=cfg.descriptors.ratio
        )
        self._last_fix: PoseFix | None = None
        # measured by ICP against the clouds: a fix without ICP errs more in its own ways
        self._map_floor = (
            smap.fix_floor if self._target is not None and smap.fix_floor.any() else None
        )
        self._frame_cloud: tuple[Frame, np.ndarray] | None = None
        self._twist: np.ndarray | None = None  # the frame's motion (see localize)
        self._rng = np.random.default_rng(cfg.pose.seed)

    @property
    def residual_factor(self) -> float:
        """How much the map's ICP residual model has been scaled at run time (1: not)."""
        return self.online_scale.factor

    def localize(
        self,
        frame: Frame,
        detections: list[Detection],
        prior: np.ndarray | None = None,
        prior_covariance: np.ndarray | None = None,
        prior_age: float = 0.0,
        twist: np.ndarray | None = None,
    ) -> FrameResult:
        """Fix for ``frame``. ``prior`` (4, 4) is a predicted T_world_camera, with its (6, 6)
        covariance [rotation, translation] if known, and how long ago (s) it was last moved
        to a measured pose (0: carried to this frame); without one, a recent fix of this
        localizer serves, and global matching is the fallback. ``twist`` (6,): the camera's
        motion [rad/s, m/s] in its frame while the depth image was read, to de-skew a
        rolling-shutter depth cloud (None: taken as still)."""
        timer = StageTimer()
        self._twist = twist
        graph = self.graphs.build(frame, detections, timer, describe=False)
        self.lifted = LiftedObjects(graph.positions, graph.covariances, tuple(graph.classes))
        if prior is None:
            prior, prior_age = self._recent_prior(frame.timestamp)
            prior_covariance = None
        result = self._localize_graph(frame, graph, prior, prior_covariance, prior_age, timer)
        fresh = prior is not None and prior_age <= self.cfg.stale_prior
        if not result.localized and fresh:
            result = self._track_map(frame, result, prior, prior_covariance, timer)
        if result.localized:
            self._last_fix = result
        elif len(graph) and fresh:
            objects = self._associate(graph, prior, prior_covariance, prior_age)
            result = replace(result, objects=objects)
        return result

    def _track_map(
        self,
        frame: Frame,
        failed: NotLocalized,
        prior: np.ndarray | None,
        prior_covariance: np.ndarray | None,
        timer: StageTimer,
    ) -> FrameResult:
        """Map-ICP tracking: the frame aligned to the map's clouds from the prior (given, or
        a recent fix); a fix without objects when ICP accepts it (partial where the geometry
        leaves directions free: a single wall holds only its normal), else ``failed`` with
        ICP's reason added. A prior whose covariance is too wide for ICP's capture range is
        not tracked from: ICP would stay where it started and report the geometry's
        confidence there, a drifting estimate confirmed."""
        if self._target is None or not self.cfg.map_tracking:
            return failed
        cfg = self.cfg
        too_wide = self._too_wide(
            prior_covariance, cfg.map_tracking_max_sigma, cfg.map_tracking_max_sigma_deg
        )
        if too_wide:
            return replace(failed, reason=f"{failed.reason}; map tracking: {too_wide}")
        with timer("icp"):
            icp = refine(self._cloud(frame), self._target, prior, self._residual, self.cfg.icp)
        if not icp.accepted:
            return replace(
                failed, reason=f"{failed.reason}; map tracking: {icp.reason}", timings=timer.times
            )
        seen = self._sees_through(frame, icp.T, timer)
        if seen:
            return replace(failed, reason=f"{failed.reason}; map tracking: {seen}")
        return PoseFix(
            timestamp=frame.timestamp,
            T_world_camera=icp.T,
            covariance=icp.covariance,
            n_objects=failed.n_objects,
            n_inliers=0,
            correspondences=np.zeros((0, 2), np.int64),
            T_semantic=prior,
            icp_fitness=icp.fitness,
            icp_rmse=icp.rmse,
            timings=dict(timer.times),
            source="map",
            free_directions=icp.weak_directions,
            map_floor=self._map_floor,
        )

    def _too_wide(self, covariance: np.ndarray | None, max_m: float, max_deg: float) -> str:
        """Why a prior of this (6, 6) covariance is more uncertain than ``max_m`` / ``max_deg``
        (largest axis std) allow ("": it is not, or its covariance is unknown)."""
        if covariance is None or not np.all(np.isfinite(covariance)):
            return ""
        pos = float(np.sqrt(np.max(np.linalg.eigvalsh(covariance[3:, 3:]))))
        rot = float(np.rad2deg(np.sqrt(np.max(np.linalg.eigvalsh(covariance[:3, :3])))))
        if pos > max_m:
            return f"prediction std {pos:.2f} m > {max_m} m"
        if rot > max_deg:
            return f"prediction std {rot:.1f} deg > {max_deg} deg"
        return ""

    def _recent_prior(self, t: float) -> tuple[np.ndarray | None, float]:
        """A recent fix of this localizer as the prior, and its age (s), when within the
        tracking timeout."""
        if self._last_fix is None:
            return None, 0.0
        age = t - self._last_fix.timestamp
        if age > self.cfg.tracking_timeout:
            return None, 0.0
        return self._last_fix.T_world_camera, age

    def _associate(
        self,
        graph: ObjectGraph,
        prior: np.ndarray,
        prior_covariance: np.ndarray | None,
        age: float,
    ) -> ObjectMatches | None:
        """A frame without a fix: its objects associated with landmarks from the prior, for
        an estimator to use one by one (None: a prior too uncertain to tell a landmark from
        its neighbours)."""
        cfg = self.cfg
        if self._too_wide(
            prior_covariance, cfg.association_max_sigma, cfg.association_max_sigma_deg
        ):
            return None
        nodes, marks = nearest_landmarks(graph, self.map, self.cfg.matching, prior, age)
        return ObjectMatches(
            graph.positions[nodes],
            self._centre_covariance(graph, nodes),
            marks,
            self.map.positions[marks],
            self.map.covariances[marks],
        )

    def _localize_graph(
        self,
        frame: Frame,
        graph: ObjectGraph,
        prior: np.ndarray | None,
        prior_covariance: np.ndarray | None,
        age: float,
        timer: StageTimer,
    ) -> FrameResult:
        """The fix from the frame's objects, matched around the prior (its gate grown with
        the prior's ``age``, s); where the pose that matching gives fails ICP or the checks
        after it, matched once more against the whole map: a prior gone stale (a gap, a turn
        the prediction missed) gates the matcher onto the wrong landmarks, and the right ones
        lie outside its gate."""
        result, gated = self._from_objects(frame, graph, prior, prior_covariance, age, timer)
        if not gated or result.localized or not result.reason.startswith(_RETRIED):
            return result
        again, _ = self._from_objects(frame, graph, None, None, 0.0, timer)
        return again if again.localized else result

    def _from_objects(
        self,
        frame: Frame,
        graph: ObjectGraph,
        prior: np.ndarray | None,
        prior_covariance: np.ndarray | None,
        age: float,
        timer: StageTimer,
    ) -> tuple[FrameResult, bool]:
        """The fix from objects matched around ``prior`` (None: the whole map), and whether
        the matches it was made from were gated by the prior."""
        t, n = frame.timestamp, len(graph)
        gated = prior is not None

        def fail(reason: str) -> tuple[NotLocalized, bool]:
            return NotLocalized(t, reason, n, dict(timer.times)), gated

        pairs = self.cfg.two_object_poses and graph.gravity is not None
        if n < (2 if pairs else self.cfg.min_objects):
            return fail(f"too few objects ({n} < {2 if pairs else self.cfg.min_objects})")
        graph, cands, chosen = self._match(frame, graph, prior, age, timer)
        if len(chosen) < 3 and prior is not None:  # lost track: match against the whole map
            graph, cands, chosen = self._match(frame, graph, None, 0.0, timer)
            gated = False
        if len(chosen) < (2 if pairs else 3):
            return fail(f"no consistent set ({len(chosen)} of {len(cands)} candidates)")
        with timer("pose"):
            if len(chosen) == 2:
                evidence = PairEvidence(
                    graph.height,
                    self.cfg.pose.height_sigma,
                    prior,
                    prior_covariance,
                    self.cfg.matching.track_radius + self.cfg.matching.track_growth * age,
                )
                hyp, chosen = self._pair_pose(graph, cands, chosen, evidence)
            nodes, marks = cands.node[chosen], cands.landmark[chosen]
            src_cov = self._centre_covariance(graph, nodes)
            if len(chosen) > 2:
                hyp = ransac_rigid(
                    graph.positions[nodes],
                    self.map.positions[marks],
                    src_cov,
                    self.map.covariances[marks],
                    self.cfg.pose,
                    self._rng,
                )
        if isinstance(hyp, PoseFailure):
            return fail(f"pose rejected: {hyp.reason}")
        T, cov = hyp.T, hyp.covariance
        fitness = rmse = None
        free = 0
        if self._target is not None:
            # a stale prior gates the matcher, but as an ICP seed it is anywhere the camera
            # may have turned since, and ICP from there settles in whatever basin is nearest
            seed = prior if age <= self.cfg.stale_prior else None
            with timer("icp"):
                icp, free = self._refine(
                    frame, T, cov, seed, prior_covariance, graph.gravity is not None
                )
            if not icp.accepted:
                return fail(f"ICP rejected: {icp.reason}")
            T, cov, fitness, rmse = icp.T, icp.covariance, icp.fitness, icp.rmse
            seen = self._sees_through(frame, T, timer)
            if seen:
                return fail(f"pose rejected: {seen}")
        tilt = tilt_error(frame, graph, T)
        if tilt is not None and tilt > self.cfg.max_tilt_error:
            return fail(f"pose rejected: {tilt:.0f} deg from the measured down direction")
        if graph.below_rangefinder(T, self.cfg.range_tolerance):
            return fail(
                f"pose rejected: camera at {T[2, 3]:.2f} m, below the rangefinder's "
                f"{graph.height:.2f} m"
            )
        inl = hyp.inliers
        fix = PoseFix(
            timestamp=t,
            T_world_camera=T,
            covariance=cov,
            n_objects=n,
            n_inliers=hyp.n_inliers,
            correspondences=np.stack([nodes[inl], marks[inl]], axis=1),
            T_semantic=hyp.T,
            icp_fitness=fitness,
            icp_rmse=rmse,
            timings=dict(timer.times),
            free_directions=free,
            map_floor=self._map_floor,
        )
        return fix, gated

    def _sees_through(self, frame: Frame, T: np.ndarray, timer: StageTimer) -> str:
        """Why the pose ``T`` (4, 4) puts the map's surfaces where the frame's depth saw free
        space beyond them ("": it does not, or too little of the map is in view to tell)."""
        if self._free_space is None:
            return ""
        with timer("free space"):
            seen = self._free_space.see_through(T, frame.depth)
        limit = self.cfg.max_see_through
        if seen is None or seen <= limit:
            return ""
        return (
            f"the depth sees through {100 * seen:.0f} % of the map's surfaces in view > "
            f"{100 * limit:.0f} %"
        )

    def _centre_covariance(self, graph: ObjectGraph, nodes: np.ndarray) -> np.ndarray:
        """(K, 3, 3) covariances of the nodes' positions as measurements of their landmarks:
        the lift's, the floor the edge test allows, and the surface's offset from the
        landmark along the ray (a fraction of the box's width in metres)."""
        cfg = self.cfg.matching
        p = graph.positions[nodes]
        ray = p / np.linalg.norm(p, axis=1, keepdims=True)
        width = (
            (graph.boxes[nodes, 2] - graph.boxes[nodes, 0]) * p[:, 2] / self.calibration.camera.fx
        )
        along = (cfg.surface_fraction * width) ** 2
        return (
            graph.covariances[nodes]
            + np.eye(3) * (cfg.edge_floor / 2.0) ** 2
            + along[:, None, None] * ray[:, :, None] * ray[:, None, :]
        )

    def _pair_pose(
        self, graph: ObjectGraph, cands: Candidates, chosen: np.ndarray, evidence: PairEvidence
    ) -> tuple[PoseHypothesis | PoseFailure, np.ndarray]:
        """Two matched objects and gravity, and the (2,) candidates used. When the pair's
        edge fits other landmark pairs among the candidates too (a symmetric layout), each
        reading is posed and :func:`~semantic.frontend.pairs.decide_pair` chooses."""
        a, b = cands.node[chosen]
        if any(self.graphs.truncated(graph.boxes[i]).any() for i in (a, b)):
            # a centre of the visible part only, and no third object to catch it: decimetres
            # off along a direction the pair's covariance does not cover
            return PoseFailure("two objects, one cut by the image edge"), chosen
        compatible = compatibility(graph, self.map, cands, self.cfg.matching)
        options = [
            np.array([i, j])
            for i in np.flatnonzero(cands.node == a)
            for j in np.flatnonzero(cands.node == b)
            if compatible[i, j]
        ]
        readings = [
            PairReading(c, cands.similarity[c], self._two_point(graph, cands, c)) for c in options
        ]
        decided = decide_pair(readings, evidence)
        if isinstance(decided, PoseFailure):
            return decided, chosen
        return decided[0].pose, decided[0].candidates

    def _two_point(
        self, graph: ObjectGraph, cands: Candidates, chosen: np.ndarray
    ) -> PoseHypothesis | PoseFailure:
        nodes, marks = cands.node[chosen], cands.landmark[chosen]
        return two_point_pose(
            graph.positions[nodes],
            self.map.positions[marks],
            self._centre_covariance(graph, nodes),
            self.map.covariances[marks],
            graph.gravity,
            self.cfg.pose,
            graph.height,
        )

    def _refine(
        self,
        frame: Frame,
        T_semantic: np.ndarray,
        cov_semantic: np.ndarray,
        prior: np.ndarray | None,
        prior_covariance: np.ndarray | None,
        gravity_checked: bool,
    ) -> tuple[IcpResult, int]:
        """ICP against the map from the semantic pose and, when there is one, from the prior.

        Object centres of a real detector's boxes put the semantic pose 10-40 cm and up to
        20 deg off; from there ICP on a desk seen from above can slide into a wrong basin
        that fits as well as any single measure tells, and the matched objects, that far
        off themselves, cannot tell either. The prior (a recent pose) is usually inside the
        right one: of the two results the one whose residuals over all source points are
        lower wins. Directions the geometry leaves free keep their seed's value. From the
        semantic pose, when gravity checked the matched objects' heights
        (``gravity_checked``), they are the objects' measurement and its information is added
        to ICP's (an empty hall's floor holds height, roll and pitch; the objects the rest);
        without it a symmetric set of objects can put the pose half a turn off about the very
        direction a desk or floor leaves free, so the result is rejected. From the prior they
        stand with those directions' covariance inflated (no measurement there: the prior's),
        and their number is returned with the result: a partial fix.
        """
        icp_cfg = self.cfg.icp
        cloud = self._cloud(frame)
        best = refine(cloud, self._target, T_semantic, self._residual, icp_cfg)
        if self._model_too_optimistic(frame, best, T_semantic, cov_semantic):
            best = refine(cloud, self._target, T_semantic, self._residual, icp_cfg)
        if best.accepted and best.weak_directions:
            if gravity_checked:
                information = np.linalg.inv(best.covariance) + np.linalg.inv(cov_semantic)
                best = replace(best, covariance=np.linalg.inv(0.5 * (information + information.T)))
            else:
                best = replace(
                    best,
                    accepted=False,
                    reason=f"{best.weak_directions} direction(s) free of the map's geometry, "
                    "left where the semantic pose put them",
                )
        free = 0
        if prior is not None and not (best.accepted and self._near(best.T, prior)):
            tracked = self._from_prior(cloud, prior, prior_covariance)
            if tracked.accepted and (not best.accepted or tracked.cost < best.cost):
                best, free = tracked, tracked.weak_directions
        return best, free

    def _from_prior(
        self, cloud: np.ndarray, prior: np.ndarray, prior_covariance: np.ndarray | None
    ) -> IcpResult:
        """ICP of ``cloud`` from the prior, searched around it where its covariance is wider
        than map tracking's limits (:func:`~semantic.frontend.prior_search.icp_from_prior`)."""
        cfg = self.cfg
        return icp_from_prior(
            cloud,
            self._target,
            prior,
            prior_covariance,
            self._residual,
            cfg.icp,
            cfg.map_tracking_max_sigma,
            cfg.map_tracking_max_sigma_deg,
            cfg.prior_search_directions,
        )

    def _model_too_optimistic(
        self, frame: Frame, icp: IcpResult, T_semantic: np.ndarray, cov_semantic: np.ndarray
    ) -> bool:
        """Whether ICP from a semantic pose, rejected for its residuals alone while landing
        where the objects put it (within their covariance) and seeing through none of the
        map's surfaces, completed the online evidence that the residual model is too
        optimistic for this sequence; the model is then scaled up
        (:class:`~semantic.frontend.residual.OnlineScale`)."""
        if icp.accepted or not icp.geometry_accepted:
            return False
        if self._sees_through(frame, icp.T, StageTimer()):
            return False
        xi = gtsam.Pose3.Logmap(gtsam.Pose3(T_semantic).between(gtsam.Pose3(icp.T)))
        try:
            if not xi @ np.linalg.solve(cov_semantic, xi) <= _AGREEMENT_CHI2:
                return False
        except np.linalg.LinAlgError:  # a degenerate semantic covariance tells nothing
            return False
        step = self.online_scale.observe(frame.timestamp, icp.residual_scale)
        if step is None:
            return False
        self._residual = self._residual.scaled(step)
        return True

    def _cloud(self, frame: Frame) -> np.ndarray:
        """(N, 3) the frame's depth as ICP's source, made once per frame (a frame whose
        semantic pose ICP rejected is then aligned again from the prior)."""
        if self._frame_cloud is None or self._frame_cloud[0] is not frame:
            icp_cfg = self.cfg.icp
            camera = self.calibration.camera
            cloud = depth_to_cloud(frame.depth, camera, icp_cfg.pixel_stride, icp_cfg.max_depth)
            if self._twist is not None:
                cloud = deskew(cloud, camera, self._twist, self.calibration.depth_readout)
            self._frame_cloud = (frame, cloud)
        return self._frame_cloud[1]

    def _near(self, T: np.ndarray, prior: np.ndarray) -> bool:
        """``T`` within ICP's fine pair distance and 2 deg of ``prior``: ICP from the prior
        would settle in the same basin, so it need not run."""
        moved = np.linalg.norm(T[:3, 3] - prior[:3, 3])
        turned = np.rad2deg(rotation_angle(T[:3, :3].T @ prior[:3, :3]))
        return bool(moved < self.cfg.icp.fine_correspondence_distance and turned < 2.0)

    def _match(
        self,
        frame: Frame,
        graph: ObjectGraph,
        prior: np.ndarray | None,
        age: float,
        timer: StageTimer,
    ) -> tuple[ObjectGraph, Candidates, np.ndarray]:
        cfg = self.cfg.matching
        with timer("match"):
            pools = candidate_pools(graph, self.map, cfg, prior, age)
        need = [i for i in nodes_needing_descriptors(pools, cfg) if not len(graph.descriptors[i])]
        graph = self.graphs.describe(frame, graph, need, timer)
        with timer("match"):
            cands = rank_candidates(
                graph,
                self.map,
                pools,
                cfg,
                self._pool_similarity,
                self.cfg.descriptors.ratio,
                self.cfg.descriptors.kind,
            )
            chosen = consistent_set(cands, compatibility(graph, self.map, cands, cfg), cfg)
        return graph, cands, chosen

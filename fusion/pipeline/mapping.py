"""``semfuse map``: a semantic map from a mapping run, at its given poses (ground truth or a
TUM file) or at poses estimated from its own sensors (:mod:`fusion.slam`).

One pass over the frames lifts and describes each frame's objects and keeps the depth clouds
of the frames that become keyframes of the map or measure its residuals (chosen by the poses
as they are known during the pass: given, or the estimate so far); the map is then assembled
at the final poses.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime
from pathlib import Path

import gtsam
import numpy as np
from tqdm import tqdm

from fusion.config import Config
from fusion.evaluation import align_poses, pose_errors, rotation_lag
from fusion.pipeline.detectors import detector_for
from fusion.pipeline.residual_fit import CHECK_VIEWS, fit_map_residuals
from fusion.slam.graph import GraphResult
from fusion.slam.tracker import SlamTracker
from semantic.config import dump_yaml
from semantic.errors import InputError
from semantic.frontend.describe import DESCRIPTOR_BYTES
from semantic.frontend.graph import ObjectGraph
from semantic.frontend.icp import depth_to_cloud, voxel_downsample
from semantic.frontend.localizer import ObjectGraphBuilder, StageTimer
from semantic.frontend.rolling_shutter import deskew
from semantic.geometry import invert
from semantic.io import SequenceReader, Trajectory, read_tum_trajectory, write_tum_trajectory
from semantic.io.output import check_output_file
from semantic.io.prefetch import prefetched
from semantic.mapping.builder import MapBuilder, keyframe_due
from semantic.mapping.semantic_map import SemanticMap
from semantic.progress import bar_disabled
from semantic.types import Frame

ESTIMATE = "estimate"  # --poses estimate: estimate the poses even with ground truth
_TWIST_HALF_SPAN = 0.01  # s, half the span a given trajectory's motion is measured over


@dataclass
class _Collected:
    """What the pass keeps of each frame with a pose: its index, time and object graph with
    each object's apparent size (m); and the camera-frame clouds of the map's keyframes and of
    the views that measure its residuals, by the frame's position in those lists."""

    index: list[int] = field(default_factory=list)
    times: list[float] = field(default_factory=list)
    graphs: list[ObjectGraph] = field(default_factory=list)
    extents: list[np.ndarray] = field(default_factory=list)
    keyframes: list[tuple[int, np.ndarray]] = field(default_factory=list)
    views: list[tuple[int, np.ndarray]] = field(default_factory=list)


@dataclass(frozen=True)
class MappingResult:
    """The map, the mapping run's poses it was built at (frames with one), and when they were
    estimated the optimised graph and, with ground truth, their error after one rigid
    alignment of the whole run (positions and rotations)."""

    map: SemanticMap
    trajectory: Trajectory
    graph: GraphResult | None = None
    ate_m: float | None = None
    ate_deg: float | None = None


def build_map(
    sequence: SequenceReader,
    cfg: Config,
    poses: Trajectory | None = None,
    progress: bool = True,
    estimate: bool = False,
) -> MappingResult:
    """Map from every frame with a pose: ``poses`` (interpolated to frame times), else the
    sequence's ground truth, else (or with ``estimate``) poses estimated from the run itself.
    Frames that do not become keyframes, spread over the run, then measure the residual a
    correct pose leaves against the clouds of keyframes seen from elsewhere."""
    estimate = estimate or (poses is None and sequence.groundtruth is None)
    given = None
    if not estimate:
        given = poses if poses is not None else sequence.groundtruth
        T_given, valid = given.interpolate(sequence.timestamps, cfg.reader.groundtruth_max_gap)
        if not valid.any():
            raise InputError(sequence.path, "no frame has a pose to map from")
        if poses is not None and valid.mean() < 0.5:
            warnings.warn(
                f"{sequence.path}: the poses cover {100 * valid.mean():.0f} % of the frames",
                stacklevel=2,
            )
    front = cfg.frontend
    detector = detector_for(sequence, front.detector)
    # Boxes cut by the image edge are kept (some objects are never seen whole) with a wider
    # lateral covariance; the duplicates they make of large objects are merged by extent.
    graphs = ObjectGraphBuilder(sequence.calibration, front, drop_truncated=False)
    tracker = None
    if estimate:
        tracker = SlamTracker(
            sequence.calibration,
            cfg.slam,
            front.odometry,
            front.icp,
            front.matching,
            front.pose,
            front.max_see_through,
            cfg.fusion,
        )
    collected = _Collected()
    check_every = max(1, len(sequence) // (2 * CHECK_VIEWS))
    last_keyframe = None
    timer = StageTimer()
    cam, readout = sequence.calibration.camera, sequence.calibration.depth_readout
    skewed = None  # (list, index) of the last frame's cloud if no motion was known for it
    # Frames are read and detected ahead on the reading thread (both release the GIL).
    detected = prefetched(
        (frame, detector.detect(frame.color, frame.timestamp)) for frame in sequence
    )
    for frame, detections in tqdm(
        detected, total=len(sequence), desc="map", unit="frame", disable=bar_disabled(progress)
    ):
        graph = graphs.build(frame, detections, timer)
        twist = None  # the camera's motion over the depth image, for its rolling shutter
        if tracker is not None:
            where = tracker.add(frame, graph)
            twist = where.twist
            if skewed is not None and twist is not None:  # by the step from it, as the tracker
                entries, n = skewed
                entries[n] = (entries[n][0], deskew(entries[n][1], cam, twist, readout))
            skewed = None
            T = None  # the odometry lost it: no pose so far, no cloud kept
            if where.keyframe is not None:
                T = tracker.graph.pose(where.keyframe) @ where.T_keyframe_frame
        elif valid[frame.index]:
            T = T_given[frame.index]
        else:
            continue
        row = len(collected.index)
        sides = np.maximum(
            (graph.boxes[:, 2] - graph.boxes[:, 0]) / cam.fx,
            (graph.boxes[:, 3] - graph.boxes[:, 1]) / cam.fy,
        )
        collected.index.append(frame.index)
        collected.times.append(frame.timestamp)
        collected.graphs.append(graph)
        collected.extents.append(sides * graph.positions[:, 2])
        if T is None:
            continue
        keyframe = keyframe_due(last_keyframe, T, cfg.mapping)
        if keyframe or row % check_every == 0:
            # Keyframe clouds finer than a frame's ICP source: built once, their surfaces set
            # ICP's accuracy. The views that measure the residual are sources like any other.
            stride = cfg.mapping.cloud_stride if keyframe else front.icp.pixel_stride
            cloud = depth_to_cloud(frame.depth, cam, stride, front.icp.max_depth)
            gap = cfg.reader.groundtruth_max_gap
            if given is not None:
                twist = given_twist(given, frame, gap)
            if twist is not None:
                cloud = deskew(cloud, cam, twist, readout)
            if given is not None:
                D = depth_in_color_camera(given, T, frame, gap)
                cloud = cloud @ D[:3, :3].T + D[:3, 3]
            entries = collected.keyframes if keyframe else collected.views
            entries.append((row, cloud))
            if keyframe:
                last_keyframe = T
            if tracker is not None and twist is None:  # a segment's first frame: no motion yet
                skewed = (entries, len(entries) - 1)
    if tracker is None:
        T_rows = T_given[collected.index]
        kept = np.ones(len(collected.index), dtype=bool)
        source = "file" if poses is not None else "groundtruth"
        result = None
    else:
        result, T_frames, valid_frames = tracker.finish()
        T_rows, kept = T_frames, valid_frames
        source = "estimated"
        _warn_dropped(sequence, collected, kept)
    smap = _assemble(sequence, cfg, collected, T_rows, kept, source)
    trajectory = Trajectory(np.array(collected.times)[kept], T_rows[kept].reshape(-1, 4, 4))
    if result is None:
        return MappingResult(smap, trajectory)
    smap = _with_graph(smap, result, cfg)
    ate_m = ate_deg = None
    if sequence.groundtruth is not None:
        ate_m, ate_deg = _aligned_error(trajectory, sequence.groundtruth, cfg)
        lag = rotation_lag(trajectory, sequence.groundtruth)  # an image latency left uncorrected
        smap.info["poses"] |= {"ate_m": ate_m, "ate_deg": ate_deg, "lag_s": lag}
    return MappingResult(smap, trajectory, result, ate_m, ate_deg)


def given_twist(given: Trajectory, frame: Frame, max_gap: float) -> np.ndarray | None:
    """(6,) the camera's motion [rad/s, m/s] in its frame when the frame's depth image was
    taken, by the ``given`` trajectory (a central difference over 20 ms); None where the
    trajectory misses that time."""
    t = frame.depth_timestamp + np.array([-_TWIST_HALF_SPAN, _TWIST_HALF_SPAN])
    T, ok = given.interpolate(t, max_gap)
    if not ok.all():
        return None
    return gtsam.Pose3.Logmap(gtsam.Pose3(invert(T[0]) @ T[1])) / (2 * _TWIST_HALF_SPAN)


def depth_in_color_camera(
    given: Trajectory, T_color: np.ndarray, frame: Frame, max_gap: float
) -> np.ndarray:
    """(4, 4) where the camera was when the frame's depth image was taken, in its frame at
    the colour image's time ``T_color`` (4, 4), by the ``given`` trajectory: a camera turning
    at 100 deg/s moves 1.5 deg in fr1's typical 15 ms between the two, which puts a cloud 2 m
    away 5 cm off. Identity where they were taken together or the trajectory misses the depth
    image's time."""
    if frame.depth_timestamp == frame.timestamp:
        return np.eye(4)
    T_depth, ok = given.interpolate(np.array([frame.depth_timestamp]), max_gap)
    return invert(T_color) @ T_depth[0] if ok[0] else np.eye(4)


def _assemble(
    sequence: SequenceReader,
    cfg: Config,
    collected: _Collected,
    T_rows: np.ndarray,
    kept: np.ndarray,
    source: str,
) -> SemanticMap:
    """The map of the collected frames at their poses (N, 4, 4) (``kept`` (N,): those that
    have one), with its residual model."""
    front = cfg.frontend
    builder = MapBuilder(cfg.mapping, ObjectGraphBuilder(sequence.calibration, front).similarity)
    for row, graph in enumerate(collected.graphs):
        if kept[row]:
            builder.add_observations(
                T_rows[row],
                list(graph.classes),
                graph.scores,
                graph.positions,
                graph.covariances,
                graph.descriptors,
                extents=collected.extents[row],
            )
    keyframe_times = []
    for row, cloud in collected.keyframes:
        if kept[row]:
            T = T_rows[row]
            world = cloud @ T[:3, :3].T + T[:3, 3]
            builder.add_keyframe(T, voxel_downsample(world, front.icp.voxel_size))
            keyframe_times.append(collected.times[row])
    views = [(collected.times[r], T_rows[r], c) for r, c in collected.views if kept[r]]
    info = {
        "source": str(sequence.path),
        "created": datetime.now(UTC).isoformat(timespec="seconds"),
        "frames": int(kept.sum()),
        "descriptor_kind": front.descriptors.kind,
        "settings": dump_yaml(cfg.mapping),
        "poses": {"source": source},
    }
    smap = builder.finish(info, DESCRIPTOR_BYTES[front.descriptors.kind])
    if len(smap.cloud_points) == 0:
        return smap
    fit, spread, record = fit_map_residuals(
        smap, keyframe_times, views, sequence.calibration, front.icp
    )
    smap.info["residual_fit"] = record
    return replace(
        smap,
        residual_scale=fit.model.depth_scale,
        residual_floor=fit.model.target,
        residual_shared=fit.model.shared,
        fix_spread_deg=spread.rotation_deg,
        fix_spread_m=spread.position_m,
    )


def _with_graph(smap: SemanticMap, result: GraphResult, cfg: Config) -> SemanticMap:
    """The map's landmarks with the graph's marginal covariance of the same landmark added
    (the poses' share of their uncertainty, which the views' scatter does not hold), and the
    graph's record in the header."""
    covariances = smap.covariances.copy()
    positions = result.landmark_positions
    for i, (name, p) in enumerate(zip(smap.classes, smap.positions, strict=True)):
        same = np.flatnonzero(result.landmark_classes == name)
        if not len(same):
            continue
        d = np.linalg.norm(positions[same] - p, axis=1)
        nearest = same[np.argmin(d)]
        if d.min() <= cfg.mapping.max_distance:
            covariances[i] = covariances[i] + result.landmark_covariances[nearest]
    sigma = np.sqrt(np.linalg.eigvalsh(covariances)[:, -1]) if len(covariances) else np.zeros(0)
    closures = {}
    for kind in ("icp", "objects"):
        tried = [c for c in result.closures if c.kind == kind]
        closures[kind] = {
            "accepted": sum(c.accepted for c in tried),
            "rejected": sum(not c.accepted for c in tried),
        }
    smap.info["poses"] = {
        "source": "estimated",
        "keyframes": int(len(result.poses)),
        "keyframes_kept": int(result.kept.sum()),
        "segments": int(len(set(result.segment.tolist()))),
        "segments_kept": int(len(set(result.segment[result.kept].tolist()))),
        "closures": closures,
        "graph_error": result.error,
        "factors": result.factors,
        "landmark_sigma_m": np.percentile(sigma, [10, 50, 90]).tolist() if len(sigma) else [],
    }
    return replace(smap, covariances=covariances)


def _aligned_error(
    trajectory: Trajectory, groundtruth: Trajectory, cfg: Config
) -> tuple[float | None, float | None]:
    """RMSE of position (m) and rotation (deg) of the estimated mapping trajectory against the
    ground truth after one rigid alignment of the whole run by positions and rotations."""
    T_gt, ok = groundtruth.interpolate(trajectory.t, cfg.reader.groundtruth_max_gap)
    if ok.sum() < 3:
        return None, None
    T_est = trajectory.poses[ok]
    A = align_poses(T_est, T_gt[ok])
    pos, rot = pose_errors(A @ T_est, T_gt[ok])
    return float(np.sqrt(np.mean(pos**2))), float(np.sqrt(np.mean(rot**2)))


def _warn_dropped(sequence: SequenceReader, collected: _Collected, kept: np.ndarray) -> None:
    """One warning naming the frames of segments no closure joined to the first."""
    if kept.all():
        return
    index = np.array(collected.index)
    dropped = index[~kept]
    spans, start = [], dropped[0]
    for a, b in zip(dropped[:-1], dropped[1:], strict=True):
        if b != a + 1:
            spans.append((start, a))
            start = b
    spans.append((start, dropped[-1]))
    text = ", ".join(f"{a}-{b}" if a != b else f"{a}" for a, b in spans)
    warnings.warn(
        f"{sequence.path}: frames {text} left out of the map: the odometry lost them and no "
        "loop closure joined them to the rest",
        stacklevel=2,
    )


def trajectory_path(map_path: Path) -> Path:
    """Where the mapping run's estimated poses are written: beside the map (TUM format)."""
    return map_path.with_name(f"{map_path.stem}_trajectory.txt")


def map_sequence(
    sequence_path: Path,
    output: Path,
    cfg: Config,
    poses_path: Path | str | None = None,
    progress: bool = True,
) -> SemanticMap:
    """Build and save the map of a sequence folder; returns it. ``poses_path``: a TUM file of
    the run's poses, ``"estimate"`` to estimate them even with ground truth, or None (ground
    truth, else estimated). Estimated poses are written beside the map as well
    (:func:`trajectory_path`)."""
    check_output_file(output)
    sequence = cfg.reader.open(sequence_path)
    estimate = poses_path == ESTIMATE
    poses = None
    if poses_path is not None and not estimate:
        poses = read_tum_trajectory(Path(poses_path))
    built = build_map(sequence, cfg, poses, progress, estimate)
    if len(built.map) == 0:
        covered = len(built.trajectory.t) / max(len(sequence), 1)
        why = f" (the poses cover {100 * covered:.0f} % of the frames)" if covered < 0.5 else ""
        raise InputError(sequence_path, f"no landmark was observed often enough to map{why}")
    built.map.save(output)
    if built.graph is not None:
        write_tum_trajectory(
            trajectory_path(output), built.trajectory, "estimated mapping poses, T_world_camera"
        )
        if cfg.output.record:
            try:
                record_mapping(recording_path(output), built, sequence)
            except InputError as exc:
                exc.add_note(f"the map and its poses are written ({output})")
                raise
    return built.map


def recording_path(map_path: Path) -> Path:
    """Where the recording of an estimated mapping run goes: beside the map (rerun, .rrd)."""
    return map_path.with_name(f"{map_path.stem}_mapping.rrd")


def record_mapping(path: Path, built: MappingResult, sequence: SequenceReader) -> None:
    """The estimated graph (keyframes, closures, landmarks with their ellipsoids), the map and
    the ground truth when there is one, as a rerun recording."""
    from fusion.recording import RunRecorder

    graph = built.graph
    assert graph is not None
    closures = [(c.earlier, c.later, c.accepted) for c in graph.closures]
    with RunRecorder(path, recording_name=f"{sequence.name} (mapping)", camera_view=False) as rec:
        rec.log_map(built.map)
        rec.log_mapping(
            graph.poses,
            graph.kept,
            closures,
            built.map.positions,
            built.map.covariances,
            [str(c) for c in built.map.classes],
        )
        if sequence.groundtruth is not None and built.ate_m is not None:
            T_gt, ok = sequence.groundtruth.interpolate(built.trajectory.t, 0.1)
            A = align_poses(built.trajectory.poses[ok], T_gt[ok])  # the truth in the map's frame
            truth = np.linalg.inv(A) @ T_gt[ok]
            rec.log_groundtruth(built.trajectory.t[ok], truth)


__all__ = [
    "ESTIMATE",
    "MappingResult",
    "build_map",
    "map_sequence",
    "recording_path",
    "trajectory_path",
]

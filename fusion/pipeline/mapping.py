"""``semfuse map``: a semantic map from a mapping run with known poses."""

from __future__ import annotations

from dataclasses import replace
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
from tqdm import tqdm

from fusion.config import Config
from fusion.pipeline.detectors import detector_for
from semantic.config import dump_yaml
from semantic.errors import InputError
from semantic.frontend.describe import DESCRIPTOR_BYTES
from semantic.frontend.icp import depth_to_cloud, fit_residual_model, make_target, voxel_downsample
from semantic.frontend.localizer import ObjectGraphBuilder, StageTimer
from semantic.io import SequenceReader, Trajectory, read_tum_trajectory
from semantic.io.output import check_output_file
from semantic.mapping.builder import MapBuilder
from semantic.mapping.semantic_map import SemanticMap
from semantic.progress import bar_disabled

_CHECK_VIEWS = 30  # mapping frames, not keyframes, that measure the clouds' residuals


def build_map(
    sequence: SequenceReader,
    cfg: Config,
    poses: Trajectory | None = None,
    progress: bool = True,
) -> SemanticMap:
    """Map from every frame with a pose: ``poses`` (interpolated to frame times) or the
    sequence's ground truth. Frames that do not become keyframes, spread over the run, then
    measure the residual a correct pose leaves against the keyframe clouds."""
    front = cfg.frontend
    if poses is not None:
        T_frames, valid = poses.interpolate(sequence.timestamps, cfg.reader.groundtruth_max_gap)
    elif sequence.groundtruth is not None:
        T_frames, valid = sequence.groundtruth.interpolate(
            sequence.timestamps, cfg.reader.groundtruth_max_gap
        )
    else:
        raise InputError(sequence.path, "no groundtruth.txt: give the mapping poses (--poses)")
    if not valid.any():
        raise InputError(sequence.path, "no frame has a pose to map from")
    detector = detector_for(sequence, front.detector)
    # Boxes cut by the image edge are kept (some objects are never seen whole) with a wider
    # lateral covariance; the duplicates they make of large objects are merged by extent.
    graphs = ObjectGraphBuilder(sequence.calibration, front, drop_truncated=False)
    builder = MapBuilder(cfg.mapping, graphs.similarity)
    timer = StageTimer()
    used = 0
    check_every = max(1, int(valid.sum()) // _CHECK_VIEWS)
    views: list[tuple[np.ndarray, np.ndarray]] = []  # (T_world_camera, camera points)
    for frame in tqdm(
        sequence, total=len(sequence), desc="map", unit="frame", disable=bar_disabled(progress)
    ):
        if not valid[frame.index]:
            continue
        T = T_frames[frame.index]
        graph = graphs.build(frame, detector.detect(frame.color, frame.timestamp), timer)
        cam = sequence.calibration.camera
        sides = np.maximum(
            (graph.boxes[:, 2] - graph.boxes[:, 0]) / cam.fx,
            (graph.boxes[:, 3] - graph.boxes[:, 1]) / cam.fy,
        )
        builder.add_observations(
            T,
            list(graph.classes),
            graph.scores,
            graph.positions,
            graph.covariances,
            graph.descriptors,
            extents=sides * graph.positions[:, 2],
        )
        keyframe = builder.wants_keyframe(T)
        if keyframe or used % check_every == 0:
            # Keyframe clouds finer than a frame's ICP source: built once, their surfaces set
            # ICP's accuracy. The views that measure the residual are sources like any other.
            stride = cfg.mapping.cloud_stride if keyframe else front.icp.pixel_stride
            cloud = depth_to_cloud(
                frame.depth, sequence.calibration.camera, stride, front.icp.max_depth
            )
            if keyframe:
                world = cloud @ T[:3, :3].T + T[:3, 3]
                builder.add_keyframe(T, voxel_downsample(world, front.icp.voxel_size))
            else:
                views.append((T, cloud))
        used += 1
    info = {
        "source": str(sequence.path),
        "created": datetime.now(UTC).isoformat(timespec="seconds"),
        "frames": used,
        "descriptor_kind": front.descriptors.kind,
        "settings": dump_yaml(cfg.mapping),
    }
    smap = builder.finish(info, DESCRIPTOR_BYTES[front.descriptors.kind])
    if len(smap.cloud_points) == 0:
        return smap
    target = make_target(smap.cloud_points, front.icp)
    model = fit_residual_model(target, views, sequence.calibration.depth_noise, front.icp)
    return replace(
        smap,
        residual_scale=model.depth_scale,
        residual_floor=model.target,
        residual_shared=model.shared,
    )


def map_sequence(
    sequence_path: Path,
    output: Path,
    cfg: Config,
    poses_path: Path | None = None,
    progress: bool = True,
) -> SemanticMap:
    """Build and save the map of a sequence folder; returns it."""
    check_output_file(output)
    sequence = cfg.reader.open(sequence_path)
    poses = read_tum_trajectory(poses_path) if poses_path is not None else None
    smap = build_map(sequence, cfg, poses, progress)
    if len(smap) == 0:
        raise InputError(sequence_path, "no landmark was observed often enough to map")
    smap.save(output)
    return smap


__all__ = ["build_map", "map_sequence"]

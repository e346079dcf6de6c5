"""``semfuse map``: a semantic map from a mapping run with known poses."""

from __future__ import annotations

from datetime import UTC, datetime
from pathlib import Path

import numpy as np
from tqdm import tqdm

from fusion.config import Config
from fusion.pipeline.detectors import detector_for
from semantic.config import dump_yaml
from semantic.describe import DESCRIPTOR_BYTES
from semantic.errors import InputError
from semantic.icp import depth_to_cloud, voxel_downsample
from semantic.io import SequenceReader, Trajectory, read_tum_trajectory
from semantic.localizer import ObjectGraphBuilder, StageTimer
from semantic.mapping import MapBuilder
from semantic.semantic_map import SemanticMap


def build_map(
    sequence: SequenceReader,
    cfg: Config,
    poses: Trajectory | None = None,
    progress: bool = True,
) -> SemanticMap:
    """Map from every frame with a pose: ``poses`` (interpolated to frame times) or the
    sequence's ground truth."""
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
    for frame in tqdm(
        sequence, total=len(sequence), desc="map", unit="frame", disable=not progress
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
        if builder.wants_keyframe(T):
            cloud = depth_to_cloud(
                frame.depth,
                sequence.calibration.camera,
                front.icp.pixel_stride,
                front.icp.max_depth,
            )
            world = cloud @ T[:3, :3].T + T[:3, 3]
            builder.add_keyframe(T, voxel_downsample(world, front.icp.voxel_size))
        used += 1
    info = {
        "source": str(sequence.path),
        "created": datetime.now(UTC).isoformat(timespec="seconds"),
        "frames": used,
        "descriptor_kind": front.descriptors.kind,
        "settings": dump_yaml(cfg.mapping),
    }
    return builder.finish(info, DESCRIPTOR_BYTES[front.descriptors.kind])


def map_sequence(
    sequence_path: Path,
    output: Path,
    cfg: Config,
    poses_path: Path | None = None,
    progress: bool = True,
) -> SemanticMap:
    """Build and save the map of a sequence folder; returns it."""
    sequence = cfg.reader.open(sequence_path)
    poses = read_tum_trajectory(poses_path) if poses_path is not None else None
    smap = build_map(sequence, cfg, poses, progress)
    if len(smap) == 0:
        raise InputError(sequence_path, "no landmark was observed often enough to map")
    output.parent.mkdir(parents=True, exist_ok=True)
    smap.save(output)
    return smap


__all__ = ["build_map", "map_sequence"]

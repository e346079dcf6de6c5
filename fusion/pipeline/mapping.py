"""``semfuse map``: a semantic map from a mapping run with known poses."""

from __future__ import annotations

from dataclasses import replace
from datetime import UTC, datetime
from itertools import pairwise
from pathlib import Path

import numpy as np
from tqdm import tqdm

from fusion.config import Config
from fusion.pipeline.detectors import detector_for
from semantic.config import dump_yaml
from semantic.errors import InputError
from semantic.frontend.describe import DESCRIPTOR_BYTES
from semantic.frontend.icp import (
    FitView,
    IcpConfig,
    depth_to_cloud,
    fit_residual_model,
    make_target,
    voxel_downsample,
)
from semantic.frontend.localizer import ObjectGraphBuilder, StageTimer
from semantic.frontend.residual import SourceSampling
from semantic.io import SequenceReader, Trajectory, read_tum_trajectory
from semantic.io.output import check_output_file
from semantic.mapping.builder import MapBuilder
from semantic.mapping.semantic_map import SemanticMap
from semantic.progress import bar_disabled

_CHECK_VIEWS = 30  # mapping frames, not keyframes, that measure the clouds' residuals
# The run is cut into this many blocks of time, alternately in two folds; a view from the
# middle half of a block is measured against the clouds of the other fold's keyframes only,
# at least a quarter block away in time: other viewpoints than its own, as in flight.
_FIT_BLOCKS = 6


def build_map(
    sequence: SequenceReader,
    cfg: Config,
    poses: Trajectory | None = None,
    progress: bool = True,
) -> SemanticMap:
    """Map from every frame with a pose: ``poses`` (interpolated to frame times) or the
    sequence's ground truth. Frames that do not become keyframes, spread over the run, then
    measure the residual a correct pose leaves against the clouds of keyframes seen from
    elsewhere (:func:`held_out_views`)."""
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
    check_every = max(1, int(valid.sum()) // (2 * _CHECK_VIEWS))  # half are held out
    views: list[tuple[float, np.ndarray, np.ndarray]] = []  # (t, T_world_camera, points)
    keyframe_times: list[float] = []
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
                keyframe_times.append(frame.timestamp)
            else:
                views.append((frame.timestamp, T, cloud))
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
    fit_views, held_out = held_out_views(smap, keyframe_times, views, front.icp)
    cal = sequence.calibration
    sampling = SourceSampling.of(cal.camera, front.icp.pixel_stride, front.icp.voxel_size)
    fit = fit_residual_model(fit_views, cal.depth_noise, sampling, front.icp)
    if not fit.pairs and held_out:  # the other fold never saw what the views see
        fit_views, held_out = held_out_views(smap, keyframe_times, views, front.icp, folds=False)
        fit = fit_residual_model(fit_views, cal.depth_noise, sampling, front.icp)
    smap.info["residual_fit"] = {
        "views": fit.views,
        "pairs": fit.pairs,
        "held_out": held_out,
        "depth_noise": [cal.depth_noise.base, cal.depth_noise.quadratic],
        "focal_px": sampling.focal,
        "pixel_stride": sampling.stride,
        "voxel_size": sampling.voxel,
    }
    return replace(
        smap,
        residual_scale=fit.model.depth_scale,
        residual_floor=fit.model.target,
        residual_shared=fit.model.shared,
    )


def held_out_views(
    smap: SemanticMap,
    keyframe_times: list[float],
    views: list[tuple[float, np.ndarray, np.ndarray]],
    cfg: IcpConfig,
    folds: bool = True,
) -> tuple[list[FitView], bool]:
    """The residual fit's views (time, T_world_camera, camera points), each with the target it
    is measured against, and whether those are held out. With ``folds``, the run is cut into
    ``_FIT_BLOCKS`` blocks of time, alternately in two folds, and a view from the middle half of
    a block is paired with the other fold's keyframe clouds (a fold with too small a cloud
    gives none); without, every view is paired with all of them."""
    clouds = [smap.cloud_points[a:b] for a, b in pairwise(smap.cloud_offsets)]
    if not folds:
        target = make_target(smap.cloud_points, cfg)
        return [FitView(target, T, p) for _, T, p in views], False
    t = np.array(keyframe_times + [v[0] for v in views])
    start, length = float(t.min()), max(float(np.ptp(t)), 1e-9) / _FIT_BLOCKS

    def block(time: float) -> tuple[int, float]:
        position = (time - start) / length
        k = min(int(position), _FIT_BLOCKS - 1)
        return k, position - k

    targets = []
    for fold in (0, 1):
        points = [
            c for c, tk in zip(clouds, keyframe_times, strict=True) if block(tk)[0] % 2 == fold
        ]
        try:
            targets.append(make_target(np.concatenate(points), cfg) if points else None)
        except ValueError:  # fewer voxels than a target needs
            targets.append(None)
    out = []
    for time, T, points in views:
        k, phase = block(time)
        target = targets[1 - k % 2]
        if target is not None and 0.25 <= phase <= 0.75:
            out.append(FitView(target, T, points))
    return out, True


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

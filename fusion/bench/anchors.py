"""Open3D's RGB-D mapping as the yardstick of semfuse's: its RGB-D odometry (hybrid
photometric and geometric term) chained frame to frame, and its pose graph with loop closures
between keyframes optimised by ``registration.global_optimization``, as its reconstruction
system builds fragments. Open3D's odometry takes no lens distortion: as it is, as a user gets
it."""

from __future__ import annotations

import cv2
import numpy as np

from semantic.geometry import rotation_angle
from semantic.io import SequenceReader, Trajectory
from semantic.open3d_quiet import o3d

MAX_DEPTH = 4.0  # m, as semfuse's ICP
KEYFRAME_EVERY = 5  # frames (Open3D's reconstruction system's n_keyframes_per_n_frame)
CLOSURE_RADIUS, CLOSURE_ANGLE_DEG, CLOSURES_PER_KEYFRAME = 1.0, 35.0, 2


def _rgbd(color: np.ndarray, depth: np.ndarray) -> o3d.geometry.RGBDImage:
    rgb = cv2.cvtColor(color, cv2.COLOR_BGR2RGB)
    return o3d.geometry.RGBDImage.create_from_color_and_depth(
        o3d.geometry.Image(np.ascontiguousarray(rgb)),
        o3d.geometry.Image(np.ascontiguousarray(depth.astype(np.float32))),
        depth_scale=1.0,
        depth_trunc=MAX_DEPTH,
        convert_rgb_to_intensity=True,
    )


def _intrinsic(sequence: SequenceReader) -> o3d.camera.PinholeCameraIntrinsic:
    c = sequence.calibration.camera
    return o3d.camera.PinholeCameraIntrinsic(c.width, c.height, c.fx, c.fy, c.cx, c.cy)


def _odometry(
    source: o3d.geometry.RGBDImage,
    target: o3d.geometry.RGBDImage,
    intrinsic: o3d.camera.PinholeCameraIntrinsic,
    init: np.ndarray,
) -> tuple[bool, np.ndarray, np.ndarray]:
    """(success, T_target_source (4, 4), information (6, 6)) of Open3D's RGB-D odometry."""
    option = o3d.pipelines.odometry.OdometryOption()
    jacobian = o3d.pipelines.odometry.RGBDOdometryJacobianFromHybridTerm()
    ok, T, info = o3d.pipelines.odometry.compute_rgbd_odometry(
        source, target, intrinsic, init, jacobian, option
    )
    return bool(ok), np.asarray(T), np.asarray(info)


def open3d_mapping(sequence: SequenceReader) -> tuple[Trajectory, Trajectory]:
    """The run's camera poses (T_world_camera, first frame the world) by Open3D's chained
    RGB-D odometry, and by its pose graph of those and loop closures between keyframes near
    one another (RGB-D odometry from the chain's estimate), globally optimised."""
    intrinsic = _intrinsic(sequence)
    times, chain = [], [np.eye(4)]
    images: list[o3d.geometry.RGBDImage] = []
    graph = o3d.pipelines.registration.PoseGraph()
    graph.nodes.append(o3d.pipelines.registration.PoseGraphNode(np.eye(4)))
    previous = None
    for frame in sequence:
        image = _rgbd(frame.color, frame.depth)
        times.append(frame.timestamp)
        if previous is not None:
            ok, T_prev_from_cur, info = _odometry(image, previous, intrinsic, np.eye(4))
            if not ok:  # Open3D gives up: hold the pose, as its pipeline does with identity
                T_prev_from_cur, info = np.eye(4), np.eye(6)
            chain.append(chain[-1] @ T_prev_from_cur)
            graph.nodes.append(o3d.pipelines.registration.PoseGraphNode(chain[-1]))
            n = len(chain) - 1
            graph.edges.append(
                o3d.pipelines.registration.PoseGraphEdge(
                    n, n - 1, T_prev_from_cur, info, uncertain=False
                )
            )
        images.append(image if len(images) % KEYFRAME_EVERY == 0 else None)
        previous = image
    odometry = Trajectory(np.array(times), np.array(chain))
    _close_loops(graph, images, chain, intrinsic)
    option = o3d.pipelines.registration.GlobalOptimizationOption(
        max_correspondence_distance=0.03, edge_prune_threshold=0.25, reference_node=0
    )
    o3d.pipelines.registration.global_optimization(
        graph,
        o3d.pipelines.registration.GlobalOptimizationLevenbergMarquardt(),
        o3d.pipelines.registration.GlobalOptimizationConvergenceCriteria(),
        option,
    )
    optimised = np.array([np.asarray(node.pose) for node in graph.nodes])
    return odometry, Trajectory(np.array(times), optimised)


def _close_loops(
    graph: o3d.pipelines.registration.PoseGraph,
    images: list[o3d.geometry.RGBDImage | None],
    chain: list[np.ndarray],
    intrinsic: o3d.camera.PinholeCameraIntrinsic,
) -> None:
    """Uncertain edges between keyframes (every ``KEYFRAME_EVERY``-th frame) the chain puts
    within ``CLOSURE_RADIUS`` and ``CLOSURE_ANGLE_DEG``, not neighbours, nearest first."""
    keys = [k for k, image in enumerate(images) if image is not None]
    for i, a in enumerate(keys):
        options = []
        for b in keys[: max(i - 1, 0)]:
            moved = np.linalg.norm(chain[a][:3, 3] - chain[b][:3, 3])
            turned = np.rad2deg(rotation_angle(chain[a][:3, :3].T @ chain[b][:3, :3]))
            if moved <= CLOSURE_RADIUS and turned <= CLOSURE_ANGLE_DEG:
                options.append((moved, b))
        for _, b in sorted(options)[:CLOSURES_PER_KEYFRAME]:
            init = np.linalg.inv(chain[b]) @ chain[a]  # T_b_a, the source a into b
            ok, T, info = _odometry(images[a], images[b], intrinsic, init)
            if ok:
                graph.edges.append(
                    o3d.pipelines.registration.PoseGraphEdge(a, b, T, info, uncertain=True)
                )

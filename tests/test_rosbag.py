"""ROS 2 bags: a simulated sequence written with rosbags' writer reads back equal (sqlite3 and
mcap, raw and compressed images); convert, export and run on a bag; bad bags give one clear
error naming the bag and the topic or config key."""

from __future__ import annotations

import dataclasses
import json
import shutil
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import gtsam
import numpy as np
import pytest
from conftest import Office, simulated
from rosbags.highlevel import AnyReader
from rosbags.rosbag1 import Reader as Ros1Reader
from rosbags.rosbag2 import Writer
from scipy.spatial.transform import Rotation
from typer.testing import CliRunner

from fusion.cli import app
from fusion.convert import convert_bag
from fusion.pipeline.results import read_result
from semantic.errors import InputError
from semantic.io import BagTopics, Trajectory, TumSequence, open_sequence
from semantic.io.rosbag import RosbagSequence, humble_typestore, list_topics
from semantic.io.rosbag.bag import open_bag
from semantic.io.rosbag_config import RosFrames
from semantic.io.rosbag_writer import (
    BodyOdometry,
    body_covariance,
    ros_pose_covariance,
    write_pose_bag,
    write_sequence_bag,
)
from semantic.types import Calibration, Frame

runner = CliRunner()

# storage, colour encoding, depth encoding
BAGS = [
    ("sqlite3", "bgr8", "16UC1"),
    ("mcap", "rgb8", "32FC1"),
    ("mcap", "jpeg", "compressedDepth"),
    ("sqlite3", "png", "mono16"),
]


@pytest.fixture(scope="module")
def source(tmp_path_factory) -> TumSequence:
    """A 3 s simulated flight at 10 Hz (31 frames), half-size images."""
    folder = simulated(tmp_path_factory.mktemp("sim"), "office", "flight", 3.0, 10.0, seed=5)
    return TumSequence(folder)


@pytest.fixture(scope="module", params=BAGS, ids=["-".join(b) for b in BAGS])
def bag(request, source: TumSequence, tmp_path_factory) -> tuple[Path, str]:
    storage, color, depth = request.param
    out = tmp_path_factory.mktemp("bags") / f"flight_{storage}_{color}_{depth}"
    return write_sequence_bag(source, out, storage, color, depth), depth


@pytest.fixture(scope="module")
def plain_bag(source: TumSequence, tmp_path_factory) -> Path:
    """sqlite3, bgr8, 16UC1: the bag the error tests edit."""
    return write_sequence_bag(source, tmp_path_factory.mktemp("plain") / "flight", "sqlite3")


def _rewrite(src: Path, dst: Path, edit: Callable[[str, Any], Iterable[tuple[str, Any]]]) -> Path:
    """Copy a bag message by message; ``edit(topic, msg)`` gives the (topic, msg) to write."""
    with AnyReader([src]) as reader, Writer(dst, version=9) as writer:
        store = humble_typestore()
        connections: dict[tuple[str, str], Any] = {}
        for conn, ns, raw in reader.messages():
            for topic, msg in edit(conn.topic, reader.deserialize(raw, conn.msgtype)):
                key = (topic, msg.__msgtype__)
                if key not in connections:
                    connections[key] = writer.add_connection(topic, key[1], typestore=store)
                writer.write(connections[key], ns, store.serialize_cdr(msg, key[1]))
    return dst


def _same_calibration(a: Calibration, b: Calibration) -> None:
    """Intrinsics and mounts equal (depth units aside: a bag's 16-bit depth is in mm)."""
    for name in ("width", "height", "fx", "fy", "cx", "cy", "distortion"):
        assert getattr(a.camera, name) == getattr(b.camera, name), name
    np.testing.assert_allclose(a.T_body_camera, b.T_body_camera, atol=1e-12)
    np.testing.assert_allclose(
        a.rangefinder.T_body_rangefinder, b.rangefinder.T_body_rangefinder, atol=1e-12
    )
    assert (a.rangefinder.min_range, a.rangefinder.max_range) == (
        b.rangefinder.min_range,
        b.rangefinder.max_range,
    )


def _same_frame(a: Frame, b: Frame, depth_atol: float, color_exact: bool) -> None:
    assert (a.index, a.timestamp, a.depth_timestamp) == (b.index, b.timestamp, b.depth_timestamp)
    assert a.color.shape == b.color.shape and a.color.dtype == b.color.dtype
    if color_exact:
        np.testing.assert_array_equal(a.color, b.color)
    else:  # JPEG of a JPEG
        assert np.abs(a.color.astype(int) - b.color).mean() < 3.0
    assert a.depth.dtype == np.float32
    np.testing.assert_allclose(a.depth, b.depth, rtol=0, atol=depth_atol)
    np.testing.assert_array_equal(a.depth > 0, b.depth > 0)
    np.testing.assert_array_equal(a.imu.t, b.imu.t)
    np.testing.assert_array_equal(a.imu.gyro, b.imu.gyro)
    np.testing.assert_array_equal(a.imu.accel, b.imu.accel)
    np.testing.assert_array_equal(a.ranges.t, b.ranges.t)
    np.testing.assert_allclose(a.ranges.range, b.ranges.range, atol=1e-6)
    np.testing.assert_allclose(a.groundtruth, b.groundtruth, atol=1e-8)
    assert [d.class_name for d in a.detections] == [d.class_name for d in b.detections]
    assert [d.score for d in a.detections] == [d.score for d in b.detections]
    for da, db in zip(a.detections, b.detections, strict=True):
        np.testing.assert_allclose(da.box, db.box, atol=1e-9)


# -- round trips -----------------------------------------------------------------------------


def test_bag_reads_back_as_the_sequence(bag: tuple[Path, str], source: TumSequence):
    path, depth_encoding = bag
    seq = open_sequence(path)
    assert isinstance(seq, RosbagSequence) and seq.name == path.name
    assert len(seq) == len(source) == 31
    np.testing.assert_array_equal(seq.timestamps, source.timestamps)
    depth_16bit = depth_encoding != "32FC1"
    _same_calibration(source.calibration, seq.calibration)
    # 16-bit depth is in mm (REP 118); float depth keeps the source's PNG units exactly
    assert seq.calibration.camera.depth_scale == (1000.0 if depth_16bit else 5000.0)
    assert seq.calibration.imu == source.calibration.imu
    np.testing.assert_array_equal(seq.imu.t, source.imu.t)
    np.testing.assert_array_equal(seq.imu.gyro, source.imu.gyro)
    np.testing.assert_array_equal(seq.ranges.t, source.ranges.t)
    np.testing.assert_array_equal(seq.ranges.range, source.ranges.range)
    np.testing.assert_array_equal(seq.groundtruth.t, source.groundtruth.t)
    np.testing.assert_allclose(seq.groundtruth.poses, source.groundtruth.poses, atol=1e-9)
    np.testing.assert_array_equal(seq.groundtruth_at_frames[1], source.groundtruth_at_frames[1])
    assert seq.accel is None and source.accel is None
    exact = "jpeg" not in path.name
    for a, b in zip(source, seq, strict=True):
        _same_frame(a, b, 0.5e-3 + 1e-6 if depth_16bit else 0.0, exact)


def test_ros1_bag_reads_back_frame_for_frame(source: TumSequence, tmp_path: Path):
    """A flight written as a ROS 1 bag (Noetic types, in a folder of its own) reads back as
    the sequence, from the folder or the .bag file; calibration from CameraInfo as well."""
    out = write_sequence_bag(source, tmp_path / "flight_ros1", "ros1")
    (bag_file,) = out.glob("*.bag")
    with Ros1Reader(bag_file) as raw:  # a genuine ROS 1 bag, Noetic's types
        types = {c.topic: c.msgtype for c in raw.connections}
    assert types["/camera/color/camera_info"] == "sensor_msgs/msg/CameraInfo"
    assert "/detections" not in types  # ROS 1's vision_msgs name classes by number
    for path in (out, bag_file):
        seq = open_sequence(path)
        assert isinstance(seq, RosbagSequence) and len(seq) == len(source) == 31
        _same_calibration(source.calibration, seq.calibration)
        np.testing.assert_allclose(seq.groundtruth.poses, source.groundtruth.poses, atol=1e-9)
        for a, b in zip(source, seq, strict=True):
            assert b.detections is None
            _same_frame(
                dataclasses.replace(a, detections=[]),
                dataclasses.replace(b, detections=[]),
                0.5e-3 + 1e-6,
                True,
            )
    with pytest.raises(InputError, match="folder exists"):
        write_sequence_bag(source, out, "ros1")
    bare = tmp_path / "bare.bag"
    shutil.copy(bag_file, bare)  # no calibration.yaml beside it: CameraInfo's D, K
    seq = open_sequence(bare)
    assert any("no IMU noise model" in n for n in seq.notes)
    for name in ("width", "height", "fx", "fy", "cx", "cy", "distortion"):
        assert getattr(seq.calibration.camera, name) == getattr(source.calibration.camera, name)


def test_frame_by_index_matches_iteration(plain_bag: Path):
    seq = RosbagSequence(plain_bag)
    frames = list(seq)
    for k in (0, 7, -1):
        _same_frame(frames[k], seq.frame(k), 0.0, True)
    with pytest.raises(IndexError):
        seq.frame(len(seq))


def test_calibration_from_messages_and_tf_static(plain_bag: Path, source, tmp_path: Path):
    bare = Path(shutil.copytree(plain_bag, tmp_path / "bare"))
    (bare / "calibration.yaml").unlink()
    seq = RosbagSequence(bare)
    _same_calibration(source.calibration, seq.calibration)
    assert seq.calibration.camera.depth_scale == 1000.0 and seq.calibration.imu is None
    assert any("no IMU noise model" in n for n in seq.notes)
    # the body pose in the bag becomes the camera's through T_body_camera
    np.testing.assert_allclose(seq.groundtruth.poses, source.groundtruth.poses, atol=1e-9)

    no_tf = _rewrite(bare, tmp_path / "no_tf", lambda t, m: [] if t == "/tf_static" else [(t, m)])
    seq = RosbagSequence(no_tf)
    np.testing.assert_array_equal(seq.calibration.T_body_camera, np.eye(4))
    assert any(n.startswith("T_body_camera = identity") for n in seq.notes)
    assert any(n.startswith("T_body_rangefinder = identity") for n in seq.notes)


def _as_tf(store: Any, topic: str, msg: Any) -> list[tuple[str, Any]]:
    if topic != "/groundtruth/pose":
        return [(topic, msg)]
    T = store.types
    p, q = msg.pose.position, msg.pose.orientation
    transform = T["geometry_msgs/msg/TransformStamped"](
        header=msg.header,
        child_frame_id="base_link",
        transform=T["geometry_msgs/msg/Transform"](
            translation=T["geometry_msgs/msg/Vector3"](x=p.x, y=p.y, z=p.z), rotation=q
        ),
    )
    return [("/tf", T["tf2_msgs/msg/TFMessage"](transforms=[transform]))]


def _as_odometry(store: Any, topic: str, msg: Any) -> list[tuple[str, Any]]:
    if topic != "/groundtruth/pose":
        return [(topic, msg)]
    T = store.types
    zero = T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
    odom = T["nav_msgs/msg/Odometry"](
        header=msg.header,
        child_frame_id="base_link",
        pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=msg.pose, covariance=np.zeros(36)),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](
            twist=T["geometry_msgs/msg/Twist"](linear=zero, angular=zero), covariance=np.zeros(36)
        ),
    )
    return [("/odom", odom)]


@pytest.mark.parametrize(
    ("convert", "topics"), [(_as_tf, BagTopics(groundtruth="/tf")), (_as_odometry, None)]
)
def test_groundtruth_from_tf_and_odometry(plain_bag, source, tmp_path, convert, topics):
    store = humble_typestore()
    edited = _rewrite(plain_bag, tmp_path / "gt", lambda t, m: convert(store, t, m))
    shutil.copy(plain_bag / "calibration.yaml", edited)
    seq = RosbagSequence(edited, topics=topics)
    np.testing.assert_allclose(seq.groundtruth.poses, source.groundtruth.poses, atol=1e-9)


def test_convert_round_trip(plain_bag: Path, tmp_path: Path):
    bag_seq = RosbagSequence(plain_bag)
    folder = convert_bag(plain_bag, tmp_path / "converted")
    seq = TumSequence(folder)
    assert seq.calibration.camera.depth_scale == 1000.0
    for a, b in zip(bag_seq, seq, strict=True):
        _same_frame(a, b, 0.0, True)
    with pytest.raises(InputError, match="exists and is not empty"):
        convert_bag(plain_bag, folder)


def test_ros_covariance_is_a_world_frame_perturbation():
    rng = np.random.default_rng(0)
    T = gtsam.Pose3(gtsam.Rot3.RzRyRx(0.3, -0.5, 1.2), np.array([1.0, -2.0, 0.5]))
    for _ in range(5):
        xi = rng.normal(size=6) * 1e-7  # GTSAM order: rotation, translation; T Exp(xi)
        moved = T.compose(gtsam.Pose3.Expmap(xi))
        dp = moved.translation() - T.translation()
        dtheta = Rotation.from_matrix(moved.rotation().matrix() @ T.rotation().matrix().T)
        delta = np.concatenate([dp, dtheta.as_rotvec()])  # ROS order, parent frame
        ros = ros_pose_covariance(T.matrix(), np.outer(xi, xi))
        np.testing.assert_allclose(ros, np.outer(delta, delta), atol=1e-20)


def test_body_covariance_is_the_body_perturbation():
    rng = np.random.default_rng(1)
    T_wc = gtsam.Pose3(gtsam.Rot3.RzRyRx(0.2, 0.4, -1.0), np.array([0.5, 1.0, 1.5]))
    T_bc = gtsam.Pose3(gtsam.Rot3.RzRyRx(-1.57, 0.0, -1.57), np.array([0.1, 0.02, -0.05]))
    for _ in range(5):
        xi = rng.normal(size=6) * 1e-7  # the camera's right perturbation
        moved_body = T_wc.compose(gtsam.Pose3.Expmap(xi)).compose(T_bc.inverse())
        xi_body = gtsam.Pose3.Logmap(T_wc.compose(T_bc.inverse()).between(moved_body))
        body = body_covariance(T_bc.matrix(), np.outer(xi, xi))
        np.testing.assert_allclose(body, np.outer(xi_body, xi_body), atol=1e-20)


@pytest.mark.parametrize("storage", ["mcap", "ros1"])
def test_rep105_tree_and_odometry(tmp_path: Path, storage: str):
    """map -> odom -> base_link -> camera: static map -> odom and mount, odom -> base_link
    per pose on /tf, nav_msgs/Odometry of the body with its covariance; names as configured."""
    n = 5
    t = 100.0 + 0.1 * np.arange(n)
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, 0, 3] = np.arange(n)
    covariance = np.tile(np.diag([1e-4, 2e-4, 3e-4, 1e-2, 2e-2, 3e-2]), (n, 1, 1))
    mount = np.eye(4)
    mount[:3, 3] = [0.1, 0.0, -0.05]
    frames = RosFrames(map="world_map", odom="odom_frame", base_link="body", camera="cam")
    odometry = BodyOdometry(Trajectory(t, poses), covariance, mount)
    out = write_pose_bag(tmp_path / "rep105", Trajectory(t, poses), [], storage, frames, odometry)
    messages: dict[str, list] = {}
    with open_bag(out) as reader:  # a ROS 2 folder, or a folder holding the ROS 1 .bag
        for conn, _, raw in reader.messages():
            messages.setdefault(conn.topic, []).append(reader.deserialize(raw, conn.msgtype))
    (static,) = messages["/tf_static"]
    links = {(x.header.frame_id, x.child_frame_id): x.transform for x in static.transforms}
    assert set(links) == {("world_map", "odom_frame"), ("body", "cam")}
    assert links[("body", "cam")].translation.x == pytest.approx(0.1)
    tf = [x for msg in messages["/tf"] for x in msg.transforms]
    assert [(x.header.frame_id, x.child_frame_id) for x in tf] == [("odom_frame", "body")] * n
    assert [x.transform.translation.x for x in tf] == list(range(n))
    odom = messages["/odometry/filtered"]
    assert [(o.header.frame_id, o.child_frame_id) for o in odom] == [("odom_frame", "body")] * n
    expected = ros_pose_covariance(poses[2], covariance[2])
    np.testing.assert_allclose(odom[2].pose.covariance.reshape(6, 6), expected)
    assert odom[2].twist.covariance[0] == -1.0  # the twist is unknown
    (path,) = messages["/semfuse/path"]
    assert path.header.frame_id == "world_map"


# -- the command line ----------------------------------------------------------------------


def test_cli_info_convert_export(plain_bag: Path, source: TumSequence, tmp_path: Path):
    result = runner.invoke(app, ["info", str(plain_bag)])
    assert result.exit_code == 0, result.output
    for text in (
        "31 colour/depth pairs at 10.0 Hz",
        "depth scale 1000/m",
        "/camera/color/image_raw",
        "-> color",
        "sensor_msgs/msg/Imu",
        "200.0 Hz  -> imu",
        "-> groundtruth",
        "-> detections",
    ):
        assert text in result.output, text
    out = tmp_path / "seq"
    result = runner.invoke(app, ["convert", str(plain_bag), "-o", str(out)])
    assert result.exit_code == 0, result.output
    assert len(TumSequence(out)) == 31
    exported = tmp_path / "again"
    args = ["export", str(source.path), "-o", str(exported), "--storage", "mcap"]
    result = runner.invoke(app, [*args, "--image-encoding", "png"])
    assert result.exit_code == 0, result.output
    assert len(open_sequence(exported)) == 31
    (mcap,) = exported.glob("*.mcap")  # the storage file alone, calibration.yaml beside it
    single = open_sequence(mcap)
    assert isinstance(single, RosbagSequence) and len(single) == 31
    assert single.calibration.imu == source.calibration.imu
    result = runner.invoke(
        app, ["export", str(source.path), "-o", str(tmp_path / "x"), "--storage", "zip"]
    )
    assert result.exit_code == 2 and "sqlite3, mcap, ros1" in result.output


@pytest.mark.slow
def test_run_on_a_bag_then_export_the_result(office: Office, tmp_path: Path):
    source = TumSequence(office.flight)
    bag = write_sequence_bag(source, tmp_path / "office_bag", "mcap")
    results = tmp_path / "results"
    args = ["run", str(bag), "--map", str(office.map), "-o", str(results)]
    result = runner.invoke(app, [*args, "--set", "output.record=false"])
    assert result.exit_code == 0, result.output
    run = read_result((results / "latest").resolve())
    assert run.folder.name.startswith("office_bag_")
    metrics = json.loads((run.folder / "metrics.json").read_text())
    assert metrics["fused"]["frames_with_estimate"] >= 0.8 * len(source)
    assert metrics["fused"]["position_rmse_m"] < 0.05

    out = tmp_path / "result_bag"
    result = runner.invoke(app, ["export", str(run.folder), "-o", str(out), "--storage", "mcap"])
    assert result.exit_code == 0, result.output
    messages: dict[str, list] = {}
    with AnyReader([out]) as reader:
        for conn, _, raw in reader.messages():
            messages.setdefault(conn.topic, []).append(reader.deserialize(raw, conn.msgtype))
    (path,) = messages["/semfuse/path"]
    assert len(path.poses) == len(run.trajectory) and path.header.frame_id == "map"
    poses = messages["/semfuse/pose"]
    assert len(poses) == len(run.fused.t)
    k = len(poses) // 2
    expected = ros_pose_covariance(run.fused.poses[k], run.fused.covariance[k])
    np.testing.assert_allclose(poses[k].pose.covariance.reshape(6, 6), expected, rtol=1e-12)
    p = poses[k].pose.pose.position
    np.testing.assert_allclose([p.x, p.y, p.z], run.fused.poses[k][:3, 3])
    accepted = int(run.fixes.accepted.sum())
    assert len(messages["/semfuse/fixes"]) == accepted
    assert len(messages.get("/semfuse/fixes_rejected", [])) == len(run.fixes.t) - accepted

    # ROS 1, REP 105: the body placed by the sequence's camera mount
    out = tmp_path / "result_ros1"
    args = ["export", str(run.folder), "-o", str(out), "--storage", "ros1", "--sequence", str(bag)]
    result = runner.invoke(app, [*args, "--set", "output.frames.odom=odom_1"])
    assert result.exit_code == 0, result.output
    with open_bag(out) as reader:
        odometry = [
            reader.deserialize(raw, conn.msgtype)
            for conn, _, raw in reader.messages()
            if conn.topic == "/odometry/filtered"
        ]
    assert len(odometry) == len(run.fused.t)
    assert (odometry[k].header.frame_id, odometry[k].child_frame_id) == ("odom_1", "base_link")
    T_body = run.fused.poses[k] @ np.linalg.inv(source.calibration.T_body_camera)
    p = odometry[k].pose.pose.position
    np.testing.assert_allclose([p.x, p.y, p.z], T_body[:3, 3], atol=1e-9)


# -- bad bags ------------------------------------------------------------------------------


def _error(path: Path, topics: BagTopics | None = None) -> str:
    with pytest.raises(InputError) as info:
        RosbagSequence(path, topics=topics)
    message = str(info.value)
    assert "\n" not in message and message.startswith(str(path))
    return message


def test_missing_topics(plain_bag: Path, tmp_path: Path):
    depth = "/camera/aligned_depth_to_color/image_raw"
    no_depth = _rewrite(
        plain_bag, tmp_path / "no_depth", lambda t, m: [] if t == depth else [(t, m)]
    )
    message = _error(no_depth)
    assert "no depth image topic" in message and "reader.bag.depth" in message
    message = _error(plain_bag, BagTopics(imu="/imu/nope"))
    assert (
        "topic /imu/nope (reader.bag.imu) is not in the bag" in message and "/imu/data" in message
    )
    message = _error(plain_bag, BagTopics(imu="/rangefinder/range"))
    assert "(reader.bag.imu) is sensor_msgs/msg/Range" in message


def test_two_candidate_topics(plain_bag: Path, tmp_path: Path):
    color, info = "/camera/color/image_raw", "/camera/color/camera_info"
    copies = {color: "/camera2/color/image_raw", info: "/camera/depth/camera_info"}
    twice = _rewrite(
        plain_bag,
        tmp_path / "twice",
        lambda t, m: [(t, m), (copies[t], m)] if t in copies else [(t, m)],
    )
    message = _error(twice)
    assert f"2 topics could be the colour image: {color}, /camera2/color/image_raw" in message
    assert f"--set reader.bag.color={color}" in message
    # naming the colour topic resolves it, and picks the camera_info beside it
    seq = RosbagSequence(twice, topics=BagTopics(color=color))
    assert len(seq) == 31 and seq.topics["camera_info"] == info
    roles = {t.name: t.role for t in list_topics(twice)}
    assert roles[color] is None and roles["/camera/aligned_depth_to_color/image_raw"] == "depth"


def test_unknown_encoding(plain_bag: Path, tmp_path: Path):
    def yuv(topic: str, msg: Any) -> list[tuple[str, Any]]:
        if topic == "/camera/color/image_raw":
            msg = dataclasses.replace(msg, encoding="yuv422")
        return [(topic, msg)]

    message = _error(_rewrite(plain_bag, tmp_path / "yuv", yuv))
    assert "topic /camera/color/image_raw (reader.bag.color)" in message
    assert "encoding 'yuv422' is not supported (color: bgr8, rgb8" in message


def _frame_error(path: Path) -> str:
    """The error of reading the bag's frames (opening it is fine)."""
    seq = RosbagSequence(path)
    with pytest.raises(InputError) as info:
        list(seq)
    return str(info.value)


def test_image_sizes_and_detection_stamps(plain_bag: Path, tmp_path: Path):
    color, depth = "/camera/color/image_raw", "/camera/aligned_depth_to_color/image_raw"
    seq = RosbagSequence(plain_bag)
    t0, (h, w) = seq.timestamps[0], seq.frame(0).depth.shape

    def half_depth(topic: str, msg: Any) -> list[tuple[str, Any]]:
        if topic == depth:
            rows = msg.height // 2
            msg = dataclasses.replace(msg, height=rows, data=msg.data[: rows * msg.step])
        return [(topic, msg)]

    message = _frame_error(_rewrite(plain_bag, tmp_path / "half", half_depth))
    assert message == (
        f"{tmp_path / 'half'}: depth image {t0:.9f} on {depth} is {w}x{h // 2}, "
        f"the colour image {t0:.9f} on {color} is {w}x{h}"
    )

    def wider_info(topic: str, msg: Any) -> list[tuple[str, Any]]:
        if topic == "/camera/color/camera_info":
            msg = dataclasses.replace(msg, width=msg.width + 2)
        return [(topic, msg)]

    message = _frame_error(_rewrite(plain_bag, tmp_path / "wider", wider_info))
    assert message.endswith(
        f"calibration ({w + 2}x{h}) is {w + 2}x{h}, the colour image {t0:.9f} on {color} is {w}x{h}"
    )

    def late(topic: str, msg: Any) -> list[tuple[str, Any]]:
        if topic == "/detections":
            stamp = dataclasses.replace(msg.header.stamp, nanosec=msg.header.stamp.nanosec + 5000)
            msg = dataclasses.replace(msg, header=dataclasses.replace(msg.header, stamp=stamp))
        return [(topic, msg)]

    message = _error(_rewrite(plain_bag, tmp_path / "late", late))
    assert "topic /detections (reader.bag.detections): stamp " in message
    assert message.endswith(" is no colour image's")


def test_corrupt_or_absent_metadata(plain_bag: Path, tmp_path: Path):
    broken = Path(shutil.copytree(plain_bag, tmp_path / "broken"))
    (broken / "metadata.yaml").write_text("rosbag2_bagfile_information: [unclosed\n")
    assert "not a readable ROS 2 bag" in _error(broken)
    (broken / "metadata.yaml").unlink()
    message = _error(broken)
    assert "metadata.yaml: not found" in message and "ros2 bag reindex" in message
    (db3,) = broken.glob("*.db3")
    db3.write_bytes(b"not a database" * 100)
    assert "not a readable ROS 2 bag" in _error(db3)
    assert _error(tmp_path / "nothing.mcap").endswith("bag not found")


def test_bad_bag_is_one_line_on_the_command_line(plain_bag: Path, tmp_path: Path):
    result = runner.invoke(app, ["info", str(plain_bag), "--set", "reader.bag.color=/nope"])
    assert result.exit_code == 1
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "reader.bag.color" in lines[0]


@pytest.mark.parametrize("storage", ["sqlite3", "ros1"])
def test_an_export_cut_short_leaves_no_bag(
    source: TumSequence, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, storage: str
):
    """Ctrl-C mid-export: no bag at the output, nothing hidden left beside it; the same
    export then writes it whole."""
    import semantic.io.rosbag_writer as writer_module

    real_write = writer_module._BagOut.write

    def interrupted(self, items):
        for n, item in enumerate(items):
            if n == 20:
                raise KeyboardInterrupt
            real_write(self, [item])

    monkeypatch.setattr(writer_module._BagOut, "write", interrupted)
    out = tmp_path / "flight"
    with pytest.raises(KeyboardInterrupt):
        write_sequence_bag(source, out, storage)  # type: ignore[arg-type]
    assert list(tmp_path.iterdir()) == []
    monkeypatch.setattr(writer_module._BagOut, "write", real_write)
    assert write_sequence_bag(source, out, storage) == out  # type: ignore[arg-type]
    assert (out / "calibration.yaml").is_file() and list(tmp_path.iterdir()) == [out]

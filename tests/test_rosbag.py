"""ROS 2 bags: a simulated sequence written with rosbags' writer reads back equal (sqlite3 and
mcap, raw and compressed images); convert, export and run on a bag; bad bags give one clear
error naming the bag and the topic or config key."""

from __future__ import annotations

import dataclasses
import json
import shutil
import subprocess
import sys
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import gtsam
import numpy as np
import pytest
import yaml
from conftest import Office, simulated
from rosbags.highlevel import AnyReader
from rosbags.interfaces import QosDurability
from rosbags.rosbag1 import Reader as Ros1Reader
from rosbags.rosbag1 import Writer as Ros1Writer
from rosbags.rosbag2 import Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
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
from semantic.types import CONSUMER_MEMS_IMU, Calibration, Frame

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
    with pytest.warns(UserWarning, match="the detections are not written"):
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
    assert any("white noise from /imu/data's covariances" in n for n in seq.notes)
    for name in ("width", "height", "fx", "fy", "cx", "cy", "distortion"):
        assert getattr(seq.calibration.camera, name) == getattr(source.calibration.camera, name)


# ROS 1 vision_msgs (Noetic): classes by number
NOETIC_VISION_MSGS = {
    "vision_msgs/msg/ObjectHypothesisWithPose": (
        "int64 id\nfloat64 score\ngeometry_msgs/PoseWithCovariance pose\n"
    ),
    "vision_msgs/msg/BoundingBox2D": (
        "geometry_msgs/Pose2D center\nfloat64 size_x\nfloat64 size_y\n"
    ),
    "vision_msgs/msg/Detection2D": (
        "std_msgs/Header header\nvision_msgs/ObjectHypothesisWithPose[] results\n"
        "vision_msgs/BoundingBox2D bbox\nsensor_msgs/Image source_img\n"
    ),
    "vision_msgs/msg/Detection2DArray": (
        "std_msgs/Header header\nvision_msgs/Detection2D[] detections\n"
    ),
}


def test_ros1_detections_with_numbered_classes_are_skipped_with_a_warning(
    source: TumSequence, tmp_path: Path
):
    """A ROS 1 bag whose detections follow Noetic's vision_msgs (an int id, no names table):
    not read, said once, and the sequence reads without them (the run detects instead)."""
    with pytest.warns(UserWarning):
        (ros1,) = write_sequence_bag(source, tmp_path / "src", "ros1").glob("*.bag")
    store = get_typestore(Stores.ROS1_NOETIC)
    for name, text in NOETIC_VISION_MSGS.items():
        store.register(get_types_from_msg(text, name))
    T = store.types
    out = tmp_path / "with_detections" / "flight.bag"
    out.parent.mkdir()
    with Ros1Reader(ros1) as reader, Ros1Writer(out) as writer:
        conns = {
            c.id: writer.add_connection(c.topic, c.msgtype, msgdef=c.msgdef.data, md5sum=c.digest)
            for c in reader.connections
        }
        det = writer.add_connection(
            "/detections", "vision_msgs/msg/Detection2DArray", typestore=store
        )
        for conn, ns, raw in reader.messages():
            writer.write(conns[conn.id], ns, raw)
            if conn.topic == "/camera/color/image_raw":
                header = store.deserialize_ros1(raw, conn.msgtype).header
                box = T["vision_msgs/msg/BoundingBox2D"](
                    center=T["geometry_msgs/msg/Pose2D"](x=50.0, y=40.0, theta=0.0),
                    size_x=20.0,
                    size_y=10.0,
                )
                hyp = T["vision_msgs/msg/ObjectHypothesisWithPose"](
                    id=3,
                    score=0.9,
                    pose=T["geometry_msgs/msg/PoseWithCovariance"](
                        pose=T["geometry_msgs/msg/Pose"](
                            position=T["geometry_msgs/msg/Point"](x=0.0, y=0.0, z=0.0),
                            orientation=T["geometry_msgs/msg/Quaternion"](
                                x=0.0, y=0.0, z=0.0, w=1.0
                            ),
                        ),
                        covariance=np.zeros(36),
                    ),
                )
                item = T["vision_msgs/msg/Detection2D"](
                    header=header,
                    results=[hyp],
                    bbox=box,
                    source_img=T["sensor_msgs/msg/Image"](
                        header=header,
                        height=0,
                        width=0,
                        encoding="",
                        is_bigendian=0,
                        step=0,
                        data=np.zeros(0, dtype=np.uint8),
                    ),
                )
                msg = T["vision_msgs/msg/Detection2DArray"](header=header, detections=[item])
                writer.write(det, ns, store.serialize_ros1(msg, "vision_msgs/msg/Detection2DArray"))
    with pytest.warns(UserWarning, match="name classes by number") as caught:
        seq = open_sequence(out)
    assert len(caught) == 1 and "/detections" in str(caught[0].message)
    assert seq.detections is None and len(seq) == len(source)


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
    assert seq.calibration.camera.depth_scale == 1000.0
    # the IMU's white noise from its messages' covariances, its bias walks a MEMS part's
    imu, truth = seq.calibration.imu, source.calibration.imu
    for name in ("rate_hz", "gyro_noise_density", "accel_noise_density"):
        assert getattr(imu, name) == pytest.approx(getattr(truth, name), rel=1e-9), name
    assert imu.gyro_random_walk == CONSUMER_MEMS_IMU.gyro_random_walk
    assert any("white noise from /imu/data's covariances" in n for n in seq.notes)
    # the body pose in the bag becomes the camera's through T_body_camera
    np.testing.assert_allclose(seq.groundtruth.poses, source.groundtruth.poses, atol=1e-9)

    no_tf = _rewrite(bare, tmp_path / "no_tf", lambda t, m: [] if t == "/tf_static" else [(t, m)])
    seq = RosbagSequence(no_tf)
    np.testing.assert_array_equal(seq.calibration.T_body_camera, np.eye(4))
    assert any(n.startswith("T_body_camera = identity") for n in seq.notes)
    assert any(n.startswith("T_body_rangefinder = identity") for n in seq.notes)


def test_a_calibration_yaml_without_a_camera_takes_camerainfos(
    plain_bag: Path, source: TumSequence, tmp_path: Path
):
    """A hand-written calibration.yaml beside a driver's bag may leave the camera out: the
    CameraInfo messages give it, the file the rest (here the IMU's noise and the mounts)."""
    bare = Path(shutil.copytree(plain_bag, tmp_path / "bare"))
    data = yaml.safe_load((bare / "calibration.yaml").read_text())
    del data["camera"]
    (bare / "calibration.yaml").write_text(yaml.safe_dump(data))
    seq = RosbagSequence(bare)
    _same_calibration(source.calibration, seq.calibration)
    assert seq.calibration.imu == source.calibration.imu  # the file's, not a default
    assert any(n.startswith("camera from CameraInfo on") for n in seq.notes)
    data["camera"] = None  # written out empty: the same
    (bare / "calibration.yaml").write_text(yaml.safe_dump(data))
    _same_calibration(source.calibration, RosbagSequence(bare).calibration)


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
        (static_conn,) = [c for c in reader.connections if c.topic == "/tf_static"]
    # latched / transient local: a tf2 listener that starts after it still gets the mounts
    if storage == "ros1":
        assert static_conn.ext.latching == 1
    else:
        (qos,) = static_conn.ext.offered_qos_profiles
        assert qos.durability == QosDurability.TRANSIENT_LOCAL and qos.depth == 1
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
    assert "base_link is the camera's optical frame" in result.output  # no --sequence
    messages: dict[str, list] = {}
    with AnyReader([out]) as reader:
        for conn, _, raw in reader.messages():
            messages.setdefault(conn.topic, []).append(reader.deserialize(raw, conn.msgtype))
    # the path so far about once a second (a viewer that joins late sees it), all at the end
    *growing, path = messages["/semfuse/path"]
    assert len(path.poses) == len(run.trajectory) and path.header.frame_id == "map"
    span = run.trajectory.t[-1] - run.trajectory.t[0]
    assert span - 1.5 <= len(growing) <= span and growing
    sizes = [len(p.poses) for p in growing]
    assert sizes == sorted(sizes) and sizes[-1] < len(path.poses)
    first = growing[0].poses[0].pose.position
    np.testing.assert_allclose([first.x, first.y, first.z], run.trajectory.poses[0][:3, 3])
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
    mount = source.calibration.T_body_camera
    T_odom_body = run.odom.poses[k] @ np.linalg.inv(mount)
    p = odometry[k].pose.pose.position
    np.testing.assert_allclose([p.x, p.y, p.z], T_odom_body[:3, 3], atol=1e-9)
    # the twist: the body's motion over the step before, with the odometry's covariance
    twists = [o.twist for o in odometry[1:]]
    assert sum(tw.covariance[0] > 0 for tw in twists) >= 0.6 * len(twists)
    speeds = [
        np.linalg.norm([tw.twist.linear.x, tw.twist.linear.y, tw.twist.linear.z]) for tw in twists
    ]
    assert 0.05 < np.median(speeds) < 5.0


def _tf_at(messages: list, parent: str, child: str) -> dict[float, np.ndarray]:
    out = {}
    for msg in messages:
        for x in msg.transforms:
            if (x.header.frame_id, x.child_frame_id) == (parent, child):
                q, p = x.transform.rotation, x.transform.translation
                T = np.eye(4)
                T[:3, :3] = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
                T[:3, 3] = [p.x, p.y, p.z]
                out[x.header.stamp.sec + 1e-9 * x.header.stamp.nanosec] = T
    return out


def test_rep105_odom_is_continuous_and_map_to_odom_carries_the_corrections(
    office: Office, tmp_path: Path
):
    """A fused run's odom.txt chains the front-end's odometry from the first estimate; in the
    result bag odom -> base_link follows it (no jumps where fixes correct the estimate),
    map -> odom moves instead, and their product is the fused body pose."""
    source = TumSequence(office.flight)
    results = tmp_path / "results"
    args = ["run", str(office.flight), "--map", str(office.map), "-o", str(results)]
    assert runner.invoke(app, [*args, "--set", "output.record=false"]).exit_code == 0
    run = read_result((results / "latest").resolve())
    odom, fused = run.odom, run.fused
    assert odom is not None and np.array_equal(odom.t, fused.t)
    np.testing.assert_allclose(odom.poses[0], fused.poses[0])  # odom = map at the start
    truth, known = source.groundtruth.interpolate(fused.t, 0.1)
    assert known.all()

    def step_errors(poses: np.ndarray) -> np.ndarray:
        """(N - 1,) m: each frame-to-frame motion against the true one."""
        moved = np.linalg.inv(poses[:-1]) @ poses[1:]
        true = np.linalg.inv(truth[:-1]) @ truth[1:]
        return np.linalg.norm(moved[:, :3, 3] - true[:, :3, 3], axis=1)

    # odom's steps are mostly the odometry's (millimetres off the truth; a jump a fix makes
    # in the estimate is left to map -> odom: tests/test_odom.py)
    assert np.isfinite(odom.step_covariance[1:]).all(axis=(1, 2)).mean() > 0.6
    assert np.median(step_errors(odom.poses)) < 0.005 and np.max(step_errors(odom.poses)) < 0.05

    out = tmp_path / "bag"
    export = ["export", str(run.folder), "-o", str(out), "--sequence", str(office.flight)]
    assert runner.invoke(app, export).exit_code == 0
    with open_bag(out) as reader:
        tf = [
            reader.deserialize(raw, c.msgtype)
            for c, _, raw in reader.messages()
            if c.topic in ("/tf", "/tf_static")
        ]
    map_odom, odom_base = _tf_at(tf, "map", "odom"), _tf_at(tf, "odom", "base_link")
    assert len(map_odom) == len(odom_base) == len(fused.t)  # per frame, not static
    mount = source.calibration.T_body_camera
    for k in (0, len(fused.t) // 2, len(fused.t) - 1):
        t = min(map_odom, key=lambda s: abs(s - fused.t[k]))
        np.testing.assert_allclose(
            map_odom[t] @ odom_base[t], fused.poses[k] @ np.linalg.inv(mount), atol=1e-6
        )


def _fused_rmse(bag: Path, smap: Path, results: Path) -> tuple[float, str]:
    args = ["run", str(bag), "--map", str(smap), "-o", str(results), "--set"]
    result = runner.invoke(app, [*args, "output.record=false"])
    assert result.exit_code == 0, result.output
    metrics = json.loads(((results / "latest").resolve() / "metrics.json").read_text())
    return metrics["fused"]["position_rmse_m"], result.output


def test_a_bag_converted_by_rosbags_without_its_calibration_keeps_the_imu(
    office: Office, tmp_path: Path
):
    """``rosbags-convert`` to ROS 1 leaves calibration.yaml behind: the IMU's noise comes from
    the Imu messages' covariances (and a MEMS part's bias walks), so preintegration stays on
    and the fused estimate is as good as with the sidecar (it was 55 cm without the IMU)."""
    bag = write_sequence_bag(TumSequence(office.flight), tmp_path / "office_bag", "mcap")
    ros1 = tmp_path / "ros1" / "office.bag"
    ros1.parent.mkdir()
    convert = Path(sys.executable).with_name("rosbags-convert")
    subprocess.run([str(convert), "--src", str(bag), "--dst", str(ros1)], check=True)
    assert not (ros1.parent / "calibration.yaml").exists()
    assert open_sequence(ros1).detections is not None  # Humble's layout, classes by name
    with_sidecar, _ = _fused_rmse(bag, office.map, tmp_path / "r2")
    bare, _ = _fused_rmse(ros1, office.map, tmp_path / "r1")
    assert with_sidecar < 0.03 and bare <= 1.1 * with_sidecar, (bare, with_sidecar)


def test_imu_messages_without_covariances_take_mems_defaults_with_one_warning(
    plain_bag: Path, tmp_path: Path
):
    def unknown(topic: str, msg: Any) -> list[tuple[str, Any]]:
        if topic == "/imu/data":  # REP 145: all zero is "unknown"
            zero = np.zeros(9)
            msg = dataclasses.replace(
                msg, angular_velocity_covariance=zero, linear_acceleration_covariance=zero
            )
        return [(topic, msg)]

    bare = Path(shutil.copytree(plain_bag, tmp_path / "bare"))
    (bare / "calibration.yaml").unlink()
    edited = _rewrite(bare, tmp_path / "no_cov", unknown)
    with pytest.warns(UserWarning, match="no IMU noise model") as caught:
        seq = RosbagSequence(edited)
    assert len(caught) == 1 and "set fusion.imu.* to your part's" in str(caught[0].message)
    imu = seq.calibration.imu
    assert imu.rate_hz == pytest.approx(200.0)
    assert dataclasses.replace(imu, rate_hz=CONSUMER_MEMS_IMU.rate_hz) == CONSUMER_MEMS_IMU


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


@pytest.mark.filterwarnings("ignore:.*the detections are not written")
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

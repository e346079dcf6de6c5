"""Writers of ROS bags through rosbags: ROS 2 (sqlite3 or mcap, Humble message types) or ROS 1
(a .bag file, Noetic message types).

``write_sequence_bag`` exports a sequence (recorded or simulated) as a camera driver, an IMU,
a rangefinder and a motion-capture system would have recorded it; ``write_pose_bag`` writes
estimated poses (nav_msgs/Path, PoseWithCovarianceStamped, PoseStamped) to replay in RViz and,
given the body's odometry, REP 105's map -> odom -> base_link on /tf with nav_msgs/Odometry.
Messages are written in time order, images one frame at a time.
"""

from __future__ import annotations

import contextlib
import heapq
import os
import shutil
import sqlite3
import struct
import warnings
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import cv2
import gtsam
import numpy as np
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag1 import Writer as Ros1Writer
from rosbags.rosbag1 import WriterError as Ros1WriterError
from rosbags.rosbag2 import StoragePlugin, Writer, WriterError

from semantic.errors import InputError
from semantic.geometry import invert, poses_to_tum, skew
from semantic.io.calibration import save_calibration
from semantic.io.output import os_error_text
from semantic.io.rosbag.bag import one_line
from semantic.io.rosbag.images import DEPTH_MM
from semantic.io.rosbag.mcap_crc import stamp_chunk_crcs
from semantic.io.rosbag.typestore import (
    CAMERA_INFO,
    COMPRESSED,
    DETECTIONS,
    IMAGE,
    IMU,
    ODOMETRY,
    POSE_STAMPED,
    RANGE,
    TF,
    TF_STATIC,
    humble_typestore,
    noetic_typestore,
)
from semantic.io.rosbag_config import RosFrames
from semantic.io.trajectory import Trajectory
from semantic.types import Calibration, Detection, Frame

if TYPE_CHECKING:
    from semantic.io import SequenceReader

Storage = Literal["sqlite3", "mcap", "ros1"]
ColorEncoding = Literal["bgr8", "rgb8", "jpeg", "png"]
DepthEncoding = Literal["16UC1", "mono16", "32FC1", "compressedDepth"]

WORLD_FRAME = "world"
BODY_FRAME = "base_link"  # also the IMU's frame
CAMERA_FRAME = "camera_color_optical_frame"
RANGEFINDER_FRAME = "rangefinder"

# The topics write_sequence_bag uses (image topics get image_transport's suffix when compressed)
COLOR_TOPIC = "/camera/color/image_raw"
DEPTH_TOPIC = "/camera/aligned_depth_to_color/image_raw"
CAMERA_INFO_TOPIC = "/camera/color/camera_info"
IMU_TOPIC = "/imu/data"
RANGE_TOPIC = "/rangefinder/range"
GROUNDTRUTH_TOPIC = "/groundtruth/pose"
DETECTIONS_TOPIC = "/detections"

PATH_PERIOD_S = 1.0  # /semfuse/path: the path so far, this often
PATH_STEP_S = 0.2  # ... thinned to a pose per this long (the last message holds them all)
_FOREVER = QosTime(0x7FFFFFFF, 0xFFFFFFFF)  # rclcpp's "infinite" duration
STATIC_QOS = Qos(  # tf2_ros::StaticTransformBroadcaster's
    QosHistory.KEEP_LAST,
    1,
    QosReliability.RELIABLE,
    QosDurability.TRANSIENT_LOCAL,
    _FOREVER,
    _FOREVER,
    QosLiveliness.AUTOMATIC,
    _FOREVER,
    False,
)
_STORAGES = {"sqlite3": StoragePlugin.SQLITE3, "mcap": StoragePlugin.MCAP, "ros1": None}
ODOMETRY_TOPIC = "/odometry/filtered"  # robot_localization's name for the fused odometry
_COLOR_ENCODINGS = ("bgr8", "rgb8", "jpeg", "png")
POSE_WITH_COVARIANCE = "geometry_msgs/msg/PoseWithCovarianceStamped"
_DEPTH_ENCODINGS = ("16UC1", "mono16", "32FC1", "compressedDepth")


class _Messages:
    """Builds Humble (or, ``ros1``, Noetic) messages from the project's types (times in s,
    poses 4x4)."""

    def __init__(self, ros1: bool = False) -> None:
        self.ros1 = ros1
        self.store = noetic_typestore() if ros1 else humble_typestore()
        self.T = self.store.types

    def serialize(self, msg: Any, msgtype: str) -> bytes:
        if self.ros1:
            return self.store.serialize_ros1(msg, msgtype)
        return self.store.serialize_cdr(msg, msgtype)

    def time(self, t: float) -> Any:
        ns = round(t * 1e9)
        return self.T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)

    def header(self, t: float, frame: str) -> Any:
        if self.ros1:  # ROS 1 headers carry a sequence number
            return self.T["std_msgs/msg/Header"](seq=0, stamp=self.time(t), frame_id=frame)
        return self.T["std_msgs/msg/Header"](stamp=self.time(t), frame_id=frame)

    def pose(self, T_a_b: np.ndarray) -> Any:
        x, y, z, qx, qy, qz, qw = poses_to_tum(T_a_b)[0]
        point = self.T["geometry_msgs/msg/Point"](x=x, y=y, z=z)
        q = self.T["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw)
        return self.T["geometry_msgs/msg/Pose"](position=point, orientation=q)

    def pose_stamped(self, t: float, frame: str, T_a_b: np.ndarray) -> Any:
        return self.T["geometry_msgs/msg/PoseStamped"](
            header=self.header(t, frame), pose=self.pose(T_a_b)
        )

    def transform(self, t: float, parent: str, child: str, T_parent_child: np.ndarray) -> Any:
        x, y, z, qx, qy, qz, qw = poses_to_tum(T_parent_child)[0]
        transform = self.T["geometry_msgs/msg/Transform"](
            translation=self.T["geometry_msgs/msg/Vector3"](x=x, y=y, z=z),
            rotation=self.T["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw),
        )
        return self.T["geometry_msgs/msg/TransformStamped"](
            header=self.header(t, parent), child_frame_id=child, transform=transform
        )

    def vector(self, v: np.ndarray) -> Any:
        return self.T["geometry_msgs/msg/Vector3"](x=v[0], y=v[1], z=v[2])

    def image(self, t: float, frame: str, pixels: np.ndarray, encoding: str) -> Any:
        """Image of (H, W) or (H, W, C) ``pixels`` already in ``encoding``'s layout."""
        pixels = np.ascontiguousarray(pixels)
        h, w = pixels.shape[:2]
        return self.T[IMAGE](
            header=self.header(t, frame),
            height=h,
            width=w,
            encoding=encoding,
            is_bigendian=0,
            step=pixels.strides[0],
            data=pixels.view(np.uint8).reshape(-1),
        )

    def compressed(self, t: float, frame: str, fmt: str, data: bytes) -> Any:
        return self.T[COMPRESSED](
            header=self.header(t, frame), format=fmt, data=np.frombuffer(data, np.uint8)
        )

    def camera_info(self, t: float, frame: str, calibration: Calibration) -> Any:
        c = calibration.camera
        matrices = {
            "d": np.array(c.distortion, dtype=np.float64),
            "k": c.K.ravel(),
            "r": np.eye(3).ravel(),
            "p": np.hstack([c.K, np.zeros((3, 1))]).ravel(),
        }
        if self.ros1:  # ROS 1 spells them D, K, R, P
            matrices = {name.upper(): value for name, value in matrices.items()}
        return self.T[CAMERA_INFO](
            header=self.header(t, frame),
            height=c.height,
            width=c.width,
            distortion_model="plumb_bob",
            **matrices,
            binning_x=0,
            binning_y=0,
            roi=self.T["sensor_msgs/msg/RegionOfInterest"](
                x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
            ),
        )

    def imu(self, t: float, gyro: np.ndarray, accel: np.ndarray, cov: np.ndarray) -> Any:
        """Imu without orientation (covariance[0] = -1, REP 145); ``cov`` (2,) per-axis
        variances of gyro and accel samples, 0 when unknown."""
        no_orientation = np.zeros(9)
        no_orientation[0] = -1.0
        return self.T[IMU](
            header=self.header(t, BODY_FRAME),
            orientation=self.T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
            orientation_covariance=no_orientation,
            angular_velocity=self.vector(gyro),
            angular_velocity_covariance=(np.eye(3) * cov[0]).ravel(),
            linear_acceleration=self.vector(accel),
            linear_acceleration_covariance=(np.eye(3) * cov[1]).ravel(),
        )

    def range(self, t: float, r: float, calibration: Calibration) -> Any:
        spec = calibration.rangefinder
        return self.T[RANGE](
            header=self.header(t, RANGEFINDER_FRAME),
            radiation_type=self.T[RANGE].INFRARED,
            field_of_view=0.05,
            min_range=0.0 if spec is None else spec.min_range,
            max_range=np.inf if spec is None else spec.max_range,
            range=r,
        )

    def detections(self, t: float, detections: list[Detection]) -> Any:
        T = self.T
        items = []
        for d in detections:
            x1, y1, x2, y2 = d.box
            center = T["vision_msgs/msg/Pose2D"](
                position=T["vision_msgs/msg/Point2D"](x=(x1 + x2) / 2, y=(y1 + y2) / 2), theta=0.0
            )
            hypothesis = T["vision_msgs/msg/ObjectHypothesisWithPose"](
                hypothesis=T["vision_msgs/msg/ObjectHypothesis"](
                    class_id=d.class_name, score=d.score
                ),
                pose=T["geometry_msgs/msg/PoseWithCovariance"](
                    pose=self.pose(np.eye(4)), covariance=np.zeros(36)
                ),
            )
            items.append(
                T["vision_msgs/msg/Detection2D"](
                    header=self.header(t, CAMERA_FRAME),
                    results=[hypothesis],
                    bbox=T["vision_msgs/msg/BoundingBox2D"](
                        center=center, size_x=x2 - x1, size_y=y2 - y1
                    ),
                    id="",
                )
            )
        return T[DETECTIONS](header=self.header(t, CAMERA_FRAME), detections=items)


def _color_message(m: _Messages, frame: Frame, encoding: str) -> Any:
    if encoding in ("jpeg", "png"):
        ok, data = cv2.imencode(f".{'jpg' if encoding == 'jpeg' else 'png'}", frame.color)
        if not ok:
            raise ValueError(f"{encoding} encoding failed")
        # image_transport's "compressed" format string
        return m.compressed(
            frame.timestamp, CAMERA_FRAME, f"bgr8; {encoding} compressed bgr8", data.tobytes()
        )
    pixels = frame.color if encoding == "bgr8" else frame.color[:, :, ::-1]
    return m.image(frame.timestamp, CAMERA_FRAME, pixels, encoding)


def _depth_message(m: _Messages, frame: Frame, encoding: str) -> Any:
    t = frame.timestamp
    if encoding == "32FC1":
        metres = np.where(frame.depth > 0, frame.depth, np.nan).astype(np.float32)  # REP 118
        return m.image(t, CAMERA_FRAME, metres, "32FC1")
    mm = np.round(np.nan_to_num(frame.depth, nan=0.0) * DEPTH_MM)
    mm = np.where((mm > 0) & (mm <= 65535), mm, 0).astype(np.uint16)
    if encoding != "compressedDepth":
        return m.image(t, CAMERA_FRAME, mm, encoding)
    ok, png = cv2.imencode(".png", mm)
    if not ok:
        raise ValueError("depth PNG encoding failed")
    # compressed_depth_image_transport: format, two quantisation floats (unused for 16-bit)
    header = struct.pack("<iff", 0, 0.0, 0.0)
    return m.compressed(t, CAMERA_FRAME, "16UC1; compressedDepth png", header + png.tobytes())


_Item = tuple[int, int, int, str, Any]  # log time ns, stream, index, topic key, message


def _stream(stream: int, items: Iterable[tuple[float, str, Any]]) -> Iterator[_Item]:
    """Items of one time-ordered stream, keyed so a merge never compares messages."""
    for k, (t, key, msg) in enumerate(items):
        yield round(t * 1e9), stream, k, key, msg


class _BagOut:
    """A rosbags Writer with connections by key; errors name the bag. A ROS 2 bag is the
    folder ``out``; a ROS 1 bag the file ``out/<name>.bag``, so that both keep their
    calibration.yaml in a folder of their own. The bag is written under a hidden folder
    beside ``out`` and moved to ``out`` by :meth:`commit`: a bag cut short (an interrupt, a
    full disk) is removed, never left to read as whole."""

    def __init__(self, out: Path, storage: str) -> None:
        if storage not in _STORAGES:
            raise ValueError(f"storage must be one of {', '.join(_STORAGES)}, got {storage!r}")
        self.out = Path(out)
        self.m = _Messages(ros1=storage == "ros1")
        if self.out.exists():  # as rosbags' ROS 2 writer refuses one
            raise InputError(self.out, "cannot write the bag (the folder exists)")
        self._staging = self.out.parent / f".{self.out.name}.part-{os.getpid()}"
        self.folder = self._staging / self.out.name  # where it is written, named as it ends
        try:
            self._staging.mkdir(parents=True)
            if self.m.ros1:
                self.folder.mkdir()
                self.writer: Writer | Ros1Writer = Ros1Writer(self.folder / f"{self.out.name}.bag")
            else:
                self.writer = Writer(self.folder, version=9, storage_plugin=_STORAGES[storage])
            self.writer.open()
        except (WriterError, Ros1WriterError, OSError, sqlite3.Error) as exc:
            self.discard()
            raise InputError(self.out, f"could not be written ({one_line(exc)})") from None
        self.connections: dict[str, Any] = {}

    def add(self, key: str, topic: str, msgtype: str) -> None:
        """A connection; /tf_static latched (ROS 1) or transient local (ROS 2), as tf2's
        static broadcaster offers it, so a listener that starts late still gets it."""
        if topic != TF_STATIC:
            conn = self.writer.add_connection(topic, msgtype, typestore=self.m.store)
        elif isinstance(self.writer, Ros1Writer):
            conn = self.writer.add_connection(topic, msgtype, typestore=self.m.store, latching=1)
        else:
            conn = self.writer.add_connection(
                topic, msgtype, typestore=self.m.store, offered_qos_profiles=[STATIC_QOS]
            )
        self.connections[key] = conn

    def write(self, items: Iterable[_Item]) -> None:
        for ns, _, _, key, msg in items:
            conn = self.connections[key]
            self.writer.write(conn, ns, self.m.serialize(msg, conn.msgtype))

    def close(self) -> None:
        self.writer.close()
        for mcap in self.folder.glob("*.mcap"):
            stamp_chunk_crcs(mcap)

    @contextlib.contextmanager
    def written(self) -> Iterator[None]:
        """Around the whole writing, commit included: on any failure the bag is closed
        quietly and discarded, and a failed write (a full disk: "-: File too large", or
        sqlite's "disk I/O error" traceback) is said naming the bag."""
        try:
            yield
        except BaseException as exc:
            with contextlib.suppress(Exception):
                self.writer.close()
            self.discard()
            if isinstance(exc, sqlite3.Error | WriterError | Ros1WriterError):
                why = one_line(exc)
            elif isinstance(exc, OSError) and (
                exc.filename is None or str(self._staging) in str(exc.filename)
            ):
                why = os_error_text(exc)
            else:
                raise
            raise InputError(self.out, f"could not be written ({why})") from None

    def commit(self) -> Path:
        """The closed bag moved to ``out`` (one rename); returns ``out``."""
        self.folder.rename(self.out)
        self._staging.rmdir()
        return self.out

    def discard(self) -> None:
        shutil.rmtree(self._staging, ignore_errors=True)


def write_sequence_bag(
    sequence: SequenceReader,
    out: Path,
    storage: Storage = "sqlite3",
    image_encoding: ColorEncoding = "bgr8",
    depth_encoding: DepthEncoding = "16UC1",
) -> Path:
    """Write a sequence as a bag folder ``out`` (ROS 2, or with ``storage`` "ros1" a folder
    holding one ROS 1 .bag file); returns it.

    Colour as Image (bgr8, rgb8) or CompressedImage (jpeg, png); depth as Image (16UC1 or
    mono16 in mm, 32FC1 in m with NaN for none) or compressedDepth PNG, registered to colour;
    CameraInfo with every frame; Imu in ``base_link`` (the body); Range; ground truth as
    PoseStamped of the body in ``world``; detections as vision_msgs/Detection2DArray; the
    camera and rangefinder mounts on /tf_static. IMU noise densities and gravity have no ROS
    message: they go into ``calibration.yaml`` beside the bag's files, which ROS ignores.
    Accelerometer-only data (TUM's accelerometer.txt) is not written, nor are detections to a
    ROS 1 bag (ROS 1's vision_msgs name classes by number, not by name).
    """
    if image_encoding not in _COLOR_ENCODINGS:
        raise ValueError(f"image_encoding must be one of {', '.join(_COLOR_ENCODINGS)}")
    if depth_encoding not in _DEPTH_ENCODINGS:
        raise ValueError(f"depth_encoding must be one of {', '.join(_DEPTH_ENCODINGS)}")
    bag = _BagOut(out, storage)
    # the frames' times are capture times already (see write_sequence)
    cal = replace(sequence.calibration, color_latency=0.0, depth_latency=0.0)
    # 16-bit depth is in millimetres whatever the source's PNG units were
    depth_scale = cal.camera.depth_scale if depth_encoding == "32FC1" else DEPTH_MM
    with bag.written():
        sources = [
            _camera_messages(bag, sequence, image_encoding, depth_encoding),
            *_sensor_messages(bag, sequence),
        ]
        bag.write(heapq.merge(*(_stream(k, items) for k, items in enumerate(sources))))
        bag.close()
        save_calibration(
            bag.folder / "calibration.yaml",
            replace(cal, camera=replace(cal.camera, depth_scale=depth_scale)),
        )
        return bag.commit()


def _camera_messages(
    bag: _BagOut, sequence: SequenceReader, image_encoding: str, depth_encoding: str
) -> Iterator[tuple[float, str, Any]]:
    """Adds the camera's connections; yields /tf_static, then each frame's messages."""
    m, cal = bag.m, sequence.calibration
    compressed_color = image_encoding in ("jpeg", "png")
    compressed_depth = depth_encoding == "compressedDepth"
    bag.add(
        "color",
        COLOR_TOPIC + ("/compressed" if compressed_color else ""),
        COMPRESSED if compressed_color else IMAGE,
    )
    bag.add(
        "depth",
        DEPTH_TOPIC + ("/compressedDepth" if compressed_depth else ""),
        COMPRESSED if compressed_depth else IMAGE,
    )
    bag.add("camera_info", CAMERA_INFO_TOPIC, CAMERA_INFO)
    bag.add("tf_static", TF_STATIC, TF)
    detections = sequence.detections is not None and not m.ros1
    if sequence.detections is not None and m.ros1:
        warnings.warn(
            f"{bag.out}: the detections are not written: ROS 1's vision_msgs name classes by "
            "number with no names table (a ROS 2 bag carries them); a run on this bag detects "
            "on the images",
            stacklevel=2,
        )
    if detections:
        bag.add("detections", DETECTIONS_TOPIC, DETECTIONS)

    def items() -> Iterator[tuple[float, str, Any]]:
        t0 = float(sequence.timestamps[0])
        yield t0, "tf_static", _static_tf(m, t0, cal)
        for frame in sequence:
            t = frame.timestamp
            yield t, "color", _color_message(m, frame, image_encoding)
            yield t, "depth", _depth_message(m, frame, depth_encoding)
            yield t, "camera_info", m.camera_info(t, CAMERA_FRAME, cal)
            if detections and frame.detections is not None:
                yield t, "detections", m.detections(t, frame.detections)

    return items()


def _sensor_messages(
    bag: _BagOut, sequence: SequenceReader
) -> list[Iterator[tuple[float, str, Any]]]:
    """Adds the IMU's, rangefinder's and ground truth's connections; their message streams."""
    m, cal = bag.m, sequence.calibration
    streams = []
    if sequence.imu is not None:
        bag.add("imu", IMU_TOPIC, IMU)
        imu, cov = sequence.imu, _imu_variances(cal)
        streams.append(
            (t, "imu", m.imu(t, w, a, cov))
            for t, w, a in zip(imu.t, imu.gyro, imu.accel, strict=True)
        )
    if sequence.ranges is not None:
        bag.add("range", RANGE_TOPIC, RANGE)
        r = sequence.ranges
        streams.append((t, "range", m.range(t, v, cal)) for t, v in zip(r.t, r.range, strict=True))
    if sequence.groundtruth is not None:
        bag.add("groundtruth", GROUNDTRUTH_TOPIC, POSE_STAMPED)
        gt = sequence.groundtruth
        T_world_body = gt.poses @ invert(cal.T_body_camera)  # mocap tracks the body
        streams.append(
            (t, "groundtruth", m.pose_stamped(t, WORLD_FRAME, T))
            for t, T in zip(gt.t, T_world_body, strict=True)
        )
    return streams


def _static_tf(m: _Messages, t: float, cal: Calibration) -> Any:
    transforms = [m.transform(t, BODY_FRAME, CAMERA_FRAME, cal.T_body_camera)]
    if cal.rangefinder is not None:
        transforms.append(
            m.transform(t, BODY_FRAME, RANGEFINDER_FRAME, cal.rangefinder.T_body_rangefinder)
        )
    return m.T[TF](transforms=transforms)


def _imu_variances(cal: Calibration) -> np.ndarray:
    """(2,) per-sample variances of gyro and accel: density^2 * rate (0 when unknown)."""
    if cal.imu is None:
        return np.zeros(2)
    n = cal.imu
    return np.array([n.gyro_noise_density**2, n.accel_noise_density**2]) * n.rate_hz


def ros_pose_covariance(T_world_camera: np.ndarray, covariance: np.ndarray) -> np.ndarray:
    """(6, 6) ROS PoseWithCovariance covariance from a GTSAM one.

    GTSAM's is over [rotation, translation] of a right perturbation, T Exp(xi), in the camera
    frame; ROS's is over [x, y, z, rot x, rot y, rot z] in the parent frame (a left
    perturbation). To first order dp = R v and dtheta = R omega.
    """
    R = T_world_camera[:3, :3]
    J = np.zeros((6, 6))
    J[:3, 3:] = R
    J[3:, :3] = R
    return J @ covariance @ J.T


def body_covariance(T_body_camera: np.ndarray, covariance: np.ndarray) -> np.ndarray:
    """(6, 6) a camera pose's GTSAM covariance (right perturbation, [rotation, translation])
    as the body's: T_wc Exp(xi) T_cb = T_wb Exp(Ad(T_bc) xi)."""
    R, p = T_body_camera[:3, :3], T_body_camera[:3, 3]
    adjoint = np.zeros((6, 6))
    adjoint[:3, :3] = R
    adjoint[3:, 3:] = R
    adjoint[3:, :3] = skew(p) @ R
    return adjoint @ covariance @ adjoint.T


def body_twists(
    t: np.ndarray, poses: np.ndarray, steps: np.ndarray | None
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per pose (N, 4, 4) at times (N,): the body's twist [omega, v] (6,) in its own frame over
    the step from the previous pose, and its ROS covariance (36,) over [v, omega]: the step's
    (``steps`` (N, 6, 6), GTSAM order) / dt^2, or unknown (covariance[0] = -1) without one
    (the first pose's twist is zero and unknown)."""
    unknown = np.zeros(36)
    unknown[0] = -1.0
    out = [(np.zeros(6), unknown)]
    order = [3, 4, 5, 0, 1, 2]  # GTSAM [rotation, translation] -> ROS [linear, angular]
    for k in range(1, len(t)):
        dt = float(t[k] - t[k - 1])
        xi = gtsam.Pose3.Logmap(gtsam.Pose3(invert(poses[k - 1]) @ poses[k]))
        cov = unknown
        if steps is not None and np.isfinite(steps[k]).all():
            cov = (steps[k][np.ix_(order, order)] / dt**2).ravel()
        out.append((xi / dt, cov))
    return out


def _ros_covariance(T: np.ndarray, covariance: np.ndarray) -> np.ndarray:
    """(36,) the ROS covariance of a pose; a NaN one is published as unknown (covariance[0] =
    -1, as REP 145 does for Imu)."""
    if np.isfinite(covariance).all():
        return ros_pose_covariance(T, covariance).ravel()
    unknown = np.zeros(36)
    unknown[0] = -1.0
    return unknown


@dataclass(frozen=True)
class PoseTopic:
    """Poses to publish on one topic: t (N,), T_world_camera (N, 4, 4); with ``covariance``
    (N, 6, 6) in GTSAM order they go out as PoseWithCovarianceStamped, else as PoseStamped."""

    topic: str
    track: Trajectory
    covariance: np.ndarray | None = None


@dataclass(frozen=True)
class BodyOdometry:
    """The body's fused poses for REP 105: ``track`` T_map_base_link (N, 4, 4), ``covariance``
    (N, 6, 6) in GTSAM order for a right perturbation of the body, and the camera's mount.
    With ``odom`` (N, 4, 4) T_odom_base_link at the same times, continuous, and ``steps``
    (N, 6, 6) the covariance of the body's motion since the previous pose (NaN: unknown),
    ``map -> odom`` carries the corrections; without, it is the identity."""

    track: Trajectory
    covariance: np.ndarray
    T_body_camera: np.ndarray
    odom: np.ndarray | None = None
    steps: np.ndarray | None = None


def write_pose_bag(
    out: Path,
    path: Trajectory,
    poses: list[PoseTopic],
    storage: Storage = "sqlite3",
    frames: RosFrames | None = None,
    odometry: BodyOdometry | None = None,
) -> Path:
    """Write estimated camera poses as a bag for RViz; returns ``out``.

    ``path`` becomes nav_msgs/Path on /semfuse/path, the path so far each ``PATH_PERIOD_S``
    (thinned) and all of it at its last pose; each
    PoseTopic becomes one message per pose; all in the map frame. With ``odometry``, REP 105's
    tree as well: base_link -> camera on /tf_static; per pose on /tf odom -> base_link and,
    with a continuous odom track, map -> odom carrying the corrections (without one, map ->
    odom is a static identity); and nav_msgs/Odometry on /odometry/filtered: the body in
    odom with its covariance, and its twist over the step before (see :func:`body_twists`).
    """
    frames = frames or RosFrames()
    bag = _BagOut(out, storage)
    m = bag.m
    sources: list[Iterable[tuple[float, str, Any]]] = []
    with bag.written():
        if len(path):
            bag.add("path", "/semfuse/path", "nav_msgs/msg/Path")
            sources.append(_path_items(m, path, frames.map))
        for k, topic in enumerate(poses):
            key = f"poses{k}"
            with_cov = topic.covariance is not None
            bag.add(key, topic.topic, POSE_WITH_COVARIANCE if with_cov else POSE_STAMPED)
            sources.append(_pose_items(m, key, topic, frames.map))
        if odometry is not None and len(odometry.track):
            sources.extend(_odometry_items(bag, odometry, frames))
        bag.write(heapq.merge(*(_stream(k, items) for k, items in enumerate(sources))))
        bag.close()
        return bag.commit()


def _path_items(m: _Messages, path: Trajectory, frame: str) -> Iterator[tuple[float, str, Any]]:
    """nav_msgs/Path as a viewer that joins late wants it: every ``PATH_PERIOD_S`` the path so
    far (thinned to one pose per ``PATH_STEP_S``, for display), and at the last pose all."""
    stamped = [m.pose_stamped(t, frame, T) for t, T in zip(path.t, path.poses, strict=True)]
    kept, last_kept, next_at = [], -np.inf, float(path.t[0]) + PATH_PERIOD_S
    for k, t in enumerate(path.t[:-1]):
        if t - last_kept >= PATH_STEP_S:
            kept.append(stamped[k])
            last_kept = t
        if t >= next_at:
            yield float(t), "path", m.T["nav_msgs/msg/Path"](header=m.header(t, frame), poses=kept)
            kept = list(kept)  # the message holds its own list
            next_at += PATH_PERIOD_S * np.ceil((t - next_at + 1e-9) / PATH_PERIOD_S)
    t_end = float(path.t[-1])
    yield t_end, "path", m.T["nav_msgs/msg/Path"](header=m.header(t_end, frame), poses=stamped)


def _pose_items(
    m: _Messages, key: str, topic: PoseTopic, frame: str
) -> Iterator[tuple[float, str, Any]]:
    for k, (t, T) in enumerate(zip(topic.track.t, topic.track.poses, strict=True)):
        if topic.covariance is None:
            yield t, key, m.pose_stamped(t, frame, T)
            continue
        pose = m.T["geometry_msgs/msg/PoseWithCovariance"](
            pose=m.pose(T), covariance=_ros_covariance(T, topic.covariance[k])
        )
        yield t, key, m.T[POSE_WITH_COVARIANCE](header=m.header(t, frame), pose=pose)


def _odometry_items(
    bag: _BagOut, odometry: BodyOdometry, frames: RosFrames
) -> list[Iterable[tuple[float, str, Any]]]:
    """Adds /tf_static, /tf and /odometry/filtered; their message streams."""
    m, track = bag.m, odometry.track
    bag.add("tf_static", TF_STATIC, TF)
    bag.add("tf", "/tf", TF)
    bag.add("odometry", ODOMETRY_TOPIC, ODOMETRY)
    t0 = float(track.t[0])
    mount = m.transform(t0, frames.base_link, frames.camera, odometry.T_body_camera)
    continuous = odometry.odom is not None
    odom = odometry.odom if continuous else track.poses
    fixed = [] if continuous else [m.transform(t0, frames.map, frames.odom, np.eye(4))]
    static = m.T[TF](transforms=[*fixed, mount])
    twists = body_twists(track.t, odom, odometry.steps)

    def moving() -> Iterator[tuple[float, str, Any]]:
        for k, t in enumerate(track.t):
            T_odom = odom[k]
            transforms = [m.transform(t, frames.odom, frames.base_link, T_odom)]
            if continuous:  # the corrections: map -> odom = T_map_base T_odom_base^-1
                T_map_odom = track.poses[k] @ invert(T_odom)
                transforms.insert(0, m.transform(t, frames.map, frames.odom, T_map_odom))
            yield t, "tf", m.T[TF](transforms=transforms)
            pose = m.T["geometry_msgs/msg/PoseWithCovariance"](
                pose=m.pose(T_odom), covariance=_ros_covariance(T_odom, odometry.covariance[k])
            )
            velocity, covariance = twists[k]
            twist = m.T["geometry_msgs/msg/TwistWithCovariance"](
                twist=m.T["geometry_msgs/msg/Twist"](
                    linear=m.vector(velocity[3:]), angular=m.vector(velocity[:3])
                ),
                covariance=covariance,
            )
            yield (
                t,
                "odometry",
                m.T[ODOMETRY](
                    header=m.header(t, frames.odom),
                    child_frame_id=frames.base_link,
                    pose=pose,
                    twist=twist,
                ),
            )

    return [[(t0, "tf_static", static)], moving()]

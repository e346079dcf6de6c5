"""Reader of ROS 2 bags (sqlite3 ``.db3`` or ``.mcap``) through rosbags: no ROS installation.

What a bag is taken to mean:

- Frames are the colour images, each paired with the nearest depth image by header stamp
  (``max_association_dt``). Depth must be registered to the colour camera (same size); 16-bit
  depth is in millimetres and 32FC1 in metres, 0 or NaN meaning no measurement (REP 118).
- The body frame is the IMU's frame (the Imu messages' frame_id): gyro and accel are used as
  they are. Without an IMU, the body is the camera.
- Calibration: a ``calibration.yaml`` in the bag's folder (the sequence format's file) is used
  whole. Otherwise intrinsics come from CameraInfo, T_body_camera and the rangefinder's mount
  from /tf_static (identity, with a note, when no static transform links the frames), the
  rangefinder limits from the Range messages, and there is no IMU noise model (no ROS message
  carries one). Either way 16-bit depth reads as millimetres: ``depth_scale`` is 1000.
- Ground truth (PoseStamped, Odometry, or /tf when named in the config) is the pose of one frame
  (``groundtruth_frame``) in the message's parent frame, which is taken as the world; it becomes
  T_world_camera through the calibration (body) or /tf_static (any other frame).
- Detections (vision_msgs/Detection2DArray, Humble's 4.x layout) carry their colour image's stamp.
"""

from __future__ import annotations

import sqlite3
import struct
from collections import deque
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from functools import cache
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.rosbag2 import ReaderError
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from semantic.errors import InputError
from semantic.geometry import poses_from_tum
from semantic.io.associate import associate
from semantic.io.calibration import load_calibration
from semantic.io.rosbag_config import BagTopics
from semantic.io.trajectory import Trajectory
from semantic.io.tum import _slice
from semantic.types import (
    Calibration,
    CameraIntrinsics,
    Detection,
    Frame,
    ImuSamples,
    RangefinderSpec,
    RangeSamples,
)

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
IMU = "sensor_msgs/msg/Imu"
RANGE = "sensor_msgs/msg/Range"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
ODOMETRY = "nav_msgs/msg/Odometry"
TF = "tf2_msgs/msg/TFMessage"
DETECTIONS = "vision_msgs/msg/Detection2DArray"
TF_STATIC = "/tf_static"
DEPTH_MM = 1000.0  # depth_scale of 16-bit depth: millimetres (REP 118)

# encoding -> (channels, conversion to BGR or None)
COLOR_ENCODINGS: dict[str, tuple[int, int | None]] = {
    "bgr8": (3, None),
    "rgb8": (3, cv2.COLOR_RGB2BGR),
    "bgra8": (4, cv2.COLOR_BGRA2BGR),
    "rgba8": (4, cv2.COLOR_RGBA2BGR),
    "mono8": (1, cv2.COLOR_GRAY2BGR),
}
DEPTH_ENCODINGS: dict[str, type[np.generic]] = {
    "16UC1": np.uint16,
    "mono16": np.uint16,
    "32FC1": np.float32,
}

# vision_msgs 4.x (Humble) is no core package, so no typestore has it
VISION_MSGS: dict[str, str] = {
    "vision_msgs/msg/Point2D": "float64 x\nfloat64 y\n",
    "vision_msgs/msg/Pose2D": "vision_msgs/Point2D position\nfloat64 theta\n",
    "vision_msgs/msg/BoundingBox2D": "vision_msgs/Pose2D center\nfloat64 size_x\nfloat64 size_y\n",
    "vision_msgs/msg/ObjectHypothesis": "string class_id\nfloat64 score\n",
    "vision_msgs/msg/ObjectHypothesisWithPose": (
        "vision_msgs/ObjectHypothesis hypothesis\ngeometry_msgs/PoseWithCovariance pose\n"
    ),
    "vision_msgs/msg/Detection2D": (
        "std_msgs/Header header\nvision_msgs/ObjectHypothesisWithPose[] results\n"
        "vision_msgs/BoundingBox2D bbox\nstring id\n"
    ),
    "vision_msgs/msg/Detection2DArray": (
        "std_msgs/Header header\nvision_msgs/Detection2D[] detections\n"
    ),
}

# what rosbags and its storages raise on a bag they cannot read
_BAG_ERRORS = (
    AnyReaderError,
    ReaderError,
    sqlite3.Error,
    OSError,
    ValueError,
    KeyError,
    struct.error,
)


def one_line(exc: BaseException) -> str:
    """An exception's text on one line (YAML errors span several)."""
    return " ".join(str(exc).split())


@cache
def humble_typestore() -> Typestore:
    """ROS 2 Humble's message types plus vision_msgs' 2D detections."""
    store = get_typestore(Stores.ROS2_HUMBLE)
    for name, text in VISION_MSGS.items():
        store.register(get_types_from_msg(text, name))
    return store


@dataclass(frozen=True)
class _Role:
    key: str  # the BagTopics field
    what: str
    msgtypes: tuple[str, ...]  # accepted when named in the config
    guess: tuple[str, ...]  # considered when guessing


_ROLES = (
    _Role("color", "colour image", (IMAGE, COMPRESSED), (IMAGE, COMPRESSED)),
    _Role("depth", "depth image", (IMAGE, COMPRESSED), (IMAGE, COMPRESSED)),
    _Role("camera_info", "camera info", (CAMERA_INFO,), (CAMERA_INFO,)),
    _Role("imu", "IMU", (IMU,), (IMU,)),
    _Role("range", "rangefinder", (RANGE,), (RANGE,)),
    # /tf carries every moving frame: it is ground truth only when named
    _Role("groundtruth", "ground truth", (POSE_STAMPED, ODOMETRY, TF), (POSE_STAMPED, ODOMETRY)),
    _Role("detections", "detections", (DETECTIONS,), (DETECTIONS,)),
)


@dataclass(frozen=True)
class TopicInfo:
    """One topic of a bag: message count, mean rate and the part it plays (if any)."""

    name: str
    msgtype: str
    count: int
    rate_hz: float | None
    role: str | None  # a BagTopics key


# -- opening, reading -------------------------------------------------------------------------


def _check_layout(path: Path) -> None:
    if not path.exists():
        raise InputError(path, "bag not found")
    if path.is_dir() and not (path / "metadata.yaml").is_file():
        raise InputError(
            path / "metadata.yaml",
            "not found: a ROS 2 bag folder needs it (rebuild it with `ros2 bag reindex`, or "
            "open the .db3/.mcap file itself)",
        )


@contextmanager
def _open(path: Path) -> Iterator[AnyReader]:
    _check_layout(path)
    try:
        reader = AnyReader([path], default_typestore=humble_typestore())
        reader.open()
    except _BAG_ERRORS as exc:
        raise InputError(path, f"not a readable ROS 2 bag ({one_line(exc)})") from None
    try:
        yield reader
    finally:
        reader.close()


def _messages(
    reader: AnyReader,
    path: Path,
    topics: list[str],
    start: int | None = None,
    stop: int | None = None,
) -> Iterator[tuple[str, int, Any]]:
    """(topic, log time ns, message) of ``topics`` in log-time order; read errors name the bag."""
    by_topic = reader.topics
    connections = [c for t in topics for c in by_topic[t].connections]
    try:
        for conn, log_ns, raw in reader.messages(connections, start, stop):
            yield conn.topic, log_ns, reader.deserialize(raw, conn.msgtype)
    except _BAG_ERRORS as exc:
        raise InputError(
            path, f"cannot read messages of {', '.join(topics)} ({one_line(exc)})"
        ) from None


def _stamp(header: Any) -> float:
    # integer nanoseconds first: one rounding, so a stamp written from a float reads back equal
    return (header.stamp.sec * 1_000_000_000 + header.stamp.nanosec) / 1_000_000_000


def _float32(value: float) -> float:
    """A float32 field as the shortest decimal that rounds to it: 0.05, not 0.0500000007."""
    return float(str(np.float32(value)))


def _frame_id(name: str) -> str:
    return name.lstrip("/")  # ROS 1 style "/base_link" names the same frame


# -- which topic plays which part ---------------------------------------------------------------


def _image_kind(msgtype: str, msg: Any) -> str:
    """'depth' or 'color', by encoding (Image) or format (CompressedImage)."""
    if msgtype == COMPRESSED:
        return "depth" if "compresseddepth" in msg.format.lower() else "color"
    return "depth" if msg.encoding in DEPTH_ENCODINGS else "color"


def _namespace(topic: str) -> str:
    """The camera namespace of an image or camera_info topic (image_transport's siblings)."""
    base = topic.rstrip("/")
    for suffix in ("/compressed", "/compressedDepth"):
        base = base.removesuffix(suffix)
    return base.rsplit("/", 1)[0]


class _Topics:
    """Resolves roles to topics: the config's names, else the one topic of the right type."""

    def __init__(self, reader: AnyReader, path: Path, names: BagTopics) -> None:
        self.reader = reader
        self.path = path
        self.names = names
        self.types = {t: info.msgtype or "" for t, info in reader.topics.items()}
        self._first: dict[str, Any] = {}

    def first(self, topic: str) -> Any | None:
        """The topic's first message (None when it has none), read once."""
        if topic not in self._first:
            messages = _messages(self.reader, self.path, [topic])
            try:
                self._first[topic] = next((msg for _, _, msg in messages), None)
            finally:
                messages.close()
        return self._first[topic]

    def _listing(self) -> str:
        return ", ".join(f"{t} ({ty})" for t, ty in sorted(self.types.items())) or "none"

    def named(self, role: _Role, topic: str) -> str:
        if topic not in self.types:
            raise InputError(
                self.path,
                f"topic {topic} (reader.bag.{role.key}) is not in the bag; "
                f"it has {self._listing()}",
            )
        if self.types[topic] not in role.msgtypes:
            raise InputError(
                self.path,
                f"topic {topic} (reader.bag.{role.key}) is {self.types[topic]}, the "
                f"{role.what} must be {' or '.join(role.msgtypes)}",
            )
        return topic

    def candidates(self, role: _Role, chosen: dict[str, str]) -> list[str]:
        taken = set(chosen.values())
        found = [t for t, ty in sorted(self.types.items()) if ty in role.guess and t not in taken]
        if role.key in ("color", "depth"):
            found = [t for t in found if self._is_kind(t, role.key)]
        if role.key == "camera_info" and len(found) > 1 and "color" in chosen:
            beside = [t for t in found if _namespace(t) == _namespace(chosen["color"])]
            found = beside or found
        return found

    def _is_kind(self, topic: str, kind: str) -> bool:
        msg = self.first(topic)
        return msg is not None and _image_kind(self.types[topic], msg) == kind

    def resolve(self, strict: bool) -> dict[str, str]:
        """Role key -> topic, for every role the bag has. ``strict``: several candidates for a
        role, or none for colour or depth, is an error (else the role stays unassigned)."""
        chosen: dict[str, str] = {}
        for role in _ROLES:
            name = getattr(self.names, role.key)
            if name is not None:
                chosen[role.key] = self.named(role, name)
                continue
            found = self.candidates(role, chosen)
            if len(found) == 1:
                chosen[role.key] = found[0]
            elif strict and not found and role.key in ("color", "depth"):
                raise self._missing(role)
            elif strict and len(found) > 1:
                raise InputError(
                    self.path,
                    f"{len(found)} topics could be the {role.what}: {', '.join(found)}; choose "
                    f"one with reader.bag.{role.key} (e.g. --set reader.bag.{role.key}={found[0]})",
                )
        return chosen

    def _missing(self, role: _Role) -> InputError:
        return InputError(
            self.path,
            f"no {role.what} topic ({' or '.join(role.guess)}) found; name it with "
            f"reader.bag.{role.key}. The bag has {self._listing()}",
        )


def list_topics(bag: Path, topics: BagTopics | None = None) -> list[TopicInfo]:
    """Every topic of the bag with its type, count, mean rate and guessed role (a role with
    several candidates is left unassigned; opening the sequence says which)."""
    bag = Path(bag)
    with _open(bag) as reader:
        roles = _Topics(reader, bag, topics or BagTopics()).resolve(strict=False)
        role_of = {topic: key for key, topic in roles.items()}
        first: dict[str, int] = {}
        last: dict[str, int] = {}
        counts: dict[str, int] = {}
        try:
            for conn, log_ns, _ in reader.messages():
                first.setdefault(conn.topic, log_ns)
                last[conn.topic] = log_ns
                counts[conn.topic] = counts.get(conn.topic, 0) + 1
        except _BAG_ERRORS as exc:
            raise InputError(bag, f"cannot read messages ({one_line(exc)})") from None
        out = []
        for name, info in sorted(reader.topics.items()):
            n = counts.get(name, 0)
            span = (last[name] - first[name]) / 1e9 if n > 1 else 0.0
            rate = (n - 1) / span if span > 0 else None
            out.append(TopicInfo(name, info.msgtype or "?", n, rate, role_of.get(name)))
        return out


# -- decoding images -----------------------------------------------------------------------


def _pixels(msg: Any, dtype: type[np.generic], channels: int) -> np.ndarray:
    """(H, W, C) array of a raw Image, honouring its row step and byte order."""
    item = np.dtype(dtype).itemsize
    row = msg.width * channels * item
    if msg.step < row or len(msg.data) < msg.step * msg.height:
        raise ValueError(
            f"{len(msg.data)} bytes with step {msg.step} do not hold a {msg.width}x{msg.height} "
            f"{msg.encoding} image"
        )
    rows = np.asarray(msg.data, np.uint8)[: msg.step * msg.height].reshape(msg.height, msg.step)
    order = ">" if msg.is_bigendian else "<"
    wire = np.dtype(dtype).newbyteorder(order)
    values = np.ascontiguousarray(rows[:, :row]).view(wire)
    return values.reshape(msg.height, msg.width, channels).astype(dtype)


def decode_color(msgtype: str, msg: Any) -> np.ndarray:
    """(H, W, 3) uint8 BGR image of an Image (``COLOR_ENCODINGS``) or CompressedImage."""
    if msgtype == COMPRESSED:
        image = cv2.imdecode(np.asarray(msg.data, np.uint8), cv2.IMREAD_COLOR)
        if image is None:
            raise ValueError(f"{msg.format!r} data does not decode")
        return image
    if msg.encoding not in COLOR_ENCODINGS:
        raise ValueError(f"encoding {msg.encoding!r} is not a colour one")
    channels, conversion = COLOR_ENCODINGS[msg.encoding]
    image = _pixels(msg, np.uint8, channels)
    if conversion is None:
        return image
    return cv2.cvtColor(image if channels > 1 else image[:, :, 0], conversion)


def decode_depth(msgtype: str, msg: Any, depth_scale: float = DEPTH_MM) -> np.ndarray:
    """(H, W) float32 metres of an Image (``DEPTH_ENCODINGS``) or 16-bit compressedDepth PNG;
    16-bit values are ``depth_scale`` units per metre, non-finite float depth becomes 0."""
    if msgtype == COMPRESSED:
        # compressed_depth_image_transport: a 12-byte header (format, two floats), then the PNG
        raw = cv2.imdecode(np.asarray(msg.data[12:], np.uint8), cv2.IMREAD_UNCHANGED)
        if raw is None or raw.dtype != np.uint16 or raw.ndim != 2:
            raise ValueError(f"{msg.format!r} data is no 16-bit single-channel PNG")
        return raw.astype(np.float32) / np.float32(depth_scale)
    if msg.encoding not in DEPTH_ENCODINGS:
        raise ValueError(f"encoding {msg.encoding!r} is not a depth one")
    dtype = DEPTH_ENCODINGS[msg.encoding]
    values = _pixels(msg, dtype, 1)[:, :, 0]
    if dtype is np.uint16:
        return values.astype(np.float32) / np.float32(depth_scale)
    return np.where(np.isfinite(values) & (values > 0), values, 0.0).astype(np.float32)


def _check_encoding(role: str, msgtype: str, msg: Any) -> str | None:
    """Why the image message cannot be the role's (None when it can)."""
    if msgtype == COMPRESSED:
        fmt = msg.format
        depth = "compresseddepth" in fmt.lower()
        if role == "color" and depth:
            return f"format {fmt!r} is compressed depth, not colour"
        if role == "depth" and not depth:
            return f"format {fmt!r} is not compressedDepth"
        if depth and (not fmt.startswith(("16UC1", "mono16")) or "png" not in fmt):
            return f"format {fmt!r} is not supported (compressedDepth: 16UC1 or mono16 as png)"
        return None
    table = COLOR_ENCODINGS if role == "color" else DEPTH_ENCODINGS
    if msg.encoding not in table:
        return f"encoding {msg.encoding!r} is not supported ({role}: {', '.join(table)})"
    return None


# -- geometry from messages --------------------------------------------------------------------


def _pose_row(position: Any, orientation: Any) -> list[float]:
    o = orientation
    return [position.x, position.y, position.z, o.x, o.y, o.z, o.w]


def _transform_row(transform: Any) -> list[float]:
    return _pose_row(transform.translation, transform.rotation)


class _StaticTf:
    """The /tf_static tree: T_a_b between any two frames it links, either direction."""

    def __init__(self) -> None:
        self.edges: dict[str, dict[str, np.ndarray]] = {}

    def add(self, parent: str, child: str, T_parent_child: np.ndarray) -> None:
        self.edges.setdefault(parent, {})[child] = T_parent_child
        self.edges.setdefault(child, {})[parent] = np.linalg.inv(T_parent_child)

    def lookup(self, a: str, b: str) -> np.ndarray | None:
        """T_a_b, or None when no chain of static transforms links the frames."""
        found = {a: np.eye(4)}
        queue = deque([a])
        while queue:
            frame = queue.popleft()
            for other, T in self.edges.get(frame, {}).items():
                if other not in found:
                    found[other] = found[frame] @ T
                    queue.append(other)
        return found.get(b)


def _intrinsics(msg: Any, path: Path, topic: str) -> CameraIntrinsics:
    where = f"topic {topic} (reader.bag.camera_info)"
    model = msg.distortion_model
    d = [float(v) for v in msg.d]
    if model not in ("", "plumb_bob", "rational_polynomial") or any(d[5:]):
        raise InputError(
            path,
            f"{where}: distortion {model!r} with {len(d)} coefficients is not supported "
            "(plumb_bob k1 k2 p1 p2 k3)",
        )
    k = [float(v) for v in msg.k]
    if msg.width <= 0 or msg.height <= 0 or k[0] <= 0 or k[4] <= 0:
        raise InputError(path, f"{where}: no calibration (size {msg.width}x{msg.height}, K {k})")
    distortion = tuple((d + [0.0] * 5)[:5])
    return CameraIntrinsics(msg.width, msg.height, k[0], k[4], k[2], k[5], distortion, DEPTH_MM)


# -- what one pass over the bag collects -------------------------------------------------------


@dataclass(frozen=True)
class _ImageIndex:
    """Where the messages of an image topic are: header stamps and log times, by stamp."""

    topic: str
    msgtype: str
    t: np.ndarray  # (N,) s
    log_ns: np.ndarray  # (N,) int64, what finds the message again


@dataclass
class _Scan:
    """Rows of every role's messages as read (log-time order), turned into arrays after."""

    rows: dict[str, list] = field(default_factory=dict)
    frame_ids: dict[str, str] = field(default_factory=dict)  # role -> first message's frame
    first: dict[str, Any] = field(default_factory=dict)  # role -> first message
    tf: _StaticTf = field(default_factory=_StaticTf)

    def add(self, role: str, row: Any) -> None:
        self.rows.setdefault(role, []).append(row)


def _body(scan: _Scan) -> str:
    """The body frame: the IMU's, or the camera's when there is no IMU."""
    return scan.frame_ids.get("imu", scan.frame_ids["color"])


def _sorted_unique(t: np.ndarray, path: Path, topic: str, key: str) -> np.ndarray:
    """Order of ``t`` by time; two messages with one stamp are an error."""
    order = np.argsort(t, kind="stable")
    dup = np.flatnonzero(np.diff(t[order]) <= 0)
    if len(dup):
        raise InputError(
            path, f"topic {topic} (reader.bag.{key}): two messages stamped {t[order][dup[0]]:.9f}"
        )
    return order


class RosbagSequence:
    """A ROS 2 bag read as a sequence; images are decoded only when their frame is yielded.

    ``path`` is a bag folder (with metadata.yaml) or a single .db3/.mcap file. Options as
    TumSequence's; ``topics`` names topics instead of guessing them from message types.
    """

    def __init__(
        self,
        path: Path,
        max_association_dt: float = 0.02,
        groundtruth_max_gap: float = 0.1,
        camera: str | None = None,
        topics: BagTopics | None = None,
    ) -> None:
        self.path = Path(path)
        self.name = (self.path.name if self.path.is_dir() else self.path.stem) or "bag"
        self.notes: list[str] = []  # assumptions made for want of data, for `semfuse info`
        self.accel = None  # accelerometer-only data has no ROS 2 message of its own
        with _open(self.path) as reader:
            resolver = _Topics(reader, self.path, topics or BagTopics())
            self.topics = resolver.resolve(strict=True)
            scan = self._scan(reader, resolver)
        folder = self.path if self.path.is_dir() else self.path.parent
        self._types = {key: resolver.types[topic] for key, topic in self.topics.items()}
        self._color = self._index(scan, "color")
        self._depth = self._index(scan, "depth")
        self.calibration = self._calibration(scan, folder, camera)
        self._pairs = associate(self._color.t, self._depth.t, max_association_dt)
        if len(self._pairs) == 0:
            raise InputError(
                self.path,
                f"no depth image on {self._depth.topic} within {max_association_dt} s "
                f"(reader.max_association_dt) of any colour image on {self._color.topic}",
            )
        self.timestamps = self._color.t[self._pairs[:, 0]]
        self.imu = self._imu(scan)
        self.ranges = self._ranges(scan)
        self.groundtruth = self._groundtruth(scan)
        self._gt_poses, self._gt_valid = (
            self.groundtruth.interpolate(self.timestamps, groundtruth_max_gap)
            if self.groundtruth is not None
            else (None, None)
        )
        self.detections = self._detections(scan)

    # -- the one pass ---------------------------------------------------------------------

    def _scan(self, reader: AnyReader, resolver: _Topics) -> _Scan:
        scan = _Scan()
        role_of = {topic: key for key, topic in self.topics.items()}
        gt_child = self._groundtruth_child(resolver)
        if gt_child is not None:
            scan.frame_ids["groundtruth"] = gt_child
        readers: dict[str, Callable[[float, int, Any], Any]] = {
            "color": lambda t, ns, m: (t, ns),
            "depth": lambda t, ns, m: (t, ns),
            "imu": lambda t, ns, m: (
                t,
                m.angular_velocity.x,
                m.angular_velocity.y,
                m.angular_velocity.z,
                m.linear_acceleration.x,
                m.linear_acceleration.y,
                m.linear_acceleration.z,
            ),
            "range": lambda t, ns, m: (t, _float32(m.range)),
            "detections": lambda t, ns, m: (t, self._detection_list(m)),
        }
        extra = [TF_STATIC] if TF_STATIC in reader.topics else []
        for topic, log_ns, msg in _messages(reader, self.path, [*role_of, *extra]):
            if topic == TF_STATIC:
                for tr in msg.transforms:
                    T = poses_from_tum(np.array(_transform_row(tr.transform)))[0]
                    scan.tf.add(_frame_id(tr.header.frame_id), _frame_id(tr.child_frame_id), T)
                continue
            role = role_of[topic]
            if role == "groundtruth":
                self._scan_groundtruth(scan, resolver.types[topic], msg, gt_child)
                continue
            if role not in scan.first:
                scan.first[role] = msg
                scan.frame_ids[role] = _frame_id(msg.header.frame_id)
            if role in ("color", "depth"):
                why = _check_encoding(role, resolver.types[topic], msg)
                if why is not None:
                    raise InputError(self.path, f"topic {topic} (reader.bag.{role}): {why}")
            if role in readers:
                scan.add(role, readers[role](_stamp(msg.header), log_ns, msg))
        return scan

    def _groundtruth_child(self, resolver: _Topics) -> str | None:
        """The frame the ground truth is of (None: Odometry's child_frame_id, read per message)."""
        if "groundtruth" not in self.topics:
            return None
        if resolver.names.groundtruth_frame is not None:
            return _frame_id(resolver.names.groundtruth_frame)
        if resolver.types[self.topics["groundtruth"]] == ODOMETRY:
            return None
        for role in ("imu", "color"):  # the body frame, as _body() will find it
            msg = resolver.first(self.topics[role]) if role in self.topics else None
            if msg is not None:
                return _frame_id(msg.header.frame_id)
        return ""

    def _scan_groundtruth(self, scan: _Scan, msgtype: str, msg: Any, child: str | None) -> None:
        if msgtype == TF:
            for tr in msg.transforms:
                if _frame_id(tr.child_frame_id) == child:
                    scan.add("groundtruth", (_stamp(tr.header), *_transform_row(tr.transform)))
            return
        if msgtype == ODOMETRY:
            scan.frame_ids.setdefault("groundtruth", _frame_id(msg.child_frame_id))
        pose = msg.pose.pose if msgtype == ODOMETRY else msg.pose
        scan.add("groundtruth", (_stamp(msg.header), *_pose_row(pose.position, pose.orientation)))

    # -- turning rows into the reader's data ----------------------------------------------

    def _index(self, scan: _Scan, role: str) -> _ImageIndex:
        topic = self.topics[role]
        rows = scan.rows.get(role, [])
        if not rows:
            raise InputError(self.path, f"topic {topic} (reader.bag.{role}) has no messages")
        t = np.array([r[0] for r in rows], dtype=np.float64)
        ns = np.array([r[1] for r in rows], dtype=np.int64)
        order = _sorted_unique(t, self.path, topic, role)
        return _ImageIndex(topic, self._types[role], t[order], ns[order])

    def _calibration(self, scan: _Scan, folder: Path, camera: str | None) -> Calibration:
        depth = scan.first["depth"]
        depth_16bit = self._types["depth"] == COMPRESSED or depth.encoding != "32FC1"
        if camera is not None or (folder / "calibration.yaml").is_file():
            calibration = load_calibration(folder, camera)
            self.notes.append(
                f"calibration from {folder / 'calibration.yaml'}"
                if camera is None
                else f"TUM {camera} intrinsics"
            )
        else:
            calibration = self._calibration_from_messages(scan)
        scale = calibration.camera.depth_scale
        if depth_16bit and scale != DEPTH_MM:
            self.notes.append(
                f"16-bit depth read as millimetres, not the calibration's {scale:g}/m"
            )
            calibration = replace(
                calibration, camera=replace(calibration.camera, depth_scale=DEPTH_MM)
            )
        return calibration

    def _calibration_from_messages(self, scan: _Scan) -> Calibration:
        if "camera_info" not in scan.first:
            raise InputError(
                self.path,
                "no calibration: the bag has no sensor_msgs/CameraInfo message "
                "(name its topic with reader.bag.camera_info) and its folder no calibration.yaml",
            )
        topic = self.topics["camera_info"]
        intrinsics = _intrinsics(scan.first["camera_info"], self.path, topic)
        body = _body(scan)
        camera_frame = scan.frame_ids["color"]
        rangefinder = None
        if "range" in scan.first:
            first = scan.first["range"]
            T_rf = self._static(scan, body, scan.frame_ids["range"], "T_body_rangefinder")
            rangefinder = RangefinderSpec(
                T_rf, _float32(first.min_range), _float32(first.max_range)
            )
        if "imu" in self.topics:
            self.notes.append("no IMU noise model: no ROS message has one (give calibration.yaml)")
        return Calibration(
            camera=intrinsics,
            T_body_camera=self._static(scan, body, camera_frame, "T_body_camera"),
            rangefinder=rangefinder,
        )

    def _static(self, scan: _Scan, a: str, b: str, what: str) -> np.ndarray:
        T = scan.tf.lookup(a, b)
        if T is None:
            self.notes.append(f"{what} = identity: no /tf_static transform from {a!r} to {b!r}")
            return np.eye(4)
        return T

    def _imu(self, scan: _Scan) -> ImuSamples | None:
        if "imu" not in self.topics:
            return None
        rows = np.array(scan.rows.get("imu", []), dtype=np.float64).reshape(-1, 7)
        rows = rows[np.argsort(rows[:, 0], kind="stable")]
        return ImuSamples(rows[:, 0], rows[:, 1:4], rows[:, 4:7])

    def _ranges(self, scan: _Scan) -> RangeSamples | None:
        if "range" not in self.topics:
            return None
        rows = np.array(scan.rows.get("range", []), dtype=np.float64).reshape(-1, 2)
        rows = rows[np.argsort(rows[:, 0], kind="stable")]
        rows = rows[np.isfinite(rows[:, 1])]  # +-inf: no return or too close (REP 117)
        if (rows[:, 1] < 0).any():
            at = rows[np.argmax(rows[:, 1] < 0), 0]
            raise InputError(
                self.path,
                f"topic {self.topics['range']} (reader.bag.range): negative range at {at:.9f}",
            )
        return RangeSamples(rows[:, 0], rows[:, 1])

    def _groundtruth(self, scan: _Scan) -> Trajectory | None:
        if "groundtruth" not in self.topics:
            return None
        topic = self.topics["groundtruth"]
        rows = np.array(scan.rows.get("groundtruth", []), dtype=np.float64).reshape(-1, 8)
        if len(rows) == 0:
            raise InputError(
                self.path,
                f"topic {topic} (reader.bag.groundtruth) has no pose of frame "
                f"{scan.frame_ids.get('groundtruth', '')!r} (reader.bag.groundtruth_frame)",
            )
        rows = rows[np.argsort(rows[:, 0], kind="stable")]
        rows = rows[np.r_[True, np.diff(rows[:, 0]) > 0]]  # a repeated stamp adds nothing
        T_frame_camera = self._groundtruth_offset(scan, scan.frame_ids["groundtruth"], topic)
        return Trajectory(rows[:, 0], poses_from_tum(rows[:, 1:]) @ T_frame_camera)

    def _groundtruth_offset(self, scan: _Scan, frame: str, topic: str) -> np.ndarray:
        """T_frame_camera: how the ground truth's frame holds the camera."""
        camera_frame = scan.frame_ids["color"]
        if frame == camera_frame:
            return np.eye(4)
        if frame == _body(scan):
            return self.calibration.T_body_camera
        T = scan.tf.lookup(frame, camera_frame)
        if T is None:
            raise InputError(
                self.path,
                f"topic {topic} (reader.bag.groundtruth) is the pose of {frame!r}, and no "
                f"/tf_static transform links it to the camera frame {camera_frame!r} "
                "(set reader.bag.groundtruth_frame)",
            )
        return T

    def _detections(self, scan: _Scan) -> dict[float, list[Detection]] | None:
        if "detections" not in self.topics:
            return None
        topic = self.topics["detections"]
        t_color = self._color.t
        out: dict[float, list[Detection]] = {}
        for t, detections in scan.rows.get("detections", []):
            i = int(np.clip(np.searchsorted(t_color, t - 1e-6), 0, len(t_color) - 1))
            if abs(t_color[i] - t) > 1e-6:
                raise InputError(
                    self.path,
                    f"topic {topic} (reader.bag.detections): stamp {t:.9f} is no colour image's",
                )
            out.setdefault(float(t_color[i]), []).extend(detections)
        return out

    def _detection_list(self, msg: Any) -> list[Detection]:
        try:
            found = [_detection(d) for d in msg.detections]
        except ValueError as exc:
            topic = self.topics["detections"]
            raise InputError(
                self.path,
                f"topic {topic} (reader.bag.detections), stamp {_stamp(msg.header):.9f}: {exc}",
            ) from None
        return [d for d in found if d is not None]

    # -- frames ---------------------------------------------------------------------------

    def __len__(self) -> int:
        return len(self._pairs)

    @property
    def groundtruth_at_frames(self) -> tuple[np.ndarray, np.ndarray] | None:
        """(N, 4, 4) interpolated ground truth at frame times and its (N,) validity mask."""
        return None if self._gt_poses is None else (self._gt_poses, self._gt_valid)

    def __iter__(self) -> Iterator[Frame]:
        with _open(self.path) as reader:
            prev = -np.inf
            for index in range(len(self)):
                frame = self._frame(reader, index, prev)
                prev = frame.timestamp
                yield frame

    def frame(self, index: int, since: float | None = None) -> Frame:
        """Frame ``index``; sensor samples are those after ``since`` (default: previous frame)."""
        if not -len(self) <= index < len(self):
            raise IndexError(f"frame {index} of a {len(self)}-frame sequence")
        index = int(index) % len(self)
        if since is None:
            since = float(self.timestamps[index - 1]) if index > 0 else -np.inf
        with _open(self.path) as reader:
            return self._frame(reader, index, since)

    def _fetch(self, reader: AnyReader, images: _ImageIndex, i: int) -> Any:
        ns = int(images.log_ns[i])
        for _, _, msg in _messages(reader, self.path, [images.topic], ns, ns + 1):
            if _stamp(msg.header) == images.t[i]:
                return msg
        raise InputError(self.path, f"topic {images.topic}: image {images.t[i]:.9f} vanished")

    def _decode(self, images: _ImageIndex, role: str, msg: Any) -> np.ndarray:
        try:
            if role == "color":
                return decode_color(images.msgtype, msg)
            return decode_depth(images.msgtype, msg, self.calibration.camera.depth_scale)
        except ValueError as exc:
            raise InputError(
                self.path,
                f"topic {images.topic} (reader.bag.{role}), image {_stamp(msg.header):.9f}: {exc}",
            ) from None

    def _frame(self, reader: AnyReader, index: int, since: float) -> Frame:
        i_color, i_depth = self._pairs[index]
        t = float(self._color.t[i_color])
        color = self._decode(self._color, "color", self._fetch(reader, self._color, i_color))
        depth = self._decode(self._depth, "depth", self._fetch(reader, self._depth, i_depth))
        cam = self.calibration.camera
        sizes = {
            f"depth image {self._depth.t[i_depth]:.9f} on {self._depth.topic}": depth.shape[::-1],
            f"calibration ({cam.width}x{cam.height})": (cam.width, cam.height),
        }
        for what, (w, h) in sizes.items():
            if (w, h) != (color.shape[1], color.shape[0]):
                raise InputError(
                    self.path,
                    f"{what} is {w}x{h}, the colour image {t:.9f} on {self._color.topic} is "
                    f"{color.shape[1]}x{color.shape[0]}",
                )
        gt = None
        if self._gt_poses is not None and self._gt_valid[index]:
            gt = self._gt_poses[index]
        return Frame(
            index=index,
            timestamp=t,
            color=color,
            depth=depth,
            depth_timestamp=float(self._depth.t[i_depth]),
            detections=None if self.detections is None else self.detections.get(t, []),
            imu=None if self.imu is None else _slice(self.imu, since, t),
            accel=None,
            ranges=None if self.ranges is None else _slice(self.ranges, since, t),
            T_world_camera=gt,
        )


def _detection(msg: Any) -> Detection | None:
    """A vision_msgs Detection2D as a Detection (None: no hypothesis); ValueError if invalid."""
    if not msg.results:
        return None
    best = max(msg.results, key=lambda r: r.hypothesis.score)
    name, score = best.hypothesis.class_id, float(best.hypothesis.score)
    box = msg.bbox
    center = box.center.position
    if not 0.0 <= score <= 1.0:
        raise ValueError(f"score {score} of {name!r} outside [0, 1]")
    if box.size_x < 0 or box.size_y < 0:
        raise ValueError(f"negative box size for {name!r}")
    half = np.array([box.size_x, box.size_y]) / 2.0
    c = np.array([center.x, center.y])
    return Detection(name, score, np.concatenate([c - half, c + half]))


__all__ = [
    "BagTopics",
    "RosbagSequence",
    "TopicInfo",
    "decode_color",
    "decode_depth",
    "humble_typestore",
    "list_topics",
]

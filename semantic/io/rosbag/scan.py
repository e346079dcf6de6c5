"""The one pass over a bag: every role's messages as rows (log-time order), the first
message and frame of each role, and the /tf_static tree; images stay in the bag."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rosbags.highlevel import AnyReader

from semantic.errors import InputError
from semantic.io.rosbag.bag import float32, frame_id, messages, stamp
from semantic.io.rosbag.detections import detection_list
from semantic.io.rosbag.images import check_encoding
from semantic.io.rosbag.tf import StaticTf, pose_row, transform_row
from semantic.io.rosbag.topics import TopicResolver
from semantic.io.rosbag.typestore import ODOMETRY, TF, TF_STATIC


@dataclass
class Scan:
    """What the pass collects; ``topics`` and ``types`` map roles to topics and message types."""

    path: Path
    topics: dict[str, str]
    types: dict[str, str]
    rows: dict[str, list] = field(default_factory=dict)
    frame_ids: dict[str, str] = field(default_factory=dict)  # role -> first message's frame
    first: dict[str, Any] = field(default_factory=dict)  # role -> first message
    tf: StaticTf = field(default_factory=StaticTf)

    def add(self, role: str, row: Any) -> None:
        self.rows.setdefault(role, []).append(row)


def body(scan: Scan) -> str:
    """The body frame: the IMU's, or the camera's when there is no IMU."""
    return scan.frame_ids.get("imu", scan.frame_ids["color"])


def scan_bag(reader: AnyReader, resolver: TopicResolver, topics: dict[str, str]) -> Scan:
    """Read the messages of ``topics`` (role -> topic) and /tf_static once, checking images'
    encodings on the way."""
    path = resolver.path
    scan = Scan(path, topics, {key: resolver.types[topic] for key, topic in topics.items()})
    role_of = {topic: key for key, topic in topics.items()}
    gt_child = _groundtruth_child(resolver, topics)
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
        "range": lambda t, ns, m: (t, float32(m.range)),
        "detections": lambda t, ns, m: (t, detection_list(m, path, topics["detections"])),
    }
    extra = [TF_STATIC] if TF_STATIC in reader.topics else []
    for topic, log_ns, msg in messages(reader, path, [*role_of, *extra]):
        if topic == TF_STATIC:
            scan.tf.add_message(msg)
            continue
        role = role_of[topic]
        if role == "groundtruth":
            _add_groundtruth(scan, resolver.types[topic], msg, gt_child)
            continue
        if role not in scan.first:
            scan.first[role] = msg
            scan.frame_ids[role] = frame_id(msg.header.frame_id)
        if role in ("color", "depth"):
            why = check_encoding(role, resolver.types[topic], msg)
            if why is not None:
                raise InputError(path, f"topic {topic} (reader.bag.{role}): {why}")
        if role in readers:
            scan.add(role, readers[role](stamp(msg.header), log_ns, msg))
    return scan


def _groundtruth_child(resolver: TopicResolver, topics: dict[str, str]) -> str | None:
    """The frame the ground truth is of (None: Odometry's child_frame_id, read per message)."""
    if "groundtruth" not in topics:
        return None
    if resolver.names.groundtruth_frame is not None:
        return frame_id(resolver.names.groundtruth_frame)
    if resolver.types[topics["groundtruth"]] == ODOMETRY:
        return None
    for role in ("imu", "color"):  # the body frame, as body() will find it
        msg = resolver.first(topics[role]) if role in topics else None
        if msg is not None:
            return frame_id(msg.header.frame_id)
    return ""


def _add_groundtruth(scan: Scan, msgtype: str, msg: Any, child: str | None) -> None:
    """The message's rows [t, tx, ty, tz, qx, qy, qz, qw] of the ground-truth frame."""
    if msgtype == TF:
        for tr in msg.transforms:
            if frame_id(tr.child_frame_id) == child:
                scan.add("groundtruth", (stamp(tr.header), *transform_row(tr.transform)))
        return
    if msgtype == ODOMETRY:
        scan.frame_ids.setdefault("groundtruth", frame_id(msg.child_frame_id))
    pose = msg.pose.pose if msgtype == ODOMETRY else msg.pose
    scan.add("groundtruth", (stamp(msg.header), *pose_row(pose.position, pose.orientation)))

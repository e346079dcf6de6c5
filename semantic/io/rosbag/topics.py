"""Which topic plays which part (colour, depth, IMU, ...): named in the config, else guessed
from message types, and the listing of a bag's topics with the role of each."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rosbags.highlevel import AnyReader

from semantic.errors import InputError
from semantic.io.rosbag.bag import BAG_ERRORS, messages, one_line, open_bag
from semantic.io.rosbag.images import image_kind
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
)
from semantic.io.rosbag_config import BagTopics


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


def _namespace(topic: str) -> str:
    """The camera namespace of an image or camera_info topic (image_transport's siblings)."""
    base = topic.rstrip("/")
    for suffix in ("/compressed", "/compressedDepth"):
        base = base.removesuffix(suffix)
    return base.rsplit("/", 1)[0]


class TopicResolver:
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
            found = messages(self.reader, self.path, [topic])
            try:
                self._first[topic] = next((msg for _, _, msg in found), None)
            finally:
                found.close()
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
        return msg is not None and image_kind(self.types[topic], msg) == kind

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
    with open_bag(bag) as reader:
        roles = TopicResolver(reader, bag, topics or BagTopics()).resolve(strict=False)
        role_of = {topic: key for key, topic in roles.items()}
        first: dict[str, int] = {}
        last: dict[str, int] = {}
        counts: dict[str, int] = {}
        try:
            for conn, log_ns, _ in reader.messages():
                first.setdefault(conn.topic, log_ns)
                last[conn.topic] = log_ns
                counts[conn.topic] = counts.get(conn.topic, 0) + 1
        except BAG_ERRORS as exc:
            raise InputError(bag, f"cannot read messages ({one_line(exc)})") from None
        out = []
        for name, info in sorted(reader.topics.items()):
            n = counts.get(name, 0)
            span = (last[name] - first[name]) / 1e9 if n > 1 else 0.0
            rate = (n - 1) / span if span > 0 else None
            out.append(TopicInfo(name, info.msgtype or "?", n, rate, role_of.get(name)))
        return out

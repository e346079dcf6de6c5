"""RosbagSequence: a bag read as a sequence, frames assembled as TumSequence's are."""

from __future__ import annotations

import warnings
from contextlib import AbstractContextManager
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.highlevel import AnyReader

from semantic.errors import InputError
from semantic.io.rosbag.bag import messages, open_bag, stamp
from semantic.io.rosbag.calibration import bag_calibration
from semantic.io.rosbag.detections import detections_by_image
from semantic.io.rosbag.groundtruth import groundtruth_trajectory
from semantic.io.rosbag.images import decode_color, decode_depth
from semantic.io.rosbag.samples import ImageIndex, image_index, imu_samples, range_samples
from semantic.io.rosbag.scan import scan_bag
from semantic.io.rosbag.topics import TopicResolver
from semantic.io.rosbag_config import BagTopics
from semantic.io.sequence import FrameSequence


def _numbered_classes(reader: AnyReader, topics: dict[str, str]) -> bool:
    """The detections topic is ROS 1 vision_msgs' (class ids by number): a ROS 1 bag stores
    its definitions, and Humble's layout (e.g. from rosbags-convert) names classes."""
    if reader.is2:
        return False
    (conn,) = [c for c in reader.connections if c.topic == topics["detections"]][:1]
    return "class_id" not in conn.msgdef.data


class RosbagSequence(FrameSequence[AnyReader]):
    """A ROS bag read as a sequence; images are decoded only when their frame is yielded.

    ``path`` is a ROS 2 bag folder (with metadata.yaml), a single .db3/.mcap file, or a ROS 1
    .bag file (or a folder holding one). Options as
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
        with open_bag(self.path) as reader:
            resolver = TopicResolver(reader, self.path, topics or BagTopics())
            self.topics = resolver.resolve(strict=True)
            if "detections" in self.topics and _numbered_classes(reader, self.topics):
                self._skip_ros1_detections(self.topics.pop("detections"))
            scan = scan_bag(reader, resolver, self.topics)
        folder = self.path if self.path.is_dir() else self.path.parent
        self._color = image_index(scan, "color")
        self._depth = image_index(scan, "depth")
        self.calibration = bag_calibration(scan, folder, camera, self.notes)
        self._pair_frames(self._color.t, self._depth.t, max_association_dt)
        if len(self) == 0:
            raise InputError(
                self.path,
                f"no depth image on {self._depth.topic} within {max_association_dt} s "
                f"(reader.max_association_dt) of any colour image on {self._color.topic}",
            )
        self.imu = imu_samples(scan)
        self.ranges = range_samples(scan)
        self._set_groundtruth(groundtruth_trajectory(scan, self.calibration), groundtruth_max_gap)
        self.detections = self._at_capture_times(
            detections_by_image(
                scan.rows.get("detections", []),
                self._color.t,
                self.path,
                self.topics["detections"],
            )
            if "detections" in self.topics
            else None
        )

    def _skip_ros1_detections(self, topic: str) -> None:
        message = (
            f"{self.path}: detections on {topic} are not read: ROS 1's vision_msgs name "
            "classes by number with no names table; the run detects on the images (a ROS 2 "
            "bag carries them)"
        )
        self.notes.append(message)
        warnings.warn(message, stacklevel=3)

    def _image_source(self) -> AbstractContextManager[AnyReader]:
        return open_bag(self.path)  # once per run of frames: opening a bag reads its index

    def _read_color(self, source: AnyReader, i: int) -> np.ndarray:
        return self._decode(self._color, "color", self._fetch(source, self._color, i))

    def _read_depth(self, source: AnyReader, i: int) -> np.ndarray:
        return self._decode(self._depth, "depth", self._fetch(source, self._depth, i))

    def _fetch(self, reader: AnyReader, images: ImageIndex, i: int) -> Any:
        """Image message ``i``, found again by its log time."""
        ns = int(images.log_ns[i])
        for _, _, msg in messages(reader, self.path, [images.topic], ns, ns + 1):
            if stamp(msg.header) == images.t[i]:
                return msg
        raise InputError(self.path, f"topic {images.topic}: image {images.t[i]:.9f} vanished")

    def _decode(self, images: ImageIndex, role: str, msg: Any) -> np.ndarray:
        cam = self.calibration.camera
        size = (cam.width, cam.height)
        try:
            if role == "color":
                return decode_color(images.msgtype, msg, size)
            return decode_depth(images.msgtype, msg, cam.depth_scale, size)
        except ValueError as exc:
            raise InputError(
                self.path,
                f"topic {images.topic} (reader.bag.{role}), image {stamp(msg.header):.9f}: {exc}",
            ) from None

    def _depth_size_error(
        self, i_color: int, i_depth: int, color: tuple[int, int], depth: tuple[int, int]
    ) -> InputError:
        what = f"depth image {self._depth.t[i_depth]:.9f} on {self._depth.topic}"
        return self._size_error(what, depth, i_color, color)

    def _calibration_size_error(self, i_color: int, color: tuple[int, int]) -> InputError:
        cam = self.calibration.camera
        what = f"calibration ({cam.width}x{cam.height})"
        return self._size_error(what, (cam.width, cam.height), i_color, color)

    def _size_error(
        self, what: str, size: tuple[int, int], i_color: int, color: tuple[int, int]
    ) -> InputError:
        """``what`` is (width, height) ``size``, not colour image ``i_color``'s ``color``."""
        return InputError(
            self.path,
            f"{what} is {size[0]}x{size[1]}, the colour image {self._color.t[i_color]:.9f} on "
            f"{self._color.topic} is {color[0]}x{color[1]}",
        )

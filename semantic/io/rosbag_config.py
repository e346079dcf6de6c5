"""Which topics of a bag play which part, and the frames a result bag names (kept apart from
the reader and writer: no rosbags import)."""

from __future__ import annotations

from pydantic import Field

from semantic.config import StrictModel


class BagTopics(StrictModel):
    """Topic names in a ROS 2 bag; null: the one topic of the right message type."""

    color: str | None = Field(None, description="colour images: Image or CompressedImage")
    depth: str | None = Field(
        None, description="depth on colour: Image 16UC1/mono16 mm, 32FC1 m, compressedDepth"
    )
    camera_info: str | None = Field(None, description="CameraInfo of the colour camera")
    imu: str | None = Field(None, description="Imu; its frame_id is the body frame")
    range: str | None = Field(None, description="Range of the downward rangefinder")
    groundtruth: str | None = Field(
        None, description="PoseStamped or Odometry; /tf only when named here"
    )
    groundtruth_frame: str | None = Field(
        None, description="frame the ground truth is of (null: Odometry child, else IMU frame)"
    )
    detections: str | None = Field(None, description="vision_msgs/Detection2DArray to replay")


class RosFrames(StrictModel):
    """The TF frame names of a result bag (REP 105: map -> odom -> base_link)."""

    map: str = Field("map", description="fixed world frame the map's poses are in")
    odom: str = Field("odom", description="odometry frame (one global estimator: map = odom)")
    base_link: str = Field("base_link", description="the body (IMU) frame")
    camera: str = Field("camera_color_optical_frame", description="the camera's optical frame")

"""Reader of ROS 2 bags (sqlite3 ``.db3`` or ``.mcap``) and ROS 1 bags (``.bag``) through
rosbags: no ROS installation. ROS 1 messages read as their ROS 2 counterparts (rosbags maps the
names; CameraInfo's capitalised matrices are read as well).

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

from semantic.io.rosbag.bag import one_line
from semantic.io.rosbag.images import decode_color, decode_depth
from semantic.io.rosbag.reader import RosbagSequence
from semantic.io.rosbag.topics import TopicInfo, list_topics
from semantic.io.rosbag.typestore import humble_typestore
from semantic.io.rosbag_config import BagTopics

__all__ = [
    "BagTopics",
    "RosbagSequence",
    "TopicInfo",
    "decode_color",
    "decode_depth",
    "humble_typestore",
    "list_topics",
    "one_line",
]

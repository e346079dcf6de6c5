"""Settings of the whole semantic front-end, one section per stage."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field

from semantic.config import StrictModel
from semantic.frontend.describe import DescriptorConfig
from semantic.frontend.icp import IcpConfig
from semantic.frontend.lift import LiftConfig
from semantic.frontend.match import MatchConfig
from semantic.frontend.odometry import OdometryConfig
from semantic.frontend.pose import PoseConfig
from semantic.mapping.builder import MappingConfig

# COCO classes that move (both spellings: Ultralytics YOLO's and FastestDet's coco.names):
# landmarks must stay put, so they are neither mapped nor used to localize
MOVING_CLASSES: tuple[str, ...] = (
    "person",
    "bicycle",
    "car",
    "motorcycle",
    "motorbike",
    "airplane",
    "aeroplane",
    "bus",
    "train",
    "truck",
    "boat",
    "bird",
    "cat",
    "dog",
    "horse",
    "sheep",
    "cow",
    "elephant",
    "bear",
    "zebra",
    "giraffe",
)


class DetectorConfig(StrictModel):
    source: Literal["auto", "replay", "model"] = Field(
        "auto", description="auto: replay detections.txt when the sequence has one, else the model"
    )
    kind: Literal["auto", "yolo", "fastestdet"] = Field(
        "auto", description="network output layout; auto picks it from the output shape"
    )
    model_path: Path | None = Field(
        None, description="ONNX model file; null: the FastestDet (COCO) shipped with semfuse"
    )
    names_path: Path | None = Field(None, description="class names file, one per line")
    conf_threshold: float = Field(0.35, ge=0, le=1, description="box score threshold (-)")
    iou_threshold: float = Field(0.45, ge=0, le=1, description="NMS overlap threshold (-)")
    max_detections: int = Field(100, ge=1, description="boxes kept per frame")
    threads: int = Field(
        1,
        ge=1,
        le=64,
        description="onnxruntime intra-op threads: the detector runs on the reading thread "
        "beside the front-end, so a second compute thread of its own competes with it",
    )
    class_map: dict[str, str] = Field(
        default_factory=dict, description="rename detector classes to map classes"
    )


class FrontendConfig(StrictModel):
    detector: DetectorConfig = DetectorConfig()
    lift: LiftConfig = LiftConfig()
    descriptors: DescriptorConfig = DescriptorConfig()
    matching: MatchConfig = MatchConfig()
    pose: PoseConfig = PoseConfig()
    icp: IcpConfig = IcpConfig()
    odometry: OdometryConfig = OdometryConfig()
    use_icp: bool = Field(True, description="refine semantic poses by ICP against map clouds")
    use_odometry: bool = Field(
        True, description="frame-to-frame depth odometry, for tracking and fusion"
    )
    map_tracking: bool = Field(
        True,
        description="a frame without a semantic fix is aligned to the map's clouds from the "
        "predicted pose (ICP); accepted, it is a fix that needs no object, with the "
        "directions the geometry leaves free inflated",
    )
    map_tracking_max_sigma: float = Field(
        0.05,
        gt=0,
        description="map tracking runs only from a prediction whose position std (largest "
        "axis) is at most this: three of it must fall inside ICP's capture range, or ICP "
        "settles where it started and reports the geometry's confidence there (m)",
    )
    map_tracking_max_sigma_deg: float = Field(
        3.0, gt=0, description="and whose rotation std (largest axis) is at most this (deg)"
    )
    prior_search_directions: int = Field(
        3,
        ge=0,
        le=6,
        description="ICP from a prior wider than map tracking's limits (a prediction carried "
        "across a gap) starts also from seeds at 1 and 2 std along the prior's widest this "
        "many directions, and the accepted result of lowest cost wins: from the prior alone "
        "ICP settles in the nearest basin, often a wrong one (0: from the prior alone) (-)",
    )
    stale_prior: float = Field(
        0.2,
        ge=0,
        description="a prior nothing carried for longer than this (without an estimator's "
        "prediction, the estimate of a frame before a gap the odometry did not bridge, or the "
        "last fix) seeds no ICP and has no single objects associated from it: the camera may "
        "have turned anywhere meanwhile, while its covariance is still that of before (s)",
    )
    association_max_sigma: float = Field(
        0.5,
        gt=0,
        description="a frame without a fix has its objects associated with landmarks one by "
        "one only from a prediction whose position std (largest axis) is at most this (m)",
    )
    association_max_sigma_deg: float = Field(
        5.0,
        gt=0,
        description="and whose rotation std (largest axis) is at most this: turned by more, "
        "the nearest landmark of a class is often another (deg)",
    )
    two_object_poses: bool = Field(
        True,
        description="with gravity from an IMU, two matched objects give a pose (roll and "
        "pitch from gravity, heading from the pair), refined by ICP like any other",
    )
    min_objects: int = Field(3, ge=3, description="frames with fewer lifted objects are skipped")
    max_see_through: float = Field(
        0.15,
        ge=0,
        le=1,
        description="a fix is rejected when the frame's depth reads clearly beyond more than "
        "this share of the map's surface points in view (farther by 3 std of the depth noise, "
        "5 cm and 3 % of the range): the pose puts surfaces where the camera saw free space "
        "(-)",
    )
    range_tolerance: float = Field(
        0.15, gt=0, description="a pose this far below the rangefinder's height is rejected (m)"
    )
    max_tilt_error: float = Field(
        15.0,
        gt=0,
        le=180,
        description="a pose that tilts the camera this far from the measured down direction "
        "is rejected: objects at similar heights (a desk's) match as well upside down "
        "(fr1/rpy's accelerometer alone: 1.9 deg median error, 11 at most) (deg)",
    )
    border_margin: float = Field(
        2.0, ge=0, description="boxes this close to the image edge count as truncated (px)"
    )
    tracking_timeout: float = Field(
        1.0, ge=0, description="a fix this recent gates candidates spatially (s)"
    )
    ignore_classes: list[str] = Field(
        default_factory=lambda: list(MOVING_CLASSES),
        description="moving classes, neither mapped nor used to localize (names after class_map)",
    )


__all__ = ["DetectorConfig", "FrontendConfig", "MappingConfig"]

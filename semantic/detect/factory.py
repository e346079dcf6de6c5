"""Building a detector from configuration values."""

from __future__ import annotations

from contextlib import ExitStack
from pathlib import Path
from typing import Literal

from semantic.detect.base import Detector, ModelFormatError, format_shape
from semantic.detect.builtin import shipped_fastestdet
from semantic.detect.fastestdet import FastestDetDetector, fits_fastestdet_layout
from semantic.detect.onnx_model import OnnxModel, load_onnx_model
from semantic.detect.yolo import YoloDetector, fits_yolo_layout
from semantic.errors import ConfigError

DetectorKind = Literal["yolo", "fastestdet", "auto"]
KINDS: tuple[str, ...] = ("yolo", "fastestdet", "auto")
CONFIG_SOURCE = "detector config"


def model_layout(model: OnnxModel) -> Literal["yolo", "fastestdet"]:
    """The detector layout the model's output shape fits."""
    if fits_yolo_layout(model.output_shape):
        return "yolo"
    if fits_fastestdet_layout(model.output_shape):
        return "fastestdet"
    raise ModelFormatError(
        model.path,
        f"output shape {format_shape(model.output_shape)} fits neither the YOLOv8/YOLO11 layout "
        "1x(4+C)xN nor the FastestDet layout 1x(5+C)xHxW",
        model.output_shape,
    )


def create_detector(
    kind: str,
    model_path: Path | None,
    names_path: Path | None,
    conf_threshold: float,
    iou_threshold: float,
    max_detections: int = 100,
    intra_op_threads: int = 2,
) -> Detector:
    """A network detector of ``kind`` ("yolo", "fastestdet" or "auto": chosen from the output
    shape). Without ``model_path`` it is the FastestDet shipped with the package. Without
    ``names_path`` the names come from the model metadata (FastestDet: from coco.names beside
    the model first)."""
    if kind not in KINDS:
        raise ConfigError(CONFIG_SOURCE, "kind", f"{kind!r} is not one of {', '.join(KINDS)}")
    if model_path is None and kind == "yolo":
        raise ConfigError(
            CONFIG_SOURCE,
            "model_path",
            "detector kind 'yolo' needs a model file (the shipped model is FastestDet)",
        )
    for key, value in (("conf_threshold", conf_threshold), ("iou_threshold", iou_threshold)):
        if not 0.0 <= value <= 1.0:
            raise ConfigError(CONFIG_SOURCE, key, f"{value} is outside [0, 1]")
    if max_detections < 1:
        raise ConfigError(CONFIG_SOURCE, "max_detections", f"{max_detections} is below 1")
    if intra_op_threads < 1:
        raise ConfigError(CONFIG_SOURCE, "intra_op_threads", f"{intra_op_threads} is below 1")
    with ExitStack() as stack:
        if model_path is None:
            # the session and the names are read here, so the files may vanish after the block
            model_path, shipped_names = stack.enter_context(shipped_fastestdet())
            names_path = names_path or shipped_names
        model = load_onnx_model(model_path, intra_op_threads)
        layout = model_layout(model) if kind == "auto" else kind
        detector_class = YoloDetector if layout == "yolo" else FastestDetDetector
        return detector_class(
            model,
            names_path=names_path,
            conf_threshold=conf_threshold,
            iou_threshold=iou_threshold,
            max_detections=max_detections,
        )

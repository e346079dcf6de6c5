"""Object detectors: ONNX networks (YOLOv8/YOLO11, FastestDet) and replay of recorded boxes."""

from __future__ import annotations

from semantic.detect.base import Detector, ModelFormatError
from semantic.detect.factory import create_detector, model_layout
from semantic.detect.fastestdet import FastestDetDetector
from semantic.detect.nms import nms_classwise
from semantic.detect.noise import NoisyDetector
from semantic.detect.onnx_model import OnnxModel, load_onnx_model
from semantic.detect.replay import ReplayDetector
from semantic.detect.yolo import Letterbox, YoloDetector

__all__ = [
    "Detector",
    "FastestDetDetector",
    "Letterbox",
    "ModelFormatError",
    "NoisyDetector",
    "OnnxModel",
    "ReplayDetector",
    "YoloDetector",
    "create_detector",
    "load_onnx_model",
    "model_layout",
    "nms_classwise",
]

"""Ultralytics YOLOv8 / YOLO11 ONNX exports: letterbox in, 1 x (4+C) x N out."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from semantic.detect.network import OnnxDetector
from semantic.detect.nms import nms_classwise
from semantic.detect.onnx_model import OnnxModel
from semantic.types import Detection

PAD_VALUE = 114  # Ultralytics' letterbox grey


def fits_yolo_layout(shape: Sequence[int | None]) -> bool:
    """True for 1 x (4+C) x N with C >= 1 (dynamic dimensions allowed)."""
    return (
        len(shape) == 3
        and shape[0] in (1, None)
        and (shape[1] is None or shape[1] > 4)
        and (shape[2] is None or shape[2] >= 1)
    )


@dataclass(frozen=True)
class Letterbox:
    """Placement of an image inside the network input: ``input = image * scale + pad``."""

    scale: float
    pad_x: int
    pad_y: int
    resized_w: int
    resized_h: int

    @classmethod
    def fit(cls, image_hw: tuple[int, int], input_hw: tuple[int, int]) -> Letterbox:
        """Ultralytics' LetterBox(auto=False, center=True): same rounding, same padding split."""
        (h, w), (in_h, in_w) = image_hw, input_hw
        scale = min(in_h / h, in_w / w)
        resized_w, resized_h = round(w * scale), round(h * scale)
        pad_x = round((in_w - resized_w) / 2 - 0.1)
        pad_y = round((in_h - resized_h) / 2 - 0.1)
        return cls(scale, pad_x, pad_y, resized_w, resized_h)

    def to_image(self, boxes: np.ndarray, image_hw: tuple[int, int]) -> np.ndarray:
        """(K, 4) input-pixel corners -> image-pixel corners clipped to [0, W] x [0, H]."""
        pad = np.array([self.pad_x, self.pad_y, self.pad_x, self.pad_y], dtype=np.float64)
        out = (boxes - pad) / self.scale
        h, w = image_hw
        np.clip(out, 0.0, np.array([w, h, w, h], dtype=np.float64), out=out)
        return out


class YoloDetector(OnnxDetector):
    """Anchor-free YOLOv8/YOLO11 detection head decoded on the CPU.

    Not thread-safe: the input buffers are reused from frame to frame.
    """

    layout = "the YOLOv8/YOLO11 layout 1x(4+C)xN"
    box_channels = 4
    default_input_size = 640
    fits = staticmethod(fits_yolo_layout)

    def __init__(
        self,
        model: OnnxModel,
        names_path: Path | None = None,
        conf_threshold: float = 0.25,
        iou_threshold: float = 0.45,
        max_detections: int = 100,
    ) -> None:
        super().__init__(model, names_path, conf_threshold, iou_threshold, max_detections)
        self._canvas = np.full((*self.input_hw, 3), PAD_VALUE, dtype=np.uint8)
        self._letterbox: tuple[tuple[int, int], Letterbox] | None = None  # (image_hw, fit)

    def detect(self, color_bgr: np.ndarray, timestamp: float) -> list[Detection]:
        image_hw = (color_bgr.shape[0], color_bgr.shape[1])
        letterbox = self._preprocess(color_bgr, image_hw)
        prediction = self._model.run(self._blob)[0]  # (4+C, N)
        return self._decode(prediction, letterbox, image_hw)

    def _preprocess(self, color_bgr: np.ndarray, image_hw: tuple[int, int]) -> Letterbox:
        """Letterbox ``color_bgr`` into the reused canvas and write the RGB NCHW [0,1] blob."""
        if self._letterbox is None or self._letterbox[0] != image_hw:
            self._letterbox = (image_hw, Letterbox.fit(image_hw, self.input_hw))
            self._canvas.fill(PAD_VALUE)  # the padding stays untouched until the size changes
        lb = self._letterbox[1]
        roi = self._canvas[lb.pad_y : lb.pad_y + lb.resized_h, lb.pad_x : lb.pad_x + lb.resized_w]
        if (lb.resized_h, lb.resized_w) == image_hw:
            roi[...] = color_bgr
        else:
            roi[...] = cv2.resize(
                color_bgr, (lb.resized_w, lb.resized_h), interpolation=cv2.INTER_LINEAR
            )
        # BGR->RGB, HWC->CHW and /255 in one pass; a float32 divisor keeps the maths in float32
        np.divide(self._canvas[:, :, ::-1].transpose(2, 0, 1), np.float32(255.0), out=self._blob[0])
        return lb

    def _decode(
        self, prediction: np.ndarray, letterbox: Letterbox, image_hw: tuple[int, int]
    ) -> list[Detection]:
        """prediction: (4+C, N) rows cx, cy, w, h (input pixels) then C class scores."""
        class_scores = prediction[4:]
        best = class_scores.max(axis=0)
        candidates = np.flatnonzero(best > self.conf_threshold)
        if candidates.size == 0:
            return []
        scores = best[candidates]
        class_ids = class_scores[:, candidates].argmax(axis=0)
        cx, cy, w, h = prediction[:4, candidates].astype(np.float64)
        boxes = np.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], axis=1)
        # NMS in input pixels before mapping back and clipping, as Ultralytics does
        keep = nms_classwise(boxes, scores, class_ids, self.iou_threshold, self.max_detections)
        image_boxes = letterbox.to_image(boxes[keep], image_hw)
        return [
            Detection(self.class_names[c], float(s), box)
            for c, s, box in zip(class_ids[keep], scores[keep], image_boxes, strict=True)
        ]

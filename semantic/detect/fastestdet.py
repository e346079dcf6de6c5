"""FastestDet (1x3x352x352 BGR in, 1 x (5+C) x 22 x 22 grid out), a tiny COCO detector.

Inspected in the shipped FastestDet.onnx graph and on TUM frames: the obj channel already
passes through a Sigmoid (values in (0, 1)) and the class channels through a Softmax over the
class axis (they sum to 1 per cell), so both are probabilities and are used as they are; only
the four box channels are raw and need tanh (offset) and sigmoid (size).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from semantic.detect.network import OnnxDetector
from semantic.detect.nms import nms_classwise
from semantic.detect.onnx_model import OnnxModel
from semantic.types import Detection

DEFAULT_INPUT_SIZE = 352
NAMES_FILE = "coco.names"  # looked for beside the model when no names file is given


def fits_fastestdet_layout(shape: Sequence[int | None]) -> bool:
    """True for 1 x (5+C) x H x W with C >= 1 (dynamic dimensions allowed)."""
    return (
        len(shape) == 4
        and shape[0] in (1, None)
        and (shape[1] is None or shape[1] > 5)
        and all(d is None or d >= 1 for d in shape[2:])
    )


class FastestDetDetector(OnnxDetector):
    """Per grid cell [obj, dx, dy, w, h, C class scores], score obj^0.6 * max(cls)^0.4.

    Not thread-safe: the input buffers are reused from frame to frame.
    """

    layout = "the FastestDet layout 1x(5+C)xHxW"
    box_channels = 5
    default_input_size = DEFAULT_INPUT_SIZE
    names_file = NAMES_FILE
    fits = staticmethod(fits_fastestdet_layout)

    def __init__(
        self,
        model: OnnxModel,
        names_path: Path | None = None,
        conf_threshold: float = 0.65,
        iou_threshold: float = 0.45,
        max_detections: int = 100,
    ) -> None:
        super().__init__(model, names_path, conf_threshold, iou_threshold, max_detections)
        grid_h, grid_w = self.output_shape[2], self.output_shape[3]
        rows, cols = np.mgrid[0:grid_h, 0:grid_w]
        # cell k of the flattened grid is row k // W, column k % W
        self._cell_col = cols.ravel().astype(np.float64)
        self._cell_row = rows.ravel().astype(np.float64)
        self._grid_hw = (grid_h, grid_w)
        self._resized = np.empty((*self.input_hw, 3), dtype=np.uint8)

    def detect(self, color_bgr: np.ndarray, timestamp: float) -> list[Detection]:
        in_h, in_w = self.input_hw
        cv2.resize(color_bgr, (in_w, in_h), dst=self._resized, interpolation=cv2.INTER_AREA)
        # HWC->CHW and /255 in one pass, BGR kept; a float32 divisor keeps the maths in float32
        np.divide(self._resized.transpose(2, 0, 1), np.float32(255.0), out=self._blob[0])
        grid = self._model.run(self._blob)[0]  # (5+C, H, W)
        return self._decode(grid.reshape(grid.shape[0], -1), color_bgr.shape[:2])

    def _decode(self, cells: np.ndarray, image_hw: tuple[int, int]) -> list[Detection]:
        """cells: (5+C, H*W) rows obj, dx, dy, w, h, then C class probabilities."""
        class_probs = cells[5:]
        best = class_probs.max(axis=0)
        scores = cells[0] ** 0.6 * best**0.4
        candidates = np.flatnonzero(scores > self.conf_threshold)
        if candidates.size == 0:
            return []
        scores = scores[candidates]
        class_ids = class_probs[:, candidates].argmax(axis=0)
        dx, dy, tw, th = cells[1:5, candidates].astype(np.float64)
        grid_h, grid_w = self._grid_hw
        img_h, img_w = image_hw
        # centre and size are relative to the whole image, so scale straight to its pixels
        cx = (self._cell_col[candidates] + np.tanh(dx)) / grid_w * img_w
        cy = (self._cell_row[candidates] + np.tanh(dy)) / grid_h * img_h
        half_w = 0.5 * img_w / (1.0 + np.exp(-tw))
        half_h = 0.5 * img_h / (1.0 + np.exp(-th))
        boxes = np.stack([cx - half_w, cy - half_h, cx + half_w, cy + half_h], axis=1)
        np.clip(boxes, 0.0, np.array([img_w, img_h, img_w, img_h], dtype=np.float64), out=boxes)
        keep = nms_classwise(boxes, scores, class_ids, self.iou_threshold, self.max_detections)
        return [
            Detection(self.class_names[c], float(s), box)
            for c, s, box in zip(class_ids[keep], scores[keep], boxes[keep], strict=True)
        ]

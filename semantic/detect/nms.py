"""Class-wise non-maximum suppression on corner boxes, by OpenCV's ``NMSBoxesBatched``."""

from __future__ import annotations

import cv2
import numpy as np


def nms_classwise(
    boxes: np.ndarray,
    scores: np.ndarray,
    class_ids: np.ndarray,
    iou_threshold: float,
    max_detections: int,
) -> np.ndarray:
    """Indices of the boxes that survive NMS within their class, by decreasing score.

    boxes: (N, 4) x1, y1, x2, y2; scores: (N,); class_ids: (N,) int. A box is dropped when a
    higher-scored box of the same class overlaps it with IoU > ``iou_threshold`` (as
    torchvision's nms); equal scores keep input order. Returns (K,) int64, K <= max_detections.

    ``cv2.dnn.NMSBoxesBatched`` does the work (boxes as x, y, w, h). OpenCV counts two
    zero-area boxes as identical (IoU 1); here a zero-area box overlaps nothing, so such
    boxes bypass OpenCV and are merged back in score order. OpenCV ranks by float32 scores;
    the detectors' scores are float32 already.
    """
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    scores = np.asarray(scores, dtype=np.float64)
    class_ids = np.asarray(class_ids, dtype=np.int64)
    if boxes.shape[0] == 0 or max_detections <= 0:
        return np.zeros(0, dtype=np.int64)
    sizes = np.clip(boxes[:, 2:] - boxes[:, :2], 0.0, None)
    flat = np.flatnonzero(sizes.prod(axis=1) <= 0.0)
    solid = np.flatnonzero(sizes.prod(axis=1) > 0.0)
    kept = flat
    if solid.size:
        xywh = np.hstack([boxes[solid, :2], sizes[solid]])
        # score threshold -inf: the callers have already thresholded by confidence. No top_k:
        # OpenCV applies it to the candidates before suppression, not to the survivors.
        picked = cv2.dnn.NMSBoxesBatched(
            xywh, scores[solid], class_ids[solid], -np.inf, iou_threshold
        )
        kept = np.concatenate([solid[np.asarray(picked, dtype=np.int64).ravel()], flat])
    # decreasing score, ties by input order (OpenCV sorts stably by score too)
    kept = kept[np.lexsort((kept, -scores[kept]))]
    return kept[:max_detections].astype(np.int64)

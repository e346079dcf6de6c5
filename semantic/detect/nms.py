"""Class-wise greedy non-maximum suppression on corner boxes."""

from __future__ import annotations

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
    """
    order = np.argsort(-scores, kind="stable")
    x1, y1, x2, y2 = boxes.T
    areas = np.clip(x2 - x1, 0.0, None) * np.clip(y2 - y1, 0.0, None)
    keep: list[int] = []
    # one iteration per kept box; each compares it against all remaining boxes at once
    while order.size and len(keep) < max_detections:
        best = order[0]
        keep.append(int(best))
        rest = order[1:]
        same = np.flatnonzero(class_ids[rest] == class_ids[best])
        others = rest[same]
        w = np.minimum(x2[best], x2[others]) - np.maximum(x1[best], x1[others])
        h = np.minimum(y2[best], y2[others]) - np.maximum(y1[best], y1[others])
        inter = np.clip(w, 0.0, None) * np.clip(h, 0.0, None)
        union = areas[best] + areas[others] - inter
        # two zero-area boxes have union 0 and inter 0: IoU 0, not NaN
        iou = inter / np.maximum(union, np.finfo(np.float64).tiny)
        survives = np.ones(rest.size, dtype=bool)
        survives[same[iou > iou_threshold]] = False
        order = rest[survives]
    return np.asarray(keep, dtype=np.int64)

"""A detector model: boxes from the instance buffer, with the errors a real small YOLO makes."""

from __future__ import annotations

import cv2
import numpy as np

from semantic.geometry import invert
from semantic.sim.config import DetectorSim
from semantic.sim.world import World
from semantic.types import CameraIntrinsics, Detection

_CORNERS = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (0.0, 1.0)])


def visible_boxes(instance: np.ndarray, n_instances: int) -> tuple[np.ndarray, np.ndarray]:
    """Pixel counts (K,) and tight boxes (K, 4) x1 y1 x2 y2 of instances 1..K in the buffer.

    Boxes are corner coordinates (right/bottom edge = last pixel + 1); absent instances get
    count 0. One bincount per axis instead of a pass per instance.
    """
    h, w = instance.shape
    k = n_instances + 1
    ids = np.clip(instance, 0, None).astype(np.int64)  # -1 (nothing) counts as room
    counts = np.bincount(ids.ravel(), minlength=k)[1:]
    cols = np.bincount((ids * w + np.arange(w)).ravel(), minlength=k * w).reshape(k, w)[1:] > 0
    rows = np.bincount((ids * h + np.arange(h)[:, None]).ravel(), minlength=k * h)
    rows = rows.reshape(k, h)[1:] > 0
    boxes = np.zeros((n_instances, 4))
    present = counts > 0
    boxes[present, 0] = np.argmax(cols[present], axis=1)
    boxes[present, 2] = w - np.argmax(cols[present, ::-1], axis=1)
    boxes[present, 1] = np.argmax(rows[present], axis=1)
    boxes[present, 3] = h - np.argmax(rows[present, ::-1], axis=1)
    return counts, boxes


def simulate_detections(
    instance: np.ndarray,
    world: World,
    T_world_camera: np.ndarray,
    camera: CameraIntrinsics,
    cfg: DetectorSim,
    rng: np.random.Generator,
) -> list[Detection]:
    """Detections of one frame from its (H, W) instance buffer (0 room, k object k)."""
    counts, boxes = visible_boxes(instance, len(world.objects))
    T_camera_world = invert(T_world_camera)
    classes = world.classes
    out: list[Detection] = []
    for obj, count, box in zip(world.objects, counts, boxes, strict=True):
        if count < cfg.min_pixels or min(box[2] - box[0], box[3] - box[1]) < cfg.min_box_side:
            continue
        centre = T_camera_world[:3, :3] @ obj.center + T_camera_world[:3, 3]
        occlusion = _occlusion(
            obj.T_world_object, obj.size, obj.fill, count, T_camera_world, camera
        )
        p_miss = (
            cfg.miss_rate
            + cfg.miss_per_occlusion * occlusion
            + cfg.miss_per_metre * max(0.0, centre[2] - 3.0)
        )
        if rng.random() < p_miss:
            continue
        size = np.array([box[2] - box[0], box[3] - box[1]] * 2)
        noisy = box + rng.normal(0.0, cfg.box_jitter, 4) * size
        noisy = _clip_box(noisy, camera)
        score = 0.88 - 0.35 * occlusion - 0.04 * max(0.0, centre[2] - 2.0) + rng.normal(0, 0.07)
        name = obj.class_name
        if len(classes) > 1 and rng.random() < cfg.confusion_rate:
            name = str(rng.choice([c for c in classes if c != name]))
            score *= 0.8
        if score >= cfg.score_threshold:
            out.append(Detection(name, float(min(score, 0.99)), noisy))
    for _ in range(rng.poisson(cfg.false_positive_rate)):
        wh = rng.uniform(0.03, 0.3, 2) * [camera.width, camera.height]
        xy = rng.uniform([0, 0], [camera.width - wh[0], camera.height - wh[1]])
        box = _clip_box(np.array([xy[0], xy[1], xy[0] + wh[0], xy[1] + wh[1]]), camera)
        score = rng.uniform(cfg.score_threshold, max(cfg.score_threshold, 0.6))
        out.append(Detection(str(rng.choice(classes)) if classes else "object", score, box))
    return out


def _clip_box(box: np.ndarray, camera: CameraIntrinsics) -> np.ndarray:
    x1, x2 = np.clip(np.sort(box[[0, 2]]), 0, camera.width)
    y1, y2 = np.clip(np.sort(box[[1, 3]]), 0, camera.height)
    return np.array([x1, y1, x2, y2])


def _occlusion(
    T_world_object: np.ndarray,
    size: np.ndarray,
    fill: float,
    visible_pixels: int,
    T_camera_world: np.ndarray,
    camera: CameraIntrinsics,
) -> float:
    """Fraction of the object hidden or outside the image: 1 - visible / expected pixels.

    Expected pixels: the projected bounding box's hull area times the class's fill ratio.
    """
    corners = _CORNERS * size
    pts = (T_camera_world @ T_world_object)[:3, :3] @ corners.T
    pts = pts.T + (T_camera_world @ T_world_object)[:3, 3]
    if (pts[:, 2] < 0.05).any():  # partly behind the camera: heavily truncated
        return 0.8
    uv = np.stack(
        [
            camera.fx * pts[:, 0] / pts[:, 2] + camera.cx,
            camera.fy * pts[:, 1] / pts[:, 2] + camera.cy,
        ],
        axis=1,
    )
    hull = cv2.convexHull(uv.astype(np.float32))
    expected = fill * cv2.contourArea(hull)
    return float(np.clip(1.0 - visible_pixels / max(expected, 1.0), 0.0, 1.0))

"""Keypoint descriptors per detection box, so objects of one class can be told apart.

Keypoints are detected once per frame, on the image cropped to the boxes' union (plus a margin
for the descriptors' support) and masked to the boxes, then assigned to boxes by position.
Each box keeps its strongest keypoints by detector response among those not too small for the
box: detail finer than ``min_keypoint_size`` of the box vanishes when the object is seen from
farther away, so such keypoints would crowd out the ones other views can match.

Descriptors are uint8 rows in both kinds, so they serialise compactly and exactly: ORB's are
32 bytes of binary tests; SIFT's are OpenCV's 128 float32 values, which OpenCV already rounds
and saturates to integers in 0..255 (``saturate_cast<uchar>`` of the normalised histogram
times 512), so the cast to uint8 loses nothing.
"""

from __future__ import annotations

from typing import Literal

import cv2
import numpy as np
from pydantic import Field

from semantic.config import StrictModel

Kind = Literal["sift", "orb"]
DESCRIPTOR_BYTES: dict[str, int] = {"sift": 128, "orb": 32}
_MARGIN = {"sift": 16, "orb": 32}  # px beyond the boxes: SIFT's border, ORB's patch radius


class DescriptorConfig(StrictModel):
    kind: Kind = Field("sift", description="keypoint detector and descriptor (-)")
    max_keypoints: int = Field(
        128, ge=2, le=4096, description="strongest keypoints kept per box (-)"
    )
    ratio: float = Field(0.8, gt=0, le=1, description="Lowe's ratio test threshold (-)")
    min_box_side: float = Field(
        16.0, ge=1, description="boxes with a shorter side get no descriptors (px)"
    )
    box_shrink: float = Field(
        0.05, ge=0, lt=0.5, description="fraction of each box side cut from every edge (-)"
    )
    min_keypoint_size: float = Field(
        0.03, ge=0, le=1, description="smallest keypoint diameter / shorter box side (-)"
    )
    image_scale: float = Field(
        0.35,
        gt=0,
        le=1,
        description="keypoints are found on the image resized by this; OpenCV doubles it first (-)",
    )
    contrast_threshold: float = Field(
        0.01, gt=0, le=1, description="SIFT: smallest difference-of-Gaussian contrast (-)"
    )
    fast_threshold: int = Field(
        20, ge=1, le=255, description="ORB: FAST corner threshold (8-bit intensity)"
    )
    orb_features: int = Field(
        1500, ge=10, le=100_000, description="ORB: keypoints detected per frame at most (-)"
    )


class Describer:
    """Descriptors of boxes in grey images; builds its OpenCV detector once."""

    def __init__(self, cfg: DescriptorConfig | None = None) -> None:
        self.cfg = cfg or DescriptorConfig()
        self.kind: Kind = self.cfg.kind
        self.width = DESCRIPTOR_BYTES[self.kind]
        if self.kind == "sift":
            self._detector = cv2.SIFT_create(contrastThreshold=self.cfg.contrast_threshold)
        else:
            self._detector = cv2.ORB_create(
                nfeatures=self.cfg.orb_features, fastThreshold=self.cfg.fast_threshold
            )

    def describe(self, gray: np.ndarray, boxes: np.ndarray) -> list[np.ndarray]:
        """Descriptors (N_k, 128) or (N_k, 32) uint8 per box, N_k <= max_keypoints.

        ``gray`` is (H, W) uint8; ``boxes`` (K, 4) x1 y1 x2 y2 in pixel corner coordinates
        (pixel i spans [i, i + 1)). Boxes too small, or with no keypoints, get (0, D) arrays.
        Rows are ordered by decreasing detector response.
        """
        if gray.ndim != 2 or gray.dtype != np.uint8:
            raise ValueError(f"need an (H, W) uint8 grey image, got {gray.dtype} {gray.shape}")
        cfg = self.cfg
        boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
        out = [np.empty((0, self.width), np.uint8) for _ in range(len(boxes))]
        h, w = gray.shape
        size = boxes[:, 2:] - boxes[:, :2]  # (K, 2)
        short = size.min(axis=1)
        inner = np.clip(boxes + np.hstack([size, -size]) * cfg.box_shrink, 0, [w, h, w, h])
        usable = (short >= cfg.min_box_side) & np.all(inner[:, 2:] > inner[:, :2], axis=1)
        if not usable.any():
            return out
        # One detection pass on the boxes' union, grown by the descriptors' support.
        margin = _MARGIN[self.kind] / cfg.image_scale
        x0, y0 = np.maximum(np.floor(inner[usable, :2].min(axis=0) - margin), 0).astype(int)
        x1, y1 = np.minimum(np.ceil(inner[usable, 2:].max(axis=0) + margin), [w, h]).astype(int)
        crop = gray[y0:y1, x0:x1]
        mask = np.zeros(crop.shape, np.uint8)
        for bx0, by0, bx1, by1 in np.rint(inner[usable] - [x0, y0, x0, y0]).astype(int):
            mask[by0:by1, bx0:bx1] = 255
        if cfg.image_scale != 1.0:
            s = cfg.image_scale
            crop = cv2.resize(crop, None, fx=s, fy=s, interpolation=cv2.INTER_AREA)
            mask = cv2.resize(mask, crop.shape[::-1], interpolation=cv2.INTER_NEAREST)
        keypoints, descriptors = self._detector.detectAndCompute(crop, mask)
        if descriptors is None or not keypoints:
            return out
        response = np.array([kp.response for kp in keypoints], np.float32)
        diameter = np.array([kp.size for kp in keypoints], np.float32) / cfg.image_scale
        order = np.argsort(-response, kind="stable")
        # Keypoints put pixel centres at integers, boxes are in corner coordinates: + 0.5.
        xy = (cv2.KeyPoint_convert(keypoints)[order] + 0.5) / cfg.image_scale + [x0, y0]
        descriptors = descriptors[order].astype(np.uint8)
        inside = (
            (xy[None, :, 0] >= inner[:, :1])
            & (xy[None, :, 0] < inner[:, 2:3])
            & (xy[None, :, 1] >= inner[:, 1:2])
            & (xy[None, :, 1] < inner[:, 3:])
            & (diameter[order][None, :] >= cfg.min_keypoint_size * short[:, None])
            & usable[:, None]
        )  # (K, N), keypoints by decreasing response
        keep = inside & (np.cumsum(inside, axis=1) <= cfg.max_keypoints)
        return [descriptors[row] for row in keep]


def match_count(a: np.ndarray, b: np.ndarray, kind: Kind = "sift", ratio: float = 0.8) -> int:
    """Ratio-test matches from descriptors ``a`` (N, D) to ``b`` (M, D), one per row of b.

    Each row of a is matched to its nearest row of b when that is closer than ``ratio`` times
    the second nearest; rows of b matched more than once count once, so the count is at most
    min(N, M). Fewer than two rows in b: no ratio test is possible, 0 matches. SIFT compares
    by L2 after the RootSIFT map (L1 normalisation and square root: the Hellinger kernel,
    which matches better than L2 on the raw histograms); ORB by Hamming distance.
    """
    width = DESCRIPTOR_BYTES[kind]
    if a.shape[1:] != (width,) or b.shape[1:] != (width,):
        raise ValueError(f"{kind} descriptors have {width} bytes, got {a.shape} and {b.shape}")
    if len(a) == 0 or len(b) < 2:
        return 0
    if kind == "sift":
        # Unit rows: squared distance = 2 - 2 cos, so one product gives both neighbours
        # (faster than cv2.batchDistance or BFMatcher.knnMatch at 64 x 64).
        cos = cv2.gemm(_root_sift(a), _root_sift(b), 1.0, None, 0.0, flags=cv2.GEMM_2_T)
        rows = np.arange(len(a))
        nearest = np.argmax(cos, axis=1)
        first = cos[rows, nearest]
        cos[rows, nearest] = -np.inf
        good = 1.0 - first < ratio**2 * (1.0 - cos.max(axis=1))
    else:
        dist, two = cv2.batchDistance(a, b, cv2.CV_32S, normType=cv2.NORM_HAMMING, K=2)
        nearest = two[:, 0]
        good = dist[:, 0] < ratio * dist[:, 1]
    return int(np.unique(nearest[good]).size)


def similarity(a: np.ndarray, b: np.ndarray, kind: Kind = "sift", ratio: float = 0.8) -> float:
    """match_count(a, b) / min(len(a), len(b)) in [0, 1]; 0 when either set is empty."""
    if len(a) == 0 or len(b) == 0:
        return 0.0
    return match_count(a, b, kind, ratio) / min(len(a), len(b))


def _root_sift(d: np.ndarray) -> np.ndarray:
    """(N, 128) float32 RootSIFT of uint8 SIFT rows, of unit L2 norm (0 for a zero row)."""
    x = d.astype(np.float32)
    total = x.sum(axis=1, keepdims=True)
    x /= np.maximum(total, 1.0, out=total)
    return np.sqrt(x, out=x)

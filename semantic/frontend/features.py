"""Image corners tracked between two frames (pyramidal Lucas-Kanade), for the odometry's
directions that depth alone leaves free: over a bare floor, depth holds height, roll and
pitch, while the floor's texture holds the rest. No I/O.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

_WINDOW = (11, 11)  # px of the half-size image, Lucas-Kanade window
_LEVELS = 2  # pyramid levels above it: motions up to about 40 full-size px a frame
_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 20, 0.03)
_FAST_THRESHOLD = 5  # intensity step of a FAST corner (8-bit): low, the strongest are kept


@dataclass(frozen=True)
class Tracks:
    """Corners found in both of two images: pixel positions (K, 2) in each."""

    previous: np.ndarray  # (K, 2) float64 px in the previous image
    current: np.ndarray  # (K, 2) float64 px in the current image


def track_corners(
    previous: np.ndarray, current: np.ndarray, max_corners: int, spacing: int, round_trip: float
) -> Tracks:
    """Corners of the (H, W) uint8 grey image ``previous`` found again in ``current``, in
    full-size pixels.

    Found and tracked on the half-size images (a quarter of the cost; Lucas-Kanade still
    settles to a tenth of a pixel there): at most ``max_corners``, the strongest FAST corner
    of each ``spacing`` px grid cell. Each must track forward and back to within
    ``round_trip`` px of where it started, which drops the ones that slid along an edge,
    were occluded or left the image.
    """
    if previous.shape != current.shape:
        return Tracks(np.empty((0, 2)), np.empty((0, 2)))
    previous, current = cv2.pyrDown(previous), cv2.pyrDown(current)
    start = _strongest_corners(previous, max_corners, max(spacing // 2, 1))
    if not len(start):
        return Tracks(np.empty((0, 2)), np.empty((0, 2)))
    lk = {"winSize": _WINDOW, "maxLevel": _LEVELS, "criteria": _CRITERIA}
    ahead, ok, _ = cv2.calcOpticalFlowPyrLK(previous, current, start, None, **lk)
    back, ok_back, _ = cv2.calcOpticalFlowPyrLK(current, previous, ahead, None, **lk)
    h, w = current.shape
    xy = ahead.reshape(-1, 2)
    good = ok.ravel().astype(bool) & ok_back.ravel().astype(bool)
    good &= (xy[:, 0] >= 0) & (xy[:, 0] <= w - 1) & (xy[:, 1] >= 0) & (xy[:, 1] <= h - 1)
    good &= np.linalg.norm((back - start).reshape(-1, 2), axis=1) <= round_trip / 2.0
    # pyrDown keeps the even rows and columns: half-size pixel i is full-size pixel 2 i.
    return Tracks(
        2.0 * start.reshape(-1, 2)[good].astype(np.float64), 2.0 * xy[good].astype(np.float64)
    )


def _strongest_corners(gray: np.ndarray, max_corners: int, spacing: int) -> np.ndarray:
    """(M, 1, 2) float32 px: the strongest FAST corner of each ``spacing`` px grid cell, the
    ``max_corners`` strongest of those."""
    found = cv2.FastFeatureDetector_create(_FAST_THRESHOLD).detect(gray, None)
    if not found:
        return np.empty((0, 1, 2), np.float32)
    xy = np.array([k.pt for k in found], np.float32)
    strength = np.array([k.response for k in found], np.float32)
    width = gray.shape[1] // spacing + 1
    cell = (xy[:, 1] // spacing).astype(np.intp) * width + (xy[:, 0] // spacing).astype(np.intp)
    order = np.lexsort((-strength, cell))  # by cell, strongest first
    best = order[np.r_[True, cell[order][1:] != cell[order][:-1]]]
    best = best[np.argsort(-strength[best])][:max_corners]
    return xy[best].reshape(-1, 1, 2)

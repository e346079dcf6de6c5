"""Robust 3D object centres from detector boxes and a depth image.

Each box is lifted by the depth of a disc around its centre: a robust statistic of the disc's
valid depths (median or trimmed mean, optionally of the nearest depth mode only) gives the
depth of the ray through the box centre. All detections of a frame are processed together:
their discs are sampled on regular grids of at most ``max_samples`` points, gathered into one
(K, T) array and sorted once, so every statistic is an index into sorted rows.

Pixel convention: box corners are continuous coordinates in which pixel ``i`` spans
[i, i + 1) (the detector's and the simulator's), while the pinhole model puts pixel centres at
integers (OpenCV's). The centre pixel of a box is therefore its corner midpoint minus 0.5.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np
from pydantic import Field, model_validator

from semantic.config import StrictModel
from semantic.types import CameraIntrinsics, DepthNoise, Detection

_MEDIAN_EFFICIENCY = np.pi / 2  # variance of the median of Gaussian samples / that of the mean
_IQR_TO_STD = 1.349  # interquartile range of a unit Gaussian


class LiftConfig(StrictModel):
    method: Literal["median", "trimmed_mean"] = Field(
        "median", description="robust statistic of the disc's depths (-)"
    )
    disc_radius_fraction: float = Field(
        1.0 / 3.0, gt=0, le=0.5, description="disc radius / shorter box side (-)"
    )
    trim_fraction: float = Field(
        0.2, ge=0, lt=0.5, description="trimmed mean: fraction cut from each end (-)"
    )
    background_mask: bool = Field(
        False, description="keep only the nearest depth mode of the disc, not the wall behind (-)"
    )
    mode_bin: float = Field(
        0.03, gt=0, le=0.5, description="depth histogram bin width, relative to depth (-)"
    )
    mode_density: float = Field(
        0.01, gt=0, le=1, description="a bin is part of a mode with this fraction of the disc (-)"
    )
    mode_min_fraction: float = Field(
        0.2, gt=0, le=1, description="smallest mode, as a fraction of the disc's valid pixels (-)"
    )
    min_valid_pixels: int = Field(
        20, ge=1, description="objects with fewer valid depth samples are dropped (px)"
    )
    max_samples: int = Field(
        1500, ge=16, description="disc points sampled at most, on a regular grid (px)"
    )
    min_depth: float = Field(0.3, ge=0, description="depths below are invalid (m)")
    max_depth: float = Field(8.0, gt=0, description="depths above are invalid (m)")
    center_sigma_fraction: float = Field(
        0.05, ge=0, le=1, description="std of the box centre per box side (-)"
    )

    @model_validator(mode="after")
    def _depth_interval(self) -> LiftConfig:
        if self.max_depth <= self.min_depth:
            raise ValueError("max_depth must exceed min_depth")
        return self


@dataclass(frozen=True)
class ObjectObservation:
    """One detection lifted to 3D, in the camera optical frame (x right, y down, z forward)."""

    detection: Detection
    position: np.ndarray  # (3,) m
    covariance: np.ndarray  # (3, 3) m^2
    depth_spread: float  # robust std of the depths used (m)
    n_valid: int  # depth samples used


def lift_detections(
    detections: list[Detection],
    depth: np.ndarray,
    camera: CameraIntrinsics,
    cfg: LiftConfig | None = None,
    noise: DepthNoise | None = None,
) -> list[ObjectObservation]:
    """Observations of the detections whose disc has enough valid depth, in input order.

    ``depth`` is (H, W) float32 z-depth in metres, 0 where invalid. The position is the ray
    through the box centre (undistorted first if the camera is distorted) at the robust depth
    z of the disc, so it lies on the object's visible surface, not at its volumetric centre.

    Covariance model, all terms independent:

    * depth: ``var_z = (pi/2) sigma(z)^2 / n + max(s^2 - sigma(z)^2, 0)``. The first term is
      the sensor noise ``sigma(z)`` (``noise``, the calibration's; default Kinect v1) over the n
      samples used, with the median's efficiency (used for the trimmed mean too, which errs on
      the safe side). The second is the depth extent of the surface the disc sees beyond the
      noise (s: robust std of the disc's depths): which point of that extent the estimate
      lands on depends on the view, so it does not average out over pixels.
    * pixel: the box centre jitters by ``center_sigma_fraction`` of the box width and height.

    Both are propagated through the back-projection ``p = z (x_n(u, v), y_n(u, v), 1)``:
    ``Cov = z^2 J S_uv J^T + r r^T var_z`` with ``r = (x_n, y_n, 1)`` and J the Jacobian of the
    normalised coordinates by pixel (from the undistortion when the camera is distorted).
    """
    cfg = cfg or LiftConfig()
    noise = noise or DepthNoise()
    if not detections:
        return []
    boxes = np.array([d.box for d in detections], dtype=np.float64)  # (K, 4)
    size = np.stack([boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1]], axis=1)  # (K, 2)
    centre = (boxes[:, :2] + boxes[:, 2:]) / 2.0 - 0.5  # (K, 2) pinhole pixel coordinates
    radius = cfg.disc_radius_fraction * np.maximum(size.min(axis=1), 0.0)  # (K,)

    z_sorted, n = _sorted_disc_depths(depth, centre, radius, cfg)
    lo = np.zeros_like(n)
    hi = n.copy()
    if cfg.background_mask:
        lo, hi = _nearest_mode(z_sorted, n, cfg)
    m = hi - lo
    keep = np.flatnonzero((n >= cfg.min_valid_pixels) & (m >= cfg.min_valid_pixels))
    if keep.size == 0:
        return []
    z_sorted, lo, hi, m = z_sorted[keep], lo[keep], hi[keep], m[keep]
    rows = np.arange(len(keep))

    def at(q: float) -> np.ndarray:
        """(k,) value at quantile q of each row's used range [lo, hi)."""
        return z_sorted[rows, lo + np.rint(q * (m - 1)).astype(np.int64)].astype(np.float64)

    if cfg.method == "median":
        z = 0.5 * (
            z_sorted[rows, lo + (m - 1) // 2].astype(np.float64)
            + z_sorted[rows, lo + m // 2].astype(np.float64)
        )
    else:
        cut = np.floor(cfg.trim_fraction * m).astype(np.int64)
        finite = np.where(np.isfinite(z_sorted), z_sorted, 0.0).astype(np.float64)
        cumulative = np.concatenate([np.zeros((len(keep), 1)), np.cumsum(finite, axis=1)], axis=1)
        z = (cumulative[rows, hi - cut] - cumulative[rows, lo + cut]) / (m - 2 * cut)
    spread = (at(0.75) - at(0.25)) / _IQR_TO_STD

    xy, J = _normalised(centre[keep], camera)  # (k, 2), (k, 2, 2)
    sigma = noise.sigma(z)
    var_z = _MEDIAN_EFFICIENCY * sigma**2 / m + np.maximum(spread**2 - sigma**2, 0.0)
    S_uv = (cfg.center_sigma_fraction * size[keep]) ** 2  # (k, 2) pixel variances
    ray = np.concatenate([xy, np.ones((len(keep), 1))], axis=1)  # (k, 3)
    cov = ray[:, :, None] * ray[:, None, :] * var_z[:, None, None]
    cov[:, :2, :2] += (z**2)[:, None, None] * np.einsum("kij,kj,klj->kil", J, S_uv, J)
    position = ray * z[:, None]
    return [
        ObjectObservation(
            detection=detections[k],
            position=position[i],
            covariance=cov[i],
            depth_spread=float(spread[i]),
            n_valid=int(m[i]),
        )
        for i, k in enumerate(keep)
    ]


def _sorted_disc_depths(
    depth: np.ndarray, centre: np.ndarray, radius: np.ndarray, cfg: LiftConfig
) -> tuple[np.ndarray, np.ndarray]:
    """(K, T) valid disc depths sorted per row (inf pads the end) and their counts (K,).

    Disc k is sampled every ``step_k`` pixels around the pixel nearest its centre, so it holds
    at most ``max_samples`` points; all discs share one offset template, masked per row.
    """
    h, w = depth.shape
    step = np.maximum(1, np.ceil(radius * np.sqrt(np.pi / cfg.max_samples))).astype(np.int32)
    reach = (radius / step) ** 2  # (K,) squared radius in steps
    half = int(np.sqrt(reach.max()))
    oy, ox = np.mgrid[-half : half + 1, -half : half + 1].reshape(2, -1).astype(np.int32)
    r2 = ox**2 + oy**2
    disc = r2 <= half**2 + 2 * half + 1  # the widest disc; narrower ones are masked below
    ox, oy, r2 = ox[disc], oy[disc], r2[disc]
    anchor = np.rint(centre).astype(np.int32)  # (K, 2)
    px = anchor[:, :1] + step[:, None] * ox  # (K, T)
    py = anchor[:, 1:] + step[:, None] * oy
    # Negative coordinates wrap to huge unsigned values: one comparison per axis.
    inside = (r2 <= reach[:, None]) & (px.view(np.uint32) < w) & (py.view(np.uint32) < h)
    z = depth.ravel().take(np.where(inside, py * w + px, 0))
    valid = inside & (z >= cfg.min_depth) & (z <= cfg.max_depth)
    z_sorted = np.sort(np.where(valid, z, np.float32(np.inf)), axis=1)
    return z_sorted, valid.sum(axis=1)


def _nearest_mode(
    z_sorted: np.ndarray, n: np.ndarray, cfg: LiftConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Index range [lo, hi) (K,) of each row's nearest depth mode; the whole row if none.

    A histogram of depth with bins ``mode_bin`` wide in log depth (so the bin width follows the
    noise's growth with depth); runs of bins holding at least ``mode_density`` of the row's
    samples are modes, and the nearest one with ``mode_min_fraction`` of the samples is kept.
    Sparse salt-and-pepper outliers never fill a bin, so they neither form nor join a mode.
    Rows are sorted, so the histogram is one search of the bin edges in all rows at once.
    """
    k, t = z_sorted.shape
    n_bins = int(np.ceil(np.log(cfg.max_depth / cfg.min_depth) / cfg.mode_bin))
    edges = cfg.min_depth * np.exp(cfg.mode_bin * np.arange(n_bins + 1))
    edges[-1] = max(edges[-1], cfg.max_depth)
    # Offsetting row r by r * stride keeps the flattened rows sorted (inf padding clipped).
    stride = 2.0 * edges[-1]
    rows = np.arange(k)
    flat = (np.minimum(z_sorted, edges[-1] * 1.5) + (rows * stride)[:, None]).ravel()
    queries = edges[None, :] + (rows * stride)[:, None]
    queries[:, -1] = np.nextafter(queries[:, -1], np.inf)  # the last bin includes max_depth
    below = np.searchsorted(flat, queries.ravel()).reshape(k, n_bins + 1) - (rows * t)[:, None]
    counts = np.diff(below, axis=1)  # (K, n_bins)
    occupied = counts >= np.maximum(1.0, cfg.mode_density * n)[:, None]
    bins = np.arange(n_bins)
    starts = occupied.copy()
    starts[:, 1:] &= ~occupied[:, :-1]
    ends = occupied.copy()
    ends[:, :-1] &= ~occupied[:, 1:]
    run_start = np.maximum.accumulate(np.where(starts, bins, 0), axis=1)  # per bin
    mass = below[:, 1:] - below[rows[:, None], run_start]  # run mass up to each bin
    big_end = ends & (mass >= cfg.mode_min_fraction * n[:, None])
    found = big_end.any(axis=1)
    last = np.argmax(big_end, axis=1)  # (K,) last bin of the nearest big mode
    lo = np.where(found, below[rows, run_start[rows, last]], 0)
    hi = np.where(found, below[rows, last + 1], n)
    return lo, hi


def _normalised(pixels: np.ndarray, camera: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray]:
    """Undistorted normalised coordinates (K, 2) of pixels (K, 2) and their Jacobians (K, 2, 2).

    With distortion the Jacobian is a one-pixel central difference of cv2.undistortPoints.
    """
    if not camera.is_distorted:
        xy = (pixels - [camera.cx, camera.cy]) / [camera.fx, camera.fy]
        J = np.broadcast_to(np.diag([1.0 / camera.fx, 1.0 / camera.fy]), (len(pixels), 2, 2))
        return xy, J
    probes = pixels[:, None, :] + np.array([[0, 0], [1, 0], [-1, 0], [0, 1], [0, -1]])
    und = cv2.undistortPoints(
        probes.reshape(-1, 1, 2), camera.K, np.array(camera.distortion)
    ).reshape(-1, 5, 2)
    J = np.stack([(und[:, 1] - und[:, 2]) / 2.0, (und[:, 3] - und[:, 4]) / 2.0], axis=2)
    return und[:, 0].astype(np.float64), J.astype(np.float64)

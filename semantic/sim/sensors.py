"""Sensor models: camera image, depth, IMU and rangefinder, from noise-free simulated truth."""

from __future__ import annotations

from collections.abc import Callable

import cv2
import numpy as np

from semantic.sim.config import CameraSim, DepthSim, ImuSim, RangefinderSim
from semantic.sim.renderer import RenderedView
from semantic.sim.trajectory import BodyTrajectory


class NoiseBank:
    """Standard normal float32 values drawn once; each call takes a window at a random offset.

    Drawing a fresh normal per pixel costs more than rendering; windows of one large bank are
    independent between frames unless two offsets coincide, which is rare and harmless.
    """

    def __init__(self, size: int, seed: int) -> None:
        self._values = np.random.default_rng(seed).standard_normal(size, dtype=np.float32)

    def draw(self, rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
        n = int(np.prod(shape))
        if n > len(self._values):
            return rng.standard_normal(shape, dtype=np.float32)
        start = int(rng.integers(0, len(self._values) - n + 1))
        return self._values[start : start + n].reshape(shape)


def camera_image(
    view: RenderedView, cfg: CameraSim, rng: np.random.Generator, bank: NoiseBank
) -> np.ndarray:
    """(H, W, 3) uint8: the ideal image through slight optical blur plus sensor noise."""
    blurred = cv2.GaussianBlur(view.color, (0, 0), 0.6).astype(np.float32)
    blurred += np.float32(cfg.pixel_noise) * bank.draw(rng, blurred.shape)
    return np.clip(blurred, 0, 255).astype(np.uint8)


def depth_image(
    view: RenderedView, cfg: DepthSim, rng: np.random.Generator, bank: NoiseBank
) -> np.ndarray:
    """(H, W) float32 metres, 0 where the sensor returns nothing.

    By default a cheap structured-light sensor: noise std ``base + k z^2``, most of its
    variance smooth over patches of ``correlation_px`` (the matching window couples
    neighbouring pixels), depth quantized in steps growing with z^2 (disparity steps), holes
    at depth edges and on dark surfaces (in blobs, not single pixels), and salt-and-pepper
    outliers. Optionally pixels lost at random, and edge pixels that mix the two surfaces'
    depths (a time-of-flight sensor's flying pixels) instead of dropping out.
    """
    z = np.where(np.isfinite(view.depth), view.depth, 0.0).astype(np.float32)
    h, w = z.shape
    valid = (z >= cfg.min_range) & (z <= cfg.max_range)
    # Edges: a large relative jump to a 4-neighbour (grey-level morphology finds it fast).
    cross = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))
    jump = np.maximum(cv2.dilate(z, cross) - z, z - cv2.erode(z, cross))
    edge = cv2.dilate((jump > cfg.edge_jump * np.maximum(z, 1e-3)).astype(np.uint8), None) > 0
    flying = np.zeros((h, w), bool)
    if cfg.flying_pixels > 0:
        flying = edge & (rng.random((h, w), dtype=np.float32) < cfg.flying_pixels)
        near, far = cv2.erode(z, cross), cv2.dilate(z, cross)
        mix = rng.random(int(flying.sum()), dtype=np.float32)
        z = z.copy()
        z[flying] = near[flying] + mix * (far[flying] - near[flying])
        valid |= flying & (z >= cfg.min_range) & (z <= cfg.max_range)
    valid &= ~(edge & ~flying & (rng.random((h, w), dtype=np.float32) < cfg.edge_dropout))
    if cfg.dropout > 0:
        valid &= rng.random((h, w), dtype=np.float32) >= cfg.dropout
    # Dark surfaces: blotchy dropout from a smooth random field.
    field = cv2.resize(
        rng.random((h // 8 + 1, w // 8 + 1)).astype(np.float32),
        (w, h),
        interpolation=cv2.INTER_LINEAR,
    )
    valid &= ~((view.albedo < cfg.dark_albedo) & (field < cfg.dark_dropout))
    sigma = cfg.sigma_base + cfg.sigma_quadratic * z**2
    depth = z + sigma * _correlated_noise(rng, bank, (h, w), cfg)
    if cfg.quantization > 0:  # disparity, so inverse depth, comes in equal steps
        inverse = np.round(1.0 / np.maximum(depth, cfg.min_range) / cfg.quantization)
        depth = 1.0 / (np.maximum(inverse, 1.0) * np.float32(cfg.quantization))
    outlier = rng.random((h, w), dtype=np.float32) < cfg.outlier_fraction
    depth[outlier] = rng.uniform(cfg.min_range, cfg.max_range, int(outlier.sum()))
    depth[~valid & ~outlier] = 0.0
    return depth.astype(np.float32)


def _correlated_noise(
    rng: np.random.Generator, bank: NoiseBank, shape: tuple[int, int], cfg: DepthSim
) -> np.ndarray:
    """(H, W) float32 unit-variance noise, ``correlated_fraction`` of it smooth over patches
    of ``correlation_px`` (coarse noise, upsampled bilinearly, rescaled to unit variance)."""
    h, w = shape
    white = bank.draw(rng, shape)
    if cfg.correlated_fraction <= 0:
        return white
    ch, cw = max(int(h / cfg.correlation_px), 1) + 1, max(int(w / cfg.correlation_px), 1) + 1
    coarse = rng.standard_normal((ch, cw)).astype(np.float32)
    smooth = cv2.resize(coarse, (w, h), interpolation=cv2.INTER_LINEAR)
    smooth /= max(float(smooth.std()), 1e-6)
    a = np.float32(np.sqrt(cfg.correlated_fraction))
    return a * smooth + np.sqrt(np.float32(1.0) - a * a) * white


def imu_measurements(
    traj: BodyTrajectory, t: np.ndarray, cfg: ImuSim, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Gyro (N, 3) and accel (N, 3) at times ``t`` with white noise and random-walk biases.

    Also returns the true biases (N, 3) each, for evaluation. Discrete noise from continuous
    densities: std = density * sqrt(rate); bias steps: std = walk * sqrt(dt).
    """
    dt = 1.0 / cfg.rate_hz
    n = len(t)

    def bias(initial_sigma: float, walk: float) -> np.ndarray:
        start = rng.normal(0.0, initial_sigma, 3)
        steps = rng.normal(0.0, walk * np.sqrt(dt), (n, 3))
        steps[0] = 0.0
        return start + np.cumsum(steps, axis=0)

    b_gyro = bias(cfg.gyro_bias_sigma, cfg.gyro_random_walk)
    b_accel = bias(cfg.accel_bias_sigma, cfg.accel_random_walk)
    root_rate = np.sqrt(cfg.rate_hz)
    gyro = traj.angular_velocity(t) + b_gyro
    gyro += rng.normal(0.0, cfg.gyro_noise_density * root_rate, (n, 3))
    accel = traj.specific_force(t) + b_accel
    accel += rng.normal(0.0, cfg.accel_noise_density * root_rate, (n, 3))
    return gyro, accel, b_gyro, b_accel


RayCaster = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]


def range_measurements(
    traj: BodyTrajectory,
    t: np.ndarray,
    T_body_rangefinder: np.ndarray,
    cfg: RangefinderSim,
    cast: RayCaster,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray]:
    """Times (M,) and ranges (M,) of the valid readings; the beam may hit objects below.

    Readings outside [min_range, max_range] are not reported, as a driver drops them.
    """
    T_world_rf = traj.pose(t) @ T_body_rangefinder
    origins = T_world_rf[:, :3, 3]
    beams = T_world_rf[:, :3, 2]  # the sensor measures along its +z axis
    true_range, _ = cast(origins, beams)
    r = true_range + rng.normal(0.0, 1.0, len(t)) * (
        cfg.sigma_base + cfg.sigma_relative * true_range
    )
    spurious = rng.random(len(t)) < cfg.outlier_probability
    r[spurious] = rng.uniform(cfg.min_range, np.minimum(true_range[spurious], cfg.max_range))
    keep = np.isfinite(r) & (r >= cfg.min_range) & (r <= cfg.max_range)
    return t[keep], r[keep]

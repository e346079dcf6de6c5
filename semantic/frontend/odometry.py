"""Frame-to-frame RGB-D odometry: point-to-plane ICP of each depth frame against the previous
one, with projective data association (KinectFusion's): a source point finds its plane by
projecting into the previous frame's vertex and normal maps, so there is no search structure
to build and a frame costs a few milliseconds. Seeded by the previous motion (constant
velocity) or a given prediction. No I/O.

The motion is ``T_previous_current``, the current camera pose in the previous camera frame;
its covariance is 6x6 in GTSAM's Pose3 order [rotation, translation] for the right
perturbation ``T @ Exp(xi)``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from functools import partial

import cv2
import gtsam
import numpy as np
from pydantic import Field, model_validator

from semantic.config import StrictModel
from semantic.frontend.icp import vertex_map
from semantic.frontend.pointplane import Pairs, covariance, gauss_newton, jacobians, rotation_scale
from semantic.types import CameraIntrinsics, DepthNoise

_MIN_PAIRS = 100  # fewer cannot pin six degrees of freedom against noise and outliers
_EDGE = 0.05  # neighbour farther than this fraction of the depth: across an edge, no normal
_NORMAL_AGREEMENT = 0.95  # cos 18 deg: a block whose normal strays more is on a corner


class OdometryConfig(StrictModel):
    pixel_stride: int = Field(
        8, ge=2, le=32, description="depth pixels averaged into one vertex per n x n block (px)"
    )
    max_depth: float = Field(4.0, gt=0, description="farther depth is ignored (m)")
    max_points: int = Field(
        1200, ge=100, description="source vertices used at most, evenly spread (-)"
    )
    coarse_distance: float = Field(
        0.1, gt=0, description="pair distance of the first stage, the capture range (m)"
    )
    fine_distance: float = Field(
        0.03, gt=0, description="pair distance of the final stage and the fitness (m)"
    )
    min_facing: float = Field(
        0.2,
        ge=0,
        le=1,
        description="cosine of a target plane's normal to the previous camera's ray at least: "
        "surfaces seen edge-on pair nothing (-)",
    )
    max_iterations: int = Field(20, ge=1, le=200, description="Gauss-Newton steps at most (-)")
    convergence: float = Field(
        0.5, gt=0, description="a stage ends at a step shorter than this many std devs (-)"
    )
    min_fitness: float = Field(
        0.5, ge=0, le=1, description="fraction of source vertices paired at the end, to accept"
    )
    degeneracy_ratio: float = Field(
        2e-3,
        gt=0,
        lt=1,
        description="information eigenvalue / largest below which a direction is free (-)",
    )
    degenerate_sigma: float = Field(
        10.0, gt=0, description="std reported along free directions (m; rotation: m at range)"
    )

    @model_validator(mode="after")
    def _fine_within_coarse(self) -> OdometryConfig:
        if self.fine_distance > self.coarse_distance:
            raise ValueError("fine_distance must not exceed coarse_distance")
        return self


@dataclass(frozen=True)
class OdometryStep:
    """The camera's motion between two frames, or why there is none (``accepted`` False)."""

    t_previous: float  # s
    t: float  # s
    T_previous_current: np.ndarray  # (4, 4)
    covariance: np.ndarray  # (6, 6), [rotation, translation]
    fitness: float  # fraction of source vertices paired within fine_distance
    rmse: float  # m, point-to-plane over the pairs
    iterations: int
    weak_directions: int  # tangent directions the geometry leaves free
    accepted: bool
    reason: str
    seconds: float = 0.0  # wall time of the step


@dataclass(frozen=True)
class _Maps:
    """A frame's vertex and normal maps (h, w, 3) float64, NaN where undefined."""

    t: float
    vertices: np.ndarray
    normals: np.ndarray


class DepthOdometry:
    """Feeds on consecutive depth frames; :meth:`step` returns the motion since the last one."""

    def __init__(
        self, camera: CameraIntrinsics, noise: DepthNoise, cfg: OdometryConfig | None = None
    ) -> None:
        self.camera = camera
        self.noise = noise
        self.cfg = cfg or OdometryConfig()
        self._previous: _Maps | None = None
        self._velocity: tuple[float, np.ndarray] | None = None  # dt, last accepted motion

    def reset(self) -> None:
        self._previous = None
        self._velocity = None

    def step(
        self, t: float, depth: np.ndarray, prediction: np.ndarray | None = None
    ) -> OdometryStep | None:
        """Motion from the previous frame to this one (None for the first frame).

        ``prediction`` (4, 4) T_previous_current seeds the alignment (an IMU's, say); without
        it the last accepted motion scaled to this interval does (constant velocity).
        """
        started = time.perf_counter()
        cfg = self.cfg
        vertices = vertex_map(depth, self.camera, cfg.pixel_stride, cfg.max_depth)
        current = _Maps(t, vertices.astype(np.float64), _normals(vertices))
        previous, self._previous = self._previous, current
        if previous is None:
            return None
        dt = t - previous.t
        T0 = prediction if prediction is not None else self._constant_velocity(dt)
        src = current.vertices.reshape(-1, 3)
        src = src[~np.isnan(src[:, 2])]
        if len(src) > cfg.max_points:
            src = src[np.linspace(0, len(src) - 1, cfg.max_points).astype(np.intp)]
        result = replace(
            self._align(src, previous, T0, previous.t, t), seconds=time.perf_counter() - started
        )
        if result.accepted:
            self._velocity = (dt, result.T_previous_current)
        return result

    def _constant_velocity(self, dt: float) -> np.ndarray:
        if self._velocity is None:
            return np.eye(4)
        dt_last, T = self._velocity
        if dt_last <= 0.0 or dt > 3.0 * dt_last:  # a gap: the last motion says little
            return np.eye(4)
        return gtsam.Pose3.Expmap(gtsam.Pose3.Logmap(gtsam.Pose3(T)) * (dt / dt_last)).matrix()

    def _align(
        self, src: np.ndarray, previous: _Maps, T0: np.ndarray, t0: float, t1: float
    ) -> OdometryStep:
        cfg = self.cfg
        if len(src) < _MIN_PAIRS:
            return _failed(t0, t1, T0, f"{len(src)} valid depth blocks < {_MIN_PAIRS}")
        weight = 1.0 / (self.noise.sigma(src[:, 2]) ** 2 * 2.0)  # both frames are noisy
        associate = partial(_project, src, previous, self.camera, cfg)
        scale = rotation_scale(src)
        T, iterations, converged = gauss_newton(
            associate,
            weight,
            np.array(T0, dtype=np.float64),
            (cfg.coarse_distance, cfg.fine_distance),
            cfg.max_iterations,
            cfg.convergence,
            scale,
            cfg.degeneracy_ratio,
        )
        pairs = associate(T, cfg.fine_distance)
        if pairs is None or len(pairs[0]) < _MIN_PAIRS:
            found = 0 if pairs is None else len(pairs[0])
            return _failed(t0, t1, T, f"{found} pairs < {_MIN_PAIRS}", iterations)
        keep, J, r = pairs
        w = weight[keep]
        # Blocks next to a missing one have no normal: who lands there is neither in nor out.
        undecided = _undecided(src, previous, self.camera, cfg.pixel_stride, T)
        fitness = len(keep) / max(len(src) - undecided, 1)
        # The residuals' own scale: the depth model gives only their relative sizes.
        s2 = float(np.mean(w * r**2))
        cov, weak = covariance(J, w, s2, scale, cfg.degeneracy_ratio, cfg.degenerate_sigma)
        problems = []
        if fitness < cfg.min_fitness:
            problems.append(f"fitness {fitness:.2f} < {cfg.min_fitness}")
        if not converged:
            problems.append(f"not converged in {cfg.max_iterations} iterations")
        return OdometryStep(
            t0,
            t1,
            T,
            cov,
            fitness,
            float(np.sqrt(np.mean(r**2))),
            iterations,
            weak,
            not problems,
            "; ".join(problems),
        )


def _normals(vertices: np.ndarray) -> np.ndarray:
    """(h, w, 3) unit normals facing the camera from central differences of a vertex map,
    averaged over each 3 x 3 neighbourhood; NaN at the border, next to missing vertices,
    across depth edges and where a block's own normal strays from the average (corners)."""
    V = vertices.astype(np.float64)
    N = np.full_like(V, np.nan)
    dx = V[1:-1, 2:] - V[1:-1, :-2]
    dy = V[2:, 1:-1] - V[:-2, 1:-1]
    n = np.cross(dx, dy)
    z = V[1:-1, 1:-1, 2]
    with np.errstate(invalid="ignore"):
        edge = (np.abs(dx[..., 2]) > 2 * _EDGE * z) | (np.abs(dy[..., 2]) > 2 * _EDGE * z)
        length = np.linalg.norm(n, axis=2)
        n = n / length[..., None]
        facing = np.einsum("hwi,hwi->hw", n, V[1:-1, 1:-1])
    n[facing > 0] *= -1.0
    bad = edge | ~(length > 0)
    n[bad] = 0.0
    # Averaged over 3 x 3 blocks of one surface: differences of noisy vertices tilt each
    # normal at random, and along a bare floor that tilt reads as information. On the
    # construction site's floor the raw normals left one direction free where these find
    # two, and the accepted steps' NEES (odometry_scale applied) fell from 6.7 to 1.4.
    summed = cv2.blur(n, (3, 3), borderType=cv2.BORDER_CONSTANT)
    count = cv2.blur((~bad).astype(np.float64), (3, 3), borderType=cv2.BORDER_CONSTANT)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = summed / np.linalg.norm(summed, axis=2, keepdims=True)
    agree = np.einsum("hwi,hwi->hw", mean, n) >= _NORMAL_AGREEMENT
    n = np.where((agree & (count >= 5.0 / 9.0) & ~bad)[..., None], mean, np.nan)
    N[1:-1, 1:-1] = n
    return N


def _lookup(
    src: np.ndarray, previous: _Maps, camera: CameraIntrinsics, stride: int, T: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Where source points (N, 3, current camera) land in the previous frame under ``T`` =
    T_previous_current: indices (K,) of those inside its image and in front, their positions
    in the previous camera (K, 3), and the vertices (K, 3) and normals (K, 3) of the blocks
    they project onto (NaN where a block has none)."""
    q = src @ T[:3, :3].T + T[:3, 3]
    idx = np.flatnonzero(q[:, 2] > 0.1)
    u, v = _pixels(q[idx], camera)
    h, w = previous.vertices.shape[:2]
    col = np.floor((u + 0.5) / stride).astype(np.intp)
    row = np.floor((v + 0.5) / stride).astype(np.intp)
    inside = (col >= 0) & (col < w) & (row >= 0) & (row < h)
    idx, col, row = idx[inside], col[inside], row[inside]
    return idx, q[idx], previous.vertices[row, col], previous.normals[row, col]


def _project(
    src: np.ndarray,
    previous: _Maps,
    camera: CameraIntrinsics,
    cfg: OdometryConfig,
    T: np.ndarray,
    distance: float,
) -> Pairs | None:
    """Pairs of source points (N, 3, current camera) with the previous frame's vertices they
    project onto under ``T`` = T_previous_current, within ``distance``, on planes that face
    the previous camera (the source's own normals are not computed)."""
    idx, q, target, normal = _lookup(src, previous, camera, cfg.pixel_stride, T)
    d = q - target
    r = np.einsum("ki,ki->k", normal, d)
    with np.errstate(invalid="ignore"):
        near = np.einsum("ki,ki->k", d, d) <= distance**2
        ray = q / np.linalg.norm(q, axis=1, keepdims=True)
        facing = -np.einsum("ki,ki->k", normal, ray) >= cfg.min_facing
    ok = near & facing & np.isfinite(r)
    if not ok.any():
        return None
    idx, r, normal = idx[ok], r[ok], normal[ok]
    return idx, jacobians(src[idx], normal @ T[:3, :3]), r


def _undecided(
    src: np.ndarray, previous: _Maps, camera: CameraIntrinsics, stride: int, T: np.ndarray
) -> int:
    """How many source points land on a block with a vertex but no normal."""
    _, _, target, normal = _lookup(src, previous, camera, stride, T)
    return int(np.sum(~np.isnan(target[:, 2]) & np.isnan(normal[:, 2])))


def _pixels(q: np.ndarray, camera: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray]:
    """(K,) u, v of camera-frame points (K, 3) through the lens model (OpenCV's five-term
    distortion), pixel centres at integers."""
    x, y = q[:, 0] / q[:, 2], q[:, 1] / q[:, 2]
    if camera.is_distorted:
        k1, k2, p1, p2, k3 = camera.distortion
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        x, y = (
            x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
            y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y,
        )
    return camera.fx * x + camera.cx, camera.fy * y + camera.cy


def _failed(t0: float, t1: float, T: np.ndarray, reason: str, iterations: int = 0) -> OdometryStep:
    return OdometryStep(
        t0, t1, T, np.full((6, 6), np.nan), 0.0, float("nan"), iterations, 6, False, reason
    )

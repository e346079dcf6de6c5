"""Frame-to-frame RGB-D odometry: point-to-plane ICP of each depth frame against the previous
one, with projective data association (KinectFusion's): a source point finds its plane by
projecting into the previous frame's vertex and normal maps, so there is no search structure
to build and a frame costs a few milliseconds. Image corners tracked between the two colour
images add their reprojection errors to the same Gauss-Newton problem, so that what depth
leaves free (along a bare floor: both horizontal directions and the heading) is still
measured. Seeded by the previous motion (constant velocity) or a given prediction. No I/O.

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
from semantic.frontend.features import Tracks, track_corners
from semantic.frontend.icp import pixel_rays, vertex_map
from semantic.frontend.pointplane import (
    Associate,
    Pairs,
    covariance,
    gauss_newton,
    jacobians,
    rotation_scale,
)
from semantic.types import CameraIntrinsics, DepthNoise

_MIN_PAIRS = 100  # fewer cannot pin six degrees of freedom against noise and outliers
_EDGE = 0.05  # neighbour farther than this fraction of the depth: across an edge, no normal
_NORMAL_AGREEMENT = 0.95  # cos 18 deg: a block whose normal strays more is on a corner
_MIN_CORNERS = 12  # fewer tracked corners are not used: their own noise scale is unknown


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
        1.0,
        gt=0,
        description="std reported along free directions (m; rotation: m at range): large "
        "enough to say nothing about one step, small enough for iSAM2 to invert beside "
        "well-measured directions",
    )
    corners: bool = Field(
        True,
        description="also track image corners between the colour images and fit their "
        "reprojection errors with the depth's: a bare floor's texture holds what its flat "
        "depth cannot",
    )
    corner_min_free: int = Field(
        1,
        ge=1,
        le=6,
        description="corners join a step whose depth fails or leaves at least this many "
        "directions free (a bare floor or wall leaves three; a view of one wall and a desk "
        "edge, one): without a gyroscope nothing else measures the turn about a free axis (-)",
    )
    corner_min_fitness: float = Field(
        0.0,
        ge=0,
        le=1,
        description="corners also join a step whose depth pairs less than this fraction of "
        "its blocks: such a step rests on a minority of the view and its covariance does not "
        "know it (-; 0: never)",
    )
    max_corners: int = Field(150, ge=_MIN_CORNERS, le=2000, description="corners tracked (-)")
    corner_spacing: int = Field(20, ge=1, description="least distance between corners (px)")
    corner_round_trip: float = Field(
        0.5, gt=0, description="a corner tracked forward and back must land this close (px)"
    )
    corner_sigma: float = Field(0.7, gt=0, description="std of a tracked corner's position (px)")
    corner_max_depth: float = Field(
        8.0,
        gt=0,
        description="corners on farther depth are not used (m): depth noise hardly moves "
        "a far corner's reprojection between frames, so farther than the depth's own use",
    )
    corner_coarse_gate: float = Field(
        20.0,
        gt=0,
        description="reprojection error a corner may have in the first stage (px); in the "
        "final stage three times its std",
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
    fitness: float  # fraction of source vertices paired within fine_distance (NaN: corners only)
    rmse: float  # m, point-to-plane over the pairs (NaN: corners only)
    iterations: int
    weak_directions: int  # tangent directions the geometry leaves free
    accepted: bool
    reason: str
    seconds: float = 0.0  # wall time of the step
    corners: int = 0  # tracked image corners in the final fit

    def twist(self, span: float | None = None) -> np.ndarray:
        """(6,) the mean motion [rad/s, m/s] in the camera frame over the step, taken as
        lasting ``span`` s (default: its frames' interval; the depth images' where the
        stamps passed were the colour images')."""
        span = self.t - self.t_previous if span is None else span
        return gtsam.Pose3.Logmap(gtsam.Pose3(self.T_previous_current)) / span


@dataclass(frozen=True)
class _Maps:
    """A frame's vertex and normal maps (h, w, 3) float64, NaN where undefined, its depth
    image (H, W) (m, 0 = none) and colour image (H, W, 3) BGR, if any."""

    t: float
    vertices: np.ndarray
    normals: np.ndarray
    depth: np.ndarray
    color: np.ndarray | None


@dataclass(frozen=True)
class _Corners:
    """Tracked corners as Gauss-Newton rows: their points in the previous camera (K, 3),
    their observed rays in the current camera (K, 2) at z = 1, and each one's std there."""

    points: np.ndarray  # (K, 3) m
    rays: np.ndarray  # (K, 2) -
    sigma: np.ndarray  # (K,) -
    coarse_gate: float  # - at z = 1, the first stage's reprojection error at most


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
        self,
        t: float,
        depth: np.ndarray,
        prediction: np.ndarray | None = None,
        color: np.ndarray | None = None,
    ) -> OdometryStep | None:
        """Motion from the previous frame to this one (None for the first frame).

        ``prediction`` (4, 4) T_previous_current seeds the alignment (an IMU's, say); without
        it the last accepted motion scaled to this interval does (constant velocity).
        ``color`` (H, W, 3) BGR, of the same size as ``depth``: where the depth alone fails,
        leaves ``corner_min_free`` directions free or pairs less than ``corner_min_fitness``
        of its blocks, corners tracked from the previous colour image join in.
        """
        started = time.perf_counter()
        cfg = self.cfg
        vertices = vertex_map(depth, self.camera, cfg.pixel_stride, cfg.max_depth)
        current = _Maps(t, vertices.astype(np.float64), _normals(vertices), depth, color)
        previous, self._previous = self._previous, current
        if previous is None:
            return None
        dt = t - previous.t
        T0 = prediction if prediction is not None else self._constant_velocity(dt)
        src = current.vertices.reshape(-1, 3)
        src = src[~np.isnan(src[:, 2])]
        if len(src) > cfg.max_points:
            src = src[np.linspace(0, len(src) - 1, cfg.max_points).astype(np.intp)]
        result = self._align(src, previous, T0, previous.t, t)
        if cfg.corners and (
            not result.accepted
            or result.weak_directions >= cfg.corner_min_free
            or result.fitness < cfg.corner_min_fitness
        ):
            result = self._with_image(result, src, previous, current, T0)
        result = replace(result, seconds=time.perf_counter() - started)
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

    def _with_image(
        self,
        depth_only: OdometryStep,
        src: np.ndarray,
        previous: _Maps,
        current: _Maps,
        T0: np.ndarray,
    ) -> OdometryStep:
        """The step again with the corners tracked between the two colour images (with the
        depth's pairs if its own step was accepted, else alone); the depth's own step where
        they are too few or the joint one fails."""
        if previous.color is None or current.color is None:
            return depth_only
        cfg = self.cfg
        tracks = track_corners(
            cv2.cvtColor(previous.color, cv2.COLOR_BGR2GRAY),
            cv2.cvtColor(current.color, cv2.COLOR_BGR2GRAY),
            cfg.max_corners,
            cfg.corner_spacing,
            cfg.corner_round_trip,
        )
        seed = depth_only.T_previous_current if depth_only.accepted else T0
        corners = self._corners(tracks, previous.depth, seed)
        if corners is None:
            return depth_only
        # A failed depth alignment would fail again beside the corners: they go alone.
        depth = src if depth_only.accepted else src[:0]
        joint = self._align(depth, previous, seed, depth_only.t_previous, depth_only.t, corners)
        return joint if joint.accepted or not depth_only.accepted else depth_only

    def _corners(self, tracks: Tracks, depth: np.ndarray, T0: np.ndarray) -> _Corners | None:
        """The tracked corners that have a depth in the previous frame, as rows (None: too
        few). A corner's std is its tracking std plus what its depth's noise does to its
        reprojection over the motion ``T0``'s baseline."""
        cam, cfg = self.camera, self.cfg
        z = _corner_depth(depth, tracks.previous)
        ok = (z > 0) & (z <= cfg.corner_max_depth)
        if ok.sum() < _MIN_CORNERS:
            return None
        before, after = pixel_rays(tracks.previous[ok], cam), pixel_rays(tracks.current[ok], cam)
        z = z[ok]
        points = np.column_stack([before * z[:, None], z])
        baseline = float(np.linalg.norm(T0[:3, 3]))
        sigma = np.hypot(cfg.corner_sigma / cam.fx, baseline * self.noise.sigma(z) / z**2)
        return _Corners(points, after, sigma, cfg.corner_coarse_gate / cam.fx)

    def _align(
        self,
        src: np.ndarray,
        previous: _Maps,
        T0: np.ndarray,
        t0: float,
        t1: float,
        corners: _Corners | None = None,
    ) -> OdometryStep:
        cfg = self.cfg
        use_depth = len(src) >= _MIN_PAIRS
        if not use_depth and corners is None:
            return _failed(t0, t1, T0, f"{len(src)} valid depth blocks < {_MIN_PAIRS}")
        if not use_depth:  # too little depth in range: the corners alone
            src = src[:0]
        weight = 1.0 / (self.noise.sigma(src[:, 2]) ** 2 * 2.0)  # both frames are noisy
        associate: Associate = (
            partial(_project, src, previous, self.camera, cfg) if use_depth else _no_pairs
        )
        if corners is not None:
            weight = np.concatenate([weight, np.repeat(1.0 / corners.sigma**2, 2)])
            associate = partial(_with_corners, associate, corners, len(src), cfg.fine_distance)
        scale = rotation_scale(src if use_depth else corners.points)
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
        keep, J, r = (
            pairs if pairs is not None else (np.zeros(0, np.intp), np.zeros((0, 6)), np.zeros(0))
        )
        depth_rows = keep < len(src)
        n_pairs, n_corners = int(depth_rows.sum()), int((~depth_rows).sum()) // 2
        depth_ok, corners_ok = n_pairs >= _MIN_PAIRS, n_corners >= _MIN_CORNERS
        if not (depth_ok or corners_ok):
            reason = f"{n_pairs} pairs < {_MIN_PAIRS}"
            if corners is not None:
                reason += f", {n_corners} corners < {_MIN_CORNERS}"
            return _failed(t0, t1, T, reason, iterations)
        used = (depth_rows & depth_ok) | (~depth_rows & corners_ok)
        keep, J, r, depth_rows = keep[used], J[used], r[used], depth_rows[used]
        w = weight[keep]
        # Each kind of residual at its own scale: the models give only their relative sizes.
        for rows in (depth_rows, ~depth_rows):
            if rows.any():  # (identical images leave no residual at all)
                w[rows] /= max(float(np.mean(w[rows] * r[rows] ** 2)), 1e-12)
        cov, weak = covariance(J, w, 1.0, scale, cfg.degeneracy_ratio, cfg.degenerate_sigma)
        problems = []
        fitness = float("nan")
        if depth_ok:
            # Blocks next to a missing one have no normal: who lands there is neither in nor out.
            undecided = _undecided(src, previous, self.camera, cfg.pixel_stride, T)
            fitness = n_pairs / max(len(src) - undecided, 1)
            if fitness < cfg.min_fitness and corners_ok:  # the depth misfits: corners alone
                return self._align(src[:0], previous, T0, t0, t1, corners)
            if fitness < cfg.min_fitness:
                problems.append(f"fitness {fitness:.2f} < {cfg.min_fitness}")
        if not converged:
            problems.append(f"not converged in {cfg.max_iterations} iterations")
        r = r[depth_rows]
        return OdometryStep(
            t0,
            t1,
            T,
            cov,
            fitness,
            float(np.sqrt(np.mean(r**2))) if len(r) else float("nan"),
            iterations,
            weak,
            not problems,
            "; ".join(problems),
            corners=n_corners if corners_ok else 0,
        )


def _no_pairs(T: np.ndarray, distance: float) -> None:
    """No depth pairs: the depth in range is too little to use."""
    return None


def _with_corners(
    associate: Associate,
    corners: _Corners,
    n_depth: int,
    fine_distance: float,
    T: np.ndarray,
    distance: float,
) -> Pairs | None:
    """The depth pairs of ``associate`` followed by two rows per tracked corner (x and y of
    its reprojection error at z = 1), indexed from ``n_depth`` on, of the corners within the
    stage's gate: before the fine stage (``fine_distance``) the coarse gate or twice the
    median error, whichever is wider; three std in it."""
    depth = associate(T, distance)
    R, t = T[:3, :3], T[:3, 3]
    q = (corners.points - t) @ R  # R^T (P - t): the points in the current camera
    ahead = q[:, 2] > 0.1
    z = np.where(ahead, q[:, 2], 1.0)
    x, y = q[:, 0] / z, q[:, 1] / z
    e = np.stack([x - corners.rays[:, 0], y - corners.rays[:, 1]], axis=1)
    error = np.linalg.norm(e, axis=1)
    if distance > fine_distance:
        # A fast turn the seed missed moves every corner alike: the median shows it.
        near = error <= max(corners.coarse_gate, 2.0 * float(np.median(error[ahead])))
    else:
        near = error <= 3.0 * corners.sigma
    k = np.flatnonzero(ahead & near)
    if not len(k):
        return depth
    qk, zk, xk, yk = q[k], z[k][:, None], x[k], y[k]
    # d q / d [omega, v] for T @ Exp(xi): [q]x and -I; then the projection's derivative.
    dq = np.zeros((len(k), 3, 6))
    dq[:, 0, 1], dq[:, 0, 2] = -qk[:, 2], qk[:, 1]
    dq[:, 1, 0], dq[:, 1, 2] = qk[:, 2], -qk[:, 0]
    dq[:, 2, 0], dq[:, 2, 1] = -qk[:, 1], qk[:, 0]
    dq[:, :, 3:] = -np.eye(3)
    Jx = (dq[:, 0] - xk[:, None] * dq[:, 2]) / zk
    Jy = (dq[:, 1] - yk[:, None] * dq[:, 2]) / zk
    rows = np.stack([n_depth + 2 * k, n_depth + 2 * k + 1], axis=1).ravel()
    J = np.stack([Jx, Jy], axis=1).reshape(-1, 6)
    r = e[k].ravel()
    if depth is None:
        return rows, J, r
    return np.concatenate([depth[0], rows]), np.vstack([depth[1], J]), np.concatenate([depth[2], r])


def _corner_depth(depth: np.ndarray, px: np.ndarray) -> np.ndarray:
    """(K,) depth (m) at the pixels ``px`` (K, 2): the 3 x 3 median, 0 where a pixel of it
    has none or where they spread like two surfaces (a corner on a depth edge)."""
    h, w = depth.shape
    col = np.clip(np.rint(px[:, 0]).astype(np.intp), 1, w - 2)
    row = np.clip(np.rint(px[:, 1]).astype(np.intp), 1, h - 2)
    d = np.arange(-1, 2)
    patch = depth[row[:, None, None] + d[None, :, None], col[:, None, None] + d[None, None, :]]
    patch = patch.reshape(len(px), 9).astype(np.float64)
    z = np.median(patch, axis=1)
    spread = patch.max(axis=1) - patch.min(axis=1)
    return np.where((patch.min(axis=1) > 0) & (spread <= _EDGE * z), z, 0.0)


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
    u, v = camera.project(q[idx])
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


def _failed(t0: float, t1: float, T: np.ndarray, reason: str, iterations: int = 0) -> OdometryStep:
    return OdometryStep(
        t0, t1, T, np.full((6, 6), np.nan), 0.0, float("nan"), iterations, 6, False, reason
    )

"""Point-to-plane ICP of a depth frame against a prepared target cloud, with its covariance.

The target (a keyframe or local map, world frame) is prepared once by :func:`make_target`:
voxel-downsampled, smoothed onto local planes, normals estimated and a nearest-neighbour
lookup grid precomputed, so each frame's :func:`refine` is a few vectorised Gauss-Newton
steps with no tree search. (Open3D's ``registration_icp``, legacy or tensor, rebuilds a
search tree of the target on every call: 9 ms and more per frame on 2 cores with a
17k-point target, against about 5 ms here for the whole refine.)

Residuals are weighted by the noise a correct alignment leaves
(:class:`~semantic.frontend.residual.ResidualModel`: the sensor's depth noise at each point's
range and the target's own thickness, never below what averaging the pixels allows), so
acceptance, convergence and the covariance follow the sensor instead of fixed millimetres.

Covariances are 6x6 in GTSAM's Pose3 tangent order [rotation (rad), translation (m)] for
the right perturbation ``T_world_camera @ Exp(xi)``.
"""

from __future__ import annotations

import threading
from collections.abc import Sequence
from dataclasses import dataclass, replace
from functools import lru_cache, partial

import cv2
import numpy as np
from pydantic import Field, model_validator
from scipy import ndimage
from scipy.optimize import nnls
from scipy.spatial import cKDTree

from semantic.config import StrictModel
from semantic.frontend.pointplane import (
    Pairs,
    cauchy_weights,
    covariance,
    gauss_newton,
    jacobians,
    rotation_scale,
)
from semantic.frontend.residual import OnlineScaleConfig, ResidualModel, SourceSampling
from semantic.open3d_quiet import o3d
from semantic.types import CameraIntrinsics, DepthNoise

_MAX_GRID_CELLS = 1 << 24  # lookup grid cap (64 MB of int32); coarser cells beyond it
_MIN_CORRESPONDENCES = 30  # fewer cannot pin six degrees of freedom against noise
_BLOCK_STD_RELATIVE, _BLOCK_STD_BASE = 0.02, 0.01  # depth spread of a block on one surface
_NORMAL_AGREEMENT = 0.9  # cos 25 deg: neighbours on another face stay out of a plane fit
_MAD_TO_STD = 1.4826  # median absolute deviation of a unit Gaussian, inverted
_FIT_BINS, _FIT_MIN_PAIRS = 8, 50  # residual model fit: range bins, pairs per bin at least
_SHARED_MIN_PAIRS = 4  # a cube's mean residual counts toward the shared error from this many
_last_vertex_map = threading.local()  # (depth image, settings, vertex map) per thread


class IcpConfig(StrictModel):
    pixel_stride: int = Field(
        8,
        ge=1,
        le=16,
        description="depth pixels averaged into one point per n x n block, the odometry's so "
        "that one vertex map serves both (px)",
    )
    max_depth: float = Field(4.0, gt=0, description="farther depth is ignored (m)")
    voxel_size: float = Field(0.05, gt=0, description="source and target voxel size (m)")
    max_source_points: int = Field(
        1000, ge=50, description="source points kept after voxelisation, evenly spread (-)"
    )
    max_correspondence_distance: float = Field(
        0.15, gt=0, description="pair distance of the first stage, the capture range (m)"
    )
    fine_correspondence_distance: float = Field(
        0.08, gt=0, description="pair distance of the final stage and the fitness (m)"
    )
    max_iterations: int = Field(
        30, ge=1, le=500, description="Gauss-Newton steps over both stages (-)"
    )
    robust_width: float = Field(
        1.0,
        ge=0,
        description="the final stage weighs pairs beyond robust_core by a Cauchy kernel of "
        "their excess, this many robust std of the residuals wide (0: least squares): a few "
        "pairs on edges and mixed pixels, centimetres off, would otherwise pull the pose off "
        "what the rest agree on (-)",
    )
    robust_core: float = Field(
        2.5,
        ge=0,
        description="pairs within this many robust std of the residuals keep their full "
        "weight in the final stage (0: a plain Cauchy kernel); down-weighting the Gaussian "
        "bulk drops the few pairs that hold a sparse scene's weak directions (-)",
    )
    convergence: float = Field(
        0.5,
        gt=0,
        description="a stage ends when a step is shorter than this many standard deviations "
        "of the estimate (Mahalanobis length under the pairs' information) (-)",
    )
    normal_radius: float = Field(0.15, gt=0, description="target plane-fit neighbourhood (m)")
    normal_neighbours: int = Field(40, ge=5, le=200, description="neighbours per normal (-)")
    smoothing_iterations: int = Field(
        2, ge=0, le=10, description="times target points are projected onto their local plane (-)"
    )
    min_fitness: float = Field(
        0.45,
        ge=0,
        le=1,
        description="fraction of source points with a pair, to accept: below half, a wrong "
        "pose can fit the part it overlaps as well as the right one (-)",
    )
    max_residual_scale: float = Field(
        2.0,
        gt=0,
        description="robust std of the residuals (1.4826 x their median absolute value, as "
        "the map's residual model was fitted) in units of their expected std, to accept; "
        "about 1 at a correct pose: a few pairs on edges and mixed pixels, off by centimetres "
        "at any pose, must not reject it (-)",
    )
    degeneracy_ratio: float = Field(
        2e-3,
        gt=0,
        lt=1,
        description="information eigenvalue / largest below which a direction is unconstrained (-)",
    )
    degenerate_sigma: float = Field(
        10.0,
        gt=0,
        description="std reported along unconstrained directions (m; rotation: m at rms range)",
    )
    shared_cell: float = Field(
        1.0,
        gt=0,
        description="cube within which pairs share one error of the target's surface, as the "
        "mapping views that made it share theirs: the residual model's shared part, measured "
        "in such cubes, enters the covariance once per cube, not once per pair (m)",
    )

    online_scale: OnlineScaleConfig = OnlineScaleConfig()

    @model_validator(mode="after")
    def _fine_within_capture(self) -> IcpConfig:
        if self.fine_correspondence_distance > self.max_correspondence_distance:
            raise ValueError(
                "fine_correspondence_distance must not exceed max_correspondence_distance"
            )
        return self


@dataclass(frozen=True)
class TargetViews:
    """The cameras a target's points were seen from: their intrinsics, T_camera_world of each
    (V, 4, 4) and the range the points were cut at (m).

    A source point that none of them saw has no counterpart in the target, only the edge of
    what they saw, and paired with that edge it drags ICP toward more overlap: keyframe-like
    pairs of the simulated sparse lab, ICP from their true relative poses, err 6.2 cm rms with
    their translations shrunk to 0.981, against 1.6 cm rms and 1.008 with such points left out."""

    camera: CameraIntrinsics
    T_camera_world: np.ndarray
    max_depth: float

    def seen(self, points_world: np.ndarray) -> np.ndarray:
        """(N,) whether any of the views saw where each of (N, 3) world points is."""
        R, t = self.T_camera_world[:, :3, :3], self.T_camera_world[:, :3, 3]
        q = np.matmul(points_world, R.transpose(0, 2, 1)) + t[:, None]  # (V, N, 3), one BLAS
        in_view, _, _ = self.camera.in_image(q.reshape(-1, 3), self.max_depth)
        seen = np.zeros(len(points_world), dtype=bool)
        seen[in_view % len(points_world)] = True
        return seen


@dataclass(frozen=True)
class IcpTarget:
    """A world-frame cloud prepared for :func:`refine`; build it once per map or keyframe.
    With ``views``, source points none of them saw are not paired."""

    points: np.ndarray  # (M, 3) world, smoothed voxel centroids
    normals: np.ndarray  # (M, 3) unit, sign arbitrary
    cloud: o3d.geometry.PointCloud  # the same points and normals, for Open3D users
    origin: np.ndarray  # (3,) world position of the lookup grid's first cell corner
    cell: float  # lookup grid cell size (m)
    nearest: np.ndarray  # (X, Y, Z) int32 index of the nearest point, -1 beyond reach
    reach: float  # m, the max_correspondence_distance the grid was built for
    cube: np.ndarray  # (M,) int64 label of each point's shared_cell cube
    views: TargetViews | None = None

    @property
    def last_cell(self) -> np.ndarray:
        """(3,) float index of the grid's last cell per axis, for clipping."""
        return np.array(self.nearest.shape, dtype=np.float64) - 1.0

    @property
    def cell_strides(self) -> np.ndarray:
        """(3,) element strides of ``nearest``: flat index = ijk @ strides."""
        return np.array(self.nearest.strides, dtype=np.intp) // self.nearest.itemsize


@dataclass(frozen=True)
class IcpResult:
    """Outcome of :func:`refine`. ``covariance`` is (6, 6), [rotation, translation], for the
    right perturbation ``T @ Exp(xi)`` (NaN when no pairs were left to compute it);
    ``reason`` explains a rejection, or notes weak directions whose covariance was inflated."""

    T: np.ndarray  # (4, 4) T_world_camera
    fitness: float  # fraction of source points paired within fine_correspondence_distance
    # (of those the target's views saw, if it has any)
    rmse: float  # m, point-to-plane, over the pairs
    normalized_rmse: float  # rms of the pairs' residuals over their expected std (-)
    residual_scale: float  # their robust std (1.4826 x median absolute) over it (-)
    cost: float  # m^2, mean over source points of min(r^2, fine distance^2): comparable
    covariance: np.ndarray  # (6, 6)
    accepted: bool
    # paired, fit and converged: nothing but the residuals' size can have rejected it
    geometry_accepted: bool
    reason: str
    n_correspondences: int
    iterations: int
    weak_directions: int  # tangent directions the geometry does not constrain


def depth_to_cloud(
    depth: np.ndarray,
    camera: CameraIntrinsics,
    stride: int = 1,
    max_depth: float = np.inf,
) -> np.ndarray:
    """(N, 3) float64 camera-frame points from an (H, W) depth image (m, 0 = no data).

    With ``stride`` > 1 each stride x stride block becomes one point (see
    :func:`vertex_map`), in row-major block order. Lens distortion is undone through cached
    per-pixel rays.
    """
    if stride == 1:
        rx, ry = _pixel_rays(camera)
        z = np.asarray(depth, dtype=np.float32)
        valid = (z > 0) & (z <= max_depth)  # NaN and inf fail too
        zv = z[valid].astype(np.float64)
        return np.stack([rx[valid] * zv, ry[valid] * zv, zv], axis=1)
    points = vertex_map(depth, camera, stride, max_depth).reshape(-1, 3)
    return points[~np.isnan(points[:, 2])].astype(np.float64)


def vertex_map(
    depth: np.ndarray, camera: CameraIntrinsics, stride: int, max_depth: float = np.inf
) -> np.ndarray:
    """(H // stride, W // stride, 3) float32 camera-frame points, one per stride x stride
    block of an (H, W) depth image (m, 0 = no data): the centroid of its valid pixels (depth
    in (0, max_depth]); NaN where fewer than half are valid or where their depths spread like
    two surfaces (std above 2 % of the depth + 1 cm). Averaging, unlike skipping pixels, cuts
    white depth noise by up to ``stride``.

    Read-only: the last one made on this thread is returned again for the same depth image
    and settings (the odometry and the ICP source of a frame share one).
    """
    key = (stride, float(max_depth), camera)
    last = getattr(_last_vertex_map, "value", None)
    if last is not None and last[0] is depth and last[1] == key:
        return last[2]
    out = _vertex_map(depth, camera, stride, max_depth)
    out.flags.writeable = False
    _last_vertex_map.value = (depth, key, out)
    return out


def _vertex_map(
    depth: np.ndarray, camera: CameraIntrinsics, stride: int, max_depth: float
) -> np.ndarray:
    rx, ry = _pixel_rays(camera)
    z = np.asarray(depth, dtype=np.float32)
    valid = (z > 0) & (z <= max_depth)  # NaN and inf fail too
    h, w = (z.shape[0] // stride) * stride, (z.shape[1] // stride) * stride
    size = (w // stride, h // stride)
    zv = np.where(valid, z, np.float32(0.0))[:h, :w]

    def block_mean(a: np.ndarray) -> np.ndarray:
        return cv2.resize(a, size, interpolation=cv2.INTER_AREA)  # exact for integer factors

    frac = block_mean(valid[:h, :w].astype(np.float32))
    with np.errstate(divide="ignore", invalid="ignore"):
        mean_z = block_mean(zv) / frac
        var_z = block_mean(zv * zv) / frac - mean_z**2
        one_surface = var_z <= (_BLOCK_STD_RELATIVE * mean_z + _BLOCK_STD_BASE) ** 2
        keep = (frac >= 0.5) & one_surface
        out = np.stack(
            [block_mean(zv * rx[:h, :w]) / frac, block_mean(zv * ry[:h, :w]) / frac, mean_z],
            axis=2,
        )
    out[~keep] = np.nan
    return out


@lru_cache(maxsize=8)
def _pixel_rays(camera: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray]:
    """(H, W) float32 x and y of each pixel's ray at z = 1, undistorted."""
    u, v = np.meshgrid(
        np.arange(camera.width, dtype=np.float64), np.arange(camera.height, dtype=np.float64)
    )
    xy = pixel_rays(np.stack([u.ravel(), v.ravel()], axis=1), camera).reshape(u.shape + (2,))
    x, y = xy[..., 0].astype(np.float32), xy[..., 1].astype(np.float32)
    x.flags.writeable = y.flags.writeable = False  # shared between calls
    return x, y


def pixel_rays(pixels: np.ndarray, camera: CameraIntrinsics) -> np.ndarray:
    """(N, 2) float64 x and y at z = 1 of the rays through (N, 2) pixels, undistorted."""
    pixels = np.asarray(pixels, dtype=np.float64)
    if not camera.is_distorted:
        return (pixels - [camera.cx, camera.cy]) / [camera.fx, camera.fy]
    # The default 5 iterations leave 0.1 px at the corners of a strong (TUM fr1) lens.
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-10)
    dist = np.array(camera.distortion)
    pix = pixels.reshape(-1, 1, 2)
    if hasattr(cv2, "undistortPointsIter"):  # OpenCV 4; 5 folded it into undistortPoints
        xy = cv2.undistortPointsIter(pix, camera.K, dist, None, None, criteria)
    else:
        xy = cv2.undistortPoints(pix, camera.K, dist, criteria=criteria)
    return xy.reshape(-1, 2).astype(np.float64)


def voxel_downsample(points: np.ndarray, voxel: float) -> np.ndarray:
    """(K, 3) centroids of the (N, 3) points in each occupied voxel, in voxel-key order.

    Not Open3D's ``voxel_down_sample``: its grid starts half a voxel below each cloud's own
    bounds (not at the world's origin), its order is a hash map's, and it is 2x slower (measured).
    """
    if len(points) == 0:
        return np.empty((0, 3))
    keys = np.floor(points * (1.0 / voxel)).astype(np.int64)
    keys -= keys.min(axis=0)
    packed = (keys[:, 0] << 42) | (keys[:, 1] << 21) | keys[:, 2]  # 2^21 voxels per axis
    order = np.argsort(packed)
    packed = packed[order]
    starts = np.flatnonzero(np.r_[True, packed[1:] != packed[:-1]])
    counts = np.diff(np.r_[starts, len(packed)])
    return np.add.reduceat(points[order], starts, axis=0) / counts[:, None]


def make_target(
    points_world: np.ndarray, cfg: IcpConfig | None = None, views: TargetViews | None = None
) -> IcpTarget:
    """Prepare (M, 3) world points as an ICP target (slow-ish: once per map or keyframe),
    seen from ``views`` if given.

    Depth noise along the viewing rays makes a raw cloud a slab a few cm thick; pairing
    points inside two slabs hides misalignment and biases ICP. So the voxel centroids are
    projected onto the plane fitted to their neighbourhood, ``smoothing_iterations`` times,
    using only neighbours whose normal agrees (within 25 deg) so that edges stay sharp.
    Feed it block-averaged points (``depth_to_cloud`` with stride >= 2) for the same reason.
    """
    cfg = cfg or IcpConfig()
    P = voxel_downsample(np.asarray(points_world, dtype=np.float64), cfg.voxel_size)
    if len(P) < _MIN_CORRESPONDENCES:
        raise ValueError(f"a target needs at least {_MIN_CORRESPONDENCES} voxels, got {len(P)}")
    # The first fit only seeds the normals: its planes straddle the edges.
    _, N, supported = _local_planes(P, None, cfg.normal_radius, cfg.normal_neighbours)
    P, N = P[supported], N[supported]
    for _ in range(cfg.smoothing_iterations):
        centroid, N, supported = _local_planes(P, N, cfg.normal_radius, cfg.normal_neighbours)
        P, N, centroid = P[supported], N[supported], centroid[supported]
        P = P - N * np.sum(N * (P - centroid), axis=1, keepdims=True)
    reach = cfg.max_correspondence_distance
    origin, cell, nearest = _nearest_grid(P, reach, cfg.voxel_size)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(P))
    cloud.normals = o3d.utility.Vector3dVector(N)
    cells = np.floor(P / cfg.shared_cell).astype(np.int64)
    cube = np.unique(cells, axis=0, return_inverse=True)[1].ravel()
    return IcpTarget(P, N, cloud, origin, cell, nearest, reach, cube, views)


def _local_planes(
    P: np.ndarray, N: np.ndarray | None, radius: float, k: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Plane fits to each point's k nearest neighbours within ``radius`` (and, given the
    previous normals N, only those whose normal agrees): centroids (M, 3), unit normals
    (M, 3) and a (M,) mask of points with at least 5 such neighbours."""
    k = min(k, len(P))
    dist, idx = cKDTree(P).query(P, k=k, distance_upper_bound=radius, workers=-1)
    dist, idx = dist.reshape(len(P), k), idx.reshape(len(P), k)
    use = np.isfinite(dist)
    idx = np.where(use, idx, np.arange(len(P))[:, None])
    # Batched matmul, not einsum: BLAS, twice as fast on these stacks (a keyframe's target).
    if N is not None:
        use &= np.abs(np.matmul(N[idx], N[:, :, None])[..., 0]) >= _NORMAL_AGREEMENT
    w = use.astype(np.float64)
    count = w.sum(axis=1)
    X = P[idx]
    centroid = np.matmul(w[:, None, :], X)[:, 0] / count[:, None]
    Y = (X - centroid[:, None]) * w[..., None]
    _, V = np.linalg.eigh(np.matmul(Y.transpose(0, 2, 1), Y))
    return centroid, V[:, :, 0], count >= 5


def _nearest_grid(
    P: np.ndarray, max_distance: float, cell: float
) -> tuple[np.ndarray, float, np.ndarray]:
    """Grid over the points' bounds plus ``max_distance``: each cell holds the index of the
    point nearest its occupied neighbourhood (an exact distance transform on cells), -1 when
    none is within reach. Lookups are then one gather per source point."""
    span = np.ptp(P, axis=0) + 2.0 * (max_distance + 2.0 * cell)
    cells = float(np.prod(np.ceil(span / cell)))
    if cells > _MAX_GRID_CELLS:
        cell *= float(np.cbrt(cells / _MAX_GRID_CELLS))
    pad = max_distance + 2.0 * cell  # so that the border cells are out of reach
    lo = P.min(axis=0) - pad
    shape = tuple(np.ceil((P.max(axis=0) + pad - lo) / cell).astype(int))
    ijk = ((P - lo) / cell).astype(np.intp)
    owner = np.full(shape, -1, np.int32)
    owner[ijk[:, 0], ijk[:, 1], ijk[:, 2]] = np.arange(len(P), dtype=np.int32)
    dist, (ii, jj, kk) = ndimage.distance_transform_edt(owner < 0, return_indices=True)
    nearest = owner[ii, jj, kk]
    # Query and point may each sit half a cell diagonal off their cell centres.
    nearest[dist * cell > max_distance + cell * np.sqrt(3)] = -1
    return lo, cell, nearest


def refine(
    source_points_camera: np.ndarray,
    target: IcpTarget,
    T_world_camera_init: np.ndarray,
    residual: ResidualModel,
    cfg: IcpConfig | None = None,
) -> IcpResult:
    """Point-to-plane ICP of (N, 3) camera-frame points against ``target`` from an initial
    (4, 4) T_world_camera, each residual weighted by ``residual``'s expected std.

    The source is voxelised, left without the points the target's views (if any) did not see
    from the initial pose (the fitness and cost are of what the target can judge), and thinned
    to ``max_source_points``; Gauss-Newton runs with the
    capture-range pair distance, then the fine one, whose pairs beyond ``robust_core`` robust
    std are down-weighted by a Cauchy kernel ``robust_width`` wide as well; a stage ends when
    a step is shorter than ``convergence`` standard deviations of the estimate. Directions the
    geometry leaves free (information eigenvalue below ``degeneracy_ratio`` of the largest,
    rotation scaled by the rms range) are not updated, so the estimate keeps the initial value
    there, and their covariance is inflated to ``degenerate_sigma``.

    Covariance: s^2 H^-1, H = sum q_i J_i^T J_i / sigma_i^2 with J_i = [(p_i x m_i)^T, m_i^T],
    m_i = R^T n_i - the derivative of n_i . (R p_i + t - q_i) for T @ Exp(xi) - q_i the kernel's
    weights and s^2 the weighted mean square of the normalised residuals when above 1 (the
    residuals are noisier than modelled), plus the
    residual model's shared error once per ``shared_cell`` cube of the paired target points
    (:func:`~semantic.frontend.pointplane.covariance`): a thousand pairs on one
    floor do not pin its height a thousand times better than the map knows it.
    """
    cfg = cfg or IcpConfig()
    if cfg.max_correspondence_distance > target.reach:
        raise ValueError(
            f"max_correspondence_distance {cfg.max_correspondence_distance} m exceeds the "
            f"{target.reach} m the target was built for"
        )
    src = voxel_downsample(np.asarray(source_points_camera, dtype=np.float64), cfg.voxel_size)
    T = np.array(T_world_camera_init, dtype=np.float64)
    if target.views is not None:  # at the initial pose: ICP moves it by centimetres
        src = src[target.views.seen(src @ T[:3, :3].T + T[:3, 3])]
    if len(src) > cfg.max_source_points:
        src = src[np.linspace(0, len(src) - 1, cfg.max_source_points).astype(np.intp)]
    if len(src) < _MIN_CORRESPONDENCES:
        return _rejected(T, f"{len(src)} source points < {_MIN_CORRESPONDENCES}", 0)
    weight = 1.0 / residual.sigma(src[:, 2]) ** 2
    scale = rotation_scale(src)
    robust = (cfg.robust_width, cfg.robust_core) if cfg.robust_width > 0 else None
    T, iterations, converged = gauss_newton(
        partial(_pairs, src, target),
        weight,
        T,
        (cfg.max_correspondence_distance, cfg.fine_correspondence_distance),
        cfg.max_iterations,
        cfg.convergence,
        scale,
        cfg.degeneracy_ratio,
        robust,
    )

    paired = _paired(src, target, T, cfg.fine_correspondence_distance)
    if paired is None:
        return _rejected(T, "no correspondences at the final pose", iterations)
    (keep, J, r), j = paired
    w = weight[keep]
    n_pairs = len(r)
    fitness = n_pairs / len(src)
    rmse = float(np.sqrt(np.mean(r**2)))
    u = r * np.sqrt(w)
    normalized = float(np.sqrt(np.mean(u**2)))
    residual_scale = float(_MAD_TO_STD * np.median(np.abs(u)))
    # The covariance of the weighted solution: its weights, and the spread of the residuals
    # they leave (iteratively reweighted least squares).
    q = cauchy_weights(u, *robust) if robust is not None else np.ones(n_pairs)
    spread2 = float(np.sum(q * u**2) / np.sum(q))
    cost = float(np.sum(r**2) + (len(src) - n_pairs) * cfg.fine_correspondence_distance**2)
    shared = None
    if residual.shared > 0:
        shared = (_cube_labels(target, j), residual.shared_sigma(src[keep, 2]))
    cov, weak = covariance(
        J, w * q, max(spread2, 1.0), scale, cfg.degeneracy_ratio, cfg.degenerate_sigma, shared
    )
    problems = []
    if n_pairs < _MIN_CORRESPONDENCES:
        problems.append(f"{n_pairs} correspondences < {_MIN_CORRESPONDENCES}")
    if fitness < cfg.min_fitness:
        problems.append(f"fitness {fitness:.2f} < {cfg.min_fitness}")
    if not converged:
        problems.append(f"not converged in {cfg.max_iterations} iterations")
    geometry_accepted = not problems
    if residual_scale > cfg.max_residual_scale:
        problems.append(
            f"residuals {residual_scale:.1f} x their expected std > {cfg.max_residual_scale} "
            f"(rmse {rmse * 1000:.1f} mm)"
        )
    reason = "; ".join(problems)
    if not problems and weak:
        reason = f"{weak} unconstrained direction(s), covariance inflated"
    return IcpResult(
        T=T,
        fitness=fitness,
        rmse=rmse,
        normalized_rmse=normalized,
        residual_scale=residual_scale,
        cost=cost / len(src),
        covariance=cov,
        accepted=not problems,
        geometry_accepted=geometry_accepted,
        reason=reason,
        n_correspondences=n_pairs,
        iterations=iterations,
        weak_directions=weak,
    )


@dataclass(frozen=True)
class FitView:
    """A frame at a known pose, to measure residuals against a target it did not go into
    (best one made from other viewpoints than its own)."""

    target: IcpTarget
    T_world_camera: np.ndarray  # (4, 4)
    points: np.ndarray  # (N, 3) camera frame, block-averaged as ICP's source


@dataclass(frozen=True)
class ResidualFit:
    """:func:`fit_residual_model`'s model and what it was measured on."""

    model: ResidualModel
    views: int  # views with pairs
    pairs: int  # pairs fitted (0: too few; the model is the nominal sensor's)


def fit_residual_model(
    views: Sequence[FitView],
    depth: DepthNoise,
    sampling: SourceSampling | None = None,
    cfg: IcpConfig | None = None,
) -> ResidualFit:
    """The residuals correct poses leave, as a :class:`ResidualModel` with ``sampling``'s
    floor.

    Each view is paired with its target at its known pose. The pairs' residuals are binned
    by the sensor variance the depth model predicts; each bin's robust variance (median
    absolute residual: pairs within the fine distance still hold outliers) is fitted as
    ``depth_scale * predicted + target^2`` with both terms non-negative (where that falls
    below the floor, the floor holds). Then, per view, the pairs within 3 std are grouped in
    ``shared_cell`` cubes: what the cubes' mean residuals spread beyond their pairs'
    independent noise is the shared error, fitted as ``shared`` times the sensor's std.
    Without enough pairs the nominal sensor model is returned.
    """
    cfg = cfg or IcpConfig()
    residuals, predicted, depths, cubes = [], [], [], []
    for view in views:
        src = voxel_downsample(np.asarray(view.points, dtype=np.float64), cfg.voxel_size)
        if not len(src):
            continue
        paired = _paired(src, view.target, view.T_world_camera, cfg.fine_correspondence_distance)
        if paired is not None:
            (keep, _, r), j = paired
            residuals.append(r)
            depths.append(src[keep, 2])
            predicted.append(depth.sigma(depths[-1]) ** 2)
            cubes.append(_cube_labels(view.target, j))
    pairs = sum(len(r) for r in residuals)
    if pairs < _FIT_BINS * _FIT_MIN_PAIRS:
        return ResidualFit(ResidualModel(depth, sampling=sampling), len(residuals), 0)
    r, v = np.concatenate(residuals), np.concatenate(predicted)
    bins = np.array_split(np.argsort(v), _FIT_BINS)
    robust = np.array([(_MAD_TO_STD * np.median(np.abs(r[b]))) ** 2 for b in bins])
    A = np.stack([[np.mean(v[b]) for b in bins], np.ones(_FIT_BINS)], axis=1)
    # Relative errors: the near bins' few mm^2 count as much as the far bins' cm^2.
    (scale, floor), _ = nnls(A / robust[:, None], np.ones(_FIT_BINS))
    model = ResidualModel(depth, float(scale), float(np.sqrt(floor)), sampling=sampling)
    white = [model.sigma(z) ** 2 for z in depths]
    model = replace(model, shared=_fit_shared(residuals, white, predicted, cubes))
    return ResidualFit(model, len(residuals), pairs)


def _fit_shared(
    residuals: list[np.ndarray],
    white_variances: list[np.ndarray],
    sensor_variances: list[np.ndarray],
    cubes: list[np.ndarray],
) -> float:
    """``shared`` from each view's residuals (K,), their independent variances as the model
    has them (K,), their sensor variances (K,) and cube indices (K,): sum over cubes of (mean
    residual^2 - its independent variance) over the sum of their mean sensor variance,
    square-rooted (0 when not positive)."""
    excess, sensor = 0.0, 0.0
    for r, white, v, cube in zip(residuals, white_variances, sensor_variances, cubes, strict=True):
        inlier = r**2 <= 9.0 * white
        r, v, white, cube = r[inlier], v[inlier], white[inlier], cube[inlier]
        if not len(r):
            continue
        n = np.bincount(cube)
        full = n >= _SHARED_MIN_PAIRS
        mean = np.bincount(cube, r)[full] / n[full]
        excess += float(np.sum(mean**2 - np.bincount(cube, white)[full] / n[full] ** 2))
        sensor += float(np.sum(np.bincount(cube, v)[full] / n[full]))
    return float(np.sqrt(excess / sensor)) if excess > 0 and sensor > 0 else 0.0


def _cube_labels(target: IcpTarget, j: np.ndarray) -> np.ndarray:
    """(K,) labels 0..G-1 of the cubes of target points ``j`` (K,). By the target's point,
    not the source's: a surface on a cube face would otherwise be split by the sign of each
    source point's own error."""
    return np.unique(target.cube[j], return_inverse=True)[1]


def associate(
    points_camera: np.ndarray, target: IcpTarget, T_world_camera: np.ndarray, max_distance: float
) -> tuple[np.ndarray, np.ndarray]:
    """Pairs of (N, 3) camera-frame points with target points within ``max_distance`` at a
    pose: indices (K,) into ``points_camera`` and (K,) into ``target.points``. Each point is
    paired with the nearest target point of its lookup-grid cell - the pairing ICP uses."""
    src = np.asarray(points_camera, dtype=np.float64)
    keep, j, _ = _associate(src, target, T_world_camera, max_distance)
    return keep, j


def _associate(
    src: np.ndarray, target: IcpTarget, T: np.ndarray, distance: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Source indices (K,), target indices (K,) and offsets world point - target point (K, 3)."""
    pw = src @ T[:3, :3].T + T[:3, 3]
    # Points outside the grid land on its border cells, which are all beyond reach (-1).
    cell = np.clip((pw - target.origin) * (1.0 / target.cell), 0, target.last_cell)
    j = target.nearest.ravel()[cell.astype(np.intp) @ target.cell_strides]
    keep = np.flatnonzero(j >= 0)
    j = j[keep]
    d = pw[keep] - target.points[j]
    near = np.einsum("ki,ki->k", d, d) <= distance**2
    return keep[near], j[near], d[near]


def _pairs(src: np.ndarray, target: IcpTarget, T: np.ndarray, distance: float) -> Pairs | None:
    """Indices (K,) of the source points paired within ``distance``, their Jacobians (K, 6)
    and residuals (K,)."""
    paired = _paired(src, target, T, distance)
    return None if paired is None else paired[0]


def _paired(
    src: np.ndarray, target: IcpTarget, T: np.ndarray, distance: float
) -> tuple[Pairs, np.ndarray] | None:
    """:func:`_pairs` and the (K,) target points they pair with."""
    keep, j, d = _associate(src, target, T, distance)
    if len(keep) == 0:
        return None
    n = target.normals[j]
    r = np.einsum("ki,ki->k", n, d)
    m = n @ T[:3, :3]  # R^T n_i, the normal in the camera frame
    p = src[keep]
    return (keep, jacobians(p, m), r), j


def _rejected(T: np.ndarray, reason: str, iterations: int) -> IcpResult:
    return IcpResult(
        T=T,
        fitness=0.0,
        rmse=float("nan"),
        normalized_rmse=float("nan"),
        residual_scale=float("nan"),
        cost=float("inf"),
        covariance=np.full((6, 6), np.nan),
        accepted=False,
        geometry_accepted=False,
        reason=reason,
        n_correspondences=0,
        iterations=iterations,
        weak_directions=6,
    )

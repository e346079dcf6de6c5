"""Rigid pose from 3D-3D correspondences: weighted Kabsch, batched RANSAC and its covariance.

Covariances are 6x6 in GTSAM's Pose3 tangent order [rotation (rad), translation (m)] for a
right perturbation ``T = T_est @ Exp(xi)`` (``gtsam.Pose3(T_est).retract(xi)``).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache, partial
from itertools import combinations
from math import comb

import gtsam
import numpy as np
from pydantic import Field

from semantic.config import StrictModel
from semantic.geometry import make_pose, skew

_MAX_REFITS = 3  # inlier set re-classified after each refit; it settles in one or two
_GN_ITERATIONS = 5  # Gauss-Newton steps from the Kabsch start; it converges in one to three
_GN_TOLERANCE = 1e-10  # rad or m: a step this small changes nothing


class PoseConfig(StrictModel):
    ransac_iterations: int = Field(
        200, ge=1, le=100_000, description="random triplets tried; all when fewer exist (-)"
    )
    inlier_threshold: float = Field(
        0.05, gt=0, description="inlier distance when no point covariances are given (m)"
    )
    chi2_threshold: float = Field(
        11.345,
        gt=0,
        description="inlier squared Mahalanobis distance with covariances, chi2 3 dof 0.99 (-)",
    )
    min_inliers: int = Field(3, ge=3, description="fewest inliers of an accepted pose (-)")
    collinearity_ratio: float = Field(
        0.05,
        ge=0,
        lt=1,
        description="2nd/1st singular value of centred points below which they count as a line (-)",
    )
    sigma_floor: float = Field(
        0.002, gt=0, description="smallest point noise std assumed without covariances (m)"
    )
    seed: int = Field(0, ge=0, description="random seed when the caller passes no generator (-)")
    gravity_sigma_deg: float = Field(
        2.0, gt=0, description="std of the IMU's down direction for two-object poses (deg)"
    )
    min_horizontal_separation: float = Field(
        0.3,
        gt=0,
        description="two objects closer than this in the horizontal plane give no heading: "
        "a vertical pair is rejected (m)",
    )
    height_sigma: float = Field(
        0.03,
        gt=0,
        description="std of the rangefinder's camera height as a measurement of two-object "
        "poses; a height more than three combined std off the objects' (the beam on an "
        "object) is left out (m)",
    )


@dataclass(frozen=True)
class PoseHypothesis:
    """An accepted pose ``T_dst_src`` with its inliers.

    ``covariance`` is (6, 6) in [rotation, translation] order for the right perturbation
    ``T_dst_src @ Exp(xi)``.
    """

    T: np.ndarray  # (4, 4) T_dst_src: dst = R src + t
    inliers: np.ndarray  # (N,) bool
    rmse: float  # m, over the inliers
    covariance: np.ndarray  # (6, 6)

    @property
    def n_inliers(self) -> int:
        return int(self.inliers.sum())


@dataclass(frozen=True)
class PoseFailure:
    """No trustworthy pose; ``reason`` says why (too few inliers, collinear points, ...)."""

    reason: str


def weighted_rigid_transform(
    src: np.ndarray, dst: np.ndarray, weights: np.ndarray | None = None
) -> np.ndarray:
    """(4, 4) T_dst_src minimising sum w_i |R src_i + t - dst_i|^2 (Kabsch without scale).

    ``src``, ``dst``: (N, 3); ``weights``: (N,) non-negative, default uniform. A reflection
    (det -1) that fits better is never returned: the proper rotation closest to it is.
    """
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    w = None
    if weights is not None:
        w = np.asarray(weights, dtype=np.float64)[None]
        if not np.all(w >= 0) or not w.sum() > 0:
            raise ValueError("weights must be non-negative with a positive sum")
    R, t = _kabsch(src[None], dst[None], w)
    return make_pose(R[0], t[0])


def ransac_rigid(
    src: np.ndarray,
    dst: np.ndarray,
    src_cov: np.ndarray | None = None,
    dst_cov: np.ndarray | None = None,
    cfg: PoseConfig | None = None,
    rng: np.random.Generator | None = None,
) -> PoseHypothesis | PoseFailure:
    """Robust T_dst_src from correspondences ``src[i] <-> dst[i]`` (N, 3), with outliers.

    Minimal triplets (all of them when there are at most ``cfg.ransac_iterations``) are
    solved and scored at once (MSAC). With covariances (N, 3, 3) the inlier test is the
    squared Mahalanobis distance of r_i = R src_i + t - dst_i under dst_cov_i + R src_cov_i R^T
    against ``chi2_threshold``; without, |r_i| against ``inlier_threshold``. The inliers are
    refit (Kabsch weighted by 1 / trace of the combined covariance, then Gauss-Newton on the
    full Mahalanobis cost) and re-classified until the set is stable.

    Covariance (6, 6), [rotation, translation], right perturbation: H^-1 of the linearised
    problem, H = sum J_i^T C_i^-1 J_i with J_i = [-R [src_i]x, R]; without point
    covariances C_i = sigma^2 I, sigma from the residuals (at least ``cfg.sigma_floor``).
    """
    cfg = cfg or PoseConfig()
    rng = rng if rng is not None else np.random.default_rng(cfg.seed)
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    n = len(src)
    if n < cfg.min_inliers:
        return PoseFailure(f"{n} correspondences < min_inliers {cfg.min_inliers}")
    has_cov = src_cov is not None or dst_cov is not None
    S = np.zeros((n, 3, 3)) if src_cov is None else np.asarray(src_cov, dtype=np.float64)
    D = np.zeros((n, 3, 3)) if dst_cov is None else np.asarray(dst_cov, dtype=np.float64)
    # Largest inlier residual per point, for the distance-consistency prefilter.
    if has_cov:
        tol = np.sqrt(
            cfg.chi2_threshold * (np.trace(S, axis1=1, axis2=2) + np.trace(D, axis1=1, axis2=2))
        )
    else:
        tol = np.full(n, cfg.inlier_threshold)

    triplets = _triplets(n, cfg.ransac_iterations, rng)
    P, Q = src[triplets], dst[triplets]  # (K, 3, 3)
    # A rigid motion keeps distances: drop triplets whose side lengths disagree, and lines.
    roll = [2, 0, 1]
    sides_p = np.linalg.norm(P - P[:, roll], axis=2)
    sides_q = np.linalg.norm(Q - Q[:, roll], axis=2)
    spread = _singular_ratio_triplets(P) >= cfg.collinearity_ratio
    if not spread.any():
        return PoseFailure(f"points nearly collinear: all {len(triplets)} triplets degenerate")
    ok = spread & np.all(
        np.abs(sides_p - sides_q) <= tol[triplets] + tol[triplets][:, roll], axis=1
    )
    if not ok.any():
        return PoseFailure(
            f"no triplet of {n} correspondences is consistent with a rigid motion "
            f"({len(triplets)} tried)"
        )
    R, t = _kabsch(P[ok], Q[ok])
    err = _normalised_errors(R, t, src, dst, S, D, has_cov, cfg)  # (K, N), inlier iff <= 1
    best = int(np.argmin(np.minimum(err, 1.0).sum(axis=1)))
    inliers = err[best] <= 1.0
    T = make_pose(R[best], t[best])

    # Refit and re-classify; T always ends fit on the final inlier set.
    for refit in range(_MAX_REFITS if inliers.sum() >= cfg.min_inliers else 0):
        T = _refit(T, src[inliers], dst[inliers], S[inliers], D[inliers], has_cov)
        if refit == _MAX_REFITS - 1:
            break
        err = _normalised_errors(T[None, :3, :3], T[None, :3, 3], src, dst, S, D, has_cov, cfg)
        again = err[0] <= 1.0
        if np.array_equal(again, inliers) or again.sum() < cfg.min_inliers:
            break
        inliers = again

    m = int(inliers.sum())
    if m < cfg.min_inliers:
        return PoseFailure(f"{m} inliers < min_inliers {cfg.min_inliers} (of {n})")
    ratio = _singular_ratio(src[inliers])
    if ratio < cfg.collinearity_ratio:
        return PoseFailure(
            f"inliers nearly collinear: singular value ratio {ratio:.3g} < "
            f"{cfg.collinearity_ratio} ({m} inliers)"
        )
    p, q = src[inliers], dst[inliers]
    r = p @ T[:3, :3].T + T[:3, 3] - q
    rmse = float(np.sqrt(np.mean(np.sum(r**2, axis=1))))
    if has_cov:
        H, _ = _normal_equations(T, p, q, _combined_information(T[:3, :3], S[inliers], D[inliers]))
    else:
        sigma2 = max(float(np.sum(r**2)) / max(3 * m - 6, 1), cfg.sigma_floor**2)
        H, _ = _normal_equations(T, p, q, np.broadcast_to(np.eye(3) / sigma2, (m, 3, 3)))
    return PoseHypothesis(T=T, inliers=inliers, rmse=rmse, covariance=_symmetric_inverse(H))


def two_point_pose(
    src: np.ndarray,
    dst: np.ndarray,
    src_cov: np.ndarray,
    dst_cov: np.ndarray,
    down: np.ndarray,
    cfg: PoseConfig | None = None,
    height: float | None = None,
) -> PoseHypothesis | PoseFailure:
    """T_dst_src from two points (2, 3) each, with covariances (2, 3, 3), and gravity: ``down``
    (3,) the unit down direction in the source (camera) frame, world down being -z; and, if
    known, the source's ``height`` (m) above the world's z = 0 (a rangefinder's).

    Gravity fixes roll and pitch; the pair's horizontal direction the heading; the points
    the translation; Gauss-Newton then weighs both points, the down direction and the height
    (left out when it disagrees with the points: the beam hit an object). Both points must
    agree with the result (chi-square), and a pair that is nearly vertical gives no heading
    and is rejected. Covariance from the measurements' information (rank 2 without the
    points: a rotation about the vertical leaves gravity unchanged).
    """
    cfg = cfg or PoseConfig()
    down = np.asarray(down, float) / np.linalg.norm(down)
    # The rotation taking the camera's down direction to world down, then the heading.
    R_tilt = _align(down, np.array([0.0, 0.0, -1.0]))
    d_src = R_tilt @ (src[1] - src[0])
    d_dst = dst[1] - dst[0]
    horizontal = min(np.hypot(*d_src[:2]), np.hypot(*d_dst[:2]))
    if horizontal < cfg.min_horizontal_separation:
        return PoseFailure(
            f"two objects {horizontal:.2f} m apart horizontally < "
            f"{cfg.min_horizontal_separation} m: no heading"
        )
    yaw = np.arctan2(d_dst[1], d_dst[0]) - np.arctan2(d_src[1], d_src[0])
    c, s_ = np.cos(yaw), np.sin(yaw)
    R = np.array([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]]) @ R_tilt
    T = make_pose(R, np.mean(dst - src @ R.T, axis=0))
    fit = partial(_pair_fit, src=src, dst=dst, src_cov=src_cov, dst_cov=dst_cov, down=down, cfg=cfg)
    T, H = fit(T)
    if height is not None:
        J_h = _height_jacobian(T)
        spread = np.sqrt(J_h @ _symmetric_inverse(H) @ J_h + cfg.height_sigma**2)
        if abs(T[2, 3] - height) <= 3.0 * spread:
            T, H = fit(T, height=height)
    r = src @ T[:3, :3].T + T[:3, 3] - dst
    d2 = np.einsum("mi,mij,mj->m", r, _combined_information(T[:3, :3], src_cov, dst_cov), r)
    # The down direction is a measurement too: a fit that tilts the camera away from it is
    # two objects whose height difference the map does not share.
    world_down = np.array([0.0, 0.0, -1.0])
    sigma_down = np.deg2rad(cfg.gravity_sigma_deg)
    d2 = np.append(d2, np.sum((T[:3, :3].T @ world_down - down) ** 2) / sigma_down**2)
    if np.any(d2 > cfg.chi2_threshold):
        return PoseFailure(
            f"two objects disagree with one motion (squared Mahalanobis {d2.max():.1f} > "
            f"{cfg.chi2_threshold})"
        )
    rmse = float(np.sqrt(np.mean(np.sum(r**2, axis=1))))
    return PoseHypothesis(T, np.ones(2, bool), rmse, _symmetric_inverse(H))


def _pair_fit(
    T: np.ndarray,
    *,
    src: np.ndarray,
    dst: np.ndarray,
    src_cov: np.ndarray,
    dst_cov: np.ndarray,
    down: np.ndarray,
    cfg: PoseConfig,
    height: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Newton of a two-point pose from (4, 4) ``T`` over all six directions: the
    points, the down direction and, if given, the height. The pose and its information H
    (6, 6)."""
    sigma_down = np.deg2rad(cfg.gravity_sigma_deg)
    world_down = np.array([0.0, 0.0, -1.0])
    for _ in range(_GN_ITERATIONS):
        W = _combined_information(T[:3, :3], src_cov, dst_cov)
        H, g = _normal_equations(T, src, dst, W)
        predicted = T[:3, :3].T @ world_down  # moves by [R^T e]x dtheta for T Exp(xi)
        J = np.zeros((3, 6))
        J[:, :3] = skew(predicted)
        H += J.T @ J / sigma_down**2
        g += J.T @ (predicted - down) / sigma_down**2
        if height is not None:
            J_h = _height_jacobian(T)
            H += np.outer(J_h, J_h) / cfg.height_sigma**2
            g += J_h * (T[2, 3] - height) / cfg.height_sigma**2
        step = -np.linalg.solve(H, g)
        T = T @ gtsam.Pose3.Expmap(step).matrix()
        if np.max(np.abs(step)) < _GN_TOLERANCE:
            break
    return T, H


def _height_jacobian(T: np.ndarray) -> np.ndarray:
    """(6,) derivative of the height T[2, 3] for T Exp(xi): the z row of R on the
    translation."""
    return np.r_[np.zeros(3), T[2, :3]]


def _align(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation (3, 3) taking unit vector ``a`` to unit vector ``b``."""
    v = np.cross(a, b)
    c = float(a @ b)
    if c < -1.0 + 1e-12:  # opposite: a half turn about any axis normal to a
        axis = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
        axis /= np.linalg.norm(axis)
        return 2.0 * np.outer(axis, axis) - np.eye(3)
    K = skew(v)
    return np.eye(3) + K + K @ K / (1.0 + c)


def _triplets(n: int, max_count: int, rng: np.random.Generator) -> np.ndarray:
    """(K, 3) distinct index triplets: all C(n, 3) when at most ``max_count``, else random."""
    if comb(n, 3) <= max_count:
        return _all_triplets(n)
    # The three smallest of n uniform keys are a uniform random triplet.
    return np.argpartition(rng.random((max_count, n)), 3, axis=1)[:, :3]


@lru_cache(maxsize=64)
def _all_triplets(n: int) -> np.ndarray:
    out = np.array(list(combinations(range(n), 3)), dtype=np.intp)
    out.flags.writeable = False  # shared between calls
    return out


def _kabsch(
    P: np.ndarray, Q: np.ndarray, w: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Batched weighted Kabsch: (K, M, 3) point sets and (K, M) weights -> R (K, 3, 3), t (K, 3)."""
    if w is None:
        p0, q0 = P.mean(axis=1), Q.mean(axis=1)
        H = np.swapaxes(P - p0[:, None], 1, 2) @ (Q - q0[:, None])
    else:
        w = (w / w.sum(axis=1, keepdims=True))[:, :, None]
        p0, q0 = np.sum(w * P, axis=1), np.sum(w * Q, axis=1)
        H = np.swapaxes(w * (P - p0[:, None]), 1, 2) @ (Q - q0[:, None])
    U, _, Vt = np.linalg.svd(H)
    V = np.swapaxes(Vt, 1, 2)
    # Flip the last axis where V U^T would be a reflection.
    V[:, :, 2] *= np.where(_det3(V) * _det3(U) < 0, -1.0, 1.0)[:, None]
    R = V @ np.swapaxes(U, 1, 2)
    t = q0 - np.einsum("kij,kj->ki", R, p0)
    return R, t


def _det3(M: np.ndarray) -> np.ndarray:
    """(K,) determinants of (K, 3, 3) matrices, elementwise (cheaper than LAPACK for 3x3)."""
    a, b, c = M[:, 0], M[:, 1], M[:, 2]
    return (
        a[:, 0] * (b[:, 1] * c[:, 2] - b[:, 2] * c[:, 1])
        - a[:, 1] * (b[:, 0] * c[:, 2] - b[:, 2] * c[:, 0])
        + a[:, 2] * (b[:, 0] * c[:, 1] - b[:, 1] * c[:, 0])
    )


def _singular_ratio_triplets(P: np.ndarray) -> np.ndarray:
    """(K,) s2 / s1 of each centred triplet (K, 3, 3), from the scatter's invariants.

    A centred triplet has rank <= 2: s1^2 + s2^2 = (sum of squared sides) / 3 and
    s1^2 s2^2 = |e1 x e2|^2 / 3 for two edges e1, e2 - no SVD needed.
    """
    e1, e2 = P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]
    e3 = e2 - e1
    tr = (np.sum(e1**2, axis=1) + np.sum(e2**2, axis=1) + np.sum(e3**2, axis=1)) / 3.0
    cx = e1[:, 1] * e2[:, 2] - e1[:, 2] * e2[:, 1]
    cy = e1[:, 2] * e2[:, 0] - e1[:, 0] * e2[:, 2]
    cz = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    prod = (cx**2 + cy**2 + cz**2) / 3.0
    disc = np.sqrt(np.maximum(tr**2 - 4.0 * prod, 0.0))
    l1, l2 = (tr + disc) / 2.0, np.maximum((tr - disc) / 2.0, 0.0)
    return np.sqrt(np.divide(l2, l1, out=np.zeros_like(l1), where=l1 > 0))


def _singular_ratio(points: np.ndarray) -> float:
    """s2 / s1 of the centred (M, 3) points: near 0 for points on a line."""
    s = np.linalg.svd(points - points.mean(axis=0), compute_uv=False)
    return float(s[1] / s[0]) if s[0] > 0 else 0.0


def _normalised_errors(
    R: np.ndarray,
    t: np.ndarray,
    src: np.ndarray,
    dst: np.ndarray,
    S: np.ndarray,
    D: np.ndarray,
    has_cov: bool,
    cfg: PoseConfig,
) -> np.ndarray:
    """(K, N) squared residual / threshold for K hypotheses R (K, 3, 3), t (K, 3)."""
    r = src @ np.swapaxes(R, 1, 2) + t[:, None] - dst[None]
    if not has_cov:
        return np.sum(r**2, axis=2) / cfg.inlier_threshold**2
    # R S_n R^T for all (k, n) as two K-batched products over the side-by-side S_n.
    k, n = len(R), len(S)
    RS = (R @ S.transpose(1, 0, 2).reshape(3, 3 * n)).reshape(k, 3, n, 3)
    RSRt = RS.transpose(0, 2, 1, 3).reshape(k, 3 * n, 3) @ np.swapaxes(R, 1, 2)
    C = D[None] + RSRt.reshape(k, n, 3, 3)
    return _quadratic_form_inverse(C, r) / cfg.chi2_threshold


def _quadratic_form_inverse(C: np.ndarray, r: np.ndarray) -> np.ndarray:
    """r^T C^-1 r for symmetric (..., 3, 3) C and (..., 3) r, by the adjugate (no LAPACK loop)."""
    a, b, c = C[..., 0, 0], C[..., 0, 1], C[..., 0, 2]
    d, e, f = C[..., 1, 1], C[..., 1, 2], C[..., 2, 2]
    A00, A01, A02 = d * f - e * e, c * e - b * f, b * e - c * d
    A11, A12, A22 = a * f - c * c, b * c - a * e, a * d - b * b
    det = a * A00 + b * A01 + c * A02
    x, y, z = r[..., 0], r[..., 1], r[..., 2]
    num = A00 * x * x + A11 * y * y + A22 * z * z + 2.0 * (A01 * x * y + A02 * x * z + A12 * y * z)
    # A singular covariance makes any non-zero residual infinitely unlikely.
    return np.divide(num, det, out=np.full_like(num, np.inf), where=det > 0)


def _combined_information(R: np.ndarray, S: np.ndarray, D: np.ndarray) -> np.ndarray:
    """(M, 3, 3) inverse of dst_cov + R src_cov R^T."""
    return np.linalg.inv(D + R @ S @ R.T)


def _refit(
    T: np.ndarray, p: np.ndarray, q: np.ndarray, S: np.ndarray, D: np.ndarray, has_cov: bool
) -> np.ndarray:
    """T_dst_src refit on inliers: Kabsch, then (with covariances) Gauss-Newton on Mahalanobis."""
    if not has_cov:
        return weighted_rigid_transform(p, q)
    C = D + T[:3, :3] @ S @ T[:3, :3].T
    T = weighted_rigid_transform(p, q, 1.0 / np.trace(C, axis1=1, axis2=2))
    for _ in range(_GN_ITERATIONS):
        H, g = _normal_equations(T, p, q, _combined_information(T[:3, :3], S, D))
        step = -np.linalg.solve(H, g)
        T = T @ gtsam.Pose3.Expmap(step).matrix()
        if np.max(np.abs(step)) < _GN_TOLERANCE:
            break
    return T


def _normal_equations(
    T: np.ndarray, p: np.ndarray, q: np.ndarray, W: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """H (6, 6) and g (6,) of sum r_i^T W_i r_i, r_i = R p_i + t - q_i, right perturbation.

    r_i(T Exp(xi)) ~ r_i + J_i xi with J_i = [-R [p_i]x, R] (rotation first, as in GTSAM).
    """
    R = T[:3, :3]
    r = p @ R.T + T[:3, 3] - q
    J = np.empty((len(p), 3, 6))
    J[:, :, :3] = -R @ _skew_batch(p)
    J[:, :, 3:] = R
    JtW = np.swapaxes(J, 1, 2) @ W
    return np.sum(JtW @ J, axis=0), np.einsum("mij,mj->i", JtW, r)


def _skew_batch(v: np.ndarray) -> np.ndarray:
    """(M, 3, 3) cross-product matrices of (M, 3) vectors."""
    out = np.zeros((len(v), 3, 3))
    out[:, 0, 1], out[:, 0, 2] = -v[:, 2], v[:, 1]
    out[:, 1, 0], out[:, 1, 2] = v[:, 2], -v[:, 0]
    out[:, 2, 0], out[:, 2, 1] = -v[:, 1], v[:, 0]
    return out


def _symmetric_inverse(H: np.ndarray) -> np.ndarray:
    cov = np.linalg.inv(H)
    return (cov + cov.T) / 2.0

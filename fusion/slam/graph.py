"""The mapping run's factor graph: keyframe camera poses X(k), object landmarks L(m).

Factors: a prior fixing the first keyframe's position and heading (the world frame: origin on the
floor below it by the rangefinder, its heading, z up by gravity, which the attitude factors
give); the tracked motion
between consecutive keyframes; the accelerometer's up direction on each keyframe (Huber);
loop closures as between factors; each object's position as a bearing and range from the
keyframe that saw it. Closures and observations are robust (Cauchy) and a closure is gated
first (chi-square against the graph's current relative pose and its covariance), so a false
one can neither pass as true nor bend the map. iSAM2 while mapping; at the end a batch
Levenberg-Marquardt, closures it leaves far outside their covariance dropped and the graph
solved again, and the landmarks' marginal covariances.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import gtsam
import numpy as np
from gtsam.symbol_shorthand import L, X

from fusion.estimator.factors import attitude_factor, range_factor
from fusion.slam.config import SlamConfig

_FIRST_SIGMA = 1e-4  # m and rad: the first keyframe is the world frame
_FREE_SIGMA = 10.0  # m, rad: a new segment's first keyframe is anywhere until a closure says
_TILT_SIGMA = 0.5  # rad: the first keyframe's roll and pitch are gravity's to set
_PRUNE_ROUNDS = 3  # optimise, drop closures left far outside their covariance, again


@dataclass(frozen=True)
class Closure:
    """A loop closure tried between keyframes ``earlier`` and ``later``: the measured
    T_earlier_later (4, 4) with its (6, 6) covariance [rotation, translation], its squared
    Mahalanobis distance to the graph's relative pose when tried, and its fate."""

    kind: str  # "icp" or "objects"
    earlier: int
    later: int
    T: np.ndarray
    covariance: np.ndarray
    d2: float
    accepted: bool
    reason: str = ""


@dataclass
class _Landmark:
    class_name: str
    observations: int = 0
    keyframes: set[int] = field(default_factory=set)


@dataclass(frozen=True)
class GraphResult:
    """The optimised graph: keyframe poses (K, 4, 4), whether each is kept (in the first
    segment's connected part) and its segment, landmark positions (M, 3), marginal
    covariances (M, 3, 3), classes (M,) and observation counts (M,), every closure tried, and
    the final error."""

    poses: np.ndarray
    kept: np.ndarray
    segment: np.ndarray  # (K,) each keyframe's segment: the odometry broke between segments
    landmark_positions: np.ndarray
    landmark_covariances: np.ndarray
    landmark_classes: np.ndarray
    landmark_observations: np.ndarray
    closures: list[Closure]
    error: float  # the graph's final error (sum of squared whitened residuals, halved)
    factors: int


class MappingGraph:
    def __init__(self, cfg: SlamConfig) -> None:
        self.cfg = cfg
        params = gtsam.ISAM2Params()
        params.setFactorization("QR")  # long chains with few closures stay solvable
        self._isam = gtsam.ISAM2(params)
        self._all = gtsam.NonlinearFactorGraph()  # every factor, for the final batch
        self._pending = gtsam.NonlinearFactorGraph()
        self._values = gtsam.Values()
        self._estimate = gtsam.Values()
        # (index in closures, index in _all) of each accepted closure's factor
        self._closure_factors: list[tuple[int, int]] = []
        self.closures: list[Closure] = []
        self.landmarks: list[_Landmark] = []
        self.segment: list[int] = []  # per keyframe

    def __len__(self) -> int:
        return len(self.segment)

    # -- building -------------------------------------------------------------------------------

    def add_keyframe(
        self,
        T_world_camera: np.ndarray,
        odometry: tuple[np.ndarray, np.ndarray] | None,
        up: np.ndarray | None,
    ) -> int:
        """A keyframe at the initial pose (4, 4); ``odometry`` (T_previous_this (4, 4),
        covariance (6, 6)) from the keyframe before, None for the first of a segment (the
        chain broke); ``up`` (3,) the measured up direction in the camera frame, if any.
        Returns its index."""
        k = len(self.segment)
        self._values.insert(X(k), gtsam.Pose3(T_world_camera))
        if k == 0 or odometry is None:
            sigma = _FIRST_SIGMA if k == 0 else _FREE_SIGMA
            prior = _gaussian(_gauge_covariance(T_world_camera, sigma))
            self._add(gtsam.PriorFactorPose3(X(k), gtsam.Pose3(T_world_camera), prior))
            self.segment.append(0 if k == 0 else self.segment[-1] + 1)
        else:
            T, cov = odometry
            noise = _gaussian(cov)
            self._add(gtsam.BetweenFactorPose3(X(k - 1), X(k), gtsam.Pose3(T), noise))
            self.segment.append(self.segment[-1])
        if up is not None:
            sigma = np.deg2rad(self.cfg.attitude_sigma_deg)
            self._add(attitude_factor(X(k), up, sigma, huber=self.cfg.robust_threshold))
        return k

    def add_range(
        self, k: int, measured: float, T_camera_rangefinder: np.ndarray, sigma: float, huber: float
    ) -> None:
        """Keyframe ``k``'s downward range to the floor z = 0 (m), its sensor at (4, 4)
        ``T_camera_rangefinder``, std ``sigma`` (m), under a Huber kernel of ``huber`` std
        devs (beams that hit an object)."""
        self._add(range_factor(X(k), measured, T_camera_rangefinder, sigma, huber))

    def observe(
        self, k: int, landmark: int | None, class_name: str, p: np.ndarray, cov: np.ndarray
    ) -> int:
        """Keyframe ``k`` sees an object at ``p`` (3,) in its camera frame, covariance (3, 3):
        landmark ``landmark``, or a new one when None (placed where the keyframe's current
        estimate puts the object). Returns the landmark's index."""
        if landmark is None:
            landmark = len(self.landmarks)
            self.landmarks.append(_Landmark(class_name))
            world = self.pose(k) @ np.r_[p, 1.0]
            self._values.insert(L(landmark), gtsam.Point3(world[:3]))
        mark = self.landmarks[landmark]
        mark.observations += 1
        mark.keyframes.add(k)
        distance = float(np.linalg.norm(p))
        ray = p / distance
        floor = self.cfg.landmark_floor**2
        along = float(ray @ cov @ ray) + floor
        across = max(0.5 * (float(np.trace(cov)) - along + floor), 1e-8) + floor
        sigmas = np.array([np.sqrt(across) / distance] * 2 + [np.sqrt(along)])
        noise = self._robust(gtsam.noiseModel.Diagonal.Sigmas(sigmas))
        self._add(gtsam.BearingRangeFactor3D(X(k), L(landmark), gtsam.Unit3(ray), distance, noise))
        return landmark

    def close(self, kind: str, earlier: int, later: int, T: np.ndarray, cov: np.ndarray) -> Closure:
        """Try a loop closure T_earlier_later (4, 4) with covariance (6, 6): gated against the
        graph's current relative pose, then, when taken, a robust between factor."""
        cov = cov * self.cfg.closure_scale**2
        relative = np.linalg.inv(self.pose(earlier)) @ self.pose(later)
        xi = gtsam.Pose3.Logmap(gtsam.Pose3(relative).between(gtsam.Pose3(T)))
        S = cov + self._relative_covariance(earlier, later, relative)
        d2 = float(xi @ np.linalg.solve(S, xi))
        accepted = d2 <= self.cfg.closure_gate  # a free segment's covariance lets it join
        reason = "" if accepted else f"{d2:.1f} > {self.cfg.closure_gate} off the graph"
        closure = Closure(kind, earlier, later, T, cov, d2, accepted, reason)
        self.closures.append(closure)
        if accepted:
            factor = gtsam.BetweenFactorPose3(
                X(earlier), X(later), gtsam.Pose3(T), self._robust(_gaussian(cov))
            )
            self._closure_factors.append((len(self.closures) - 1, self._add(factor)))
        return closure

    def place(
        self, kind: str, earlier: int, k: int, T_world_camera: np.ndarray, cov: np.ndarray
    ) -> Closure:
        """Try a loop closure that places keyframe ``k`` in the world (4, 4), covariance
        (6, 6), by what it shares with keyframe ``earlier`` (objects seen again: their
        observations will close the loop, no factor is added here): gated against the
        graph's estimate of ``k`` and its marginal covariance."""
        T = np.linalg.inv(self.pose(earlier)) @ T_world_camera
        xi = gtsam.Pose3.Logmap(gtsam.Pose3(self.pose(k)).between(gtsam.Pose3(T_world_camera)))
        marginal = (
            np.eye(6) * _FREE_SIGMA**2
            if self._values.exists(X(k))
            else self._isam.marginalCovariance(X(k))
        )
        d2 = float(xi @ np.linalg.solve(cov + marginal, xi))
        accepted = d2 <= self.cfg.closure_gate
        reason = "" if accepted else f"{d2:.1f} > {self.cfg.closure_gate} off the graph"
        closure = Closure(kind, earlier, k, T, cov, d2, accepted, reason)
        self.closures.append(closure)
        return closure

    def update(self) -> None:
        """Fold what was added since into the incremental estimate."""
        self._isam.update(self._pending, self._values)
        self._pending = gtsam.NonlinearFactorGraph()
        self._values = gtsam.Values()
        self._estimate = self._isam.calculateEstimate()

    # -- reading --------------------------------------------------------------------------------

    def pose(self, k: int) -> np.ndarray:
        """(4, 4) keyframe ``k``'s T_world_camera: the latest estimate, or its initial value
        when not yet folded in."""
        if self._values.exists(X(k)):
            return self._values.atPose3(X(k)).matrix()
        return self._estimate.atPose3(X(k)).matrix()

    def landmark_positions(self) -> np.ndarray:
        """(M, 3) every landmark's latest estimate (or initial value)."""
        out = np.zeros((len(self.landmarks), 3))
        for m in range(len(self.landmarks)):
            values = self._values if self._values.exists(L(m)) else self._estimate
            out[m] = values.atPoint3(L(m))
        return out

    def _relative_covariance(self, i: int, j: int, relative: np.ndarray) -> np.ndarray:
        """(6, 6) covariance of T_i^-1 T_j in j's tangent from the joint marginal of the two
        keyframes (both already folded in)."""
        if self._values.exists(X(i)) or self._values.exists(X(j)):
            return np.eye(6) * _FREE_SIGMA**2
        joint = self._isam.jointMarginalCovariance(gtsam.KeyVector([X(i), X(j)]))
        C = np.block([[joint.at(X(a), X(b)) for b in (i, j)] for a in (i, j)])
        J = np.hstack([-gtsam.Pose3(np.linalg.inv(relative)).AdjointMap(), np.eye(6)])
        return J @ C @ J.T

    # -- finishing ------------------------------------------------------------------------------

    def finish(self) -> GraphResult:
        """Batch Levenberg-Marquardt from the incremental estimate; closures whose residual
        is left above the gate are dropped and the graph solved again; then the landmarks'
        marginal covariances, and which keyframes the first segment reaches."""
        if self._pending.size() or self._values.size():
            self.update()
        estimate = self._estimate
        graph = self._all
        c = self.cfg.robust_threshold
        # a closure's robust error at the gate's distance: Cauchy's rho is c^2/2 log(1 + d2/c^2)
        limit = 0.5 * c**2 * np.log1p(self.cfg.closure_gate / c**2)
        for _ in range(_PRUNE_ROUNDS):
            estimate = gtsam.LevenbergMarquardtOptimizer(graph, estimate).optimize()
            outliers = [
                (n, index)
                for n, index in self._closure_factors
                if graph.at(index).error(estimate) > limit
            ]
            if not outliers:
                break
            for n, index in outliers:
                graph.remove(index)
                reason = "left far outside its covariance by the solved graph"
                self.closures[n] = replace(self.closures[n], accepted=False, reason=reason)
            self._closure_factors = [cf for cf in self._closure_factors if cf not in outliers]
        kept = self._connected()
        positions = np.array([estimate.atPoint3(L(m)) for m in range(len(self.landmarks))])
        covariances = self._landmark_covariances(graph, estimate)
        return GraphResult(
            poses=np.array([estimate.atPose3(X(k)).matrix() for k in range(len(self))]),
            kept=kept,
            segment=np.array(self.segment, dtype=int),
            landmark_positions=positions.reshape(-1, 3),
            landmark_covariances=covariances,
            landmark_classes=np.array([m.class_name for m in self.landmarks], dtype=str),
            landmark_observations=np.array([m.observations for m in self.landmarks], dtype=int),
            closures=self.closures,
            error=float(graph.error(estimate)),
            factors=int(graph.nrFactors()),
        )

    def _connected(self) -> np.ndarray:
        """(K,) keyframes whose segment the first one's reaches through accepted closures."""
        joins = [
            (self.segment[c.earlier], self.segment[c.later]) for c in self.closures if c.accepted
        ]
        joined, grew = {0}, True
        while grew:
            grew = False
            for a, b in joins:
                if (a in joined) != (b in joined):
                    joined |= {a, b}
                    grew = True
        return np.array([s in joined for s in self.segment], dtype=bool)

    def _landmark_covariances(
        self, graph: gtsam.NonlinearFactorGraph, estimate: gtsam.Values
    ) -> np.ndarray:
        """(M, 3, 3) each landmark's marginal covariance. A landmark whose observations the
        robust kernel has all but dropped is hardly constrained: a weak prior (``_FREE_SIGMA``)
        keeps the system solvable, and its covariance says how little is known."""
        if not self.landmarks:
            return np.zeros((0, 3, 3))
        solvable = gtsam.NonlinearFactorGraph(graph)
        weak = gtsam.noiseModel.Isotropic.Sigma(3, _FREE_SIGMA)
        for m in range(len(self.landmarks)):
            solvable.add(gtsam.PriorFactorPoint3(L(m), estimate.atPoint3(L(m)), weak))
        marginals = gtsam.Marginals(solvable, estimate)
        return np.array([marginals.marginalCovariance(L(m)) for m in range(len(self.landmarks))])

    def _robust(self, base: gtsam.noiseModel.Base) -> gtsam.noiseModel.Base:
        kernel = gtsam.noiseModel.mEstimator.Cauchy.Create(self.cfg.robust_threshold)
        return gtsam.noiseModel.Robust.Create(kernel, base)

    def _add(self, factor: gtsam.NonlinearFactor) -> int:
        self._pending.add(factor)
        self._all.add(factor)
        return self._all.size() - 1


def _gauge_covariance(T_world_camera: np.ndarray, sigma: float) -> np.ndarray:
    """(6, 6) covariance of a prior that fixes a pose's position and heading to ``sigma``
    (m, rad) but leaves its roll and pitch to gravity: the rotation's information only about
    the world's z, which in the camera's tangent is the third row of R_world_camera."""
    z = T_world_camera[2, :3]
    information = np.outer(z, z) / sigma**2 + (np.eye(3) - np.outer(z, z)) / _TILT_SIGMA**2
    cov = np.eye(6) * sigma**2
    cov[:3, :3] = np.linalg.inv(information)
    return cov


def _gaussian(cov: np.ndarray) -> gtsam.noiseModel.Base:
    return gtsam.noiseModel.Gaussian.Covariance(0.5 * (cov + cov.T))

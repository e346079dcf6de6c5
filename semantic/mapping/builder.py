"""Building a semantic map from observations with known camera poses (no I/O here).

Each frame's objects are associated with landmarks by class, a covariance-gated 3D distance
and descriptor similarity; landmark positions are fused; a bounded, diverse set of
descriptors is kept per landmark; keyframe clouds are kept for ICP.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from pydantic import Field

from semantic.config import StrictModel
from semantic.geometry import rotation_angle
from semantic.mapping.semantic_map import SemanticMap

Similarity = Callable[[np.ndarray, np.ndarray], float]


class MappingConfig(StrictModel):
    gate_sigmas: float = Field(3.0, gt=0, description="Mahalanobis gate for association (-)")
    max_distance: float = Field(0.7, gt=0, description="farthest association distance (m)")
    min_observations: int = Field(8, ge=1, description="landmarks seen less often are dropped")
    min_score: float = Field(0.3, ge=0, le=1, description="detections below are not mapped")
    max_descriptors: int = Field(300, ge=1, description="descriptors kept per landmark")
    cloud_stride: int = Field(
        5,
        ge=1,
        le=16,
        description="depth pixels averaged into one point per n x n block of the keyframe "
        "clouds (px)",
    )
    novelty: float = Field(
        0.5, ge=0, le=1, description="a view's descriptors are added if similarity is below"
    )
    position_floor: float = Field(
        0.03, ge=0, description="std added to every landmark position (m)"
    )
    merge_distance: float = Field(
        0.35, ge=0, description="same-class landmarks closer than this are merged (m)"
    )
    merge_extent: float = Field(
        0.6,
        ge=0,
        le=1,
        description="or closer than this fraction of the smaller one's apparent size (-)",
    )
    fragment_distance: float = Field(
        1.0,
        ge=0,
        description="a landmark this close to a same-class one seen far more often... (m)",
    )
    fragment_ratio: float = Field(
        0.25,
        ge=0,
        le=1,
        description="...at most this fraction as often, is a fragment of it and merged (-)",
    )
    merge_similarity: float = Field(
        0.25,
        ge=0,
        le=1,
        description="or within max_distance and this descriptor-similar: merged too (-)",
    )
    keyframe_distance: float = Field(0.4, gt=0, description="keyframe every this much travel (m)")
    # On fr1/rpy's split 20 deg left 39 of 141 later frames overlapping the keyframe clouds
    # less than ICP's min_fitness (27 keyframes at 12 deg, not 14, for 110 fixes, not 74).
    keyframe_angle: float = Field(
        12.0,
        gt=0,
        description="or this much rotation (deg): ICP localizes only where keyframes looked",
    )


@dataclass
class _Track:
    """A landmark being built: running sums for the mean and the scatter of its views."""

    class_name: str
    info: np.ndarray  # (3, 3) summed information of the observations
    info_vec: np.ndarray  # (3,)
    sum_x: np.ndarray  # (3,) plain sums for the scatter of observations
    sum_xx: np.ndarray  # (3, 3)
    count: int
    descriptors: list[np.ndarray] = field(default_factory=list)
    n_descriptors: int = 0
    last_frame: int = -1
    extent: float = 0.0  # largest apparent size of the object (m)
    # (3,) the information-weighted mean, kept with the sums: every frame gates against it
    position: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))

    @property
    def scatter(self) -> np.ndarray:
        """(3, 3) covariance of the individual observations around their mean: how far a
        single view's (surface-biased) centre strays, which is what a new view is gated by."""
        mean = self.sum_x / self.count
        return self.sum_xx / self.count - np.outer(mean, mean)

    def refresh_position(self) -> None:
        self.position = np.linalg.solve(self.info, self.info_vec)

    def all_descriptors(self) -> np.ndarray | None:
        return np.concatenate(self.descriptors) if self.descriptors else None


def keyframe_due(last: np.ndarray | None, T_world_camera: np.ndarray, cfg: MappingConfig) -> bool:
    """Whether a frame at (4, 4) ``T_world_camera`` makes a keyframe after the last one at
    ``last`` (None: there is none yet)."""
    if last is None:
        return True
    moved = np.linalg.norm(T_world_camera[:3, 3] - last[:3, 3])
    turned = np.rad2deg(rotation_angle(last[:3, :3].T @ T_world_camera[:3, :3]))
    return bool(moved >= cfg.keyframe_distance or turned >= cfg.keyframe_angle)


class MapBuilder:
    """Accumulates frames with known poses into a :class:`SemanticMap`."""

    def __init__(self, cfg: MappingConfig, similarity: Similarity | None) -> None:
        self.cfg = cfg
        self.similarity = similarity
        self.tracks: list[_Track] = []
        self._frame = 0
        self._keyframes: list[np.ndarray] = []
        self._clouds: list[np.ndarray] = []

    def add_observations(
        self,
        T_world_camera: np.ndarray,
        classes: list[str],
        scores: np.ndarray,
        positions: np.ndarray,
        covariances: np.ndarray,
        descriptors: list[np.ndarray],
        extents: np.ndarray | None = None,
    ) -> None:
        """One frame's objects: positions (N, 3) and covariances (N, 3, 3) in the camera frame;
        ``extents`` (N,) the size each appears to have (m), which bounds merging."""
        R, t = T_world_camera[:3, :3], T_world_camera[:3, 3]
        world = positions @ R.T + t
        world_cov = R @ covariances @ R.T
        keep = [k for k in range(len(classes)) if scores[k] >= self.cfg.min_score]
        pairs = self._associate(
            [classes[k] for k in keep], world[keep], world_cov[keep], [descriptors[k] for k in keep]
        )
        for k_local, track in pairs:
            k = keep[k_local]
            if track is None:
                track = _Track(
                    classes[k], np.zeros((3, 3)), np.zeros(3), np.zeros(3), np.zeros((3, 3)), 0
                )
                self.tracks.append(track)
            self._update(track, world[k], world_cov[k], descriptors[k])
            if extents is not None:
                track.extent = max(track.extent, float(extents[k]))
        self._frame += 1

    def _associate(self, classes, world, world_cov, descriptors):
        """Greedy one-to-one association by gated distance and descriptor similarity."""
        options = []
        if not self.tracks:
            return [(k, None) for k in range(len(classes))]
        names = np.array([tr.class_name for tr in self.tracks])
        means = np.array([tr.position for tr in self.tracks])
        open_ = np.array([tr.last_frame != self._frame for tr in self.tracks])
        for k, name in enumerate(classes):
            near = np.linalg.norm(means - world[k], axis=1) <= self.cfg.max_distance
            for j in np.flatnonzero((names == name) & open_ & near):
                tr = self.tracks[j]
                diff = world[k] - tr.position
                S = world_cov[k] + tr.scatter + np.eye(3) * self.cfg.position_floor**2
                m2 = float(diff @ np.linalg.solve(S, diff))
                if m2 > self.cfg.gate_sigmas**2:
                    continue
                sim = 0.0
                stored = tr.all_descriptors()
                if self.similarity is not None and stored is not None and len(descriptors[k]):
                    sim = self.similarity(descriptors[k], stored)
                options.append((m2 / self.cfg.gate_sigmas**2 - sim, k, j))
        options.sort()
        used_k: set[int] = set()
        used_j: set[int] = set()
        out = []
        for _, k, j in options:
            if k in used_k or j in used_j:
                continue
            used_k.add(k)
            used_j.add(j)
            out.append((k, self.tracks[j]))
        out += [(k, None) for k in range(len(classes)) if k not in used_k]
        return out

    def _update(self, tr: _Track, x: np.ndarray, cov: np.ndarray, desc: np.ndarray) -> None:
        W = np.linalg.inv(cov)
        tr.info += W
        tr.info_vec += W @ x
        tr.sum_x += x
        tr.sum_xx += np.outer(x, x)
        tr.count += 1
        tr.refresh_position()
        tr.last_frame = self._frame
        if len(desc) == 0 or tr.n_descriptors >= self.cfg.max_descriptors:
            return
        stored = tr.all_descriptors()
        novel = (
            stored is None
            or self.similarity is None
            or self.similarity(desc, stored) < self.cfg.novelty
        )
        if novel:  # a new aspect of the object: keep its descriptors, within the bound
            room = self.cfg.max_descriptors - tr.n_descriptors
            tr.descriptors.append(desc[:room])
            tr.n_descriptors += len(desc[:room])

    def wants_keyframe(self, T_world_camera: np.ndarray) -> bool:
        last = self._keyframes[-1] if self._keyframes else None
        return keyframe_due(last, T_world_camera, self.cfg)

    def add_keyframe(self, T_world_camera: np.ndarray, cloud_world: np.ndarray) -> None:
        """A keyframe's depth cloud (M, 3), already in the world frame and downsampled."""
        self._keyframes.append(T_world_camera.copy())
        self._clouds.append(np.asarray(cloud_world, dtype=np.float32))

    def finish(self, info: dict, descriptor_dim: int) -> SemanticMap:
        """Drop landmarks seen too rarely, merge duplicates, and pack the map."""
        tracks = [t for t in self.tracks if t.count >= self.cfg.min_observations]
        # Landmarks of different classes may share a spot: a desk whose box centre lies on
        # the chair in front, or one object a weak detector calls cup and bottle by turns.
        # Both are kept: they are what the detector reports there, and a real desk holds
        # distinct objects a hand apart, which no distance rule tells from those.
        tracks = self._merge(tracks)
        floor = np.eye(3) * self.cfg.position_floor**2
        descs = [t.all_descriptors() for t in tracks]
        descs = [d if d is not None else np.zeros((0, descriptor_dim), np.uint8) for d in descs]
        lengths = [len(d) for d in descs]
        clouds = self._clouds
        return SemanticMap(
            classes=np.array([t.class_name for t in tracks], dtype=str),
            positions=np.array([t.position for t in tracks]).reshape(-1, 3),
            covariances=np.array([t.scatter + floor for t in tracks]).reshape(-1, 3, 3),
            observations=np.array([t.count for t in tracks], dtype=np.int64),
            descriptors=(np.concatenate(descs) if descs else np.zeros((0, descriptor_dim))).astype(
                np.uint8
            ),
            descriptor_offsets=np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64),
            keyframe_poses=np.array(self._keyframes).reshape(-1, 4, 4),
            cloud_points=(np.concatenate(clouds) if clouds else np.zeros((0, 3))).astype(
                np.float32
            ),
            cloud_offsets=np.concatenate([[0], np.cumsum([len(c) for c in clouds])]).astype(
                np.int64
            ),
            info=info,
        )

    def _same_object(self, a: _Track, b: _Track) -> bool:
        """Whether ``b`` (seen no more often than ``a``) is another landmark of ``a``'s object."""
        if a.class_name != b.class_name:
            return False
        dist = np.linalg.norm(a.position - b.position)
        if dist < self.cfg.fragment_distance and b.count <= self.cfg.fragment_ratio * a.count:
            return True  # a few odd views of a well-seen object, e.g. cut by the image edge
        # Views of a large object, some cut by the image edge, land far apart on its surface.
        reach = max(self.cfg.merge_distance, self.cfg.merge_extent * min(a.extent, b.extent))
        if dist < reach:
            return True
        if dist > self.cfg.max_distance or self.similarity is None:
            return False
        da, db = a.all_descriptors(), b.all_descriptors()
        return (
            da is not None
            and db is not None
            and (self.similarity(db, da) >= self.cfg.merge_similarity)
        )

    def _merge(self, tracks: list[_Track]) -> list[_Track]:
        """Fold landmarks of one object (see ``_same_object``) into the best observed one."""
        tracks = sorted(tracks, key=lambda t: -t.count)
        kept: list[_Track] = []
        for tr in tracks:
            target = next((k for k in kept if self._same_object(k, tr)), None)
            if target is None:
                kept.append(tr)
                continue
            target.info += tr.info
            target.info_vec += tr.info_vec
            target.sum_x += tr.sum_x
            target.sum_xx += tr.sum_xx
            target.count += tr.count
            target.refresh_position()
            target.extent = max(target.extent, tr.extent)
            room = self.cfg.max_descriptors - target.n_descriptors
            for d in tr.descriptors:
                if room <= 0:
                    break
                target.descriptors.append(d[:room])
                target.n_descriptors += len(d[:room])
                room -= len(d[:room])
        return kept

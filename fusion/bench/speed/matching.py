"""Matching time against map size: synthetic multi-room buildings, frame graphs seen inside
one room, and the matching stage timed per frame without and with a pose prior."""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from functools import partial

import gtsam
import numpy as np

from fusion.bench.record import Record
from fusion.bench.speed.common import FrameTimes, SpeedSizes
from semantic.frontend.graph import ObjectGraph
from semantic.frontend.match import (
    MatchConfig,
    candidate_pools,
    compatibility,
    consistent_set,
    pool_similarity,
    rank_candidates,
)
from semantic.mapping.semantic_map import SemanticMap
from semantic.sim.world import load_world


@dataclass
class Building:
    """A synthetic multi-room building: the office room's objects repeated on a grid of rooms,
    each room's layout jittered, every landmark with its own descriptors."""

    map: SemanticMap
    room_of: np.ndarray  # (L,) room index of each landmark
    room_origins: np.ndarray  # (R, 2) south-west corner of each room (m)
    room_size: np.ndarray  # (3,) m


def synthetic_building(
    n_landmarks: int, descriptors_per_landmark: int = 16, seed: int = 0
) -> Building:
    """A map of exactly ``n_landmarks`` landmarks (the last room may be partly filled)."""
    rng = np.random.default_rng(seed)
    world = load_world("office")
    classes = np.array([o.class_name for o in world.objects])
    centres = np.array([o.center for o in world.objects])
    size = np.asarray(world.spec.room.size, float)
    per_room = len(classes)
    rooms = math.ceil(n_landmarks / per_room)
    cols = math.ceil(math.sqrt(rooms))
    origins = np.array(
        [[(r % cols) * (size[0] + 0.2), (r // cols) * (size[1] + 0.2)] for r in range(rooms)]
    )
    room_of = np.repeat(np.arange(rooms), per_room)[:n_landmarks]
    local = np.tile(centres, (rooms, 1))[:n_landmarks]
    local[:, :2] += rng.normal(0.0, 0.2, (n_landmarks, 2))  # no two rooms alike
    local[:, :2] = np.clip(local[:, :2], 0.1, size[:2] - 0.1)
    positions = local + np.c_[origins[room_of], np.zeros(n_landmarks)]
    d = descriptors_per_landmark
    smap = SemanticMap(
        classes=np.tile(classes, rooms)[:n_landmarks],
        positions=positions,
        covariances=np.tile(np.eye(3) * 0.03**2, (n_landmarks, 1, 1)),
        observations=np.full(n_landmarks, 10),
        descriptors=_sift_like(rng, n_landmarks * d),
        descriptor_offsets=np.arange(n_landmarks + 1, dtype=np.int64) * d,
        keyframe_poses=np.zeros((0, 4, 4)),
        cloud_points=np.zeros((0, 3), np.float32),
        cloud_offsets=np.zeros(1, np.int64),
        info={"descriptor_kind": "sift", "source": f"synthetic building, {rooms} rooms"},
    )
    return Building(smap, room_of, origins, size)


def _sift_like(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, 128) uint8 descriptors with SIFT's range and sparsity (many small bins)."""
    return np.minimum(20.0 * rng.standard_exponential((n, 128), np.float32), 255).astype(np.uint8)


def _level_camera(yaw: float, position: np.ndarray) -> np.ndarray:
    """(4, 4) T_world_camera of a level camera (optical z horizontal) looking along ``yaw``."""
    c, s = np.cos(yaw), np.sin(yaw)
    z = np.array([c, s, 0.0])
    x = np.array([s, -c, 0.0])
    T = np.eye(4)
    T[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
    T[:3, 3] = position
    return T


@dataclass(frozen=True)
class FrameCase:
    graph: ObjectGraph
    T_world_camera: np.ndarray  # (4, 4) true pose
    landmarks: np.ndarray  # (N,) true landmark of each node


def frame_case(
    building: Building, rng: np.random.Generator, n_objects: int = 6, n_desc: int = 64
) -> FrameCase:
    """A frame graph of ``n_objects`` objects of one full room, seen from a level camera
    inside it: positions with 3 cm noise, descriptors noisy copies of the landmarks'."""
    smap = building.map
    counts = np.bincount(building.room_of)
    room = int(rng.choice(np.flatnonzero(counts >= n_objects)))
    marks = rng.choice(np.flatnonzero(building.room_of == room), n_objects, replace=False)
    xy = building.room_origins[room] + rng.uniform(0.3, 0.7, 2) * building.room_size[:2]
    T = _level_camera(rng.uniform(-np.pi, np.pi), np.r_[xy, 1.2])
    R, t = T[:3, :3], T[:3, 3]
    positions = (smap.positions[marks] - t) @ R + rng.normal(0.0, 0.03, (n_objects, 3))
    descriptors = []
    for a in marks:
        own = smap.landmark_descriptors(int(a))
        picked = own[rng.integers(0, len(own), n_desc)].astype(float)
        descriptors.append(np.clip(picked + rng.normal(0.0, 4.0, picked.shape), 0, 255))
    graph = ObjectGraph(
        timestamp=0.0,
        classes=smap.classes[marks],
        scores=np.ones(n_objects),
        positions=positions,
        covariances=np.tile(np.eye(3) * 0.03**2, (n_objects, 1, 1)),
        descriptors=[d.astype(np.uint8) for d in descriptors],
        boxes=np.zeros((n_objects, 4)),
        gravity=R.T @ np.array([0.0, 0.0, -1.0]),
    )
    return FrameCase(graph, T, marks)


def match_once(
    smap: SemanticMap, graph: ObjectGraph, cfg: MatchConfig, prior: np.ndarray | None
) -> tuple[float, np.ndarray]:
    """Seconds of one frame's matching stage as ``SemanticLocalizer._match`` runs it (pools,
    ranking, compatibility, consistent set; the frame's descriptors are given, as after the
    describe stage), and the chosen (node, landmark) pairs (K, 2)."""
    similarity = partial(pool_similarity, kind="sift", ratio=0.8)
    start = time.perf_counter()
    pools = candidate_pools(graph, smap, cfg, prior, 0.0)
    cands = rank_candidates(graph, smap, pools, cfg, similarity, 0.8, "sift")
    chosen = consistent_set(cands, compatibility(graph, smap, cands, cfg), cfg)
    seconds = time.perf_counter() - start
    return seconds, np.stack([cands.node[chosen], cands.landmark[chosen]], axis=1)


def _warm_indexes(smap: SemanticMap) -> float:
    """Build every class's KD-tree and descriptor index (done once per map) and return the
    seconds it took, so per-frame timings hold no one-off build."""
    start = time.perf_counter()
    probe = smap.descriptors[:1]
    for name in smap.class_index:
        smap.descriptor_votes(name, probe, 0.8, "sift")
    return time.perf_counter() - start


def _perturbed(T: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A predicted pose: ``T`` off by ~5 cm and ~1 deg, as a tracking prior would be."""
    xi = np.r_[rng.normal(0.0, np.deg2rad(1.0), 3), rng.normal(0.0, 0.05, 3)]
    return gtsam.Pose3(T).retract(xi).matrix()


MATCH_CASES = ("no_prior", "with_prior")


class MatchTimes(FrameTimes):
    """One case's matching time per frame, and the share of frames matched right (at least 3
    true correspondences and nothing else)."""

    correct_fraction: float


class MatchEntry(Record):
    """One map size: its landmarks, rooms and descriptors, the building's and its indexes'
    one-off build (s), and the matching time without and with a pose prior."""

    landmarks: int
    rooms: int
    descriptors: int
    map_build_s: float
    index_build_s: float
    no_prior: MatchTimes
    with_prior: MatchTimes


class Growth(Record):
    """Time ratio largest / smallest map against their size ratio (linear growth), and the
    log-log slope (1: linear, 0: constant; None: one size)."""

    time_ratio: float
    size_ratio: float
    loglog_slope: float | None = None

    @classmethod
    def of(cls, landmarks: Sequence[int], median_ms: Sequence[float]) -> Growth:
        n, ms = np.array(landmarks, float), np.array(median_ms, float)
        slope = float(np.polyfit(np.log(n), np.log(ms), 1)[0]) if len(n) > 1 else None
        return cls(
            time_ratio=float(ms[-1] / ms[0]), size_ratio=float(n[-1] / n[0]), loglog_slope=slope
        )


class MatchGrowth(Record):
    """How the median matching time grows with map size, without and with a pose prior."""

    no_prior: Growth
    with_prior: Growth


class MatchingScaling(Record):
    """Matching time against map size: the sizes (landmarks), frames timed per size, the
    frame graphs' objects and descriptors, the room repeated, the interleaved rounds, one
    entry per size and the growth."""

    sizes: list[int]
    frames: int
    objects_per_frame: int
    descriptors_per_landmark: int
    descriptors_per_object: int
    room: str
    rounds: int
    entries: list[MatchEntry]
    growth: MatchGrowth


@dataclass
class MatchBench:
    """One map size's building, frame cases and the timings gathered so far."""

    building: Building
    cases: list[FrameCase]
    priors: list[np.ndarray]  # (4, 4) predicted pose of each case
    build_s: float
    index_s: float
    seconds: dict[str, list[float]]  # per case kind
    correct: dict[str, int]


def match_bench(n_landmarks: int, sizes: SpeedSizes, seed: int = 0) -> MatchBench:
    """A building of ``n_landmarks``, its indexes built, and ``sizes.match_frames`` cases."""
    t0 = time.perf_counter()
    building = synthetic_building(n_landmarks, sizes.descriptors_per_landmark, seed)
    build_s = time.perf_counter() - t0
    index_s = _warm_indexes(building.map)
    rng = np.random.default_rng(seed + 1)
    cases = [
        frame_case(building, rng, sizes.objects_per_frame, sizes.descriptors_per_object)
        for _ in range(sizes.match_frames)
    ]
    priors = [_perturbed(c.T_world_camera, rng) for c in cases]
    empty = {case: [] for case in MATCH_CASES}
    return MatchBench(building, cases, priors, build_s, index_s, empty, dict.fromkeys(empty, 0))


def time_cases(bench: MatchBench, which: range, cfg: MatchConfig) -> None:
    """Time the matching of cases ``which`` without and with their prior; add to ``bench``."""
    for k in which:
        case = bench.cases[k]
        for kind, prior in zip(MATCH_CASES, (None, bench.priors[k]), strict=True):
            s, pairs = match_once(bench.building.map, case.graph, cfg, prior)
            bench.seconds[kind].append(s)
            right = len(pairs) >= 3 and np.all(case.landmarks[pairs[:, 0]] == pairs[:, 1])
            bench.correct[kind] += int(right)


def match_entry(bench: MatchBench) -> MatchEntry:
    smap = bench.building.map
    times = {
        kind: MatchTimes.of(
            bench.seconds[kind], correct_fraction=bench.correct[kind] / len(bench.seconds[kind])
        )
        for kind in MATCH_CASES
    }
    return MatchEntry(
        landmarks=len(smap),
        rooms=len(bench.building.room_origins),
        descriptors=len(smap.descriptors),
        map_build_s=bench.build_s,
        index_build_s=bench.index_s,
        **times,
    )


def matching_scaling(sizes: SpeedSizes, seed: int = 0, rounds: int = 5) -> MatchingScaling:
    """Matching time per frame against map size (synthetic buildings of ``sizes.map_sizes``
    landmarks), median over ``match_frames`` frame graphs of one room each. The sizes are
    timed in interleaved rounds, so a burst of other load on the shared cores falls on all
    sizes alike instead of on one."""
    cfg = MatchConfig()
    benches = [match_bench(n, sizes, seed) for n in sorted(sizes.map_sizes)]
    rounds = max(1, min(rounds, sizes.match_frames))
    for r in range(rounds):
        for bench in benches:
            time_cases(bench, range(r, sizes.match_frames, rounds), cfg)
    entries = [match_entry(b) for b in benches]
    landmarks = [e.landmarks for e in entries]
    return MatchingScaling(
        sizes=landmarks,
        frames=sizes.match_frames,
        objects_per_frame=sizes.objects_per_frame,
        descriptors_per_landmark=sizes.descriptors_per_landmark,
        descriptors_per_object=sizes.descriptors_per_object,
        room="office (8 x 6 m, 30 objects, 14 classes), jittered per room",
        rounds=rounds,
        entries=entries,
        growth=MatchGrowth(
            no_prior=Growth.of(landmarks, [e.no_prior.median_ms for e in entries]),
            with_prior=Growth.of(landmarks, [e.with_prior.median_ms for e in entries]),
        ),
    )

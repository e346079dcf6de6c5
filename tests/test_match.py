"""Graph matching: candidates, edge/height compatibility, consistent sets, pool similarity."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from semantic.frontend.graph import ObjectGraph, camera_height, down_in_camera, gravity_in_camera
from semantic.frontend.match import (
    Candidates,
    MatchConfig,
    _grow_from_seeds,
    _maximum_clique,
    candidate_pools,
    compatibility,
    consistent_set,
    pool_similarity,
    rank_candidates,
)
from semantic.mapping.semantic_map import SemanticMap


def make_map(classes: list[str], positions: np.ndarray, sigma: float = 0.02) -> SemanticMap:
    n = len(classes)
    return SemanticMap(
        classes=np.array(classes),
        positions=np.asarray(positions, float),
        covariances=np.tile(np.eye(3) * sigma**2, (n, 1, 1)),
        observations=np.full(n, 10),
        descriptors=np.zeros((0, 128), np.uint8),
        descriptor_offsets=np.zeros(n + 1, np.int64),
        keyframe_poses=np.zeros((0, 4, 4)),
        cloud_points=np.zeros((0, 3), np.float32),
        cloud_offsets=np.zeros(1, np.int64),
    )


def make_graph(classes, positions, sigma=0.02, gravity=None, height=None) -> ObjectGraph:
    n = len(classes)
    return ObjectGraph(
        timestamp=0.0,
        classes=np.array(classes),
        scores=np.ones(n),
        positions=np.asarray(positions, float),
        covariances=np.tile(np.eye(3) * sigma**2, (n, 1, 1)),
        descriptors=[np.zeros((0, 128), np.uint8)] * n,
        boxes=np.zeros((n, 4)),
        gravity=gravity,
        height=height,
    )


def camera_pose(yaw: float, position) -> np.ndarray:
    """T_world_camera of a level camera (optical z horizontal) looking along ``yaw``."""
    c, s = np.cos(yaw), np.sin(yaw)
    z = np.array([c, s, 0.0])
    x = np.array([s, -c, 0.0])
    T = np.eye(4)
    T[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
    T[:3, 3] = position
    return T


ROOM = np.array(
    [
        [1.0, 0.5, 0.4],
        [2.0, 1.5, 0.8],
        [0.5, 2.5, 1.2],
        [3.0, 2.0, 0.3],
        [2.5, 0.2, 1.0],
        [1.5, 3.0, 0.5],
    ]
)
NAMES = ["chair", "chair", "plant", "chair", "monitor", "bin"]


def observed(T: np.ndarray, idx: list[int]) -> np.ndarray:
    return (ROOM[idx] - T[:3, 3]) @ T[:3, :3]


def test_true_correspondences_form_the_largest_consistent_set():
    smap = make_map(NAMES, ROOM)
    T = camera_pose(0.3, [-1.0, 0.5, 1.2])
    seen = [0, 1, 2, 3, 5]
    graph = make_graph([NAMES[i] for i in seen], observed(T, seen))
    cfg = MatchConfig(use_descriptors=False)
    cands = rank_candidates(graph, smap, candidate_pools(graph, smap, cfg), cfg, None)
    assert len(cands) == 3 * 3 + 1 + 1  # three chairs each could be any chair
    chosen = consistent_set(cands, compatibility(graph, smap, cands, cfg), cfg)
    pairs = {(int(cands.node[c]), int(cands.landmark[c])) for c in chosen}
    assert pairs == {(k, seen[k]) for k in range(len(seen))}


def test_gravity_height_check_rejects_a_mirror_match():
    """Two chairs at different heights swapped keep the edge lengths but not the heights."""
    positions = np.array([[0.0, 0.0, 0.4], [1.0, 0.0, 1.4], [0.0, 1.0, 0.4]])
    smap = make_map(["chair", "chair", "plant"], positions)
    T = camera_pose(0.0, [-2.0, 0.5, 1.0])
    graph_pos = (positions - T[:3, 3]) @ T[:3, :3]
    down = T[:3, :3].T @ np.array([0.0, 0.0, -1.0])
    cfg = MatchConfig(use_descriptors=False)
    # swap: node 0 <-> landmark 1 and node 1 <-> landmark 0, plus the plant
    swapped = Candidates(np.array([0, 1, 2]), np.array([1, 0, 2]), np.zeros(3))
    with_gravity = compatibility(
        make_graph(["chair", "chair", "plant"], graph_pos, gravity=down), smap, swapped, cfg
    )
    assert not with_gravity[0, 1]


def test_exact_clique_matches_brute_force():
    rng = np.random.default_rng(3)
    for _ in range(20):
        n = 12
        upper = np.triu(rng.random((n, n)) < 0.5, 1)
        adj = upper | upper.T
        sim = rng.random(n)
        best = max(
            (
                c
                for r in range(1, n + 1)
                for c in itertools.combinations(range(n), r)
                if all(adj[a, b] for a, b in itertools.combinations(c, 2))
            ),
            key=len,
        )
        clique = _maximum_clique(adj, sim)
        assert len(clique) == len(best)
        assert all(adj[a, b] for a, b in itertools.combinations(clique, 2))
        grown = _grow_from_seeds(adj, sim, n_seeds=n)
        assert all(adj[a, b] for a, b in itertools.combinations(grown, 2))
        assert len(grown) <= len(clique)


def test_prior_pose_gates_candidates_spatially():
    smap = make_map(NAMES, ROOM)
    T = camera_pose(0.3, [-1.0, 0.5, 1.2])
    graph = make_graph(["chair"], observed(T, [1]))
    cfg = MatchConfig()
    assert len(candidate_pools(graph, smap, cfg)[0]) == 3
    gated = candidate_pools(graph, smap, cfg, prior=T)[0]
    assert gated.tolist() == [1]
    # an older prediction widens the gate
    assert len(candidate_pools(graph, smap, cfg, prior=T, prior_age=1.0)[0]) == 3


def test_pool_similarity_votes_for_the_landmark_with_the_matching_view():
    rng = np.random.default_rng(0)
    a = rng.integers(0, 200, (40, 128)).astype(np.uint8)
    b = rng.integers(0, 200, (40, 128)).astype(np.uint8)
    # landmark A stores two noisy copies of each keypoint (two views): a plain two-nearest
    # ratio test inside A would reject them all as ambiguous
    views_a = np.concatenate([a, np.clip(a + rng.integers(0, 3, a.shape), 0, 255)]).astype(np.uint8)
    frame = np.clip(a.astype(int) + rng.integers(-4, 5, a.shape), 0, 255).astype(np.uint8)
    scores = pool_similarity(frame, [views_a, b])
    assert scores[0] > 0.9 and scores[1] == 0.0
    assert pool_similarity(frame[:0], [views_a, b]).tolist() == [0.0, 0.0]
    orb = pool_similarity(frame[:, :32], [views_a[:, :32], b[:, :32]], kind="orb")
    assert orb[0] > orb[1]


def test_gravity_and_height_from_imu_and_rangefinder():
    T_body_camera = np.eye(4)
    T_body_camera[:3, :3] = [[0, 0, 1], [-1, 0, 0], [0, -1, 0]]  # level forward camera
    accel = np.tile([0.0, 0.0, 9.81], (10, 1))  # hovering: specific force up
    calm = np.zeros((10, 3))
    g = gravity_in_camera(accel, calm, T_body_camera)
    assert np.allclose(g, [0, 1, 0])  # camera y points down
    assert gravity_in_camera(np.tile([0.0, 0.0, 20.0], (10, 1)), calm, T_body_camera) is None
    spinning = np.tile([0.0, 0.0, 3.0], (10, 1))
    assert gravity_in_camera(accel, spinning, T_body_camera) is None
    # An accelerometer alone, in the camera frame: its mean when it reads 1 g, else none.
    noisy = np.tile([0.0, -9.81, 0.0], (10, 1)) + np.random.default_rng(0).normal(0, 0.3, (10, 3))
    assert np.rad2deg(np.arccos(down_in_camera(noisy) @ [0, 1, 0])) < 3.0
    assert down_in_camera(2.0 * noisy) is None and down_in_camera(np.zeros((0, 3))) is None
    T_body_rf = np.eye(4)
    T_body_rf[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T_body_rf[:3, 3] = [0, 0, -0.05]  # 5 cm below the camera
    h = camera_height(np.array([1.0, 1.02, 0.98]), g, T_body_camera, T_body_rf, 0.05, 4.0)
    assert h == pytest.approx(1.05)
    assert camera_height(np.array([9.0]), g, T_body_camera, T_body_rf, 0.05, 4.0) is None


def test_large_classes_are_ranked_through_the_descriptor_index():
    """10,000 chairs: the one whose stored view the frame's descriptors match comes first."""
    rng = np.random.default_rng(5)
    n, per = 10_000, 8
    desc = rng.integers(0, 120, (n * per, 128)).astype(np.uint8)
    smap = make_map(["chair"] * n, rng.uniform(0, 100, (n, 3)))
    smap.descriptors = desc
    smap.descriptor_offsets = np.arange(0, n * per + 1, per)
    target = 4321
    view = desc[target * per : (target + 1) * per].astype(int) + rng.integers(-3, 4, (per, 128))
    graph = make_graph(["chair"], np.zeros((1, 3)))
    graph.descriptors[0] = np.clip(view, 0, 255).astype(np.uint8)
    cfg = MatchConfig()
    pools = candidate_pools(graph, smap, cfg)
    cands = rank_candidates(graph, smap, pools, cfg, pool_similarity)
    assert cands.landmark[0] == target and cands.similarity[0] > 0.5
    assert len(cands) <= cfg.max_candidates


def test_a_landmark_with_few_descriptors_stays_a_candidate_beside_one_with_hundreds():
    """A lamp stored with 4 descriptors beside one with 300: the frame's descriptors vote
    for the one with more, which says nothing about the other; it stays a candidate."""
    rng = np.random.default_rng(2)
    smap = make_map(["lamp", "lamp"], [[0.0, 0.0, 1.0], [5.0, 0.0, 1.0]])
    smap.descriptors = rng.integers(0, 120, (4 + 300, 128)).astype(np.uint8)
    smap.descriptor_offsets = np.array([0, 4, 304])
    graph = make_graph(["lamp"], np.zeros((1, 3)))
    view = smap.descriptors[4:44].astype(int) + rng.integers(-3, 4, (40, 128))
    graph.descriptors[0] = np.clip(view, 0, 255).astype(np.uint8)
    cfg = MatchConfig()
    pools = candidate_pools(graph, smap, cfg)
    cands = rank_candidates(graph, smap, pools, cfg, pool_similarity)
    assert set(cands.landmark.tolist()) == {0, 1}
    assert cands.landmark[0] == 1  # the vote still ranks
    strict = MatchConfig(min_described=0)
    assert rank_candidates(graph, smap, pools, strict, pool_similarity).landmark.tolist() == [1]


def test_rangefinder_node_rules_out_poses_below_the_floor_it_sees():
    graph = make_graph(["chair"], np.zeros((1, 3)), height=1.2)
    T = np.eye(4)
    T[2, 3] = 1.19
    assert not graph.below_rangefinder(T, 0.15)
    T[2, 3] = 1.6  # above: the beam may have hit a desk
    assert not graph.below_rangefinder(T, 0.15)
    T[2, 3] = 0.9  # the beam cannot pass through the floor
    assert graph.below_rangefinder(T, 0.15)
    assert not make_graph(["chair"], np.zeros((1, 3))).below_rangefinder(T, 0.15)

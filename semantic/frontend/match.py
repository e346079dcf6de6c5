"""Graph matching: a frame's object graph against the semantic map.

Candidate correspondences come from class, space (around each object's position predicted
from a prior pose, via the map's per-class KD-trees) and descriptor similarity; a mutually
consistent set is then grown by comparing edges (pairwise distances) and vertices (heights
along gravity), breadth-first from the most similar seeds as in the seed method, or by exact
maximum clique when small.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from pydantic import Field

from semantic.config import StrictModel
from semantic.frontend.graph import ObjectGraph
from semantic.mapping.semantic_map import SemanticMap

# (frame descriptors (M, D), candidate landmarks' descriptor sets) -> (K,) scores in [0, 1]
PoolSimilarity = Callable[[np.ndarray, list[np.ndarray]], np.ndarray]


def pool_similarity(
    desc: np.ndarray, pool: list[np.ndarray], kind: str = "sift", ratio: float = 0.8
) -> np.ndarray:
    """(K,) fraction of the frame's descriptors (M, D) voting for each of K landmarks.

    A descriptor votes for the landmark holding its nearest neighbour when that is closer
    than ``ratio`` times the nearest neighbour in any other candidate landmark: Lowe's test
    across candidates, so the many views of one keypoint a landmark stores do not cancel
    each other out as they would in a plain two-nearest test.
    """
    sizes = np.array([len(d) for d in pool])
    if len(desc) == 0 or (sizes > 0).sum() < 2:
        return np.where(sizes > 0, 1.0, 0.0) if len(desc) else np.zeros(len(pool))
    dist = _distances(desc, np.concatenate([d for d in pool if len(d)]), kind)  # (M, total)
    starts = np.concatenate([[0], np.cumsum(sizes[sizes > 0])[:-1]])
    per_landmark = np.full((len(desc), len(pool)), np.inf, np.float32)
    per_landmark[:, sizes > 0] = np.minimum.reduceat(dist, starts, axis=1)
    two = np.partition(per_landmark, 1, axis=1)[:, :2]
    best = np.argmin(per_landmark, axis=1)
    votes = two[:, 0] < ratio * two[:, 1]
    return np.bincount(best[votes], minlength=len(pool)) / len(desc)


def _distances(a: np.ndarray, b: np.ndarray, kind: str) -> np.ndarray:
    """(M, N) descriptor distances: L2 for SIFT, Hamming for ORB (uint8 rows)."""
    if kind == "sift":
        a32, b32 = a.astype(np.float32), b.astype(np.float32)
        sq = (a32 * a32).sum(1)[:, None] + (b32 * b32).sum(1)[None, :] - 2.0 * a32 @ b32.T
        return np.sqrt(np.maximum(sq, 0.0))
    bits_a = np.unpackbits(a, axis=1).astype(np.float32)
    bits_b = np.unpackbits(b, axis=1).astype(np.float32)
    return bits_a @ (1.0 - bits_b).T + (1.0 - bits_a) @ bits_b.T


class MatchConfig(StrictModel):
    use_descriptors: bool = Field(True, description="rank and gate candidates by descriptors")
    min_similarity: float = Field(
        0.04, ge=0, le=1, description="descriptor similarity below which a pair is no candidate"
    )
    min_described: int = Field(
        16,
        ge=0,
        description="in a pool ranked landmark by landmark, one with fewer stored "
        "descriptors than this stays a candidate whatever its similarity: a vote against "
        "landmarks of hundreds cannot judge it (-)",
    )
    max_candidates: int = Field(4, ge=1, le=50, description="candidate landmarks per object")
    track_radius: float = Field(
        0.6, gt=0, description="with a predicted pose: gate around each object's prediction (m)"
    )
    track_growth: float = Field(
        3.0, ge=0, description="growth of that gate with the prediction's age (m/s)"
    )
    ambiguity_ratio: float = Field(
        2.0,
        ge=1,
        description="a frame too sparse for a pose gives an object to the estimator only when "
        "every other same-class landmark in the gate is this many times farther (-)",
    )
    edge_sigmas: float = Field(3.0, gt=0, description="edge tolerance in standard deviations")
    edge_floor: float = Field(0.08, ge=0, description="smallest edge tolerance (m)")
    surface_fraction: float = Field(
        0.25,
        ge=0,
        description="a lifted centre lies on the surface the camera sees, the landmark's on "
        "the average of the mapping views: for poses, an std along the ray of this fraction "
        "of the box's width in metres (-)",
    )
    height_floor: float = Field(0.08, ge=0, description="smallest relative-height tolerance (m)")
    seeds: int = Field(8, ge=1, description="seeds the consistent set is grown from")
    index_min_landmarks: int = Field(
        64, ge=2, description="classes with more landmarks are searched by descriptor index"
    )
    index_max_queries: int = Field(
        12,
        ge=1,
        description="an object's strongest descriptors looked up in that index: the lookups "
        "cost most of matching against a large map (-)",
    )
    exact_clique_max: int = Field(
        28, ge=0, le=64, description="exact maximum clique when candidates are at most this many"
    )


@dataclass(frozen=True)
class Candidates:
    """C candidate correspondences (node i of the graph -> landmark a of the map)."""

    node: np.ndarray  # (C,)
    landmark: np.ndarray  # (C,)
    similarity: np.ndarray  # (C,) in [0, 1]

    def __len__(self) -> int:
        return len(self.node)


def candidate_pools(
    graph: ObjectGraph,
    smap: SemanticMap,
    cfg: MatchConfig,
    prior: np.ndarray | None = None,
    prior_age: float = 0.0,
) -> list[np.ndarray]:
    """Per node, the landmark indices it may be: same class, and with a predicted pose
    ``prior`` (4, 4) T_world_camera, within a radius of the node's predicted world position
    that grows with the prediction's age (s). Without a prior: every landmark of the class."""
    if prior is None:
        return [smap.of_class(str(name)) for name in graph.classes]
    radius = cfg.track_radius + cfg.track_growth * prior_age
    predicted = graph.positions @ prior[:3, :3].T + prior[:3, 3]
    return [
        smap.near(str(name), q, radius) for name, q in zip(graph.classes, predicted, strict=True)
    ]


def nearest_landmarks(
    graph: ObjectGraph,
    smap: SemanticMap,
    cfg: MatchConfig,
    prior: np.ndarray,
    prior_age: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Nodes (K,) and the landmark (K,) each is, from a predicted pose ``prior`` (4, 4)
    alone: the same-class landmark nearest the node's predicted world position inside the
    tracking gate, kept only when unambiguous (any other candidate at least
    ``ambiguity_ratio`` times farther) and not claimed by two nodes."""
    pools = candidate_pools(graph, smap, cfg, prior, prior_age)
    predicted = graph.positions @ prior[:3, :3].T + prior[:3, 3]
    nodes, marks = [], []
    for i, pool in enumerate(pools):
        if not len(pool):
            continue
        d = np.linalg.norm(smap.positions[pool] - predicted[i], axis=1)
        order = np.argsort(d)
        if len(pool) > 1 and d[order[1]] < cfg.ambiguity_ratio * d[order[0]]:
            continue
        nodes.append(i)
        marks.append(int(pool[order[0]]))
    marks_arr = np.array(marks, dtype=np.int64)
    unique = np.array([np.sum(marks_arr == m) == 1 for m in marks_arr], dtype=bool)
    return np.array(nodes, dtype=np.int64)[unique], marks_arr[unique]


def nodes_needing_descriptors(pools: list[np.ndarray], cfg: MatchConfig) -> list[int]:
    """Nodes whose candidates descriptors must rank: more than one landmark to choose from."""
    if not cfg.use_descriptors:
        return []
    return [i for i, pool in enumerate(pools) if len(pool) > 1]


def rank_candidates(
    graph: ObjectGraph,
    smap: SemanticMap,
    pools: list[np.ndarray],
    cfg: MatchConfig,
    similarity: PoolSimilarity | None,
    ratio: float = 0.8,
    kind: str = "sift",
) -> Candidates:
    """The best ``max_candidates`` landmarks of each pool by descriptor similarity; pools of
    one landmark, or nodes without descriptors, keep their landmarks unranked. A pool of the
    whole class larger than ``index_min_landmarks`` is ranked through the map's descriptor
    index instead of landmark by landmark."""
    nodes, marks, sims = [], [], []
    for i, pool in enumerate(pools):
        if len(pool) == 0:
            continue
        desc = graph.descriptors[i]
        name = str(graph.classes[i])
        large = len(pool) > cfg.index_min_landmarks and len(pool) == len(smap.of_class(name))
        if cfg.use_descriptors and similarity is not None and large and len(desc):
            pool, s = smap.descriptor_votes(name, desc[: cfg.index_max_queries], ratio, kind)
            keep = s >= cfg.min_similarity
            pool, s = pool[keep], s[keep]
        elif cfg.use_descriptors and similarity is not None and len(pool) > 1 and len(desc):
            s = similarity(desc, [smap.landmark_descriptors(a) for a in pool])
            pool, s = _kept(pool, s, smap, cfg)
        else:
            s = np.zeros(len(pool))
        order = np.argsort(-s, kind="stable")[: cfg.max_candidates]
        nodes.append(np.full(len(order), i))
        marks.append(pool[order])
        sims.append(s[order])
    if not nodes:
        empty = np.zeros(0, dtype=np.int64)
        return Candidates(empty, empty, np.zeros(0))
    return Candidates(np.concatenate(nodes), np.concatenate(marks), np.concatenate(sims))


def _kept(
    pool: np.ndarray, s: np.ndarray, smap: SemanticMap, cfg: MatchConfig
) -> tuple[np.ndarray, np.ndarray]:
    """The landmarks similar enough, and those too poorly described to be judged."""
    described = np.diff(smap.descriptor_offsets)[pool]
    keep = (s >= cfg.min_similarity) | (described < cfg.min_described)
    return pool[keep], s[keep]


def compatibility(
    graph: ObjectGraph, smap: SemanticMap, cands: Candidates, cfg: MatchConfig
) -> np.ndarray:
    """(C, C) bool: candidates that can both hold (different nodes and landmarks, consistent
    edge length and, with gravity known, consistent height difference)."""
    i, a = cands.node, cands.landmark
    p, P = graph.positions[i], smap.positions[a]
    d_frame = p[:, None, :] - p[None, :, :]
    d_map = P[:, None, :] - P[None, :, :]
    len_frame = np.linalg.norm(d_frame, axis=2)
    len_map = np.linalg.norm(d_map, axis=2)
    # Edge-length variance along the edge direction, from both ends in frame and map.
    u = d_frame / np.maximum(len_frame, 1e-9)[..., None]
    U = d_map / np.maximum(len_map, 1e-9)[..., None]
    cf, cm = graph.covariances[i], smap.covariances[a]
    var = (
        np.einsum("xyi,xij,xyj->xy", u, cf, u)
        + np.einsum("xyi,yij,xyj->xy", u, cf, u)
        + np.einsum("xyi,xij,xyj->xy", U, cm, U)
        + np.einsum("xyi,yij,xyj->xy", U, cm, U)
    )
    tol = cfg.edge_floor + cfg.edge_sigmas * np.sqrt(var)
    ok = np.abs(len_frame - len_map) <= tol
    ok &= (i[:, None] != i[None, :]) & (a[:, None] != a[None, :])
    rel = graph.heights_relative
    if rel is not None:
        dz_frame = rel[i][:, None] - rel[i][None, :]
        dz_map = P[:, None, 2] - P[None, :, 2]
        g = graph.gravity
        var_z = (
            np.einsum("i,xij,j->x", g, cf, g)[:, None]
            + np.einsum("i,xij,j->x", g, cf, g)
            + cm[:, 2, 2][:, None]
            + cm[:, 2, 2]
        )
        ok &= np.abs(dz_frame - dz_map) <= cfg.height_floor + cfg.edge_sigmas * np.sqrt(var_z)
    np.fill_diagonal(ok, False)
    return ok


def consistent_set(cands: Candidates, compatible: np.ndarray, cfg: MatchConfig) -> np.ndarray:
    """Indices into ``cands`` of the largest mutually compatible set (ties: most similar)."""
    if len(cands) == 0:
        return np.zeros(0, dtype=np.int64)
    if len(cands) <= cfg.exact_clique_max:
        best = _maximum_clique(compatible, cands.similarity)
    else:
        best = _grow_from_seeds(compatible, cands.similarity, cfg.seeds)
    return np.array(sorted(best), dtype=np.int64)


def _grow_from_seeds(compatible: np.ndarray, similarity: np.ndarray, n_seeds: int) -> list[int]:
    """Breadth-first growth: from each seed add, most similar first, every candidate that is
    compatible with all members so far."""
    order = np.argsort(-similarity, kind="stable")
    best: list[int] = []
    best_score = -1.0
    for seed in order[:n_seeds]:
        members = [int(seed)]
        allowed = compatible[seed].copy()
        for c in order:
            if allowed[c]:
                members.append(int(c))
                allowed &= compatible[c]
        score = len(members) + similarity[members].sum() / (len(members) + 1)
        if score > best_score:
            best, best_score = members, score
    return best


def _maximum_clique(compatible: np.ndarray, similarity: np.ndarray) -> list[int]:
    """Exact maximum clique (Bron-Kerbosch with pivoting over bit sets); ties: similarity."""
    n = len(compatible)
    neighbours = [sum(1 << int(j) for j in np.flatnonzero(compatible[v])) for v in range(n)]
    best: list[int] = []
    best_score = -1.0

    def score(members: list[int]) -> float:
        return len(members) + similarity[members].sum() / (len(members) + 1)

    def expand(members: list[int], candidates: int, excluded: int) -> None:
        nonlocal best, best_score
        if candidates == 0:  # a clique that cannot grow: keep it if it scores best
            s = score(members)
            if s > best_score:
                best, best_score = list(members), s
            return
        if len(members) + candidates.bit_count() < len(best):
            return  # cannot beat the best size
        pivot = max(
            _bits(candidates | excluded), key=lambda u: (candidates & neighbours[u]).bit_count()
        )
        for v in _bits(candidates & ~neighbours[pivot]):
            expand(members + [v], candidates & neighbours[v], excluded & neighbours[v])
            candidates &= ~(1 << v)
            excluded |= 1 << v

    expand([], (1 << n) - 1, 0)
    return best


def _bits(mask: int) -> list[int]:
    out = []
    while mask:
        low = mask & -mask
        out.append(low.bit_length() - 1)
        mask ^= low
    return out

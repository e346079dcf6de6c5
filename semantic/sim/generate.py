"""Procedural worlds: a seeded room of random size and shape, objects of random classes, sizes
and placement from sparse to dense, its own textures and lighting (for robustness studies:
a world the code was never tuned on).

The flight area is an ellipse kept clear of objects; objects stand against the walls facing
the room, some stand free between the walls and the flight area, and small ones sit on desks,
tables and cabinets.
"""

from __future__ import annotations

import numpy as np

from semantic.sim.world import CLASSES, WorldSpec

# Classes a generated room draws from, with weights (common furniture more often).
_CLASS_WEIGHTS: dict[str, float] = {
    "desk": 2.0,
    "chair": 2.0,
    "cabinet": 1.5,
    "bookshelf": 1.5,
    "plant": 1.2,
    "lamp": 1.0,
    "box": 1.0,
    "bin": 1.0,
    "sofa": 0.8,
    "table": 1.0,
    "armchair": 0.8,
    "printer": 0.8,
    "whiteboard": 0.7,
    "tv": 0.6,
    "barrel": 0.5,
    "pallet": 0.4,
}
_ON_WALL = {"whiteboard", "tv"}  # hung at mid height against a wall
_SMALL = {"monitor", "box", "printer", "plant", "lamp"}  # may stand on furniture
_SUPPORTS = {"desk", "table", "cabinet"}
_GAP = 0.15  # m between objects' footprints
_CLEARANCE = 0.5  # m between objects and the flight area
_ATTEMPTS = 60  # placements tried per object


def generate_world(seed: int, density: float, name: str | None = None) -> WorldSpec:
    """A world from ``seed``: along its walls an object every 3 m at ``density`` 0 (about two
    in view, as in the sparse lab), every 0.8 m at 1, spread round the room; free-standing
    ones between the walls and the flight area, 15-50 % as many; small ones on furniture.
    Same arguments, same world."""
    if not 0.0 <= density <= 1.0:
        raise ValueError(f"density must lie in [0, 1] (got {density})")
    rng = np.random.default_rng([seed, 7919])
    size = (
        float(rng.uniform(6.0, 12.0)),
        float(rng.uniform(5.0, 9.0)),
        float(rng.uniform(2.6, 3.4)),
    )
    blocks = _corner_block(rng, size) if rng.random() < 0.4 else []
    area = _free_area(rng, size, blocks)
    placed: list[dict] = []
    footprints: list[np.ndarray] = []
    walls = _walls(size, blocks)
    perimeter = sum(np.linalg.norm(np.subtract(e, s)) for s, e, _ in walls)
    n_wall = max(3, int(round(perimeter / (3.0 - 2.2 * density))))
    n_free = int(round(n_wall * (0.15 + 0.35 * density)))
    names, weights = list(_CLASS_WEIGHTS), np.array(list(_CLASS_WEIGHTS.values()))
    # one wall object per equal share of the perimeter (then the free-standing ones)
    slots = [(k + 0.5) / n_wall * perimeter for k in range(n_wall)] + [None] * n_free
    for slot in slots:
        name_k = str(rng.choice(names, p=weights / weights.sum()))
        share = (slot, perimeter / n_wall) if slot is not None else None
        obj = _place(rng, name_k, size, blocks, walls, share, area, footprints)
        if obj is None:
            continue
        placed.append(obj)
        footprints.append(_footprint(obj))
        if obj["class"] in _SUPPORTS and rng.random() < 0.5:
            placed.append(_on_top(rng, obj))
    wall_materials = ["wall", "concrete"]
    floor_materials = ["floor", "concrete", "wood"]
    direction = np.array([rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6), rng.uniform(0.6, 1.0)])
    return WorldSpec.model_validate(
        _rounded(
            {
                "name": name or f"generated_{seed}",
                "seed": int(seed),
                "room": {
                    "size": size,
                    "wall_material": str(rng.choice(wall_materials)),
                    "floor_material": str(rng.choice(floor_materials)),
                },
                "free_area": area,
                "blocks": blocks,
                "light": {
                    "direction": direction.tolist(),
                    "ambient": float(rng.uniform(0.4, 0.7)),
                    "brightness": float(rng.uniform(0.75, 1.15)),
                },
                "objects": placed,
            }
        )
    )


def _rounded(value):
    """Floats to the millimetre (and thousandth) throughout: a world file people can read."""
    if isinstance(value, float):
        return round(value, 3)
    if isinstance(value, dict):
        return {k: _rounded(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return type(value)(_rounded(v) for v in value)
    return value


def _corner_block(rng: np.random.Generator, size: tuple[float, float, float]) -> list[dict]:
    """The corner cut out of an L-shaped room, at a random corner."""
    bx, by = rng.uniform(0.25, 0.4) * size[0], rng.uniform(0.25, 0.4) * size[1]
    x0 = 0.0 if rng.random() < 0.5 else size[0] - bx
    y0 = 0.0 if rng.random() < 0.5 else size[1] - by
    return [{"min": (x0, y0), "max": (x0 + bx, y0 + by)}]


def _free_area(
    rng: np.random.Generator, size: tuple[float, float, float], blocks: list[dict]
) -> dict:
    """The flight ellipse: in the largest rectangle the block leaves (the whole room without
    one), 1.5-2.2 m from its walls so objects fit between (at most 2.5 x 2 m), flown 1.0-1.9 m
    high."""
    lo, hi = np.zeros(2), np.array(size[:2])
    if blocks:
        bmin, bmax = np.array(blocks[0]["min"]), np.array(blocks[0]["max"])
        options = []
        for axis in (0, 1):  # the strip beside the block along this axis
            strip_lo, strip_hi = lo.copy(), hi.copy()
            if bmin[axis] <= 0.0:
                strip_lo[axis] = bmax[axis]
            else:
                strip_hi[axis] = bmin[axis]
            options.append((np.prod(strip_hi - strip_lo), strip_lo, strip_hi))
        _, lo, hi = max(options, key=lambda o: o[0])
    margin = rng.uniform(1.5, 2.2)
    # at most 2.5 x 2 m: a survey of two loops at walking pace stays near a minute
    radii = np.clip((hi - lo) / 2.0 - margin, [1.0, 0.8], [2.5, 2.0])
    top = size[2] - 0.7
    low = float(rng.uniform(1.0, 1.3))
    return {
        "center": tuple(((lo + hi) / 2.0).tolist()),
        "radii": tuple(radii.tolist()),
        "height": (min(low, top - 0.3), float(min(rng.uniform(1.5, 1.9), top))),
    }


Wall = tuple[tuple[float, float], tuple[float, float], tuple[float, float]]


def _place(
    rng: np.random.Generator,
    name: str,
    size: tuple[float, float, float],
    blocks: list[dict],
    walls: list[Wall],
    share: tuple[float, float] | None,
    area: dict,
    footprints: list[np.ndarray],
) -> dict | None:
    """One object of class ``name``: against a wall within its ``share`` of the perimeter
    (start of the slot's centre, length), or standing free when ``share`` is None; its
    footprint clear of the others, the blocks and the flight area. None if none fits."""
    template = np.array(CLASSES[name].size)
    dims = template * rng.uniform(0.85, 1.2) * rng.uniform(0.92, 1.08, 3)
    if share is None and name in _ON_WALL:
        return None  # hung on a wall or nowhere
    for _ in range(_ATTEMPTS):
        if share is not None:
            centre, length = share
            xy, yaw = _wall_spot(walls, centre + rng.uniform(-0.4, 0.4) * length, dims[1])
        else:
            xy = np.array([rng.uniform(0.5, size[0] - 0.5), rng.uniform(0.5, size[1] - 0.5)])
            yaw = float(rng.uniform(-180.0, 180.0))
        z = float(rng.uniform(0.8, 1.1)) if name in _ON_WALL else 0.0
        obj = {"class": name, "position": (float(xy[0]), float(xy[1]), z), "yaw": yaw}
        obj["size"] = tuple(float(d) for d in dims)
        corners = _footprint(obj)
        inside = np.all(corners >= 0.02) and np.all(corners <= np.array(size[:2]) - 0.02)
        solid = [_rectangle(b["min"], b["max"]) for b in blocks]
        if (
            not inside
            or _near_area(corners, area)
            or _overlaps(corners, footprints, _GAP)
            or _overlaps(corners, solid, 0.02)
        ):
            continue
        return obj
    return None


def _walls(size: tuple[float, float, float], blocks: list[dict]) -> list[Wall]:
    """(start, end, inward normal) of every wall segment objects can stand against: the
    room's four and the block's faces that look into it."""
    sx, sy = size[0], size[1]
    walls: list[Wall] = [
        ((0.0, 0.0), (sx, 0.0), (0.0, 1.0)),
        ((sx, 0.0), (sx, sy), (-1.0, 0.0)),
        ((sx, sy), (0.0, sy), (0.0, -1.0)),
        ((0.0, sy), (0.0, 0.0), (1.0, 0.0)),
    ]
    for b in blocks:
        (x0, y0), (x1, y1) = b["min"], b["max"]
        if x1 < sx:
            walls.append(((x1, y0), (x1, y1), (1.0, 0.0)))
        if x0 > 0.0:
            walls.append(((x0, y1), (x0, y0), (-1.0, 0.0)))
        if y1 < sy:
            walls.append(((x1, y1), (x0, y1), (0.0, 1.0)))
        if y0 > 0.0:
            walls.append(((x0, y0), (x1, y0), (0.0, -1.0)))
    return walls


def _wall_spot(walls: list[Wall], along: float, depth: float) -> tuple[np.ndarray, float]:
    """The point ``along`` metres round the walls (in their order, wrapping), just off the
    wall, and the yaw that turns the object's +y towards the room, as the shipped worlds
    have it. Positions inside a block fall out with the footprint test."""
    lengths = np.array([np.linalg.norm(np.subtract(e, s)) for s, e, _ in walls])
    along = along % lengths.sum()
    k = int(np.searchsorted(np.cumsum(lengths), along, side="right"))
    k = min(k, len(walls) - 1)
    start, end, normal = (np.array(v) for v in walls[k])
    offset = along - (np.cumsum(lengths)[k] - lengths[k])
    n = np.array(normal)
    xy = start + (end - start) * (offset / lengths[k]) + n * (depth / 2.0 + 0.03)
    return xy, float(np.rad2deg(np.arctan2(-n[0], n[1])))


def _on_top(rng: np.random.Generator, support: dict) -> dict:
    """A small object on top of ``support``, within its top."""
    name = str(rng.choice(sorted(_SMALL)))
    dims = np.array(CLASSES[name].size) * rng.uniform(0.8, 1.1)
    w, d, h = support["size"]
    limit = np.maximum(np.array([w, d]) / 2.0 - dims[:2] / 2.0, 0.0)
    offset = rng.uniform(-1.0, 1.0, 2) * limit
    yaw = np.deg2rad(support["yaw"])
    c, s = np.cos(yaw), np.sin(yaw)
    x, y, _ = support["position"]
    xy = (x + c * offset[0] - s * offset[1], y + s * offset[0] + c * offset[1])
    return {
        "class": name,
        "position": (float(xy[0]), float(xy[1]), float(h)),
        "yaw": float(support["yaw"] + rng.uniform(-20.0, 20.0)),
        "size": tuple(float(v) for v in dims),
    }


def _rectangle(lo, hi) -> np.ndarray:
    (x0, y0), (x1, y1) = lo, hi
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float)


def _footprint(obj: dict) -> np.ndarray:
    """(4, 2) corners of an object's footprint on the floor."""
    w, d = obj["size"][0], obj["size"][1]
    yaw = np.deg2rad(obj["yaw"])
    R = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
    local = np.array([[-w, -d], [w, -d], [w, d], [-w, d]]) / 2.0
    return local @ R.T + np.array(obj["position"][:2])


def _near_area(corners: np.ndarray, area: dict) -> bool:
    """Whether a footprint reaches into the flight ellipse grown by the clearance."""
    centre, radii = np.array(area["center"]), np.array(area["radii"]) + _CLEARANCE
    ends = zip(corners, np.roll(corners, -1, axis=0), strict=True)
    edges = np.concatenate([np.linspace(a, b, 8) for a, b in ends])
    return bool(np.any(np.sum(((edges - centre) / radii) ** 2, axis=1) <= 1.0))


def _overlaps(corners: np.ndarray, others: list[np.ndarray], gap: float) -> bool:
    """Whether a footprint comes within ``gap`` of another (m)."""
    return any(not _separated(corners, other, gap) for other in others)


def _separated(a: np.ndarray, b: np.ndarray, gap: float) -> bool:
    """Two convex footprints (4, 2) are at least ``gap`` apart along some edge normal
    (separating axes)."""
    for poly in (a, b):
        for k in range(len(poly)):
            edge = poly[(k + 1) % len(poly)] - poly[k]
            axis = np.array([-edge[1], edge[0]]) / np.linalg.norm(edge)
            pa, pb = a @ axis, b @ axis
            if pa.max() + gap <= pb.min() or pb.max() + gap <= pa.min():
                return True
    return False

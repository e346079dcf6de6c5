"""How well a semantic map represents a simulated world's objects."""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

from semantic.mapping.semantic_map import SemanticMap
from semantic.sim.world import World, WorldObject


def map_quality(smap: SemanticMap, world: World, gate: float = 0.3) -> dict:
    """Landmark precision and recall against the world's objects, and position errors.

    Landmarks and objects of the same class are paired one-to-one by Hungarian assignment on
    distance to the object's bounding-box centre; a pair counts when the landmark lies within
    ``gate`` (m) of the object's bounding box (landmarks sit on visible surfaces, so a large
    object's can be far from its centre). Unpaired landmarks are duplicates or spurious;
    unpaired objects are missing. Errors are reported to the centre and to the box.
    """
    pairs: list[tuple[int, int, float]] = []
    for name in sorted({o.class_name for o in world.objects} | set(smap.classes.tolist())):
        objs = [k for k, o in enumerate(world.objects) if o.class_name == name]
        marks = np.flatnonzero(smap.classes == name)
        if not objs or not len(marks):
            continue
        centres = np.array([world.objects[k].center for k in objs])
        dist = np.linalg.norm(smap.positions[marks][:, None] - centres[None], axis=2)
        outside = np.array(
            [[_box_distance(smap.positions[m], world.objects[k]) for k in objs] for m in marks]
        )
        rows, cols = linear_sum_assignment(np.where(outside <= gate, dist, 1e6))
        pairs += [
            (int(marks[r]), objs[c], float(dist[r, c]), float(outside[r, c]))
            for r, c in zip(rows, cols, strict=True)
            if outside[r, c] <= gate
        ]
    errors = np.array([p[2] for p in pairs])
    box_errors = np.array([p[3] for p in pairs])
    found = {p[1] for p in pairs}
    return {
        "landmarks": len(smap),
        "objects": len(world.objects),
        "matched": len(pairs),
        "precision": len(pairs) / len(smap) if len(smap) else 0.0,
        "recall": len(pairs) / len(world.objects) if world.objects else 0.0,
        "position_error_median_m": float(np.median(errors)) if len(errors) else None,
        "position_error_max_m": float(errors.max()) if len(errors) else None,
        "outside_box_max_m": float(box_errors.max()) if len(box_errors) else None,
        "missing": sorted(
            world.objects[k].class_name for k in range(len(world.objects)) if k not in found
        ),
        "unmatched_landmarks": sorted(
            str(smap.classes[i]) for i in set(range(len(smap))) - {p[0] for p in pairs}
        ),
    }


def _box_distance(point: np.ndarray, obj: WorldObject) -> float:
    """Distance (m) from a point to an object's bounding box, 0 inside it."""
    local = obj.T_world_object[:3, :3].T @ (point - obj.T_world_object[:3, 3])
    local[2] -= obj.size[2] / 2.0  # the object frame sits at the bottom centre
    return float(np.linalg.norm(np.maximum(np.abs(local) - obj.size / 2.0, 0.0)))

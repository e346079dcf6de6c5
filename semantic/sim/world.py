"""Worlds: a room and its objects, from YAML, built out of textured boxes and cylinders.

Object classes are templates: a class-typical size and a composition of primitives in
fractions of the object's bounding box, so a world file only says what stands where.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydantic import Field, model_validator

from semantic.config import StrictModel, load_yaml_model
from semantic.errors import ConfigError
from semantic.resources import config_path, shipped_names

# A primitive: (shape, material, centre (fx, fy, fz), size (fx, fy, fz)) in fractions of the
# object's bounding box, origin at the bottom centre; cylinders stand along z with diameter = sx.
Part = tuple[str, str, tuple[float, float, float], tuple[float, float, float]]


@dataclass(frozen=True)
class ClassTemplate:
    size: tuple[float, float, float]  # default width (x), depth (y), height (z), m
    parts: tuple[Part, ...]
    fill: float  # silhouette area / bounding-box projection area, for occlusion estimates


CLASSES: dict[str, ClassTemplate] = {
    "desk": ClassTemplate(
        (1.4, 0.7, 0.75),
        (
            ("box", "wood", (0, 0, 0.97), (1, 1, 0.06)),
            ("box", "wood", (-0.48, 0, 0.47), (0.04, 0.95, 0.94)),
            ("box", "wood", (0.48, 0, 0.47), (0.04, 0.95, 0.94)),
            ("box", "wood", (0, 0.45, 0.6), (0.92, 0.04, 0.6)),
        ),
        0.55,
    ),
    "chair": ClassTemplate(
        (0.5, 0.5, 0.9),
        (
            ("box", "fabric", (0, 0, 0.52), (1, 1, 0.08)),
            ("box", "fabric", (0, 0.44, 0.78), (0.95, 0.12, 0.44)),
            ("cylinder", "metal", (0, 0, 0.26), (0.1, 0.1, 0.46)),
            ("cylinder", "metal", (0, 0, 0.03), (1.0, 1.0, 0.06)),
        ),
        0.5,
    ),
    "monitor": ClassTemplate(
        (0.55, 0.2, 0.45),
        (
            ("box", "screen", (0, 0, 0.64), (1, 0.15, 0.72)),
            ("box", "plastic", (0, 0.3, 0.2), (0.1, 0.15, 0.36)),
            ("box", "plastic", (0, 0.1, 0.03), (0.4, 0.9, 0.06)),
        ),
        0.8,
    ),
    "plant": ClassTemplate(
        (0.45, 0.45, 1.1),
        (
            ("cylinder", "ceramic", (0, 0, 0.16), (0.75, 0.75, 0.32)),
            ("cylinder", "foliage", (0, 0, 0.66), (1, 1, 0.68)),
        ),
        0.85,
    ),
    "cabinet": ClassTemplate((0.8, 0.45, 1.2), (("box", "wood", (0, 0, 0.5), (1, 1, 1)),), 1.0),
    "lamp": ClassTemplate(
        (0.35, 0.35, 1.6),
        (
            ("cylinder", "metal", (0, 0, 0.01), (0.8, 0.8, 0.02)),
            ("cylinder", "metal", (0, 0, 0.45), (0.08, 0.08, 0.9)),
            ("cylinder", "paper", (0, 0, 0.9), (1, 1, 0.2)),
        ),
        0.35,
    ),
    "box": ClassTemplate((0.4, 0.3, 0.3), (("box", "cardboard", (0, 0, 0.5), (1, 1, 1)),), 1.0),
    "bin": ClassTemplate((0.3, 0.3, 0.4), (("cylinder", "plastic", (0, 0, 0.5), (1, 1, 1)),), 0.9),
    "bookshelf": ClassTemplate((0.9, 0.35, 1.9), (("box", "books", (0, 0, 0.5), (1, 1, 1)),), 1.0),
    "whiteboard": ClassTemplate((1.5, 0.04, 1.0), (("box", "paper", (0, 0, 0.5), (1, 1, 1)),), 1.0),
    "sofa": ClassTemplate(
        (2.0, 0.9, 0.85),
        (
            ("box", "fabric", (0, -0.05, 0.25), (1, 0.9, 0.5)),
            ("box", "fabric", (0, 0.4, 0.7), (1, 0.2, 0.6)),
            ("box", "fabric", (-0.46, 0, 0.4), (0.08, 1, 0.8)),
            ("box", "fabric", (0.46, 0, 0.4), (0.08, 1, 0.8)),
        ),
        0.75,
    ),
    "table": ClassTemplate(
        (1.2, 0.8, 0.75),
        (
            ("box", "wood", (0, 0, 0.97), (1, 1, 0.06)),
            ("box", "wood", (-0.45, -0.43, 0.47), (0.05, 0.06, 0.94)),
            ("box", "wood", (0.45, -0.43, 0.47), (0.05, 0.06, 0.94)),
            ("box", "wood", (-0.45, 0.43, 0.47), (0.05, 0.06, 0.94)),
            ("box", "wood", (0.45, 0.43, 0.47), (0.05, 0.06, 0.94)),
        ),
        0.4,
    ),
    "tv": ClassTemplate((1.1, 0.08, 0.65), (("box", "screen", (0, 0, 0.5), (1, 1, 1)),), 1.0),
    "printer": ClassTemplate((0.5, 0.45, 0.35), (("box", "plastic", (0, 0, 0.5), (1, 1, 1)),), 1.0),
    "armchair": ClassTemplate(
        (0.85, 0.85, 0.9),
        (
            ("box", "fabric", (0, -0.05, 0.25), (1, 0.9, 0.5)),
            ("box", "fabric", (0, 0.4, 0.7), (1, 0.2, 0.6)),
        ),
        0.8,
    ),
    "pallet": ClassTemplate((1.2, 1.0, 0.15), (("box", "wood", (0, 0, 0.5), (1, 1, 1)),), 1.0),
    "barrel": ClassTemplate((0.6, 0.6, 0.9), (("cylinder", "metal", (0, 0, 0.5), (1, 1, 1)),), 0.9),
}


class ObjectSpec(StrictModel):
    class_name: str = Field(alias="class", description="object class, a key of CLASSES")
    position: tuple[float, float, float] = Field(
        description="bottom centre of the bounding box in the world (m); z = 0 stands on the floor"
    )
    yaw: float = Field(default=0.0, description="rotation about world z (deg)")
    size: tuple[float, float, float] | None = Field(
        default=None, description="bounding box width, depth, height (m); class default if unset"
    )

    @model_validator(mode="after")
    def _known_class(self) -> ObjectSpec:
        if self.class_name not in CLASSES:
            raise ValueError(f"unknown class {self.class_name!r} (known: {', '.join(CLASSES)})")
        if self.size is not None and min(self.size) <= 0:
            raise ValueError("size must be positive")
        return self


class FreeArea(StrictModel):
    """An ellipse on the floor kept clear of objects, where simulated paths fly."""

    center: tuple[float, float] = Field(description="ellipse centre x, y (m)")
    radii: tuple[float, float] = Field(description="semi-axes along x and y (m)")
    height: tuple[float, float] = Field(description="lowest and highest flight altitude (m)")


class RoomSpec(StrictModel):
    size: tuple[float, float, float] = Field(description="room extent x, y, z (m), from origin")
    wall_material: str = Field(default="wall", description="texture material of the walls")
    floor_material: str = Field(default="floor", description="texture material of the floor")


class BlockSpec(StrictModel):
    """A floor-to-ceiling block inside the room, in the wall's material: a pillar, or the
    corner cut out of an L-shaped room."""

    min: tuple[float, float] = Field(description="corner of smallest x and y (m)")
    max: tuple[float, float] = Field(description="corner of largest x and y (m)")

    @model_validator(mode="after")
    def _positive(self) -> BlockSpec:
        if not all(hi > lo for lo, hi in zip(self.min, self.max, strict=True)):
            raise ValueError("max must exceed min along x and y")
        return self


class LightSpec(StrictModel):
    direction: tuple[float, float, float] = Field(
        default=(0.3, -0.4, 0.87), description="towards the light, world frame (any length)"
    )
    ambient: float = Field(
        default=0.55, ge=0, le=1, description="shade of a surface edge-on to the light (-)"
    )
    brightness: float = Field(default=1.0, gt=0, le=2, description="scales every colour (-)")

    @model_validator(mode="after")
    def _direction(self) -> LightSpec:
        if not np.linalg.norm(self.direction) > 0:
            raise ValueError("direction must not be zero")
        return self


class WorldSpec(StrictModel):
    name: str = Field(description="world name")
    seed: int = Field(default=0, ge=0, description="seed of the world's textures")
    room: RoomSpec
    free_area: FreeArea
    blocks: list[BlockSpec] = Field(default_factory=list)
    light: LightSpec = LightSpec()
    objects: list[ObjectSpec] = Field(default_factory=list)


@dataclass(frozen=True)
class Primitive:
    """A shape placed in the world, with its texture and the object it belongs to."""

    shape: str  # "box" or "cylinder"
    T_world_local: np.ndarray  # (4, 4) centre and orientation
    size: np.ndarray  # (3,) full extents (cylinder: diameter, diameter, height), m
    material: str
    instance: int  # 0 for the room, object index + 1 otherwise
    texel: float  # m per texture pixel


@dataclass(frozen=True)
class WorldObject:
    instance: int
    class_name: str
    center: np.ndarray  # (3,) bounding-box centre in the world, m
    T_world_object: np.ndarray  # (4, 4) bottom centre and yaw
    size: np.ndarray  # (3,) bounding box extents, m
    fill: float


@dataclass(frozen=True)
class World:
    spec: WorldSpec
    objects: list[WorldObject]
    primitives: list[Primitive]

    @property
    def classes(self) -> list[str]:
        return sorted({o.class_name for o in self.objects})


def _yaw_pose(position: np.ndarray, yaw_rad: float) -> np.ndarray:
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    T[:3, 3] = position
    return T


def build_world(spec: WorldSpec) -> World:
    objects: list[WorldObject] = []
    prims: list[Primitive] = _room_primitives(spec.room) + _block_primitives(spec)
    for index, obj in enumerate(spec.objects):
        template = CLASSES[obj.class_name]
        size = np.array(obj.size if obj.size is not None else template.size, dtype=float)
        T_obj = _yaw_pose(np.array(obj.position, float), np.deg2rad(obj.yaw))
        center = (T_obj @ np.array([0.0, 0.0, size[2] / 2.0, 1.0]))[:3]
        instance = index + 1
        objects.append(WorldObject(instance, obj.class_name, center, T_obj, size, template.fill))
        for shape, material, c_frac, s_frac in template.parts:
            T_local = np.eye(4)
            T_local[:3, 3] = np.array(c_frac) * size
            prims.append(
                Primitive(
                    shape, T_obj @ T_local, np.array(s_frac) * size, material, instance, 0.003
                )
            )
    return World(spec, objects, prims)


def _room_primitives(room: RoomSpec) -> list[Primitive]:
    """Floor, ceiling and four walls as thin boxes just outside the room volume."""
    sx, sy, sz = room.size
    t = 0.1
    slabs = [
        ((sx / 2, sy / 2, -t / 2), (sx, sy, t), room.floor_material),
        ((sx / 2, sy / 2, sz + t / 2), (sx, sy, t), room.wall_material),
        ((-t / 2, sy / 2, sz / 2), (t, sy, sz), room.wall_material),
        ((sx + t / 2, sy / 2, sz / 2), (t, sy, sz), room.wall_material),
        ((sx / 2, -t / 2, sz / 2), (sx, t, sz), room.wall_material),
        ((sx / 2, sy + t / 2, sz / 2), (sx, t, sz), room.wall_material),
    ]
    return [
        Primitive("box", _yaw_pose(np.array(c), 0.0), np.array(s), m, 0, 0.006) for c, s, m in slabs
    ]


def _block_primitives(spec: WorldSpec) -> list[Primitive]:
    height, material = spec.room.size[2], spec.room.wall_material
    out = []
    for block in spec.blocks:
        lo, hi = np.array(block.min), np.array(block.max)
        centre = np.r_[(lo + hi) / 2.0, height / 2.0]
        size = np.r_[hi - lo, height]
        out.append(Primitive("box", _yaw_pose(centre, 0.0), size, material, 0, 0.006))
    return out


def load_world(name_or_path: str | Path) -> World:
    """A shipped world by name (``configs/worlds/NAME.yaml``) or a YAML file by path."""
    path = Path(name_or_path)
    if path.suffix not in (".yaml", ".yml"):
        path = config_path("worlds", f"{name_or_path}.yaml")
        if not path.is_file():
            known = ", ".join(shipped_names("worlds"))
            raise ConfigError(path, "-", f"no world named {name_or_path!r} (known: {known})")
    spec = load_yaml_model(WorldSpec, path)
    for i, obj in enumerate(spec.objects):
        x, y, z = obj.position
        if not (0 <= x <= spec.room.size[0] and 0 <= y <= spec.room.size[1] and z >= 0):
            raise ConfigError(path, f"objects.{i}.position", "outside the room")
    return build_world(spec)

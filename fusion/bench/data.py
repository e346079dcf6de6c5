"""The benchmark's simulated sequences: one mapping run and map per world, seeded flights.

Everything is made once under a work folder and reused by every section of the suite.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from fusion.config import load_config, load_simulation_config
from fusion.pipeline.mapping import map_sequence
from semantic.errors import SemfuseError
from semantic.sim.simulate import simulate

MAPPING_SECONDS = {
    "office": 60.0,
    "living_room": 50.0,
    "sparse_lab": 60.0,
    "construction_site": 40.0,
}
MAPPING_FPS = 10.0


@dataclass(frozen=True)
class WorldData:
    world: str
    map: Path | None  # None: the world could not be mapped (too few objects)
    map_error: str


def world_map(work: Path, world: str) -> WorldData:
    """Simulate the world's mapping run (seed 1, 10 Hz) and build its map, once."""
    smap = work / f"{world}_map.npz"
    if smap.is_file():
        return WorldData(world, smap, "")
    mapping = work / f"{world}_mapping"
    if not mapping.is_dir():
        sim = load_simulation_config(None, [f"simulation.camera.fps={MAPPING_FPS}"])
        simulate(world, mapping, "mapping", MAPPING_SECONDS[world], 1, sim, progress=False)
    try:
        map_sequence(mapping, smap, load_config(), progress=False)
    except SemfuseError as exc:  # a world too sparse to map is a result, not a crash
        return WorldData(world, None, str(exc))
    return WorldData(world, smap, "")


def flight(
    work: Path, world: str, seed: int, duration: float, kidnap_at: float | None = None
) -> Path:
    """A 30 Hz, 640x480 flight (with the aggressive segment at 40 %), made once."""
    name = f"{world}_flight_{seed}_{duration:g}s" + (f"_kidnap{kidnap_at:g}" if kidnap_at else "")
    folder = work / name
    if not (folder / "groundtruth.txt").is_file():
        overrides = [f"simulation.trajectory.kidnap_at={kidnap_at}"] if kidnap_at else []
        sim = load_simulation_config(None, overrides)
        simulate(world, folder, "flight", duration, seed, sim, progress=False)
    return folder

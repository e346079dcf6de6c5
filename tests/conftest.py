"""Shared fixtures: the real TUM RGB-D slices in ``../shared/data`` (skipped when absent), and
a small simulated office (mapping run, map, flight) made once per test session."""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import NamedTuple

import pytest

SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"

HALF = [
    "simulation.camera.width=320",
    "simulation.camera.height=240",
    "simulation.camera.fx=262.5",
    "simulation.camera.fy=262.5",
    # the detector's size limits scaled to the half-size image
    "simulation.detector.min_pixels=40",
    "simulation.detector.min_box_side=6",
]
# A 4 Hz mapping run sees each object in fewer frames than the 10 Hz default expects.
SPARSE_MAPPING = ["mapping.min_observations=4"]


def simulated(tmp: Path, world: str, kind: str, duration: float, fps: float, seed: int) -> Path:
    """A half-size simulated sequence of ``world`` in ``tmp``."""
    from fusion.config import load_simulation_config
    from semantic.sim.simulate import simulate

    sim = load_simulation_config(None, [*HALF, f"simulation.camera.fps={fps}"])
    folder = tmp / f"{world}_{kind}_{seed}"
    simulate(world, folder, kind, duration, seed, sim, progress=False)
    return folder


class Office(NamedTuple):
    mapping: Path
    flight: Path  # 8 s at 10 Hz, half-size images
    map: Path


@pytest.fixture(scope="session")
def office(tmp_path_factory) -> Office:
    """The office world: a 60 s mapping run at 4 Hz, its map, and an 8 s flight."""
    from fusion.config import load_config
    from fusion.pipeline.mapping import map_sequence

    tmp = tmp_path_factory.mktemp("office")
    mapping = simulated(tmp, "office", "mapping", 60.0, 4.0, seed=1)
    flight = simulated(tmp, "office", "flight", 8.0, 10.0, seed=2)
    smap_path = tmp / "office.npz"
    map_sequence(mapping, smap_path, load_config(None, SPARSE_MAPPING), progress=False)
    return Office(mapping, flight, smap_path)


def _slice(name: str) -> Path:
    folder = SHARED_DATA / name
    if not (folder / "rgb.txt").is_file():
        pytest.skip(f"real data slice {name!r} not found under {SHARED_DATA} (see its README)")
    return folder


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The folder of real sequence slices; skips the test when it is absent."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"real data folder {SHARED_DATA} not found (../shared/data beside the repo)")
    return SHARED_DATA


@pytest.fixture(scope="session")
def tum_desk(shared_data: Path) -> Path:
    """tum_fr1_desk_9: 9 frames of freiburg1_desk with the sequence's full ground truth."""
    return _slice("tum_fr1_desk_9")


@pytest.fixture(scope="session")
def tum_cabinet(shared_data: Path) -> Path:
    """tum_fr3_cabinet_kf: 58 JPEG keyframes of freiburg3_cabinet with detections."""
    return _slice("tum_fr3_cabinet_kf")


@pytest.fixture(scope="session")
def tum_rpy(shared_data: Path) -> Path:
    """tum_fr1_rpy_first_half: 361 frames of freiburg1_rpy with accelerometer and ground truth."""
    return _slice("tum_fr1_rpy_first_half")


@pytest.fixture
def desk_copy(tum_desk: Path, tmp_path: Path) -> Path:
    """A writable copy of tum_fr1_desk_9 (same folder name, so freiburg1 intrinsics apply)."""
    return Path(shutil.copytree(tum_desk, tmp_path / tum_desk.name))


@pytest.fixture
def cabinet_copy(tum_cabinet: Path, tmp_path: Path) -> Path:
    """A writable copy of tum_fr3_cabinet_kf."""
    return Path(shutil.copytree(tum_cabinet, tmp_path / tum_cabinet.name))

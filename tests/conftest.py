"""Shared fixtures: the real TUM RGB-D slices in ``../shared/data`` (skipped when absent)."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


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


@pytest.fixture
def desk_copy(tum_desk: Path, tmp_path: Path) -> Path:
    """A writable copy of tum_fr1_desk_9 (same folder name, so freiburg1 intrinsics apply)."""
    return Path(shutil.copytree(tum_desk, tmp_path / tum_desk.name))


@pytest.fixture
def cabinet_copy(tum_cabinet: Path, tmp_path: Path) -> Path:
    """A writable copy of tum_fr3_cabinet_kf."""
    return Path(shutil.copytree(tum_cabinet, tmp_path / tum_cabinet.name))

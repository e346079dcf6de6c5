"""The sequences a study is scored on: ``SEQ:MAP`` arguments, and one front-end pass of each."""

from __future__ import annotations

from pathlib import Path

from fusion.config import Config
from fusion.pipeline.replay import FrontendPass, frontend_pass
from semantic.errors import InputError, SemfuseError


def sequence_pairs(items: list[str], default_map: Path | None) -> list[tuple[Path, Path]]:
    """``SEQ:MAP`` arguments, or ``SEQ`` with ``default_map``, as (sequence, map) paths. An
    argument that is a folder is a sequence, whatever colons its name holds."""
    pairs = []
    for item in items:
        sequence, sep, map_path = item.rpartition(":")
        if sep and not Path(item).is_dir():
            pairs.append((Path(sequence), Path(map_path)))
        elif default_map is not None:
            pairs.append((Path(item), default_map))
        else:
            raise SemfuseError(f"{item}: give the map as SEQ:MAP or with --map")
    return pairs


def frontend_passes(
    sequences: list[tuple[Path, Path]], cfg: Config, progress: bool = False
) -> list[FrontendPass]:
    """The front-end pass of each (sequence, map); each sequence needs ground truth."""
    if not sequences:
        raise SemfuseError("tuning needs at least one sequence")
    passes = []
    for sequence, map_path in sequences:
        run = frontend_pass(sequence, map_path, cfg, progress)
        if run.groundtruth is None:
            raise InputError(sequence, "no ground truth: tuning scores estimates against it")
        passes.append(run)
    return passes

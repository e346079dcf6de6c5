"""Real data: the TUM fr3/cabinet keyframes (map from the even ones, localize the odd ones) and
FastestDet's detections on real TUM frames. Skipped with a note when ../shared is absent."""

from __future__ import annotations

from pathlib import Path

from fusion.config import load_config
from fusion.pipeline.localize import run_semantic
from fusion.pipeline.mapping import map_sequence
from semantic.detect import create_detector
from semantic.io import open_sequence

CABINET = "tum_fr3_cabinet_kf"
DESK = "tum_fr1_desk_9"


def _data_lines(path: Path) -> list[str]:
    return [ln for ln in path.read_text().splitlines() if ln.strip() and not ln.startswith("#")]


def split_keyframes(src: Path, work: Path) -> tuple[Path, Path]:
    """Two TUM folders of the even and odd keyframes of ``src`` (images linked, not copied)."""
    stamps = sorted(ln.split()[0] for ln in _data_lines(src / "rgb.txt"))
    folders = []
    for name, parity in (("freiburg3_even", 0), ("freiburg3_odd", 1)):
        folder = work / name
        folder.mkdir(parents=True, exist_ok=True)
        keep = set(stamps[parity::2])
        for f in ("rgb.txt", "depth.txt", "groundtruth.txt", "detections.txt"):
            if (src / f).is_file():
                rows = [ln for ln in _data_lines(src / f) if ln.split()[0] in keep]
                (folder / f).write_text("\n".join(rows) + "\n")
        for sub in ("rgb", "depth"):
            if not (folder / sub).exists():
                (folder / sub).symlink_to(src / sub)
        folders.append(folder)
    return folders[0], folders[1]


def cabinet(shared_data: Path, work: Path) -> dict:
    src = shared_data / CABINET
    if not (src / "rgb.txt").is_file():
        return {"skipped": f"{src} not found"}
    even, odd = split_keyframes(src, work / "cabinet")
    cfg = load_config(None, ["mapping.min_observations=3", "output.record=false"])
    smap = map_sequence(even, work / "cabinet.npz", cfg, progress=False)
    summary = run_semantic(odd, work / "cabinet.npz", cfg, work / "cabinet_results", progress=False)
    return {
        "landmarks": smap.classes.tolist(),
        "frames": summary.frames,
        "localized": summary.localized,
        "not_localized_reasons": summary.metrics["not_localized_reasons"],
        "note": "the slice shows one object per frame; the method needs three",
    }


def fastestdet_on_desk(shared_data: Path) -> dict:
    model = shared_data.parent / "models" / "fastestdet" / "FastestDet.onnx"
    src = shared_data / DESK
    if not model.is_file() or not (src / "rgb.txt").is_file():
        return {"skipped": f"{model} or {src} not found"}
    detector = create_detector("fastestdet", model, None, 0.5, 0.45, 50, 2)
    counts: dict[str, int] = {}
    frames = 0
    for frame in open_sequence(src):
        frames += 1
        for d in detector.detect(frame.color, frame.timestamp):
            counts[d.class_name] = counts.get(d.class_name, 0) + 1
    return {"frames": frames, "detections_by_class": dict(sorted(counts.items()))}


def real_section(shared_data: Path | None, work: Path) -> dict:
    if shared_data is None or not shared_data.is_dir():
        return {"skipped": "no ../shared/data beside the repository"}
    return {
        "cabinet": cabinet(shared_data, work),
        "fastestdet_desk": fastestdet_on_desk(shared_data),
    }

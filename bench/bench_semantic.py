"""Semantic front-end targets (issue 3), measured in one run; writes bench/semantic.json.

Office flight with default sensor noise (with and without descriptors), construction site,
the real TUM fr3/cabinet keyframes, front-end time per frame at 640x480 (detector excluded)
and the FastestDet detector's own time on real frames.
"""

from __future__ import annotations

import json
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from fusion.config import load_config
from fusion.pipeline.localize import run_semantic
from fusion.pipeline.mapping import map_sequence
from semantic import __version__
from semantic.detect import create_detector
from semantic.semantic_map import SemanticMap
from semantic.sim.evaluate import map_quality
from semantic.sim.simulate import simulate
from semantic.sim.world import load_world

OUT = Path(__file__).with_name("semantic.json")
SHARED = Path(__file__).resolve().parents[2] / "shared"


def simulated_world(work: Path, world: str, map_s: float, flight_s: float) -> tuple[Path, Path]:
    cfg = load_config(None, ["simulation.camera.fps=10"])
    mapping = work / f"{world}_mapping"
    simulate(world, mapping, "mapping", map_s, 1, cfg.simulation, progress=False)
    flight = work / f"{world}_flight"
    simulate(world, flight, "flight", flight_s, 2, load_config().simulation, progress=False)
    return mapping, flight


def localize(flight: Path, smap: Path, work: Path, overrides: list[str]) -> dict:
    summary = run_semantic(
        flight, smap, load_config(None, overrides), work / "results", progress=False
    )
    m = summary.metrics
    return {
        "semantic": m.get("semantic", {}),
        "timing_ms": m["timing_ms"],
        "not_localized_reasons": m["not_localized_reasons"],
    }


def fastestdet_ms() -> dict | None:
    model = SHARED / "models" / "fastestdet" / "FastestDet.onnx"
    images = sorted((SHARED / "data" / "tum_fr1_desk_9" / "rgb").glob("*.png"))
    if not model.is_file() or not images:
        return None
    det = create_detector("fastestdet", model, None, 0.5, 0.45)
    frames = [cv2.imread(str(p)) for p in images]
    det.detect(frames[0], 0.0)
    times = []
    for _ in range(5):
        for img in frames:
            start = time.perf_counter()
            det.detect(img, 0.0)
            times.append(time.perf_counter() - start)
    return {
        "median_ms": 1e3 * float(np.median(times)),
        "p95_ms": 1e3 * float(np.percentile(times, 95)),
    }


def cabinet(work: Path) -> dict | None:
    src = SHARED / "data" / "tum_fr3_cabinet_kf"
    if not src.is_dir():
        return None
    stamps = sorted(
        ln.split()[0]
        for ln in (src / "rgb.txt").read_text().splitlines()
        if ln and not ln.startswith("#")
    )
    folders = {}
    for name, parity in (("freiburg3_even", 0), ("freiburg3_odd", 1)):
        folder = work / name
        folder.mkdir()
        keep = set(stamps[parity::2])
        for f in ("rgb.txt", "depth.txt", "groundtruth.txt", "detections.txt"):
            rows = [
                ln
                for ln in (src / f).read_text().splitlines()
                if ln and not ln.startswith("#") and ln.split()[0] in keep
            ]
            (folder / f).write_text("\n".join(rows) + "\n")
        for sub in ("rgb", "depth"):
            (folder / sub).symlink_to(src / sub)
        folders[name] = folder
    cfg = load_config(None, ["mapping.min_observations=3"])
    smap = map_sequence(folders["freiburg3_even"], work / "cabinet.npz", cfg, progress=False)
    summary = run_semantic(
        folders["freiburg3_odd"], work / "cabinet.npz", cfg, work / "r", progress=False
    )
    return {
        "landmarks": smap.classes.tolist(),
        "frames": summary.frames,
        "localized": summary.localized,
        "not_localized_reasons": summary.metrics["not_localized_reasons"],
        "note": "the slice shows one object per frame; the method needs three",
    }


def main() -> None:
    quick = "--quick" in sys.argv
    work = Path(tempfile.mkdtemp(prefix="semfuse-bench-"))
    try:
        result: dict = {
            "machine": f"{platform.machine()}, {len(__import__('os').sched_getaffinity(0))} cpus",
            "semfuse": __version__,
            "commit": subprocess.run(
                ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True
            ).stdout.strip(),
        }
        mapping, flight = simulated_world(work, "office", 60.0, 10.0 if quick else 20.0)
        map_sequence(mapping, work / "office.npz", load_config(), progress=False)
        result["office_map"] = map_quality(
            SemanticMap.load(work / "office.npz"), load_world("office")
        )
        result["office"] = localize(flight, work / "office.npz", work, [])
        result["office_no_descriptors"] = localize(
            flight, work / "office.npz", work, ["frontend.matching.use_descriptors=false"]
        )
        site_map, site_flight = simulated_world(work, "construction_site", 40.0, 10.0)
        try:
            map_sequence(site_map, work / "site.npz", load_config(), progress=False)
            result["construction_site"] = localize(site_flight, work / "site.npz", work, [])
        except Exception as exc:  # an empty map is the expected outcome there
            result["construction_site"] = {"map": str(exc)}
        result["tum_fr3_cabinet"] = cabinet(work)
        result["fastestdet_640x480"] = fastestdet_ms()
        OUT.write_text(json.dumps(result, indent=2) + "\n")
        print(json.dumps(result, indent=2))
    finally:
        shutil.rmtree(work)


if __name__ == "__main__":
    main()

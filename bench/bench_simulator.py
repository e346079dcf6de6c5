"""Simulator throughput at 640x480: frames per second written to disk, end to end.

Writes bench/simulator.json. Run with `make bench` (or this script directly); figures are
medians over repeats measured in one run, on whatever machine runs it.
"""

from __future__ import annotations

import json
import platform
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from semantic import __version__
from semantic.sim.config import SimulationConfig
from semantic.sim.simulate import FrameSimulator, build_trajectory, calibration_for, simulate
from semantic.sim.world import load_world

OUT = Path(__file__).with_name("simulator.json")


def per_frame_ms(world: str, frames: int = 60) -> dict[str, float]:
    """Median time of each stage of one frame (render, sensor models, detections, encode)."""
    cfg = SimulationConfig()
    w = load_world(world)
    renderer = FrameSimulator(w, cfg, seed=0, n_threads=0)
    poses = build_trajectory(w, "flight", 20.0, cfg).pose(np.arange(frames) / 30.0)
    poses = poses @ calibration_for(cfg).T_body_camera
    renderer((0, poses[0]))  # warm-up (numba compile cache, first ray cast)
    times = []
    for i, T in enumerate(poses):
        start = time.perf_counter()
        renderer((i, T))
        times.append(time.perf_counter() - start)
    return {
        "median_ms": 1e3 * float(np.median(times)),
        "p95_ms": 1e3 * float(np.percentile(times, 95)),
    }


def end_to_end(world: str, duration: float, repeats: int) -> dict[str, float]:
    rates = []
    for _ in range(repeats):
        folder = Path(tempfile.mkdtemp()) / "seq"
        cfg = SimulationConfig()
        summary = simulate(world, folder, "flight", duration, seed=1, cfg=cfg, progress=False)
        rates.append(summary.frames_per_second)
        shutil.rmtree(folder.parent)
    return {
        "frames": summary.frames,
        "fps_median": float(np.median(rates)),
        "fps_min": float(np.min(rates)),
        "fps_max": float(np.max(rates)),
    }


def main() -> None:
    commit = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True
    ).stdout.strip()
    result = {
        "what": "semfuse simulate office flight, 640x480 @ 30 Hz, JPEG colour + PNG depth",
        "machine": f"{platform.processor() or platform.machine()}, {platform.node()}",
        "cpus": len(__import__("os").sched_getaffinity(0)),
        "semfuse": __version__,
        "commit": commit,
        "per_frame_inline": per_frame_ms("office"),
        "end_to_end_10s": end_to_end("office", 10.0, repeats=3),
        "target_fps": 15.0,
    }
    OUT.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()

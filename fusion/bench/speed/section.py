"""The whole "Speed and scaling" section: the machine's load, the office flight, each part
timed in turn and the goals judged."""

from __future__ import annotations

import os
import time
from dataclasses import asdict
from pathlib import Path

from fusion.bench.progress import Parts
from fusion.bench.speed.common import GOAL_MAP_SIZE, GOALS, SpeedSizes
from fusion.bench.speed.end_to_end import end_to_end
from fusion.bench.speed.matching import matching_scaling
from fusion.bench.speed.memory import peak_memory
from fusion.bench.speed.scaling import update_scaling
from fusion.bench.speed.stages import stage_timing
from fusion.config import load_config, load_simulation_config
from fusion.pipeline.mapping import map_sequence
from semantic.sim.simulate import simulate


def machine_load() -> dict:
    """Cores, load average and BLAS thread settings when the section starts: the cores are
    shared, and small matrix products slow down badly when BLAS threads contend for them."""
    keys = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
    return {
        "cores": os.cpu_count(),
        "load_average_1min": os.getloadavg()[0],
        "thread_env": {k: os.environ[k] for k in keys if k in os.environ},
        "load_average_after": {},  # 1-min load average after each sub-measurement
    }


def simulate_flight(work: Path, quick: bool) -> tuple[Path, Path]:
    """The office mapping run (10 Hz), its map and a 30 Hz 640x480 flight, made once."""
    smap, flight = work / "office_map.npz", work / "office_flight"
    if not smap.is_file():
        mapping = work / "office_mapping"
        sim = load_simulation_config(None, ["simulation.camera.fps=10"])
        simulate("office", mapping, "mapping", 60.0, 1, sim, progress=False)
        map_sequence(mapping, smap, load_config(), progress=False)
    if not (flight / "groundtruth.txt").is_file():
        duration = 10.0 if quick else 60.0
        simulate("office", flight, "flight", duration, 2, load_simulation_config(), progress=False)
    return flight, smap


def goals(section: dict) -> list[dict]:
    """Each goal of issue 5 with its target, the measured value and whether it is met."""
    runs = section["end_to_end"]["runs"]
    rows = [
        (
            "end to end, FastestDet run, frames/s",
            GOALS["fps_detector_run"],
            runs["detector_run"].get("fps"),
            True,
        ),
        (
            "end to end, detections replayed, frames/s",
            GOALS["fps_detector_replayed"],
            runs["replayed"].get("fps"),
            True,
        ),
    ]
    by_size = {e["landmarks"]: e for e in section["matching"]["entries"]}
    big = by_size.get(GOAL_MAP_SIZE)
    for case, label in (("no_prior", "no pose prior"), ("with_prior", "with pose prior")):
        value = big[case]["median_ms"] if big is not None else None
        rows.append(
            (
                f"matching at 100,000 landmarks, {label}, ms/frame",
                GOALS["match_ms_100k"],
                value,
                False,
            )
        )
    return [
        {
            "goal": goal,
            "target": target,
            "value": value,
            "met": None if value is None else (value >= target if at_least else value <= target),
        }
        for goal, target, value, at_least in rows
    ]


def speed_section(
    work: Path,
    quick: bool,
    shared_data: Path | None,
    progress: bool = False,
    flight: tuple[Path, Path] | None = None,
    *,
    sizes: SpeedSizes | None = None,
) -> dict:
    """The whole "Speed and scaling" section. ``flight`` is (sequence, map) of an office
    flight at 640x480, 30 Hz; simulated under ``work`` when None. ``sizes`` overrides the
    quick/full amounts (tests). ``progress``: a bar over the section's parts, on a terminal."""
    work = Path(work)
    work.mkdir(parents=True, exist_ok=True)
    sizes = sizes or SpeedSizes.for_mode(quick)
    sequence, map_path = flight if flight is not None else simulate_flight(work, quick)
    seconds: dict[str, float] = {}
    section: dict = {"quick": quick, "sizes": asdict(sizes), "machine": machine_load()}
    # memory first: a child's ru_maxrss starts from this process's peak at the spawn
    steps = (
        ("memory", lambda: peak_memory(sizes.memory_minutes)),
        (
            "stages",
            lambda: stage_timing(
                sequence, map_path, work / "stages", shared_data, sizes.detector_repeats
            ),
        ),
        ("end_to_end", lambda: end_to_end(sequence, map_path, work, shared_data)),
        ("matching", lambda: matching_scaling(sizes)),
        ("update_scaling", lambda: update_scaling(sizes.checkpoints, sizes.batch_budget_s)),
    )
    with Parts("speed", len(steps), progress) as parts:
        for name, step in steps:
            with parts.part(name):
                start = time.perf_counter()
                section[name] = step()
                seconds[name] = time.perf_counter() - start
            section["machine"]["load_average_after"][name] = os.getloadavg()[0]
    section["machine"]["load_average_end_1min"] = os.getloadavg()[0]
    section["goals"] = goals(section)
    section["seconds"] = seconds
    return section

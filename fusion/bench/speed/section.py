"""The whole "Speed and scaling" section: the machine's load, the office flight, each part
timed in turn and the goals judged."""

from __future__ import annotations

import os
import time
from pathlib import Path

from fusion.bench.progress import Parts
from fusion.bench.record import Failed, Record, Skipped
from fusion.bench.speed.common import GOAL_MAP_SIZE, GOALS, SpeedSizes
from fusion.bench.speed.end_to_end import EndToEnd, TimedRun, end_to_end
from fusion.bench.speed.matching import MatchingScaling, matching_scaling
from fusion.bench.speed.memory import PeakMemory, peak_memory
from fusion.bench.speed.scaling import UpdateScaling, update_scaling
from fusion.bench.speed.stages import StageTiming, stage_timing
from fusion.config import load_config, load_simulation_config
from fusion.pipeline.mapping import map_sequence
from semantic.sim.simulate import simulate


class MachineLoad(Record):
    """Cores, 1-minute load average and BLAS thread settings when the section starts, the
    load average after each part (by part) and at the end: the cores are shared, and small
    matrix products slow down badly when BLAS threads contend for them."""

    cores: int | None = None  # None: os.cpu_count() could not tell
    load_average_1min: float
    thread_env: dict[str, str]
    load_average_after: dict[str, float] = {}  # filled in as each part ends
    load_average_end_1min: float | None = None

    @classmethod
    def now(cls) -> MachineLoad:
        """The machine as the section starts."""
        keys = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
        return cls(
            cores=os.cpu_count(),
            load_average_1min=os.getloadavg()[0],
            thread_env={k: os.environ[k] for k in keys if k in os.environ},
        )


class Goal(Record):
    """A goal of issue 5: its target, the value measured (None: not measured) and whether it
    is met (None: not measured)."""

    goal: str
    target: float
    value: float | None = None
    met: bool | None = None


class SpeedSection(Record):
    """The "Speed and scaling" section: quick or full, the sizes measured, the machine's load,
    each part, the goals judged and each part's wall time (s, by part)."""

    quick: bool
    sizes: SpeedSizes
    machine: MachineLoad
    memory: PeakMemory
    stages: StageTiming
    end_to_end: EndToEnd
    matching: MatchingScaling
    update_scaling: UpdateScaling
    goals: list[Goal]
    seconds: dict[str, float]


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


def _fps(run: TimedRun | Failed | Skipped) -> float | None:
    """A run's frame rate; None if it was skipped or failed."""
    return run.fps if isinstance(run, TimedRun) else None


def goals(section: SpeedSection) -> list[Goal]:
    """Each goal of issue 5 with its target, the measured value and whether it is met."""
    runs = section.end_to_end.runs
    big = {e.landmarks: e for e in section.matching.entries}.get(GOAL_MAP_SIZE)
    rows = [
        (
            "end to end, FastestDet run, frames/s",
            GOALS["fps_detector_run"],
            _fps(runs.detector_run),
            True,
        ),
        (
            "end to end, detections replayed, frames/s",
            GOALS["fps_detector_replayed"],
            _fps(runs.replayed),
            True,
        ),
    ]
    for label, value in (
        ("no pose prior", big.no_prior.median_ms if big is not None else None),
        ("with pose prior", big.with_prior.median_ms if big is not None else None),
    ):
        rows.append(
            (
                f"matching at 100,000 landmarks, {label}, ms/frame",
                GOALS["match_ms_100k"],
                value,
                False,
            )
        )
    return [
        Goal(
            goal=goal,
            target=target,
            value=value,
            met=None if value is None else (value >= target if at_least else value <= target),
        )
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
) -> SpeedSection:
    """The whole "Speed and scaling" section. ``flight`` is (sequence, map) of an office
    flight at 640x480, 30 Hz; simulated under ``work`` when None. ``sizes`` overrides the
    quick/full amounts (tests). ``progress``: a bar over the section's parts, on a terminal."""
    work = Path(work)
    work.mkdir(parents=True, exist_ok=True)
    sizes = sizes or SpeedSizes.for_mode(quick)
    sequence, map_path = flight if flight is not None else simulate_flight(work, quick)
    seconds: dict[str, float] = {}
    machine = MachineLoad.now()
    measured: dict[str, Record] = {}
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
                measured[name] = step()
                seconds[name] = time.perf_counter() - start
            machine.load_average_after[name] = os.getloadavg()[0]
    machine.load_average_end_1min = os.getloadavg()[0]
    section = SpeedSection(
        quick=quick, sizes=sizes, machine=machine, **measured, goals=[], seconds=seconds
    )
    section.goals = goals(section)  # judged on the parts measured
    return section

"""The robustness study: generated worlds the code was never tuned on, under three depth-noise
models and two detector-noise levels, each world mapped once and flown once with the default
config, as ``semfuse map`` and ``semfuse run`` do. Worlds run one after the other, or as Ray
tasks (``semfuse bench --ray``); the records gather in one table.
"""

from __future__ import annotations

import shutil
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from pydantic import Field

from fusion.bench.live import run_scores
from fusion.bench.progress import Parts
from fusion.bench.record import Record
from fusion.config import load_config
from fusion.evaluation import pose_errors
from fusion.pipeline.localize import run_sequence
from fusion.pipeline.mapping import map_sequence
from fusion.pipeline.results import read_measurements
from semantic.errors import SemfuseError
from semantic.io import read_tum_trajectory
from semantic.sim.config import DEPTH_MODELS, DETECTOR_MODELS, SimulationConfig
from semantic.sim.generate import generate_world
from semantic.sim.renderer import Renderer
from semantic.sim.simulate import calibration_for, simulate
from semantic.sim.world import build_world

DEPTHS = ("kinect", "white", "tof")
DETECTORS = ("default", "poor")
WORLDS_PER_COMBINATION = 4
FLIGHT_S, QUICK_FLIGHT_S = 20.0, 10.0
MAPPING_FPS = 10.0
SURVEY_SPEED = 0.3  # m/s, the mapping path's (semantic.sim.trajectory.mapping_path)
WRONG_M, WRONG_DEG = 0.25, 10.0  # a fix this far off is wrong


class WorldsTargets(Record):
    """The issue's targets: the share of worlds with coverage and ATE (m) within these, the
    worst world's wrong fixes (a share), the first estimate (s) where two objects are in view
    at the start, the share of worlds with mean NEES in range."""

    good_share: float
    coverage_min: float
    ate_max_m: float
    wrong_max: float
    first_estimate_max_s: float
    nees_range: tuple[float, float]
    nees_share: float


TARGETS = WorldsTargets(
    good_share=0.9,
    coverage_min=0.9,
    ate_max_m=0.05,
    wrong_max=0.01,
    first_estimate_max_s=2.0,
    nees_range=(0.5, 6.0),
    nees_share=0.9,
)


class WorldRecord(Record):
    """One world's run: the world (its seed, density, objects and room absent where its Ray
    task was lost) and its figures, or the ``error`` it failed with instead of the figures.
    ``coverage``: the share of frames with a fused estimate; ``localized``: the front-end's
    share; ``ate_m``, ``ate_deg``: the fused RMSE against ground truth, no alignment;
    ``wrong_fixes``: the share of the front-end's full fixes that are wrong,
    ``wrong_accepted``: of those the estimator took; ``first_estimate_s``,
    ``first_correct_fix_s``: seconds from the first frame; ``nees``: mean position NEES,
    ``within_3sigma``: the share of frames inside 3 sigma; ``residual_rescale``: the factor
    the ICP residual model was scaled by online, if it was."""

    world: str
    seed: int | None = None
    density: float | None = None
    noise: str
    objects: int | None = None
    room_m: list[float] | None = None
    l_shaped: bool | None = None
    frames: int | None = None
    objects_at_start: int | None = None
    coverage: float | None = None
    localized: float | None = None
    ate_m: float | None = None
    ate_deg: float | None = None
    wrong_fixes: float | None = None
    wrong_accepted: float | None = None
    first_estimate_s: float | None = None
    first_correct_fix_s: float | None = None
    nees: float | None = None
    within_3sigma: float | None = None
    residual_rescale: float | None = None
    error: str | None = None


@dataclass(frozen=True)
class WorldCase:
    """One generated world and the sensors it is flown with."""

    seed: int
    density: float  # 0 sparse .. 1 dense (semantic.sim.generate)
    depth: str  # a DEPTH_MODELS key
    detector: str  # a DETECTOR_MODELS key

    @property
    def name(self) -> str:
        return f"world{self.seed:02d}_{self.depth}_{self.detector}"

    @property
    def noise(self) -> str:
        return f"{self.depth}/{self.detector}"

    def simulation(self, fps: float | None = None) -> SimulationConfig:
        base = SimulationConfig()
        camera = base.camera if fps is None else base.camera.model_copy(update={"fps": fps})
        return base.model_copy(
            update={
                "camera": camera,
                "depth": base.depth.model_copy(update=DEPTH_MODELS[self.depth]),
                "detector": base.detector.model_copy(update=DETECTOR_MODELS[self.detector]),
            }
        )


def cases(quick: bool) -> list[WorldCase]:
    """Every combination of depth and detector model in ``WORLDS_PER_COMBINATION`` worlds (one
    when quick), densities spread from sparse to dense; each world its own seed."""
    per = 1 if quick else WORLDS_PER_COMBINATION
    out = []
    for k, (depth, detector) in enumerate((d, m) for d in DEPTHS for m in DETECTORS):
        for j in range(per):
            seed = 1 + k * WORLDS_PER_COMBINATION + j
            density = (j + 0.5) / per if not quick else (k + 0.5) / 6.0
            out.append(WorldCase(seed, round(density, 3), depth, detector))
    return out


def survey_seconds(radii: Sequence[float]) -> float:
    """A mapping run of two loops round the flight area (the second at 0.55 of its size),
    at least a minute, at most two."""
    a, b = radii
    perimeter = np.pi * (3 * (a + b) - np.sqrt((3 * a + b) * (a + 3 * b)))  # Ramanujan
    return float(np.clip(1.55 * perimeter / SURVEY_SPEED + 6.0, 60.0, 120.0))


def run_case(case: WorldCase, work: Path, flight_s: float) -> WorldRecord:
    """The case's world generated, mapped and flown (each step kept under ``work`` and reused
    when done), and its record; a failure is recorded as the world's ``error``."""
    folder = work / case.name
    spec = generate_world(case.seed, case.density, case.name)
    world_file = folder / "world.yaml"
    text = yaml.safe_dump(spec.model_dump(mode="json", by_alias=True), sort_keys=False)
    if world_file.is_file() and world_file.read_text() != text:  # another generator made it
        shutil.rmtree(folder)
    folder.mkdir(parents=True, exist_ok=True)
    world_file.write_text(text)
    world = {
        "world": case.name,
        "seed": case.seed,
        "density": case.density,
        "noise": case.noise,
        "objects": len(spec.objects),
        "room_m": list(spec.room.size[:2]),
        "l_shaped": bool(spec.blocks),
    }
    try:
        mapping = _simulated(
            folder / "mapping",
            world_file,
            "mapping",
            survey_seconds(spec.free_area.radii),
            case.simulation(MAPPING_FPS),
        )
        flight = _simulated(folder / "flight", world_file, "flight", flight_s, case.simulation())
        smap = folder / "map.npz"
        if not smap.is_file():
            map_sequence(mapping, smap, load_config(), progress=False)
        cfg = load_config(None, ["output.record=false"])
        run = run_sequence(flight, smap, cfg, "fused", folder / "results", progress=False)
    except SemfuseError as exc:  # a world too sparse to map is a result, not a crash
        return WorldRecord(**world, error=str(exc))
    return WorldRecord(**world, **_figures(case, spec, flight, run))


def _simulated(folder: Path, world: Path, kind: str, seconds: float, sim: SimulationConfig) -> Path:
    done = folder / ".complete"
    if not done.is_file():
        if folder.exists():  # an earlier study stopped inside it
            shutil.rmtree(folder)
        seed = 1 if kind == "mapping" else 2
        simulate(world, folder, kind, seconds, seed, sim, progress=False)  # type: ignore[arg-type]
        done.touch()
    return folder


def _figures(case: WorldCase, spec, flight: Path, run) -> dict[str, Any]:
    """Coverage, ATE, NEES, first estimate and first correct fix, wrong fixes, objects in view
    at the start: the :class:`WorldRecord` fields of the run."""
    scores = run_scores(flight, run.folder)
    metrics = run.metrics
    frames = metrics.frames
    sem = metrics.semantic
    t_frames = np.loadtxt(flight / "rgb.txt", usecols=0, comments="#", ndmin=1)
    first_fix, wrong_accepted = _fix_figures(run.folder / "measurements.txt", flight, t_frames[0])
    rescale = metrics.residual_rescale
    with_estimate = metrics.fused.frames_with_estimate if metrics.fused else 0
    return {
        "frames": frames,
        "objects_at_start": _objects_in_view(spec, flight, case),
        "coverage": (with_estimate or 0) / frames if frames else 0.0,
        "localized": metrics.localized / frames if frames else 0.0,
        "ate_m": scores.ate_m,
        "ate_deg": scores.ate_deg,
        "wrong_fixes": sem.wrong_fix_fraction if sem and sem.wrong_fix_fraction is not None else 0,
        "wrong_accepted": wrong_accepted,
        "first_estimate_s": scores.init_s,
        "first_correct_fix_s": first_fix,
        "nees": scores.nees,
        "within_3sigma": scores.within_3sigma,
        "residual_rescale": rescale.factor if rescale is not None else None,
    }


def _fix_figures(measurements: Path, flight: Path, t0: float) -> tuple[float | None, float]:
    """Seconds from the first frame to the first full fix within the wrong-fix bounds, and the
    share of the fixes the estimator took that are wrong (those that hurt)."""
    fixes = read_measurements(measurements)
    truth = read_tum_trajectory(flight / "groundtruth.txt")
    if not len(fixes.t):
        return None, 0.0
    T_true, ok = truth.interpolate(fixes.t, 0.05)
    pos, rot = pose_errors(fixes.poses[ok], T_true[ok])
    full, accepted = fixes.full[ok], fixes.accepted[ok]
    correct = (pos <= WRONG_M) & (rot <= WRONG_DEG)
    good = np.flatnonzero(correct & full)
    first = float(fixes.t[ok][good[0]] - t0) if len(good) else None
    taken = full & accepted
    return first, float(np.mean(~correct[taken])) if taken.any() else 0.0


def _objects_in_view(spec, flight: Path, case: WorldCase) -> int:
    """Objects the first flight frame sees with at least the detector's minimum pixels."""
    sim = case.simulation()
    camera = calibration_for(sim).camera
    renderer = Renderer(build_world(spec), camera)
    T0 = read_tum_trajectory(flight / "groundtruth.txt").poses[0]
    ids, counts = np.unique(renderer.render(T0).instance, return_counts=True)
    return int(np.sum((ids > 0) & (counts >= sim.detector.min_pixels)))


class WorldsMet(Record):
    """Each of the targets, met or not."""

    coverage_and_ate: bool = Field(alias="coverage and ATE")
    wrong_fixes: bool = Field(alias="wrong fixes")
    first_estimate: bool = Field(alias="first estimate")
    nees: bool = Field(alias="NEES")


class WorldsSummary(Record):
    """The distribution over worlds: counts of worlds (all, failed, with two or more objects
    in view at the start and of those with a quick first estimate), shares of all worlds
    meeting the coverage and ATE and the NEES targets, the worst world's wrong fixes, the 10th,
    50th and 90th percentiles of each figure (absent: measured in no world), and the targets
    met."""

    worlds: int
    failed: int
    good_share: float
    nees_share: float
    worst_wrong_fixes: float | None = None
    seen_at_start: int
    quick_start: int
    coverage_q: list[float] | None = None
    ate_q: list[float] | None = None
    first_estimate_q: list[float] | None = None
    nees_q: list[float] | None = None
    met: WorldsMet


def _quantiles(values: Sequence[float | None]) -> list[float] | None:
    """The 10th, 50th and 90th percentile of the values measured (None: none was)."""
    measured = [v for v in values if v is not None]
    return np.percentile(measured, [10, 50, 90]).tolist() if measured else None


def summarise(records: list[WorldRecord]) -> WorldsSummary:
    """The distribution over worlds and the targets met."""
    t = TARGETS
    ok = [r for r in records if r.error is None]
    good = [
        r
        for r in ok
        if r.coverage >= t.coverage_min and r.ate_m is not None and r.ate_m <= t.ate_max_m
    ]
    lo, hi = t.nees_range
    nees_ok = [r for r in ok if r.nees is not None and lo <= r.nees <= hi]
    seen = [r for r in ok if r.objects_at_start >= 2]
    quick_start = [
        r
        for r in seen
        if r.first_estimate_s is not None and r.first_estimate_s <= t.first_estimate_max_s
    ]
    n = len(records)
    worst_wrong = max((r.wrong_fixes for r in ok), default=None)
    return WorldsSummary(
        worlds=n,
        failed=n - len(ok),
        good_share=len(good) / n if n else 0.0,
        nees_share=len(nees_ok) / n if n else 0.0,
        worst_wrong_fixes=worst_wrong,
        seen_at_start=len(seen),
        quick_start=len(quick_start),
        coverage_q=_quantiles([r.coverage for r in ok]),
        ate_q=_quantiles([r.ate_m for r in ok]),
        first_estimate_q=_quantiles([r.first_estimate_s for r in ok]),
        nees_q=_quantiles([r.nees for r in ok]),
        met=WorldsMet(
            coverage_and_ate=n > 0 and len(good) / n >= t.good_share,
            wrong_fixes=worst_wrong is not None and worst_wrong <= t.wrong_max and len(ok) == n,
            first_estimate=len(quick_start) == len(seen),
            nees=n > 0 and len(nees_ok) / n >= t.nees_share,
        ),
    )


CaseRunner = Callable[[WorldCase], WorldRecord]


def run_cases(
    todo: list[WorldCase],
    run: CaseRunner,
    ray_address: str | None = None,
    progress: bool = False,
) -> list[WorldRecord]:
    """``run`` of every case, in order: here one after the other, or as Ray tasks (one CPU
    each) on the cluster at ``ray_address`` ("auto": the one this machine belongs to,
    "local": a new one here), whose nodes must reach the same work folder. ``progress``: a
    bar over the cases (on a terminal), counting those done in order."""
    with Parts("worlds", len(todo), progress) as parts:
        if ray_address is None:
            records: list[WorldRecord] = []
            for case in todo:
                with parts.part(case.name):
                    records.append(run(case))
            return records
        return _ray_cases(todo, run, ray_address, parts)


def _ray_cases(
    todo: list[WorldCase], run: CaseRunner, ray_address: str, parts: Parts
) -> list[WorldRecord]:
    """The cases as Ray tasks at ``ray_address``, their records collected in order."""
    try:
        import ray
    except ImportError:
        raise SemfuseError("--ray needs Ray: pip install 'semfuse[ray]'") from None
    started = not ray.is_initialized()
    if started:
        try:
            ray.init(address=None if ray_address == "local" else ray_address)
        except ConnectionError as exc:
            raise SemfuseError(f"cannot connect to Ray at {ray_address!r}: {exc}") from None
    try:
        task = ray.remote(num_cpus=1)(run)
        refs = [task.remote(case) for case in todo]
        records: list[WorldRecord] = []
        for case, ref in zip(todo, refs, strict=True):
            with parts.part(case.name):
                try:
                    records.append(ray.get(ref))
                except Exception as exc:  # a lost worker fails its world, not the study
                    error = f"ray task failed: {str(exc).splitlines()[0]}"
                    records.append(WorldRecord(world=case.name, noise=case.noise, error=error))
        return records
    finally:
        if started:
            ray.shutdown()


class WorldsSection(Record):
    """Every world's record, in order, and their distribution; each world mapped at
    ``mapping_fps`` Hz and flown for ``flight_s`` seconds."""

    flight_s: float
    mapping_fps: float
    targets: WorldsTargets
    worlds: list[WorldRecord]
    summary: WorldsSummary


def worlds_section(
    work: Path, quick: bool, ray_address: str | None = None, progress: bool = False
) -> WorldsSection:
    """Every case run (locally, or as Ray tasks at ``ray_address``), one record each, and the
    distribution. ``progress``: a bar over the cases, on a terminal."""
    flight_s = QUICK_FLIGHT_S if quick else FLIGHT_S
    run = partial(run_case, work=work / "worlds", flight_s=flight_s)
    records = run_cases(cases(quick), run, ray_address, progress)
    return WorldsSection(
        flight_s=flight_s,
        mapping_fps=MAPPING_FPS,
        targets=TARGETS,
        worlds=records,
        summary=summarise(records),
    )

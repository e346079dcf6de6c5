"""The speed section measures what it says: every stage, one entry per map size, the three
estimators at every checkpoint, positive memory figures; tables and PNG plots. No timing
thresholds: these are structure and sanity checks on tiny sizes."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from fusion.bench.record import Skipped
from fusion.bench.speed import (
    GOALS,
    STAGES,
    SpeedSection,
    SpeedSizes,
    batch_series,
    frame_case,
    match_once,
    shared_paths,
    speed_markdown,
    speed_plots,
    speed_section,
    synthetic_building,
)
from fusion.bench.speed.common import FrameTimes
from fusion.bench.speed.end_to_end import TimedRun
from fusion.bench.speed.scaling import BatchSolve, SkippedSolve
from fusion.bench.speed.stages import DetectorTimes
from fusion.estimator.config import FusionConfig
from semantic.frontend.match import MatchConfig
from semantic.sim.synthetic import synthetic_run

SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
COMMITTED = Path(__file__).resolve().parents[1] / "bench" / "results.json"
TINY = SpeedSizes(
    map_sizes=(40, 90, 200),
    match_frames=4,
    descriptors_per_landmark=4,
    descriptors_per_object=8,
    checkpoints=(20, 40),
    batch_budget_s=5.0,
    memory_minutes=0.1,
    detector_repeats=1,
)
# Stages that run on every frame of the flight.
EVERY_FRAME = (
    "decode",
    "detector_replay",
    "frontend_total",
    "estimator_isam2",
    "estimator_ekf",
    "logging",
)


@pytest.fixture(scope="module")
def section(office, tmp_path_factory) -> SpeedSection:
    work = tmp_path_factory.mktemp("speed")
    shared = SHARED_DATA if SHARED_DATA.is_dir() else None
    return speed_section(work, True, shared, flight=(office.flight, office.map), sizes=TINY)


@pytest.mark.slow
def test_section_is_json_and_stamped(section: SpeedSection) -> None:
    dumped = section.dump()
    assert set(dumped) == set(SpeedSection.model_fields)
    back = json.loads(json.dumps(dumped))
    assert back["sizes"]["map_sizes"] == list(TINY.map_sizes)
    # results.json reads back into the same section, and renders the same
    again = SpeedSection.model_validate(back)
    assert again == section and again.sizes == TINY
    assert speed_markdown(again) == speed_markdown(section)
    assert section.machine.cores >= 1
    assert list(section.machine.load_average_after) == list(section.seconds)


@pytest.mark.slow
def test_stage_table_has_every_stage(section: SpeedSection) -> None:
    st = section.stages
    assert st.frames > 0 and st.image_size == (320, 240)
    assert list(st.stages)[: len(STAGES)] == list(STAGES)
    times = {k: f for k, f in st.stages.items() if isinstance(f, FrameTimes)}
    assert set(st.stages) - set(times) <= {"detector"}  # only the detector may be skipped
    for stage in EVERY_FRAME:
        assert times[stage].n == st.frames, stage
    for stage in ("lift", "graph", "match"):
        assert times[stage].n > 0, stage
    for stage, f in times.items():
        if f.n == 0:
            assert f.median_ms is None and f.max_ms is None, stage
            continue
        assert 0.0 <= f.median_ms <= f.p95_ms <= f.max_ms, stage
    # the front-end total is the sum of its stages, so never below any of them
    total = times["frontend_total"].max_ms
    assert all(times[s].max_ms <= total + 1e-9 for s in ("lift", "match"))


@pytest.mark.slow
def test_detector_timing_on_real_images(section: SpeedSection) -> None:
    det = section.stages.stages["detector"]
    if isinstance(det, Skipped):
        pytest.skip(det.skipped)
    assert isinstance(det, DetectorTimes)
    assert det.n == det.images * det.repeats
    assert det.input_size == (352, 352) and det.image_size == (640, 480)


@pytest.mark.slow
def test_end_to_end_runs(section: SpeedSection) -> None:
    e2e = section.end_to_end
    assert e2e.image_size == (320, 240)
    off, on = e2e.runs.replayed, e2e.runs.replayed_recorded
    for r in (off, on):
        assert isinstance(r, TimedRun)
        assert r.frames == e2e.frames and r.fps > 0
    assert not off.record and on.record
    run = e2e.runs.detector_run
    # no model: skipped; a run that fails is reported with its error rather than crashing
    assert not isinstance(run, TimedRun) or run.frames == e2e.frames


@pytest.mark.slow
def test_map_size_curve(section: SpeedSection) -> None:
    m = section.matching
    assert m.sizes == sorted(TINY.map_sizes)
    assert all(a < b for a, b in zip(m.sizes, m.sizes[1:], strict=False))
    assert [e.landmarks for e in m.entries] == m.sizes
    for e in m.entries:
        assert e.descriptors == e.landmarks * TINY.descriptors_per_landmark
        for f in (e.no_prior, e.with_prior):
            assert f.n == TINY.match_frames
            assert 0.0 < f.median_ms <= f.p95_ms
            assert 0.0 <= f.correct_fraction <= 1.0
    assert m.growth.no_prior.size_ratio == pytest.approx(200 / 40)
    assert m.growth.with_prior.loglog_slope is not None


@pytest.mark.parametrize("n", [30, 31, 250])
def test_synthetic_building_holds_that_many_landmarks(n: int) -> None:
    b = synthetic_building(n, descriptors_per_landmark=3, seed=1)
    smap = b.map
    assert len(smap) == n and smap.positions.shape == (n, 3)
    assert smap.descriptor_offsets[-1] == len(smap.descriptors) == 3 * n
    assert len(b.room_of) == n and b.room_of.max() + 1 == len(b.room_origins)
    # every landmark lies inside its own room
    local = smap.positions[:, :2] - b.room_origins[b.room_of]
    assert np.all(local >= 0) and np.all(local <= b.room_size[:2])


def test_matching_finds_the_true_landmarks() -> None:
    b = synthetic_building(120, descriptors_per_landmark=8, seed=2)
    case = frame_case(b, np.random.default_rng(3), n_objects=6, n_desc=16)
    for prior in (None, case.T_world_camera):
        seconds, pairs = match_once(b.map, case.graph, MatchConfig(), prior)
        assert seconds > 0 and len(pairs) >= 3
        assert np.all(case.landmarks[pairs[:, 0]] == pairs[:, 1])


@pytest.mark.slow
def test_update_scaling_has_three_estimators_at_checkpoints(section: SpeedSection) -> None:
    u = section.update_scaling
    assert u.checkpoints == list(TINY.checkpoints)
    assert u.frames >= 30 * TINY.checkpoints[-1] * u.keyframe_interval_s
    for series in (u.isam2, u.ekf, u.batch_lm):
        assert [r.keyframes for r in series] == u.checkpoints
    for r in [*u.isam2, *u.ekf]:
        assert r.n > r.at_keyframes.n > 0
        assert 0 < r.median_ms <= r.p95_ms <= r.max_ms
    for r in u.batch_lm:
        if isinstance(r, BatchSolve):
            assert r.solve_s > 0 and r.iterations >= 1
            # per keyframe: an IMU factor (but the first) and a fix prior, plus two priors
            assert r.factors == 2 * r.keyframes + 1


def test_batch_is_capped_by_its_budget() -> None:
    run = synthetic_run(3.0, seed=1, aggressive=False)
    out = batch_series(run, [5, 10, 20], FusionConfig(), budget_s=1e-9)
    assert isinstance(out[0], BatchSolve) and out[0].keyframes == 5
    assert all(isinstance(r, SkippedSolve) for r in out[1:])
    assert [r.keyframes for r in out] == [5, 10, 20]


@pytest.mark.slow
def test_memory_subprocess_returns_positive_numbers(section: SpeedSection) -> None:
    mem = section.memory
    half, full = mem.runs
    assert full.duration_s == pytest.approx(2 * half.duration_s)
    assert full.frames > half.frames > 0
    for r in mem.runs:
        assert r.maxrss_mb >= r.maxrss_before_run_mb >= r.maxrss_after_import_mb > 0
        assert r.tracemalloc_peak_mb > 0 and r.ru_maxrss_mb > 0
    assert mem.growth_mb_full_minus_half == full.maxrss_mb - half.maxrss_mb


@pytest.mark.slow
def test_goals_follow_the_measurements(section: SpeedSection) -> None:
    by_goal = {g.goal: g for g in section.goals}
    replayed = by_goal["end to end, detections replayed, frames/s"]
    assert replayed.value == section.end_to_end.runs.replayed.fps
    assert replayed.met == (replayed.value >= GOALS["fps_detector_replayed"])
    matching = [g for g in section.goals if g.goal.startswith("matching at 100,000")]
    assert len(matching) == 2 and all(g.value is None and g.met is None for g in matching)
    # a goal not measured is left out of results.json, not written as a zero
    assert all(set(g.dump()) == {"goal", "target"} for g in matching)


@pytest.mark.slow
def test_markdown_has_the_tables(section: SpeedSection) -> None:
    md = speed_markdown(section)
    assert md.startswith("## Speed and scaling")
    for head in (
        "| goal | target | measured | status |",
        "| stage | frames | median (ms) | p95 (ms) | mean (ms) | note |",
        "| detector | rerun recording |",
        "| landmarks | rooms |",
        "| keyframes | iSAM2 median (ms) |",
        "| run (min) | frames | peak RSS (MB) |",
    ):
        assert head in md
    assert "depth lifting" in md and "ICP" in md and "logging" in md
    assert "met" in md


@pytest.mark.slow
def test_plots_are_png_files(section: SpeedSection, tmp_path: Path) -> None:
    paths = speed_plots(section, tmp_path / "plots")
    assert len(paths) == 2
    for p in paths:
        assert p.is_file() and p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def _without_nulls(x: object) -> object:
    if isinstance(x, dict):
        return {k: _without_nulls(v) for k, v in x.items() if v is not None}
    if isinstance(x, list):
        return [_without_nulls(v) for v in x]
    return x


def test_the_committed_speed_section_reads_and_dumps_back() -> None:
    data = json.loads(COMMITTED.read_text(encoding="utf-8"))["speed"]
    section = SpeedSection.model_validate(data)
    assert section.dump() == _without_nulls(data)
    assert isinstance(section.stages.stages["detector"], DetectorTimes | Skipped)
    assert all(isinstance(r, BatchSolve | SkippedSolve) for r in section.update_scaling.batch_lm)


def test_shared_paths_accept_the_shared_folder_or_its_data_folder(tmp_path: Path) -> None:
    shared = tmp_path / "shared"
    (shared / "data" / "tum_fr1_desk_9" / "rgb").mkdir(parents=True)
    (shared / "models" / "fastestdet").mkdir(parents=True)
    (shared / "models" / "fastestdet" / "FastestDet.onnx").write_bytes(b"")
    expected = (
        shared / "data" / "tum_fr1_desk_9" / "rgb",
        shared / "models" / "fastestdet" / "FastestDet.onnx",
    )
    assert shared_paths(shared) == expected
    assert shared_paths(shared / "data") == expected
    assert shared_paths(None) == (None, None)
    assert shared_paths(tmp_path / "nowhere") == (None, None)

"""Worlds the code was not tuned on: a generated room with white per-pixel depth noise maps and
localizes with the default config; a flight whose depth is noisier than its calibration says
gets the residual model scaled online; and the robustness study's bookkeeping."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import HALF, SPARSE_MAPPING

from fusion.bench.worlds import (
    DEPTHS,
    DETECTORS,
    MAPPING_FPS,
    TARGETS,
    WorldCase,
    WorldRecord,
    WorldsSection,
    cases,
    run_cases,
    summarise,
)
from fusion.bench.worlds_report import worlds_markdown
from fusion.config import load_config, load_simulation_config
from fusion.pipeline.localize import run_semantic
from fusion.pipeline.mapping import map_sequence
from fusion.pipeline.results import read_measurements
from semantic.sim.config import DEPTH_MODELS
from semantic.sim.generate import generate_world
from semantic.sim.simulate import simulate


def _white(fps: float) -> list[str]:
    return [*HALF, f"simulation.camera.fps={fps}"] + [
        f"simulation.depth.{k}={v}" for k, v in DEPTH_MODELS["white"].items()
    ]


def test_a_generated_world_with_white_depth_noise_maps_and_localizes(tmp_path: Path):
    """White noise averages away in the block vertices, so the mapping views agree far better
    than the sensor model says; the model's floor and held-out fit keep the flight's correct
    alignments inside it."""
    world = tmp_path / "world.yaml"
    world.write_text(yaml.safe_dump(generate_world(3, 0.7).model_dump(mode="json", by_alias=True)))
    simulate(
        world,
        tmp_path / "mapping",
        "mapping",
        40.0,
        1,
        load_simulation_config(None, _white(4)),
        False,
    )
    simulate(
        world,
        tmp_path / "flight",
        "flight",
        6.0,
        2,
        load_simulation_config(None, _white(10)),
        False,
    )
    cfg = load_config(None, SPARSE_MAPPING)
    smap = map_sequence(tmp_path / "mapping", tmp_path / "map.npz", cfg, progress=False)
    fit = smap.info["residual_fit"]
    assert fit["held_out"] and fit["pairs"] > 1000, fit
    run = run_semantic(
        tmp_path / "flight", tmp_path / "map.npz", load_config(), tmp_path / "r", False
    )
    sem = run.metrics.semantic
    assert sem.localized_fraction >= 0.5, run.metrics.not_localized_reasons
    # ICP may miss the map where the flight sees what mapping did not (fitness), but the
    # residuals of an alignment that fits must not reject it
    reasons = [
        str(r).replace("_", " ") for r in read_measurements(run.folder / "measurements.txt").reason
    ]
    for_residuals = [r for r in reasons if r.startswith("ICP rejected: residuals")]
    assert len(for_residuals) <= 0.05 * sem.frames, for_residuals
    assert sem.wrong_fixes == 0 and sem.position_median_m < 0.03, sem
    assert run.metrics.residual_rescale is None  # the map's model held


@pytest.mark.slow
def test_a_flight_noisier_than_its_calibration_rescales_the_model_online(office, tmp_path: Path):
    """The office flight's depth three times as noisy as its calibration.yaml states: ICP's
    correct alignments leave residuals about twice the map's model, so without the
    online scale ICP rejects most frames; with it, the model is scaled once, the run says so,
    and the fixes stay correct but for the rare one a wider model lets through."""
    noisy = [
        *HALF,
        "simulation.camera.fps=10",
        f"simulation.depth.sigma_base={3 * 0.002}",
        f"simulation.depth.sigma_quadratic={3 * 0.003}",
    ]
    flight = tmp_path / "noisy_flight"
    simulate("office", flight, "flight", 8.0, 2, load_simulation_config(None, noisy), False)
    calibration = yaml.safe_load((flight / "calibration.yaml").read_text())
    calibration["depth_noise"] = {"base": 0.002, "quadratic": 0.003}  # what the map was made with
    (flight / "calibration.yaml").write_text(yaml.safe_dump(calibration))
    off = load_config(None, ["frontend.icp.online_scale.enabled=false"])
    without = run_semantic(flight, office.map, off, tmp_path / "off", False).metrics
    run = run_semantic(flight, office.map, load_config(), tmp_path / "on", False)
    with_ = run.metrics
    assert without.residual_rescale is None
    assert with_.residual_rescale is not None and 1.8 < with_.residual_rescale.factor < 5.0
    rejected = (without.not_localized_reasons, with_.not_localized_reasons)
    assert with_.localized >= without.localized + 0.1 * with_.frames, rejected
    assert 2 * rejected[1]["ICP rejected"] <= rejected[0]["ICP rejected"], rejected
    # A wider model accepts a little more: the aggressive turn's one bad match (the fused gate's
    # to reject) passes ICP's residual test that the map's model failed it on.
    assert with_.semantic.wrong_fix_fraction <= 0.02
    saved = (run.folder / "metrics.json").read_text()
    assert '"residual_rescale"' in saved


def test_the_study_covers_every_noise_combination_in_four_worlds():
    full = cases(quick=False)
    combos = {(c.depth, c.detector) for c in full}
    assert combos == {(d, m) for d in DEPTHS for m in DETECTORS} and len(full) == 24
    assert len({c.seed for c in full}) == 24  # every world its own
    for depth, detector in combos:
        densities = sorted(c.density for c in full if (c.depth, c.detector) == (depth, detector))
        assert densities[0] < 0.2 and densities[-1] > 0.8  # sparse to dense
    assert len(cases(quick=True)) == 6
    sim = WorldCase(1, 0.5, "tof", "poor").simulation(10.0)
    assert sim.depth.flying_pixels > 0 and sim.detector.false_positive_rate > 0.1
    assert sim.camera.fps == 10.0


def _record(name: str, **figures) -> WorldRecord:
    base = {
        "world": name,
        "noise": "white/default",
        "objects": 12,
        "room_m": [8.0, 6.0],
        "l_shaped": False,
        "objects_at_start": 3,
        "coverage": 0.97,
        "localized": 0.6,
        "ate_m": 0.02,
        "ate_deg": 0.3,
        "wrong_fixes": 0.0,
        "first_estimate_s": 0.4,
        "first_correct_fix_s": 0.3,
        "nees": 1.2,
        "within_3sigma": 0.99,
        "residual_rescale": None,
        "wrong_accepted": 0.0,
    }
    return WorldRecord(**(base | figures))


def test_the_summary_counts_worlds_against_the_targets():
    records = [_record(f"w{k}") for k in range(8)]
    records += [_record("far", ate_m=0.2), _record("late", first_estimate_s=5.0)]
    s = summarise(records)
    assert s.good_share == pytest.approx(0.9) and s.met.coverage_and_ate
    assert s.quick_start == 9 and not s.met.first_estimate
    # a late start with nothing in view is no miss
    records[-1].objects_at_start = 1
    assert summarise(records).met.first_estimate
    records.append(WorldRecord(world="broken", noise="tof/poor", error="no landmark"))
    s = summarise(records)
    assert s.failed == 1 and not s.met.wrong_fixes
    assert s.good_share == pytest.approx(9 / 11)
    section = WorldsSection(
        flight_s=20.0, mapping_fps=MAPPING_FPS, targets=TARGETS, worlds=records, summary=s
    )
    md = "\n".join(worlds_markdown(section))
    assert "| far | white/default |" in md and "failed: no landmark" in md
    assert md.count("**no**") == 2 and np.isfinite(s.ate_q).all()
    # results.json keeps the targets' names as keys, the NEES range a list
    saved = section.dump()
    assert saved["summary"]["met"] == {
        "coverage and ATE": False,
        "wrong fixes": False,
        "first estimate": True,
        "NEES": True,
    }
    assert saved["targets"]["nees_range"] == [0.5, 6.0]
    assert "error" not in saved["worlds"][0] and "residual_rescale" not in saved["worlds"][0]
    assert WorldsSection.model_validate(saved) == section


class _Traced(WorldRecord):
    """A world's record with the process that made it."""

    pid: int


def _fake_case(case: WorldCase) -> WorldRecord:
    """A stand-in for a world's run: the bookkeeping of the runner, not the simulation."""
    if case.seed == 3:
        raise RuntimeError("a node went away\nwith details")
    return _Traced(world=case.name, noise=case.noise, pid=os.getpid())


@pytest.mark.slow
def test_worlds_run_here_or_as_ray_tasks_in_order_and_a_failed_task_fails_its_world():
    todo = [WorldCase(s, 0.5, "white", "default") for s in (1, 2, 3, 4)]
    with pytest.raises(RuntimeError):
        run_cases(todo, _fake_case)  # here, an error is the caller's
    local = run_cases(todo[:2], _fake_case)
    assert [r.world for r in local] == [c.name for c in todo[:2]]
    ray = pytest.importorskip("ray", reason="ray is not installed (pip install semfuse[ray])")
    # the workers import this module to run its stand-in
    tests = {"PYTHONPATH": str(Path(__file__).parent)}
    ray.init(num_cpus=2, include_dashboard=False, runtime_env={"env_vars": tests})
    try:
        records = run_cases(todo, _fake_case, ray_address="auto")
        assert ray.is_initialized()  # a connection made by the caller is left open
    finally:
        ray.shutdown()
    assert [r.world for r in records] == [c.name for c in todo]
    error = records[2].error
    assert error is not None and error.startswith("ray task failed") and "\n" not in error
    traced = [r for r in records if isinstance(r, _Traced)]
    assert len(traced) == 3 and all(r.pid != os.getpid() for r in traced)

"""The benchmark suite measures what it says: its aggregation, scenario timings, detector
noise and report are checked here on small inputs (its figures are not asserted)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from fusion.bench import report
from fusion.bench.accuracy import (
    kidnap_recovery,
    semantic_scores,
    window_errors,
)
from fusion.bench.live import SiteLive, run_scores
from fusion.bench.real import split_by_turn_rate, turn_rates
from fusion.bench.real_figures import Cabinet, RealSection, RpySplit, TurnSplits
from fusion.bench.real_report import real_markdown
from fusion.bench.scores import EstimatorSummary, LiveScores, RunScores, Spread, summarise
from fusion.bench.suite import BenchResults, markdown, run_bench
from fusion.config import load_config
from fusion.estimator.base import Estimate, Status
from fusion.pipeline.frame_step import FrameStep
from fusion.pipeline.metrics import RunMetrics
from fusion.pipeline.replay import Replay, frontend_pass
from fusion.pipeline.switches import FalseFixes
from semantic.detect import NoisyDetector
from semantic.frontend.measurement import FrameInput, NotLocalized
from semantic.frontend.step import FrontendOutput
from semantic.io import Trajectory
from semantic.types import Detection


def _replay_at(t: np.ndarray, x: np.ndarray) -> Replay:
    poses = np.tile(np.eye(4), (len(t), 1, 1))
    poses[:, 0, 3] = x
    steps = []
    for k, (ti, T) in enumerate(zip(t, poses, strict=True)):
        sensors = FrameInput(ti, None, None, None, None)
        output = FrontendOutput([], NotLocalized(ti, "no objects", 0), None, 0.0)
        estimate = Estimate(ti, Status.FUSED, T, np.eye(6), None, None, 0.0)
        steps.append(FrameStep(k, None, output, sensors, sensors, estimate))
    metrics = RunMetrics(frames=len(t), localized=0, timing_ms={}, not_localized_reasons={})
    return Replay(steps, metrics, [], None)


def test_summary_is_median_and_range_over_seeds():
    runs = [
        {"ekf": RunScores(ate_m=a, recall={"0.1": r}, with_estimate=1.0)}
        for a, r in ((0.01, 0.9), (0.03, 0.7), (0.02, 0.8))
    ]
    s = summarise(runs)["ekf"]
    assert s.ate_m == Spread(median=0.02, min=0.01, max=0.03, n=3)
    assert s.recall_10cm is not None and s.recall_10cm.median == pytest.approx(0.8)
    assert s.rpe_m is None and "rpe_m" not in s.dump()  # absent figures left out, not zero
    assert s.dump()["recall_0.1"]["n"] == 3  # results.json keeps its keys


def test_kidnap_recovery_is_the_time_the_error_stays_low():
    t = np.arange(0.0, 10.0, 0.1)
    truth = Trajectory(t, np.tile(np.eye(4), (len(t), 1, 1)))
    x = np.where((t >= 5.0) & (t < 6.5), 2.0, 0.0)  # wrong from the kidnap until 6.5 s
    assert kidnap_recovery(_replay_at(t, x), truth, 5.0) == pytest.approx(1.4, abs=1e-9)
    never = np.where(t >= 5.0, 2.0, 0.0)
    assert kidnap_recovery(_replay_at(t, never), truth, 5.0) is None
    inside = window_errors(_replay_at(t, np.where(t < 3, 0.1, 0.0)), truth, 0.0, 2.95)
    assert inside.ate_m == pytest.approx(0.1)


def test_noisy_detector_rates():
    class Fixed:
        class_names = ["chair", "tv"]

        def detect(self, color, timestamp):
            return [Detection("chair", 0.9, np.array([100.0, 100.0, 200.0, 300.0]))] * 10

    noisy = NoisyDetector(Fixed(), (640, 480), 0.3, 2.0, 0.05, seed=1)
    kept, spurious, shifts = 0, 0, []
    for k in range(300):
        boxes = noisy.detect(np.zeros((480, 640, 3), np.uint8), float(k))
        near = [d for d in boxes if abs(d.box[0] - 100) < 40 and abs(d.box[3] - 300) < 60]
        kept += len(near)
        spurious += len(boxes) - len(near)
        shifts += [(d.box[0] - 100) / 100 for d in near]
        assert all(
            0 <= d.box[0] <= d.box[2] <= 640 and 0 <= d.box[1] <= d.box[3] <= 480 for d in boxes
        )
    assert kept / 3000 == pytest.approx(0.7, abs=0.03)
    assert spurious / 300 == pytest.approx(2.0, abs=0.3)
    assert np.std(shifts) == pytest.approx(0.05, abs=0.01)


@pytest.mark.slow
def test_semantic_scores_with_false_fixes(office):
    fp = frontend_pass(office.flight, office.map, load_config())
    clean = semantic_scores(fp)
    dirty = semantic_scores(fp, FalseFixes(rate=0.5, seed=2))
    assert clean.ate_m is not None and dirty.ate_m is not None
    assert clean.ate_m < 0.05
    assert dirty.ate_m > 5 * clean.ate_m  # injected offsets are 0.5 to 3 m
    assert dirty.localized == clean.localized  # same frames, only poses replaced


@pytest.mark.slow
def test_real_data_section_meets_the_targets(shared_data: Path, tmp_path: Path):
    """The bench's real section end to end: fr1/rpy mapped from its first 60 % with FastestDet
    run on the frames, localized over the rest by the front-end, iSAM2 and the EKF. Accuracy
    is asserted against the issue's targets with some margin; the frame rate is the bench's
    to report (CI machines are shared)."""
    out = tmp_path / "bench"
    results = run_bench(
        out, quick=True, shared_data=shared_data, sections=("real",), progress=lambda s: None
    )
    saved = json.loads((out / "results.json").read_text())
    real = RealSection.model_validate(saved["real"])
    assert real == results.real  # results.json is the section's dump, read back the same
    assert isinstance(real.cabinet, Cabinet) and real.cabinet.frames > 0
    assert saved["stamp"]["versions"]["gtsam"] and saved["stamp"]["commit"]
    md = (out / "results.md").read_text()
    assert "## Real data" in md and "fr1/rpy" in md and "fr3/cabinet" in md
    assert saved["stamp"]["machine"] in md and md == markdown(BenchResults.model_validate(saved))

    rpy = real.rpy
    assert isinstance(rpy, RpySplit)
    fe, isam2, ekf = rpy.frontend, rpy.isam2, rpy.ekf
    assert fe.frames > 100 and rpy.landmarks >= 10
    assert fe.localized >= 0.7 and fe.wrong is not None and fe.wrong <= 0.02
    assert fe.median_m is not None and fe.median_m <= 0.035
    assert fe.median_deg is not None and fe.median_deg <= 2.5
    for fused in (isam2, ekf):
        assert fused.estimate_after_init and fused.coverage >= 0.9
        assert fused.within(0.03, 1.5)  # 1.76 / 0.73 (iSAM2), 1.78 / 0.64 (EKF)
    assert fe.rmse_m is not None and isam2.ate_m is not None
    # Fusion removes the front-end's outliers. Since the rolling-shutter de-skew and the
    # image latency the front-end has none here (no wrong fix, 1.78 cm), and the online
    # estimate, which also covers the frames the front-end does not localize, is about as
    # good (1.76 cm); the smoothed one must beat it (1.44 cm).
    assert isam2.ate_m < 1.1 * fe.rmse_m
    assert isam2.smoothed_ate_m is not None and isam2.smoothed_ate_m < fe.rmse_m
    assert all((r.frames_per_second or 0.0) > 0 for r in (fe, isam2, ekf))
    # --quick runs each once; the full bench reports the median of REPEATS runs in turn.
    assert all(r.frames_per_second_runs == [r.frames_per_second] for r in (fe, isam2, ekf))
    assert "the median over 1 runs" in md
    # the runs are the default ones, recording on, and the recording's size is reported
    sizes = rpy.recording_mb_per_10_min
    assert sizes is not None and set(sizes) == {"frontend", "isam2", "ekf"}
    assert all(0 < v < 1000 for v in sizes.values())
    assert "MB per 10 minutes of sequence" in md


def test_each_section_says_when_it_starts_and_how_long_it_took(tmp_path: Path):
    """A line per section as it starts (which of how many) and one with its measured wall
    time as it ends; the real section without real data is skipped at once."""
    lines: list[str] = []
    results = run_bench(
        tmp_path / "bench", quick=True, shared_data=None, sections=("real",), progress=lines.append
    )
    took = results.seconds["real"]
    assert lines == ["bench: real (1/1) ...", f"bench: real took {took:.0f} s"]
    assert results.real == RealSection(skipped="no ../shared/data beside the repository")
    saved = json.loads((tmp_path / "bench" / "results.json").read_text())
    assert saved["real"] == {"skipped": "no ../shared/data beside the repository"}


def test_sweep_plot_and_tables(tmp_path: Path):
    fields = EstimatorSummary(ate_m=Spread(median=0.01, min=0.01, max=0.02, n=2))
    sweep = {f"{r:g}": {"ekf": fields, "isam2": fields} for r in (0.0, 0.5)}
    png = report.sweep_plot(sweep, tmp_path / "sweep.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    table = report.sweep_table(sweep, "false fixes")
    assert table[2].startswith("| 0 | 1.00 [1.00-2.00] | 1.00 [1.00-2.00]")


def test_live_run_scores_read_a_result_folder(tmp_path: Path):
    """ATE, first-estimate delay, NEES, 3-sigma share and the sampled error and sigma, from a
    flight's rgb.txt and ground truth and a run's estimates.txt."""
    flight, run = tmp_path / "flight", tmp_path / "run"
    flight.mkdir()
    run.mkdir()
    t = 100.0 + np.arange(60) / 30.0
    (flight / "rgb.txt").write_text("".join(f"{ti:.6f} rgb/{k}.png\n" for k, ti in enumerate(t)))
    (flight / "groundtruth.txt").write_text("".join(f"{ti:.6f} 0 0 1 0 0 0 1\n" for ti in t))
    cov = np.diag([1e-4] * 3 + [0.1**2] * 3).ravel()  # 10 cm per axis
    lines = [
        f"{ti:.6f} fused {0.1 * (k % 2):.3f} 0 1 0 0 0 1 " + " ".join(f"{c:g}" for c in cov)
        for k, ti in enumerate(t[15:])  # the first estimate half a second in
    ]
    (run / "estimates.txt").write_text("# t status pose cov\n" + "\n".join(lines) + "\n")
    s = run_scores(flight, run)
    assert s.init_s == pytest.approx(0.5)
    assert s.with_estimate == 1.0
    off = 22 / 45  # 10 cm, one sigma, on every other of the 45 estimates
    assert s.ate_m == pytest.approx(0.1 * np.sqrt(off), rel=1e-3)
    assert s.nees == pytest.approx(off, rel=1e-3)
    assert s.within_3sigma == 1.0
    assert [round(x[0], 3) for x in s.samples] == [0.5, 1.5]  # once a second
    assert s.samples[0][1] == "fused" and s.samples[0][3] == pytest.approx(np.sqrt(0.03))


def test_site_table_checks_the_targets():
    """The construction site's table says per estimator, and for the runs with the wider
    map-tracking gate, whether ATE, NEES and the 3-sigma share meet the targets."""
    good = LiveScores(localized_frames=0, ate_m=0.09, nees=1.4, within_3sigma=1.0, samples=[])
    far = good.updated(ate_m=1.56)
    tracking = good.updated(nees=9.0, partial_frames=7)
    site = SiteLive(isam2=good, ekf=far, isam2_tracking=tracking, tracking_sigma_m=0.15)
    md = "\n".join(report.site_markdown(site))
    assert "| iSAM2 (online) | 0.09 | 1.40 | 100 % | 0 (0) | met |" in md
    assert "| EKF | 1.56 | 1.40 | 100 % | 0 (0) | not met |" in md
    assert (
        "| iSAM2 (online), tracking from 15 cm std | 0.09 | 9.00 | 100 % | 0 (7) | not met |" in md
    )
    assert "ATE at most 20 cm" in md


def _without_nulls(x):
    if isinstance(x, dict):
        return {k: _without_nulls(v) for k, v in x.items() if v is not None}
    return [_without_nulls(v) for v in x] if isinstance(x, list) else x


def test_the_committed_results_json_reads_back_as_the_bench_results_model():
    """results.json is a dump of BenchResults: read and dumped again, the committed one is
    the same, and an older one that wrote absent figures as null reads too (they are left
    out now)."""
    bench = Path(__file__).resolve().parents[1] / "bench"
    results = json.loads((bench / "results.json").read_text(encoding="utf-8"))
    assert BenchResults.model_validate(results).dump() == results
    older = json.loads(json.dumps(results))
    older["accuracy"]["worlds"]["office"]["per_seed"][0]["semantic"]["rpe_m"] = None
    assert BenchResults.model_validate(older).dump() == _without_nulls(older)


def test_the_committed_results_md_is_what_results_json_renders_to():
    """bench/results.md is never edited by hand: it is the report of bench/results.json."""
    bench = Path(__file__).resolve().parents[1] / "bench"
    results = BenchResults.model_validate_json((bench / "results.json").read_bytes())
    assert (bench / "results.md").read_text(encoding="utf-8") == markdown(results)


def test_the_real_section_reads_back_from_results_json_old_and_new():
    """results.json's real section is a dump of RealSection: the committed one reads back to
    the same JSON, its targets judged from the figures; an older one (a two-term residual
    model, no recording sizes, no turn splits) still reads and renders."""
    bench = Path(__file__).resolve().parents[1] / "bench"
    saved = json.loads((bench / "results.json").read_text(encoding="utf-8"))["real"]
    real = RealSection.model_validate(saved)
    assert real.dump() == saved
    assert isinstance(real.rpy, RpySplit) and isinstance(real.turns, TurnSplits)
    assert real.rpy.targets_met["iSAM2 better than the EKF"] == (
        saved["rpy"]["isam2"]["ate_m"] < saved["rpy"]["ekf"]["ate_m"]
    )
    wrong = saved["turns"]["slow"]["frontend"]["wrong_of_fixes"]
    limit = saved["turns"]["targets"]["slow_frontend_wrong_max"]
    assert real.turns.targets_met["map of fast views: front-end wrong fixes"] == (wrong <= limit)

    older = json.loads(json.dumps(saved))
    del older["turns"], older["rpy"]["recording_mb_per_10_min"]
    older["rpy"]["residual_model"] = older["rpy"]["residual_model"][:2]
    old_real = RealSection.model_validate(older)
    assert old_real.dump() == older
    assert isinstance(old_real.rpy, RpySplit) and old_real.rpy.residual_terms[2] == 0.0
    assert not old_real.rpy.targets_met["recording under 1 GB per 10 minutes"]
    md = "\n".join(real_markdown(old_real))
    assert "0 x it shared per 1 m cube" in md and "by turn rate" not in md
    assert "MB per 10 minutes" not in md


def test_turn_rate_splits_cut_the_colour_frames_by_how_fast_the_camera_turns(
    tum_rpy: Path, tmp_path: Path
):
    """The fast split localizes the fastest-turning 40 % of fr1/rpy's colour frames against a
    map of the rest; the slow one its slowest 40 %: each frame on one side only, the rest of
    the sensors whole, and the localized side faster (or slower) than every mapped frame."""
    t, rate = turn_rates(tum_rpy)
    assert np.isnan(rate[0]) and np.isnan(rate[-1]) and np.nanmedian(rate) > 10.0
    for fastest in (True, False):
        mapping, localize = split_by_turn_rate(tum_rpy, tmp_path / str(fastest), 0.4, fastest, "f")
        stamps = {}
        for side in (mapping, localize):
            rows = [ln for ln in (side / "rgb.txt").read_text().splitlines() if ln.strip()]
            stamps[side] = {float(ln.split()[0]) for ln in rows}
            assert (side / "depth.txt").read_text() == (tum_rpy / "depth.txt").read_text()
        assert not stamps[mapping] & stamps[localize]
        assert len(stamps[mapping]) + len(stamps[localize]) == len(t)
        known = np.isfinite(rate)
        assert len(stamps[localize]) == round(0.4 * known.sum())
        rate_of = dict(zip(t, rate, strict=True))
        loc = np.array([rate_of[s] for s in stamps[localize]])
        rest = np.array([rate_of[s] for s in stamps[mapping] if np.isfinite(rate_of[s])])
        assert loc.min() >= rest.max() if fastest else loc.max() <= rest.min()

"""End to end: simulate, map, localize (semantic only), on simulated and real data."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import gtsam
import numpy as np
import pytest
from conftest import SPARSE_MAPPING, simulated
from typer.testing import CliRunner

from fusion.cli import app
from fusion.config import load_config, load_simulation_config
from fusion.evaluation import pose_errors
from fusion.pipeline.detectors import class_overlap_warning
from fusion.pipeline.localize import run_semantic, run_sequence
from fusion.pipeline.mapping import map_sequence
from fusion.pipeline.metrics import RunMetrics
from fusion.pipeline.replay import frontend_pass, replay
from fusion.pipeline.results import read_result
from fusion.pipeline.switches import FalseFixes, FalseFixInjector, KnownStart
from semantic.io.trajectory import read_tum_trajectory
from semantic.mapping.semantic_map import SemanticMap
from semantic.sim.evaluate import map_quality
from semantic.sim.world import load_world

pytestmark = pytest.mark.slow  # end to end: every test here simulates or maps and runs


def test_office_map_holds_each_object_once(office):
    _, _, smap_path = office
    quality = map_quality(SemanticMap.load(smap_path), load_world("office"))
    # Every object is mapped; large objects seen in parts (desks) may leave a duplicate.
    assert quality["recall"] >= 0.95, quality
    assert quality["precision"] >= 0.8, quality


def test_office_flight_is_localized_accurately(office, tmp_path: Path):
    _, flight, smap_path = office
    summary = run_semantic(flight, smap_path, load_config(), tmp_path / "results", progress=False)
    sem = summary.metrics.semantic
    assert sem.localized_fraction >= 0.5, sem
    assert sem.position_median_m < 0.05 and sem.rotation_median_deg < 1.0, sem
    assert sem.wrong_fix_fraction <= 0.02, sem
    folder = summary.folder
    assert (tmp_path / "results" / "latest").resolve() == folder.resolve()
    for name in ("trajectory.txt", "measurements.txt", "config.yaml", "metrics.json"):
        assert (folder / name).is_file()
    rows = [ln for ln in (folder / "trajectory.txt").read_text().splitlines() if ln[0] != "#"]
    assert len(rows) == sem.localized
    lines = [ln for ln in (folder / "measurements.txt").read_text().splitlines() if ln[0] != "#"]
    assert len(lines) == summary.frames
    saved = json.loads((folder / "metrics.json").read_text())
    assert saved.pop("status") == "complete"
    assert saved == summary.metrics.to_json() and RunMetrics.from_json(saved) == summary.metrics


def test_construction_site_says_not_localized(tmp_path: Path):
    mapping = simulated(tmp_path, "construction_site", "mapping", 40.0, 3.0, seed=3)
    flight = simulated(tmp_path, "construction_site", "flight", 6.0, 10.0, seed=4)
    smap_path = tmp_path / "site.npz"
    try:
        map_sequence(mapping, smap_path, load_config(None, SPARSE_MAPPING), progress=False)
    except Exception as exc:  # too few landmarks to map at all is an honest outcome too
        assert "no landmark" in str(exc)
        return
    summary = run_semantic(flight, smap_path, load_config(), tmp_path / "r", progress=False)
    sem = summary.metrics.semantic
    assert (sem.wrong_fixes or 0) <= max(1, int(0.01 * sem.frames))
    assert summary.metrics.not_localized_reasons


def test_cli_map_and_run(office, tmp_path: Path):
    mapping, flight, _ = office
    runner = CliRunner()
    out = tmp_path / "m.npz"
    result = runner.invoke(
        app, ["map", str(mapping), "-o", str(out), "--set", "mapping.min_observations=4"]
    )
    assert result.exit_code == 0, result.output
    assert "landmarks" in result.output
    result = runner.invoke(app, ["info", str(out)])
    assert result.exit_code == 0 and "keyframes" in result.output
    result = runner.invoke(
        app,
        ["run", str(flight), "--map", str(out), "--mode", "semantic", "-o", str(tmp_path / "res")],
    )
    assert result.exit_code == 0, result.output
    assert "frames localized" in result.output
    result = runner.invoke(app, ["run", str(flight), "--map", str(tmp_path / "nope.npz")])
    assert result.exit_code == 1 and "map file not found" in result.output


def test_real_cabinet_keyframes(shared_data: Path, tmp_path: Path):
    """Map from the even keyframes of TUM fr3/cabinet, localize the odd ones.

    The slice shows one object (the cabinet), so the three-object method must say
    "not localized: too few objects" rather than guess.
    """
    src = shared_data / "tum_fr3_cabinet_kf"
    even, odd = tmp_path / "freiburg3_even", tmp_path / "freiburg3_odd"
    for folder, parity in ((even, 0), (odd, 1)):
        folder.mkdir()
        for name in ("rgb.txt", "depth.txt", "groundtruth.txt", "detections.txt"):
            lines = [ln for ln in (src / name).read_text().splitlines() if not ln.startswith("#")]
            stamps = sorted(
                {
                    ln.split()[0]
                    for ln in (src / "rgb.txt").read_text().splitlines()
                    if not ln.startswith("#")
                }
            )
            keep = set(stamps[parity::2])
            (folder / name).write_text("\n".join(ln for ln in lines if ln.split()[0] in keep))
        for sub in ("rgb", "depth"):
            (folder / sub).symlink_to(src / sub)
    cfg = load_config(None, ["mapping.min_observations=3"])
    smap = map_sequence(even, tmp_path / "cabinet.npz", cfg, progress=False)
    assert smap.classes.tolist() == ["cabinet"]
    summary = run_semantic(odd, tmp_path / "cabinet.npz", cfg, tmp_path / "r", progress=False)
    assert summary.localized == 0
    assert set(summary.metrics.not_localized_reasons) == {"too few objects"}
    assert np.isfinite(smap.positions).all()


@pytest.mark.parametrize("estimator", ["isam2", "ekf"])
def test_office_flight_fused(office, tmp_path: Path, estimator: str):
    _, flight, smap_path = office
    cfg = load_config(None, [f"fusion.estimator={estimator}"])
    summary = run_sequence(flight, smap_path, cfg, "fused", tmp_path / "results", progress=False)
    fused = summary.metrics.fused
    ev = summary.metrics.evaluation
    assert ev.ate.position_m.rmse < 0.05, ev.ate
    assert fused.status.get("not_initialised", 0) < 0.2 * fused.frames
    # every frame after initialisation has an estimate
    assert fused.frames_with_estimate == fused.frames - fused.status.get("not_initialised", 0)
    rows = (summary.folder / "trajectory.txt").read_text().splitlines()
    assert len([r for r in rows if r[0] != "#"]) == fused.frames_with_estimate
    assert (summary.folder / "run.rrd").stat().st_size > 10_000
    result = read_result(summary.folder)
    assert len(result.fused.t) == fused.frames_with_estimate
    np.testing.assert_allclose(result.fused.poses, result.trajectory.poses, atol=1e-8)
    assert set(result.fused.status) <= {"fused", "imu_range_only"}
    assert np.isfinite(result.fused.covariance).all()
    sd = np.sqrt(np.diagonal(result.fused.covariance, axis1=1, axis2=2))
    assert (sd[:, 3:] < 0.1).all()  # position sigma under 10 cm throughout
    assert result.fixes.accepted.sum() == fused.fixes_accepted
    assert result.metrics == summary.metrics  # read back typed, as written
    assert len(result.fixes.t_all) == summary.frames


def test_replay_matches_a_semantic_run(office, tmp_path: Path):
    """The front-end pass gives the fixes of a semantic run; replays of the estimator over it
    reach the accuracy of a live fused run, and a false-fix share is injected as configured."""
    cfg = load_config(None, ["output.record=false"])
    live = run_sequence(office.flight, office.map, cfg, "semantic", tmp_path, progress=False)
    fp = frontend_pass(office.flight, office.map, cfg)
    assert sum(r.full for r in fp.results) == live.localized
    assert fp.semantic_metrics.semantic == live.metrics.semantic
    clean = replay(fp, cfg.fusion)
    assert clean.metrics.evaluation.ate.position_m.rmse < 0.05
    assert len(clean.trajectory) == clean.metrics.fused.frames_with_estimate
    noisy = replay(fp, cfg.fusion, wrappers=[FalseFixInjector(FalseFixes(rate=0.5, seed=3))])
    assert 0.3 * live.localized < len(noisy.injected) < 0.7 * live.localized


@pytest.mark.parametrize("estimator", ["isam2", "ekf"])
def test_construction_site_from_a_known_start_says_imu_range_only(tmp_path: Path, estimator: str):
    """No semantic support after a surveyed start: every later frame says "IMU/range only",
    its position uncertainty grows, and the error stays within it (no confident wrong pose)."""
    mapping = simulated(tmp_path, "construction_site", "mapping", 40.0, 3.0, seed=3)
    flight = simulated(tmp_path, "construction_site", "flight", 6.0, 10.0, seed=4)
    smap_path = tmp_path / "site.npz"
    map_sequence(mapping, smap_path, load_config(None, SPARSE_MAPPING), progress=False)
    cfg = load_config(None, [f"fusion.estimator={estimator}"])
    fp = frontend_pass(flight, smap_path, cfg)
    assert not any(r.localized for r in fp.results)
    run = replay(fp, cfg.fusion, wrappers=[KnownStart(fp.groundtruth_at_frames)])
    gt, ok = fp.groundtruth_at_frames
    t0 = run.estimates[0].timestamp
    later = [k for k, e in enumerate(run.estimates) if e.timestamp - t0 > 0.6 and ok[k]]
    assert {run.estimates[k].status.value for k in later} == {"imu_range_only"}
    sd = np.array([np.sqrt(np.trace(run.estimates[k].covariance[3:, 3:])) for k in later])
    err = np.array(
        [np.linalg.norm(run.estimates[k].T_world_camera[:3, 3] - gt[k][:3, 3]) for k in later]
    )
    assert sd[-1] > 5 * sd[0]  # it grows...
    assert (err < 3 * sd).all()  # ...and covers the error: E|e|^2 = trace for a consistent one


def test_a_detector_that_reports_none_of_the_maps_classes_is_named_at_the_start(
    office, tmp_path: Path
):
    """Boxes of classes the map does not hold (a COCO detector against a map of others): one
    warning naming both lists and frontend.detector.class_map, and the summary line says it."""
    flight = tmp_path / "flight"
    shutil.copytree(office.flight, flight)
    lines = (flight / "detections.txt").read_text().splitlines()
    renamed = [ln if ln.startswith("#") else _with_class(ln, "book") for ln in lines]
    (flight / "detections.txt").write_text("\n".join(renamed) + "\n")
    args = ["run", str(flight), "--map", str(office.map), "-o", str(tmp_path / "r")]
    result = CliRunner().invoke(app, [*args, "--mode", "semantic", "--set", "output.record=false"])
    assert result.exit_code == 0, result.output
    lines = result.output.splitlines()
    (warning,) = [ln for ln in lines if ln.startswith("warning:") and "share 0 of" in ln]
    assert "the detector reports book;" in warning and "frontend.detector.class_map" in warning
    classes = sorted(set(SemanticMap.load(office.map).classes))
    assert ", ".join(classes[:3]) in warning
    summary = next(ln for ln in lines if "frames localized" in ln)
    assert summary.startswith("0/") and "share 0 of the map's" in summary


def test_class_overlap_counts_the_detectors_classes_after_renaming():
    coco = ["person", "chair", "potted plant", "tv", "book"]
    assert class_overlap_warning(coco, {}, ["chair", "plant", "monitor", "lamp"]) is not None
    renamed = {"potted plant": "plant", "tv": "monitor"}
    assert class_overlap_warning(coco, renamed, ["chair", "plant", "monitor", "lamp"]) is None
    assert class_overlap_warning(["chair", "lamp"], {}, ["chair", "lamp"]) is None  # all of 2
    message = class_overlap_warning(coco, {}, ["chair", "lamp"])
    assert message.startswith("the detector and the map share 1 of the map's 2 classes (chair)")


def _with_class(line: str, name: str) -> str:
    t, _, *rest = line.split()
    return " ".join([t, name, *rest])


def _fused_with_and_without(office, tmp_path: Path, setting: str, undo) -> tuple:
    """The fused ATE of a 10 Hz office flight through its aggressive turn (about 400 deg/s)
    with ``simulation.<setting>``, and again after ``undo(flight)`` takes the correction away."""
    from conftest import HALF

    from semantic.sim.simulate import simulate

    sim = load_simulation_config(None, [*HALF, "simulation.camera.fps=10", f"simulation.{setting}"])
    flight = tmp_path / "flight"
    simulate("office", flight, "flight", 8.0, 2, sim, progress=False)
    run_cfg = load_config(None, ["output.record=false"])
    corrected = run_sequence(flight, office.map, run_cfg, "fused", tmp_path / "with", False)
    undo(flight)
    undone = run_sequence(flight, office.map, run_cfg, "fused", tmp_path / "without", False)
    return corrected.metrics.evaluation.ate, undone.metrics.evaluation.ate


def test_a_depth_stream_late_on_the_colour_one_is_placed_at_its_own_time(
    office, tmp_path: Path, monkeypatch
):
    """Depth images 15 ms after their colour images, through the flight's aggressive turn:
    ICP measures the camera at the depth time, and the front-end moves each fix to the
    colour time before the estimator takes it. Without that (the fix taken as the colour
    time's), the fused rotation is several times worse."""
    from semantic.frontend import step as frontend_step

    with_times, without = _fused_with_and_without(
        office,
        tmp_path,
        "depth.time_offset=0.015",
        lambda _: monkeypatch.setattr(frontend_step, "at_color_time", lambda fix, *args: fix),
    )
    assert with_times.rotation_deg.rmse < 0.5 * without.rotation_deg.rmse, (with_times, without)
    assert with_times.position_m.rmse < 0.05


def test_a_rolling_shutter_depth_cloud_is_deskewed_by_the_odometrys_motion(
    office, tmp_path: Path, monkeypatch
):
    """Depth rows read over 33 ms (a Kinect's rolling shutter), through the flight's
    aggressive turn: the front-end de-skews each frame's cloud at the odometry's motion
    before ICP, so the fused rotation is better than with the cloud taken as one instant."""
    from semantic.frontend import localizer
    from semantic.io.calibration import load_calibration

    with_it, without = _fused_with_and_without(
        office,
        tmp_path,
        "depth.readout=0.033",
        lambda _: monkeypatch.setattr(localizer, "deskew", lambda points, *args: points),
    )
    assert load_calibration(tmp_path / "flight").depth_readout == pytest.approx(0.033)
    # 0.11 against 0.46 deg, 1.5 against 3.6 cm
    assert with_it.rotation_deg.rmse < 0.5 * without.rotation_deg.rmse, (with_it, without)
    assert with_it.position_m.rmse < 0.7 * without.position_m.rmse, (with_it, without)


def test_images_stamped_late_are_placed_at_their_capture_times(office, tmp_path: Path):
    """Images captured 30 ms before their stamps, the IMU and ground truth stamped at their
    true times, through the flight's aggressive turn: with the latency in calibration.yaml
    the frames are read at their capture times and the fused estimate is near the truth;
    with it set to 0 each fix is placed 30 ms late, and the fused rotation is far worse."""

    def forget_latency(flight: Path) -> None:
        path = flight / "calibration.yaml"
        text = path.read_text()
        for field in ("color_latency", "depth_latency"):
            assert f"{field}: 0.03" in text
            text = text.replace(f"{field}: 0.03", f"{field}: 0.0")
        path.write_text(text)

    with_it, without = _fused_with_and_without(
        office, tmp_path, "camera.latency=0.03", forget_latency
    )
    assert with_it.rotation_deg.rmse < 0.5 * without.rotation_deg.rmse, (with_it, without)
    assert with_it.position_m.rmse < 0.7 * without.position_m.rmse, (with_it, without)
    assert with_it.position_m.rmse < 0.05


def _without(flight: Path, folder: Path, drop: list[float], lists: tuple[str, ...]) -> Path:
    """A copy of ``flight`` whose ``lists`` (rgb.txt, depth.txt) lack the frames at ``drop``."""
    shutil.copytree(flight, folder)
    for name in lists:
        path = folder / name
        keep = [
            ln
            for ln in path.read_text().splitlines()
            if ln.startswith("#") or min(abs(float(ln.split()[0]) - t) for t in drop) > 1e-6
        ]
        path.write_text("\n".join(keep) + "\n")
    return folder


@pytest.mark.parametrize("estimator", ["isam2", "ekf"])
def test_a_colour_frame_without_depth_gets_the_prediction(office, tmp_path: Path, estimator: str):
    """Two colour frames whose depth images are missing get the estimator's prediction
    (estimates.txt: "predicted"), near the truth; the other frames' estimates are those of the
    same flight without the two colour frames at all (the prediction changes no state)."""
    t_rgb = [
        float(ln.split()[0])
        for ln in (office.flight / "rgb.txt").read_text().splitlines()
        if not ln.startswith("#")
    ]
    drop = t_rgb[40:42]
    cfg = load_config(None, [f"fusion.estimator={estimator}", "output.record=false"])
    no_depth = _without(office.flight, tmp_path / "no_depth", drop, ("depth.txt",))
    neither = _without(
        office.flight, tmp_path / "neither", drop, ("depth.txt", "rgb.txt", "detections.txt")
    )
    predicting = run_sequence(no_depth, office.map, cfg, "fused", tmp_path / "a", progress=False)
    without = run_sequence(neither, office.map, cfg, "fused", tmp_path / "b", progress=False)

    a, b = read_result(predicting.folder), read_result(without.folder)
    predicted = a.fused.status == "predicted"
    np.testing.assert_allclose(a.fused.t[predicted], drop, atol=1e-6)
    np.testing.assert_allclose(a.fused.poses[~predicted], b.fused.poses, atol=1e-9)
    np.testing.assert_allclose(a.fused.covariance[~predicted], b.fused.covariance, atol=1e-12)
    assert np.isfinite(a.fused.covariance[predicted]).all()
    np.testing.assert_allclose(a.trajectory.t, a.fused.t)  # the output has them too
    T_true, ok = read_tum_trajectory(office.flight / "groundtruth.txt").interpolate(
        np.array(drop), 0.05
    )
    pos, rot = pose_errors(a.fused.poses[predicted], T_true)
    assert ok.all() and (pos < 0.03).all() and (rot < 1.0).all(), (pos, rot)
    assert predicting.metrics.fused.status["predicted"] == 2


@pytest.mark.parametrize(
    ("depth", "undone", "identity", "ratio"),
    [
        # 1.2 against 2.3 cm
        ("time_offset=0.015", "depth_in_color_camera", lambda *args: np.eye(4), 0.85),
        # rows read over 33 ms: 1.0 against 1.5 cm
        ("readout=0.033", "deskew", lambda points, *args: points, 0.8),
    ],
)
def test_a_map_at_given_poses_puts_each_depth_point_at_its_own_time(
    tmp_path: Path, monkeypatch, depth: str, undone: str, identity, ratio: float
):
    """A run mapped at its ground truth through the flight's fast turn, its depth images 15 ms
    after their colour images, or their rows read one after another (a rolling shutter):
    each keyframe cloud is placed at the pose of its depth image's time, and each of its rows
    at its own, so the map's surfaces lie nearer a synchronised global-shutter run's (densely
    mapped) than when placed at the colour time's pose (``undone``). Compared where the two
    runs saw the same surfaces (within 10 cm), as the other run also sees some the first did
    not."""
    from conftest import HALF
    from scipy.spatial import cKDTree

    from fusion.pipeline import mapping
    from semantic.sim.simulate import simulate

    def mapped(sim_depth: str, *overrides: str) -> np.ndarray:
        sim = load_simulation_config(
            None, [*HALF, "simulation.camera.fps=10", f"simulation.depth.{sim_depth}"]
        )
        run = tmp_path / sim_depth
        if not run.exists():
            simulate("office", run, "flight", 6.0, 3, sim, progress=False)
        cfg = load_config(None, ["mapping.min_observations=4", *overrides])
        return mapping.build_map(cfg.reader.open(run), cfg, progress=False).map.cloud_points

    reference = mapped("readout=0", "frontend.icp.voxel_size=0.01", "mapping.cloud_stride=2")
    surfaces = cKDTree(reference)

    def off(points: np.ndarray) -> float:
        d = surfaces.query(points)[0]
        return float(np.median(d[d < 0.1]))

    timed = off(mapped(depth))
    monkeypatch.setattr(mapping, undone, identity)
    untimed = off(mapped(depth))
    assert timed < ratio * untimed, (timed, untimed)


def test_a_map_measures_where_icp_lands_from_correct_poses_and_fixes_keep_it_as_a_floor(
    office, tmp_path: Path
):
    """The map's fix spread: ICP from its held-out mapping views' known poses lands within
    a fraction of a degree on a map built at the simulator's true poses, but about as far off
    as the poses were when the map was built at poses each turned by a random 1 deg per axis
    (its keyframes disagree). The fixes against that map carry it, and fusion takes it as
    their floor."""
    from fusion.estimator.config import FusionConfig
    from fusion.estimator.gating import fix_covariance
    from semantic.frontend.localizer import SemanticLocalizer
    from semantic.io.trajectory import Trajectory, write_tum_trajectory

    clean = SemanticMap.load(office.map)
    assert 0.0 < clean.fix_spread_deg < 0.3 and 0.0 < clean.fix_spread_m < 0.01, clean

    truth = read_tum_trajectory(office.mapping / "groundtruth.txt")
    rng = np.random.default_rng(4)
    turned = truth.poses.copy()
    for T in turned:
        T[:3, :3] = T[:3, :3] @ gtsam.Rot3.Expmap(np.deg2rad(rng.normal(0, 1.0, 3))).matrix()
    poses = tmp_path / "turned.txt"
    write_tum_trajectory(poses, Trajectory(truth.t, turned))
    bent = tmp_path / "bent.npz"
    map_sequence(office.mapping, bent, load_config(None, SPARSE_MAPPING), poses, progress=False)
    smap = SemanticMap.load(bent)
    assert 0.5 < smap.fix_spread_deg < 2.0, smap.fix_spread_deg

    cfg = load_config(None, [])
    sequence = cfg.reader.open(office.flight)
    localizer = SemanticLocalizer(smap, sequence.calibration, cfg.frontend)
    fix = next(
        r for f in sequence if (r := localizer.localize(f, f.detections or [])).localized and r.full
    )
    assert np.allclose(fix.map_floor, smap.fix_floor)
    floor = np.sqrt(np.diag(fix_covariance(fix, FusionConfig(prior_scale=1e-6))))
    assert np.allclose(floor[:3], np.deg2rad(smap.fix_spread_deg))


def test_a_fix_that_tilts_the_camera_away_from_the_accelerometers_down_is_rejected(office):
    """Without an IMU, the accelerometer's last samples give the camera's down direction: a
    fix that agrees with them stands, and the same fix against samples turned upside down
    (a half-turned pose, as a desk's objects allow) is rejected; samples older than the
    window (taken while the camera turned in a gap) do not count."""
    from dataclasses import replace

    from semantic.frontend.localizer import SemanticLocalizer
    from semantic.types import AccelSamples

    cfg = load_config(None, [])
    sequence = cfg.reader.open(office.flight)
    truth = read_tum_trajectory(office.flight / "groundtruth.txt")

    def with_accel(frame, down_world: np.ndarray, age: float = 0.0):
        T, _ = truth.interpolate(np.array([frame.timestamp]), 0.05)
        force = -9.81 * (T[0][:3, :3].T @ down_world)  # specific force: up, camera frame
        t = frame.timestamp - age - np.array([0.04, 0.02, 0.0])
        return replace(frame, imu=None, accel=AccelSamples(t, np.tile(force, (3, 1))))

    def localize(frames) -> list:
        localizer = SemanticLocalizer(
            SemanticMap.load(office.map), sequence.calibration, cfg.frontend
        )
        return [localizer.localize(f, f.detections or []) for f in frames]

    frames = [f for k, f in enumerate(sequence) if k % 8 == 0][:8]
    down, up = np.array([0.0, 0.0, -1.0]), np.array([0.0, 0.0, 1.0])
    right = localize([with_accel(f, down) for f in frames])
    assert sum(r.localized for r in right) >= 3
    flipped = localize([with_accel(f, up) for f in frames])
    assert not any(r.localized for r in flipped)
    first = next(k for k, r in enumerate(right) if r.localized)  # with no prior in both
    assert "from the measured down direction" in flipped[first].reason, flipped[first].reason
    stale = localize([with_accel(f, up, age=0.2) for f in frames])
    assert [r.localized for r in stale] == [r.localized for r in right]


def test_a_stale_prior_gates_the_matcher_but_seeds_no_icp(office):
    """A prior nothing carried for longer than ``frontend.stale_prior`` (the last fix before a
    gap, with no estimator to predict across it) may be anywhere the camera turned since: ICP
    beside the semantic pose starts from it only while it is fresh."""
    from semantic.frontend.localizer import SemanticLocalizer

    cfg = load_config(None, [])
    sequence = cfg.reader.open(office.flight)
    localizer = SemanticLocalizer(SemanticMap.load(office.map), sequence.calibration, cfg.frontend)
    seeds: list[np.ndarray | None] = []
    refine = localizer._refine

    def spy(frame, T, cov, prior, prior_covariance, gravity_checked):
        seeds.append(prior)
        return refine(frame, T, cov, prior, prior_covariance, gravity_checked)

    localizer._refine = spy
    frame = next(f for k, f in enumerate(sequence) if k == 40)
    truth, _ = read_tum_trajectory(office.flight / "groundtruth.txt").interpolate(
        np.array([frame.timestamp]), 0.05
    )
    for age in (0.0, 2.0 * cfg.frontend.stale_prior):
        seeds.clear()
        fix = localizer.localize(frame, frame.detections or [], truth[0], None, age)
        assert fix.localized, fix.reason
        assert seeds and all((s is None) == (age > 0.0) for s in seeds), (age, seeds)

"""semfuse plot: a fused run of the simulated office drawn as PNGs, through the library and the
CLI; the drawing functions plot the run's own data."""

from __future__ import annotations

import struct
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from typer.testing import CliRunner

from fusion.cli import app
from fusion.config import load_config
from fusion.evaluation import Evaluation
from fusion.pipeline.localize import run_sequence
from fusion.pipeline.results import RunResult, read_result
from fusion.plot import (
    RunTrack,
    ate_rmse,
    consistency_figure,
    draw_error,
    draw_positions,
    draw_top_view,
    error_distribution_figure,
    error_figure,
    evaluation_table,
    nees_bounds,
    plot_result,
    position_consistency,
    position_error,
    positions_figure,
    read_groundtruth,
    start_time,
    sweep_best,
    sweep_figure,
    top_view_figure,
    track_of_result,
)
from semantic.errors import InputError
from semantic.io.trajectory import Trajectory
from semantic.mapping.semantic_map import SemanticMap

PNGS = {
    "top_view.png",
    "position.png",
    "error.png",
    "error_distribution.png",
    "consistency.png",
}


@pytest.fixture(scope="module")
def fused(office, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The result folder of a fused run of the office flight (no recording)."""
    cfg = load_config(None, ["output.record=false"])
    root = tmp_path_factory.mktemp("results")
    return run_sequence(office.flight, office.map, cfg, "fused", root, progress=False).folder


@pytest.fixture(scope="module")
def result(fused: Path) -> RunResult:
    return read_result(fused)


def _png_size(path: Path) -> tuple[int, int]:
    """Width and height from a PNG's signature and IHDR chunk (fails on anything else)."""
    head = path.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n", f"{path} is not a PNG"
    assert head[12:16] == b"IHDR"
    return struct.unpack(">II", head[16:24])


def _line(ax: Axes, label: str):
    (line,) = [ln for ln in ax.get_lines() if ln.get_label() == label]
    return line


def _scatter(ax: Axes, prefix: str) -> np.ndarray:
    """(K, 2) offsets of the one scatter whose label starts with ``prefix``."""
    (points,) = [c for c in ax.collections if str(c.get_label()).startswith(prefix)]
    return np.asarray(points.get_offsets())


@pytest.mark.slow
def test_plot_result_writes_the_pngs(fused: Path, office, tmp_path: Path) -> None:
    paths = plot_result(fused, tmp_path / "plots", office.flight, office.map)
    assert {p.name for p in paths} == PNGS
    for path in paths:
        assert path.parent == tmp_path / "plots"
        width, height = _png_size(path)
        assert 600 <= width <= 2000 and 400 <= height <= 1500, (path.name, width, height)
        assert path.stat().st_size > 20_000  # drawn, not blank


@pytest.mark.slow
def test_without_groundtruth_and_map_only_the_trajectory(fused: Path) -> None:
    paths = plot_result(fused)
    assert {p.name for p in paths} == {"top_view.png", "position.png"}
    assert all(p.parent == fused / "plots" and p.is_file() for p in paths)


@pytest.mark.slow
def test_top_view_draws_the_run_the_truth_the_fixes_and_the_landmarks(
    result: RunResult, office
) -> None:
    run, gt, smap = track_of_result(result), read_groundtruth(office.flight), _map(office)
    assert run.name == "fused (isam2)" and result.fused is not None
    assert run.accepted.any()
    # every other fix marked rejected: both kinds drawn, whatever this run's gate decided
    accepted = run.accepted & (np.arange(len(run.accepted)) % 2 == 0)
    run = replace(run, accepted=accepted)
    ax = Figure().add_subplot()
    draw_top_view(ax, [run], gt, smap)
    line = _line(ax, run.name)
    np.testing.assert_allclose(line.get_xdata(), result.fused.poses[:, 0, 3])
    np.testing.assert_allclose(line.get_ydata(), result.fused.poses[:, 1, 3])
    np.testing.assert_allclose(_line(ax, "ground truth").get_xydata(), gt.poses[:, :2, 3])
    np.testing.assert_allclose(_scatter(ax, "landmarks"), smap.positions[:, :2])
    fixes_xy = result.fixes.poses[:, :2, 3]
    np.testing.assert_allclose(_scatter(ax, "fixes accepted"), fixes_xy[accepted])
    np.testing.assert_allclose(_scatter(ax, "fixes rejected"), fixes_xy[~accepted])
    labels = {t.get_text() for t in ax.texts}
    assert labels == {str(c) for c in smap.classes}  # every landmark labelled by its class
    assert ax.get_xlabel() == "x [m]" and ax.get_legend() is not None


@pytest.mark.slow
def test_position_per_axis_is_the_trajectory_over_time(result: RunResult, office) -> None:
    run, gt = track_of_result(result), read_groundtruth(office.flight)
    axes = Figure().subplots(3, 1)
    draw_positions(axes, [run], gt)
    t0 = start_time([run], gt)
    assert t0 == gt.t[0]
    for i, ax in enumerate(axes):
        np.testing.assert_allclose(_line(ax, run.name).get_xdata(), run.trajectory.t - t0)
        np.testing.assert_allclose(_line(ax, run.name).get_ydata(), run.trajectory.poses[:, i, 3])
        np.testing.assert_allclose(_line(ax, "ground truth").get_ydata(), gt.poses[:, i, 3])
        assert ax.get_ylabel() == f"{'xyz'[i]} [m]"


@pytest.mark.slow
def test_error_over_time_is_the_ate_of_the_run(result: RunResult, office) -> None:
    run, gt = track_of_result(result), read_groundtruth(office.flight)
    t, err = position_error(run.trajectory, gt)
    ate = ate_rmse(result.metrics.evaluation)
    assert np.sqrt(np.mean(err**2)) == pytest.approx(ate, rel=1e-4)
    ax = Figure().add_subplot()
    draw_error(ax, [run], gt)
    line = _line(ax, run.name)
    np.testing.assert_allclose(line.get_xdata(), t - gt.t[0])
    np.testing.assert_allclose(line.get_ydata(), 100 * err)
    assert ax.get_ylabel() == "position error [cm]"


def test_status_shading_marks_dead_reckoning_and_the_time_before_initialisation() -> None:
    t = 10.0 + 0.1 * np.arange(30)
    poses = np.tile(np.eye(4), (30, 1, 1))
    poses[:, 0, 3] = 0.01 * np.arange(30)
    status = np.array(["fused"] * 10 + ["imu_range_only"] * 10 + ["fused"] * 10)
    empty = Trajectory(np.zeros(0), np.zeros((0, 4, 4)))
    run = RunTrack("run", Trajectory(t, poses), status, empty, np.zeros(0, bool))
    gt = Trajectory(9.0 + 0.1 * np.arange(41), np.tile(np.eye(4), (41, 1, 1)))
    ax = Figure().add_subplot()
    draw_error(ax, [run], gt)
    spans = sorted(p.get_x() for p in ax.patches if p.get_width())
    widths = sorted(round(p.get_width(), 6) for p in ax.patches if p.get_width())
    assert spans == pytest.approx([0.0, 2.0])  # from the truth's start, and at the 11th pose
    assert widths == pytest.approx([1.0, 1.0])
    legends = [c for c in ax.get_children() if type(c).__name__ == "Legend"]
    texts = {t.get_text() for leg in legends for t in leg.get_texts()}
    assert {"not initialised", "dead reckoning (IMU + range)", "run"} <= texts


def test_a_gap_breaks_the_line() -> None:
    t = np.r_[np.arange(10) * 0.1, 5.0 + np.arange(10) * 0.1]
    poses = np.tile(np.eye(4), (20, 1, 1))
    empty = Trajectory(np.zeros(0), np.zeros((0, 4, 4)))
    run = RunTrack("run", Trajectory(t, poses), None, empty, np.zeros(0, bool))
    ax = Figure().add_subplot()
    draw_top_view(ax, [run])
    x = _line(ax, "run").get_xdata()
    assert len(x) == 21 and np.isnan(x[10]) and np.isfinite(np.delete(x, 10)).all()


@pytest.mark.slow
def test_semantic_and_never_initialised_runs(result: RunResult, office) -> None:
    gt, smap = read_groundtruth(office.flight), _map(office)
    metrics = result.metrics.model_copy(update={"fused": None})
    semantic = track_of_result(replace(result, fused=None, metrics=metrics))
    assert semantic.name == "semantic fixes" and semantic.status is None
    np.testing.assert_array_equal(semantic.trajectory.t, result.fixes.t)
    lost = track_of_result(replace(result, fused=None))  # estimates.txt never written
    assert lost.name == "fused (isam2)" and len(lost.trajectory) == 0
    for runs in ([semantic], [lost], [lost, semantic]):
        figures = [
            top_view_figure(runs, gt, smap),
            positions_figure(runs, gt),
            error_figure(runs, gt),
            error_distribution_figure(runs, gt),
        ]
        for fig in figures:
            FigureCanvasAgg(fig).draw()  # renders without error


def test_sweep_figure_and_table() -> None:
    values, ates = [0.01, 0.03, 0.1, 1.0], [0.02, 0.01, 0.015, 0.03]
    fig = sweep_figure(values, ates, "range_sigma [m]", baseline=0.03)
    (ax,) = fig.axes
    line = _line(ax, "ATE RMSE")
    np.testing.assert_allclose(line.get_xdata(), values)
    np.testing.assert_allclose(line.get_ydata(), 100 * np.array(ates))
    np.testing.assert_allclose(_line(ax, "best: 0.03").get_xydata(), [[0.03, 1.0]])
    assert ax.get_xscale() == "log" and ax.get_xlabel() == "range_sigma [m]"

    stats = {"rmse": 0.0123, "mean": 0.01, "median": 0.011, "std": 0.001, "max": 0.05}
    ev = Evaluation.model_validate(
        {
            "ate": {"poses": 9, "position_m": stats, "rotation_deg": stats},
            "rpe": None,
            "recall": {
                "frames": 10,
                "with_estimate": 9,
                "thresholds_m": [0.1, 0.25],
                "fractions": [0.9, 1.0],
            },
            "matched": 9,
            "gt_frames": 10,
            "aligned": False,
        }
    )
    failed = Evaluation(error="no common times")
    table = evaluation_table({"a": ev, "b": None, "c": failed})
    lines = table.splitlines()
    assert len(lines) == 5 and all(ln.count("|") == lines[0].count("|") for ln in lines)
    assert "| a | 1.23 | 1.10 | 5.00 |" in lines[2] and "9 / 10 | 90.0% |" in lines[2]
    assert "no ground truth" in lines[3] and "no common times" in lines[4]


@pytest.mark.slow
def test_cli_plot(fused: Path, office, tmp_path: Path) -> None:
    runner = CliRunner()
    out = tmp_path / "cli"
    args = ["plot", str(fused), "-g", str(office.flight / "groundtruth.txt"), "-m", str(office.map)]
    result = runner.invoke(app, [*args, "-o", str(out)])
    assert result.exit_code == 0, result.output
    assert result.output.count("wrote ") == len(PNGS)
    assert {p.name for p in out.iterdir()} == PNGS
    bad = runner.invoke(app, ["plot", str(office.flight)])
    assert bad.exit_code == 1
    assert "not a result folder" in bad.output and "Traceback" not in bad.output


@pytest.mark.slow
def test_a_plot_onto_a_full_disk_names_the_png(fused: Path, tmp_path: Path, monkeypatch) -> None:
    """savefig fails at a write, where no file name is kept: the error names the PNG."""
    import errno

    from matplotlib.figure import Figure

    def no_space(self, path, **kwargs) -> None:
        Path(path).write_bytes(b"\x89PNG")  # cut short
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(Figure, "savefig", no_space)
    out = tmp_path / "plots"
    with pytest.raises(InputError) as raised:
        plot_result(fused, out)
    assert str(raised.value).startswith(f"{out}/") and "No space left" in str(raised.value)
    assert not list(out.iterdir())  # no PNG cut short left


@pytest.mark.slow
def test_not_a_result_folder(tmp_path: Path, office) -> None:
    with pytest.raises(InputError, match="result folder not found"):
        plot_result(tmp_path / "absent")
    with pytest.raises(InputError, match="not a result folder"):
        plot_result(office.flight)


def _map(office) -> SemanticMap:
    return SemanticMap.load(office.map)


def test_a_best_is_marked_only_beyond_the_run_to_run_spread() -> None:
    values = [0.3, 1.0, 3.0, 10.0]
    flat = [0.0114, 0.0112, 0.0108, 0.0113]  # within 2 std (2 x 0.3 mm) of the configured 1.0
    spread = [0.0003] * 4
    assert sweep_best(values, flat, 1.0, spread) is None
    assert sweep_best(values, flat, 1.0) == 2  # without a spread: the lowest
    clear = [0.0114, 0.0160, 0.0108, 0.0113]
    assert sweep_best(values, clear, 1.0, spread) == 2
    (ax,) = sweep_figure(values, flat, "prior_scale", 1.0, spread_m=spread).axes
    labels = ax.get_legend_handles_labels()[1]
    assert not any(label.startswith("best") for label in labels)
    assert any("no value beats" in label for label in labels)
    (ax,) = sweep_figure(values, clear, "prior_scale", 1.0, spread_m=spread).axes
    np.testing.assert_allclose(_line(ax, "best: 3").get_xydata(), [[3.0, 1.08]])
    with pytest.raises(ValueError, match="baseline among the values"):
        sweep_best(values, flat, 2.0, spread)


def _landmark_map(positions: np.ndarray, classes: list[str]) -> SemanticMap:
    n = len(classes)
    return SemanticMap(
        classes=np.array(classes),
        positions=positions,
        covariances=np.tile(np.eye(3) * 1e-3, (n, 1, 1)),
        observations=np.full(n, 5),
        descriptors=np.zeros((n, 8), dtype=np.uint8),
        descriptor_offsets=np.arange(n + 1),
        keyframe_poses=np.eye(4)[None],
        cloud_points=np.zeros((0, 3), dtype=np.float32),
        cloud_offsets=np.array([0, 0]),
    )


def test_landmark_labels_do_not_overlap() -> None:
    """A cluster of 20 landmarks within 10 cm and two far apart: the labels drawn never
    overlap, the far landmarks keep theirs, the cluster's crowd is thinned."""
    rng = np.random.default_rng(0)
    cluster = np.c_[rng.uniform(0, 0.1, (20, 2)), np.zeros(20)]
    far = np.array([[3.0, 0.0, 0.0], [0.0, 3.0, 0.0]])
    smap = _landmark_map(np.r_[cluster, far], ["monitor"] * 20 + ["chair", "table"])
    fig = Figure(figsize=(8, 6))
    ax = fig.add_subplot()
    t = np.arange(5.0)
    poses = np.tile(np.eye(4), (5, 1, 1))
    empty = Trajectory(np.zeros(0), np.zeros((0, 4, 4)))
    draw_top_view(
        ax, [RunTrack("run", Trajectory(t, poses), None, empty, np.zeros(0, bool))], None, smap
    )
    renderer = FigureCanvasAgg(fig).get_renderer()
    fig.draw(renderer)
    boxes = [text.get_window_extent(renderer) for text in ax.texts]
    for i, a in enumerate(boxes):
        for b in boxes[i + 1 :]:
            assert not a.overlaps(b), (a, b)
    labels = [text.get_text() for text in ax.texts]
    assert "chair" in labels and "table" in labels
    assert 1 <= labels.count("monitor") < 20


def _consistent_run(n: int = 400, seed: int = 3) -> tuple[RunTrack, Trajectory]:
    """A run whose position errors are drawn from its own covariance (rotated poses)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 0.1
    gt_poses = np.tile(np.eye(4), (n, 1, 1))
    angles = 0.01 * np.arange(n)
    c, s = np.cos(angles), np.sin(angles)
    gt_poses[:, 0, 0], gt_poses[:, 0, 1], gt_poses[:, 1, 0], gt_poses[:, 1, 1] = c, -s, s, c
    cov_camera = np.diag([1e-4, 1e-4, 1e-4, 4e-4, 1e-4, 9e-4])  # translation: 2, 1, 3 cm
    est = gt_poses.copy()
    for k in range(n):
        v = rng.multivariate_normal(np.zeros(3), cov_camera[3:, 3:])
        est[k, :3, 3] += gt_poses[k, :3, :3] @ v  # right perturbation: dp = R v
    empty = Trajectory(np.zeros(0), np.zeros((0, 4, 4)))
    run = RunTrack(
        "run", Trajectory(t, est), None, empty, np.zeros(0, bool), np.tile(cov_camera, (n, 1, 1))
    )
    return run, Trajectory(t, gt_poses)


def test_consistency_of_a_consistent_run() -> None:
    run, gt = _consistent_run()
    t, err, sigma, nees = position_consistency(run, gt)
    assert len(t) == 400
    np.testing.assert_allclose(err, run.trajectory.poses[:, :3, 3] - gt.poses[:, :3, 3])
    assert np.mean(nees) == pytest.approx(3.0, rel=0.15)  # chi-square, 3 dof
    low, high = nees_bounds()
    assert (low, high) == pytest.approx((0.2158, 9.3484), abs=1e-4)
    assert np.mean((nees >= low) & (nees <= high)) == pytest.approx(0.95, abs=0.03)
    fig = consistency_figure(run, gt)
    axes = fig.axes
    np.testing.assert_allclose(_line(axes[0], "error").get_ydata(), 100 * err[:, 0])
    assert "within 3 sigma" in axes[0].get_title()
    np.testing.assert_allclose(_line(axes[3], "position NEES").get_ydata(), nees)
    assert "within bounds" in axes[3].get_title()
    # an overconfident covariance (10x too small a sigma) puts the NEES far above its bounds
    tight = replace(run, covariance=run.covariance / 100.0)
    assert np.mean(position_consistency(tight, gt)[3]) > 100


def test_rotation_error_over_time() -> None:
    run, gt = _consistent_run(50)
    turned = run.trajectory.poses.copy()
    turned[:, :3, :3] = turned[:, :3, :3] @ np.array(
        [[1.0, 0.0, 0.0], [0.0, np.cos(0.02), -np.sin(0.02)], [0.0, np.sin(0.02), np.cos(0.02)]]
    )
    run = replace(run, trajectory=Trajectory(run.trajectory.t, turned))
    fig = error_figure([run], gt)
    ax_rot = fig.axes[1]
    np.testing.assert_allclose(_line(ax_rot, "run").get_ydata(), np.rad2deg(0.02), rtol=1e-6)
    assert ax_rot.get_ylabel() == "rotation error [deg]"

"""Trajectory evaluation: cross-checked against evo on its own sample data, plus constructed cases.

evo (GPL-3) is imported here only, to compare numbers; ``fusion.evaluation`` never imports it.
"""

from __future__ import annotations

import copy
import json
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
from pydantic import BaseModel
from scipy.spatial.transform import Rotation
from typer.testing import CliRunner

from fusion.cli import app
from fusion.evaluation import (
    Evaluation,
    EvaluationError,
    align_se3,
    associate_trajectories,
    ate,
    evaluate,
    evaluate_files,
    format_report,
    recall,
    rotation_lag,
    rpe,
    rpe_pairs,
    time_offset_warning,
    transform_trajectory,
)
from fusion.evo_interface import POSE_RELATIONS
from semantic.errors import InputError
from semantic.geometry import invert, make_pose
from semantic.io.trajectory import Trajectory, read_tum_trajectory, write_tum_trajectory

DATA = Path(__file__).parent / "data" / "evo"
GT_FILE = DATA / "freiburg1_xyz-groundtruth.txt"
EST_FILE = DATA / "freiburg1_xyz-rgbdslam.txt"
MAX_DT = 0.02
STATS = ("rmse", "mean", "median", "std", "max")
TOL = 1e-6


@pytest.fixture(scope="module")
def evo() -> SimpleNamespace:
    """evo's modules, loaded on demand (the tests using it skip when it is not installed)."""
    pytest.importorskip("evo")
    from evo.core import filters, metrics, sync
    from evo.core.sync_method import SyncMethod
    from evo.core.trajectory import PoseTrajectory3D
    from evo.core.units import Unit
    from evo.tools import file_interface

    return SimpleNamespace(
        filters=filters,
        metrics=metrics,
        sync=sync,
        SyncMethod=SyncMethod,
        PoseTrajectory3D=PoseTrajectory3D,
        Unit=Unit,
        file_interface=file_interface,
    )


@pytest.fixture(scope="module")
def ours() -> tuple[Trajectory, Trajectory]:
    """(estimate, ground truth) read by semfuse."""
    return read_tum_trajectory(EST_FILE), read_tum_trajectory(GT_FILE)


@pytest.fixture(scope="module")
def evo_synced(evo: SimpleNamespace) -> tuple[Any, Any]:
    """(reference, estimate) as evo reads and associates them."""
    ref = evo.file_interface.read_tum_trajectory_file(str(GT_FILE))
    est = evo.file_interface.read_tum_trajectory_file(str(EST_FILE))
    return evo.sync.associate_trajectories(ref, est, max_diff=MAX_DT)


def _max_diff(mine: BaseModel | dict[str, float], theirs: dict[str, float]) -> float:
    """The largest difference of the statistics (our model, or our JSON's dict) from evo's."""
    values = mine.model_dump() if isinstance(mine, BaseModel) else mine
    return max(abs(values[k] - theirs[k]) for k in STATS)


def _evo_stats(metric: Any, data: tuple[Any, Any]) -> dict[str, float]:
    metric.process_data(data)
    return metric.get_all_statistics()


def _traj(t: np.ndarray, positions: np.ndarray, rotvecs: np.ndarray | None = None) -> Trajectory:
    """Trajectory from times (N,), positions (N, 3) and optional rotation vectors (N, 3)."""
    rot = np.zeros_like(positions) if rotvecs is None else rotvecs
    R = Rotation.from_rotvec(rot).as_matrix()
    return Trajectory(
        np.asarray(t, float), np.stack([make_pose(r, p) for r, p in zip(R, positions, strict=True)])
    )


def _wiggly(n: int = 200, rate: float = 20.0, seed: int = 0) -> Trajectory:
    """A smooth 3-D path with turning orientation, ``n`` poses at ``rate`` Hz."""
    t = np.arange(n) / rate
    pos = np.stack([np.cos(0.5 * t), np.sin(0.7 * t), 0.2 * t], axis=1)
    rot = np.stack([0.1 * np.sin(t), 0.2 * np.cos(0.3 * t), 0.4 * t], axis=1)
    rng = np.random.default_rng(seed)
    return _traj(t, pos + rng.normal(0, 1e-3, pos.shape), rot)


# --- cross-checks against evo ----------------------------------------------------------------


def test_association_matches_evo(ours: tuple[Trajectory, Trajectory], evo_synced: Any) -> None:
    est, gt = ours
    ref_synced, est_synced = evo_synced
    i_est, i_gt = associate_trajectories(est, gt, MAX_DT)
    assert len(i_est) == est_synced.num_poses == 786
    np.testing.assert_array_equal(est.t[i_est], est_synced.timestamps)
    np.testing.assert_array_equal(gt.t[i_gt], ref_synced.timestamps)


@pytest.mark.parametrize(("align", "with_scale"), [(False, False), (True, False), (True, True)])
def test_ate_matches_evo(
    ours: tuple[Trajectory, Trajectory],
    evo: SimpleNamespace,
    evo_synced: Any,
    align: bool,
    with_scale: bool,
) -> None:
    est, gt = ours
    ref_synced, est_synced = evo_synced
    est_synced = copy.deepcopy(est_synced)
    mine = ate(est, gt, align, with_scale=with_scale, max_dt=MAX_DT)
    if align:
        R, t, s = est_synced.align(ref_synced, correct_scale=with_scale)
        np.testing.assert_allclose(np.array(mine.alignment)[:3, :3], s * R, atol=1e-9)
        np.testing.assert_allclose(np.array(mine.alignment)[:3, 3], t, atol=1e-9)
    PR = evo.metrics.PoseRelation
    pos = _evo_stats(evo.metrics.APE(PR.translation_part), (ref_synced, est_synced))
    rot = _evo_stats(evo.metrics.APE(PR.rotation_angle_deg), (ref_synced, est_synced))
    assert mine.poses == est_synced.num_poses
    assert _max_diff(mine.position_m, pos) < TOL
    assert _max_diff(mine.rotation_deg, rot) < TOL


def test_rpe_pairs_follow_evo_path_rule_with_time(
    ours: tuple[Trajectory, Trajectory], evo: SimpleNamespace
) -> None:
    """evo's consecutive pairs for a path delta, on a path whose length is the elapsed time.

    The stamps share one float spacing, so evo's summed steps equal our differences exactly.
    """
    est, gt = ours
    t = est.t[associate_trajectories(est, gt, MAX_DT)[0]]
    poses = [make_pose(np.eye(3), np.array([x, 0.0, 0.0])) for x in t - t[0]]
    expected = [list(p) for p in evo.filters.filter_pairs_by_path(poses, 1.0)]
    assert rpe_pairs(t, 1.0).tolist() == expected
    assert len(expected) == 26


def test_rpe_matches_evo(
    ours: tuple[Trajectory, Trajectory], evo: SimpleNamespace, evo_synced: Any
) -> None:
    """Our 1-s pairs join successive anchors, so evo's 1-frame RPE on the anchors is the same."""
    est, gt = ours
    t = est.t[associate_trajectories(est, gt, MAX_DT)[0]]
    pairs = rpe_pairs(t, 1.0)
    anchors = np.r_[pairs[:, 0], pairs[-1, 1]]
    assert np.array_equal(anchors[1:-1], pairs[1:, 0])  # no pair was dropped: one chain
    ref_synced, est_synced = (copy.deepcopy(x) for x in evo_synced)
    ref_synced.reduce_to_ids(anchors)
    est_synced.reduce_to_ids(anchors)
    mine = rpe(est, gt, 1.0, max_dt=MAX_DT)
    PR = evo.metrics.PoseRelation
    for relation, key in (
        (PR.translation_part, "translation_m"),
        (PR.rotation_angle_deg, "rotation_deg"),
    ):
        metric = evo.metrics.RPE(relation, 1, evo.Unit.frames, all_pairs=False)
        theirs = _evo_stats(metric, (ref_synced, est_synced))
        assert _max_diff(getattr(mine, key), theirs) < TOL
    assert mine.pairs == len(pairs) == 26


@pytest.mark.parametrize(("delta", "unit"), [(1, "f"), (10, "f"), (0.1, "m"), (0.5, "m")])
def test_rpe_in_frames_and_metres_matches_evo(
    ours: tuple[Trajectory, Trajectory],
    evo: SimpleNamespace,
    evo_synced: Any,
    delta: float,
    unit: str,
) -> None:
    est, gt = ours
    mine = rpe(est, gt, delta, delta_unit=unit, max_dt=MAX_DT)  # type: ignore[arg-type]
    PR = evo.metrics.PoseRelation
    evo_unit = evo.Unit.frames if unit == "f" else evo.Unit.meters
    for relation, key in (
        (PR.translation_part, "translation_m"),
        (PR.rotation_angle_deg, "rotation_deg"),
    ):
        metric = evo.metrics.RPE(relation, delta, evo_unit, all_pairs=False)
        theirs = _evo_stats(metric, evo_synced)
        assert _max_diff(getattr(mine, key), theirs) < TOL, key
    assert mine.pairs == len(metric.delta_ids)
    assert (mine.delta, mine.delta_unit) == (delta, unit)


@pytest.mark.parametrize("flags", [["-a"], ["-a", "-s"], ["-s"]], ids=["se3", "sim3", "scale"])
def test_cli_eval_equals_evo(
    evo: SimpleNamespace, evo_synced: Any, tmp_path: Path, flags: list[str]
) -> None:
    """``semfuse eval REF EST`` with evo's alignment flags gives evo_ape's and evo_rpe's
    figures (RPE over 10 frames)."""
    out = tmp_path / "eval.json"
    args = ["eval", str(GT_FILE), str(EST_FILE), *flags, "--delta", "10", "--delta_unit", "f"]
    result = CliRunner().invoke(app, [*args, "--json", str(out)])
    assert result.exit_code == 0, result.output
    mine = json.loads(out.read_text())
    ref, est = (copy.deepcopy(x) for x in evo_synced)
    align, scale = "-a" in flags, "-s" in flags
    est.align(ref, correct_scale=align and scale, correct_only_scale=scale and not align)
    PR = evo.metrics.PoseRelation
    ape = _evo_stats(evo.metrics.APE(PR.translation_part), (ref, est))
    assert _max_diff(mine["ate"]["position_m"], ape) < TOL
    rpe_evo = _evo_stats(evo.metrics.RPE(PR.translation_part, 10, evo.Unit.frames), (ref, est))
    assert _max_diff(mine["rpe"]["translation_m"], rpe_evo) < TOL
    expected = {("-a",): "(SE(3))", ("-a", "-s"): "(Sim(3))", ("-s",): "scale-corrected"}
    assert expected[tuple(flags)] in result.output and "RPE 10 frames trans [m]" in result.output


def test_rpe_delta_must_fit_its_unit(ours: tuple[Trajectory, Trajectory]) -> None:
    est, gt = ours
    with pytest.raises(EvaluationError, match="whole number"):
        rpe(est, gt, 1.5, delta_unit="f")
    with pytest.raises(EvaluationError, match="f, m, d, r or s"):
        rpe(est, gt, 1.0, delta_unit="deg")  # type: ignore[arg-type]
    with pytest.raises(EvaluationError, match="100 m apart"):
        rpe(est, gt, 100.0, delta_unit="m")
    result = CliRunner().invoke(app, ["eval", str(GT_FILE), str(EST_FILE), "--delta-unit", "x"])
    assert result.exit_code == 2 and "--delta_unit" in result.output


def test_interpolated_ground_truth_matches_evo(
    ours: tuple[Trajectory, Trajectory], evo: SimpleNamespace
) -> None:
    est, gt = ours
    ref = evo.file_interface.read_tum_trajectory_file(str(GT_FILE))
    est_evo = evo.file_interface.read_tum_trajectory_file(str(EST_FILE))
    ref_i, est_i = evo.sync.associate_trajectories(
        ref, est_evo, max_diff=MAX_DT, sync_method=evo.SyncMethod.interpolation
    )
    # evo keeps only estimate times within MAX_DT of a ground-truth stamp; compare on those
    keep = np.isin(est.t, est_i.timestamps)
    mine = ate(Trajectory(est.t[keep], est.poses[keep]), gt, interpolate_gap=0.2)
    assert mine.poses == est_i.num_poses
    PR = evo.metrics.PoseRelation
    pos = _evo_stats(evo.metrics.APE(PR.translation_part), (ref_i, est_i))
    rot = _evo_stats(evo.metrics.APE(PR.rotation_angle_deg), (ref_i, est_i))
    assert _max_diff(mine.position_m, pos) < TOL
    assert _max_diff(mine.rotation_deg, rot) < TOL


# --- association ------------------------------------------------------------------------------


def test_association_is_one_to_one(evo: SimpleNamespace) -> None:
    gt = _traj(np.arange(5.0), np.zeros((5, 3)))
    est = _traj(np.array([0.99, 1.005, 3.0]), np.zeros((3, 3)))
    i_est, i_gt = associate_trajectories(est, gt, MAX_DT)
    assert i_est.tolist() == [1, 2] and i_gt.tolist() == [1, 3]  # the closer of 0.99 / 1.005
    # evo pairs both estimates with ground-truth pose 1: the one case where the two differ
    _, evo_est = evo.sync.associate_trajectories(
        evo.PoseTrajectory3D(poses_se3=list(gt.poses), timestamps=gt.t),
        evo.PoseTrajectory3D(poses_se3=list(est.poses), timestamps=est.t),
        max_diff=MAX_DT,
    )
    assert evo_est.num_poses == 3


def test_association_starts_from_the_shorter_trajectory(evo: SimpleNamespace) -> None:
    """Ground truth is shorter here, so each gt pose takes its nearest estimate (both want
    estimate 1, the closer gt pose keeps it); starting from the estimate would pair two."""
    gt = _traj(np.array([0.0, 0.010]), np.zeros((2, 3)))
    est = _traj(np.array([-0.015, 0.006, 0.05, 0.06]), np.zeros((4, 3)))
    i_est, i_gt = associate_trajectories(est, gt, MAX_DT)
    assert i_est.tolist() == [1] and i_gt.tolist() == [1]
    _, evo_est = evo.sync.associate_trajectories(
        evo.PoseTrajectory3D(poses_se3=list(gt.poses), timestamps=gt.t),
        evo.PoseTrajectory3D(poses_se3=list(est.poses), timestamps=est.t),
        max_diff=MAX_DT,
    )
    assert evo_est.timestamps.tolist() == [0.006, 0.006]  # evo, too, starts from ground truth


# --- conventions ------------------------------------------------------------------------------


def test_rotation_error_is_angle_of_gt_inverse_times_est() -> None:
    gt = _wiggly()
    body = Rotation.from_rotvec([0.0, 0.0, np.deg2rad(5.0)]).as_matrix()
    est = Trajectory(gt.t, gt.poses.copy())
    est.poses[:, :3, :3] = gt.poses[:, :3, :3] @ body  # R_gt^T R_est = Rz(5 deg) everywhere
    result = ate(est, gt)
    assert result.rotation_deg.max == pytest.approx(5.0, abs=1e-9)
    assert result.rotation_deg.rmse == pytest.approx(5.0, abs=1e-9)
    assert result.position_m.max == pytest.approx(0.0, abs=1e-12)
    # the opposite rotation gives the same (unsigned) angle
    est.poses[:, :3, :3] = gt.poses[:, :3, :3] @ body.T
    assert ate(est, gt).rotation_deg.mean == pytest.approx(5.0, abs=1e-9)


def test_rpe_error_is_body_frame_perturbation_of_the_second_pose() -> None:
    """est_1 = gt_1 D with est_0 = gt_0 gives E = (gt_0^-1 gt_1)^-1 gt_0^-1 gt_1 D = D."""
    t = np.arange(3.0)
    gt = _traj(
        t,
        np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0]], float),
        np.array([[0, 0, 0], [0, 0, 0.5], [0.3, 0, 1]]),
    )
    D = make_pose(
        Rotation.from_rotvec([0.0, np.deg2rad(3.0), 0.0]).as_matrix(), np.array([0.1, 0.2, 0.0])
    )
    est = Trajectory(t, gt.poses.copy())
    est.poses[1] = gt.poses[1] @ D
    est.poses[2] = est.poses[1] @ invert(gt.poses[1]) @ gt.poses[2]  # pair (1, 2): E = I
    result = rpe(est, gt, 1.0)
    assert result.pairs == 2
    assert result.translation_m.max == pytest.approx(np.hypot(0.1, 0.2), abs=1e-12)
    assert result.translation_m.mean == pytest.approx(np.hypot(0.1, 0.2) / 2, abs=1e-12)
    assert result.rotation_deg.max == pytest.approx(3.0, abs=1e-9)
    assert result.rotation_deg.mean == pytest.approx(1.5, abs=1e-9)


def test_rigid_motion_of_estimate_leaves_rpe_and_aligned_ate() -> None:
    gt = _wiggly()
    W = make_pose(Rotation.from_rotvec([0.2, -0.1, 1.0]).as_matrix(), np.array([3.0, -2.0, 0.5]))
    est = Trajectory(gt.t, W @ gt.poses)
    assert ate(est, gt).position_m.rmse > 1.0
    aligned = ate(est, gt, align=True)
    assert aligned.position_m.max < 1e-9 and aligned.rotation_deg.max < 1e-6
    np.testing.assert_allclose(np.array(aligned.alignment), invert(W), atol=1e-9)
    assert rpe(est, gt).translation_m.max < 1e-9


def test_align_with_scale_recovers_similarity() -> None:
    rng = np.random.default_rng(1)
    x = rng.normal(size=(50, 3))
    R = Rotation.from_rotvec([0.3, 0.2, -0.5]).as_matrix()
    y = 2.5 * x @ R.T + np.array([1.0, 2.0, 3.0])
    T = align_se3(x, y, with_scale=True)
    np.testing.assert_allclose(T[:3, :3], 2.5 * R, atol=1e-9)
    np.testing.assert_allclose(T[:3, 3], [1.0, 2.0, 3.0], atol=1e-9)
    moved = transform_trajectory(_traj(np.arange(50.0), x), T)
    np.testing.assert_allclose(moved.poses[:, :3, 3], y, atol=1e-9)
    np.testing.assert_allclose(moved.poses[:, :3, :3], np.broadcast_to(R, (50, 3, 3)), atol=1e-9)
    assert np.allclose(align_se3(x, y)[:3, :3] @ align_se3(x, y)[:3, :3].T, np.eye(3))


# --- RPE pairs --------------------------------------------------------------------------------


def test_rpe_pairs_chain_and_gap() -> None:
    t = np.r_[np.arange(21), np.arange(50, 61)] / 10.0  # 10 Hz, a 3-s gap after t = 2
    pairs = rpe_pairs(t, 1.0)
    np.testing.assert_allclose(t[pairs], [[0.0, 1.0], [1.0, 2.0], [5.0, 6.0]], atol=1e-12)
    # without the tolerance the pair across the gap (2 -> 5) is kept, like evo's path rule
    assert len(rpe_pairs(t, 1.0, rel_tol=np.inf)) == 4


def test_rpe_too_short_for_delta() -> None:
    gt = _wiggly(n=10)  # 0.45 s
    with pytest.raises(EvaluationError, match="1 s apart"):
        rpe(gt, gt, 1.0)
    with pytest.raises(EvaluationError, match="positive"):
        rpe(gt, gt, 0.0)
    assert evaluate(gt, gt).rpe is None
    assert "RPE: no associated poses" in format_report(evaluate(gt, gt))


# --- recall -----------------------------------------------------------------------------------


def test_recall_counts_every_ground_truth_frame() -> None:
    gt = _traj(np.arange(10) * 0.1, np.zeros((10, 3)))
    err = np.array([0.05, 0.05, 0.05, 0.2, 0.2, 0.5])
    est = _traj(gt.t[:6] + 0.005, np.c_[err, np.zeros((6, 2))])  # frames 6..9 have no estimate
    result = recall(est, gt)
    assert result.frames == 10 and result.with_estimate == 6
    assert result.thresholds_m == [0.10, 0.25]
    assert result.fractions == pytest.approx([0.3, 0.5])
    assert recall(est, gt, (1.0,)).fractions == pytest.approx([0.6])
    # an estimate further than max_dt in time is no estimate
    late = Trajectory(est.t + 0.03, est.poses)
    assert recall(late, gt).with_estimate == 0 and recall(late, gt).fractions == [0.0, 0.0]


def test_recall_with_denser_ground_truth_uses_nearest_estimate(
    ours: tuple[Trajectory, Trajectory],
) -> None:
    est, gt = ours
    result = recall(est, gt)
    # 100 Hz ground truth, 30 Hz estimate: each frame takes its nearest estimate (brute force)
    dt = np.abs(gt.t[:, None] - est.t[None, :])
    nearest = np.argmin(dt, axis=1)
    has = dt[np.arange(len(gt)), nearest] <= MAX_DT
    err = np.linalg.norm(est.poses[nearest, :3, 3] - gt.poses[:, :3, 3], axis=1)
    assert result.with_estimate == has.sum() == 2626  # of 2650 in its span: dropped frames
    expected = [np.sum(has & (err < x)) / len(gt) for x in (0.10, 0.25)]
    assert result.fractions == pytest.approx(expected, abs=1e-15)


# --- errors and output ------------------------------------------------------------------------


def test_no_common_time_names_both_files(tmp_path: Path) -> None:
    gt = _wiggly()
    est = Trajectory(gt.t + 100.0, gt.poses)
    write_tum_trajectory(tmp_path / "est.txt", est)
    write_tum_trajectory(tmp_path / "gt.txt", gt)
    with pytest.raises(EvaluationError) as info:
        evaluate_files(tmp_path / "gt.txt", tmp_path / "est.txt")
    message = str(info.value)
    assert "est.txt" in message and "gt.txt" in message and "no estimate pose" in message
    with pytest.raises(EvaluationError, match="between two samples"):
        ate(est, gt, interpolate_gap=0.1)


def test_bad_file_is_input_error_with_line(tmp_path: Path) -> None:
    write_tum_trajectory(tmp_path / "gt.txt", _wiggly())
    bad = tmp_path / "est.txt"
    bad.write_text("# t x y z qx qy qz qw\n0.0 0 0 0 0 0 0 1\n0.1 0 0 zero 0 0 0 1\n")
    with pytest.raises(InputError, match=r"est\.txt:3"):
        evaluate_files(tmp_path / "gt.txt", bad)
    with pytest.raises(InputError, match="not found"):
        evaluate_files(tmp_path / "gt.txt", tmp_path / "missing.txt")


def test_degenerate_alignment() -> None:
    t = np.arange(10) * 0.1
    line = _traj(t, np.c_[t, np.zeros((10, 2))])
    with pytest.raises(EvaluationError, match="cannot align"):
        ate(line, line, align=True)


def test_evaluate_is_json_ready(ours: tuple[Trajectory, Trajectory]) -> None:
    est, gt = ours
    for align in (False, True):
        result = evaluate(est, gt, align=align)
        data = result.to_json()
        assert set(data) == {
            "ate",
            "rpe",
            "recall",
            "matched",
            "gt_frames",
            "aligned",
            "scale_corrected",
            "time_offset_s",
        }
        assert json.loads(json.dumps(data)) == data  # plain Python types only
        assert Evaluation.model_validate(data) == result
        assert result.matched == 786 and result.gt_frames == 3000
        assert result.aligned is align
        assert (result.ate.alignment is not None) is align
        assert ("alignment" in data["ate"]) is align
        report = format_report(result)
        assert "ATE position [m]" in report and "RPE 1 s trans [m]" in report
        assert "recall:" in report
    plain, aligned = evaluate(est, gt), evaluate(est, gt, align=True)
    assert aligned.ate.position_m.rmse < plain.ate.position_m.rmse
    assert aligned.rpe.translation_m.rmse == pytest.approx(plain.rpe.translation_m.rmse, abs=1e-12)


def test_evaluate_files_matches_evaluate(ours: tuple[Trajectory, Trajectory]) -> None:
    est, gt = ours
    result = evaluate_files(GT_FILE, EST_FILE, delta=2.0)
    assert result.time_offset_s is None  # evo's sample shares the clock
    assert result == evaluate(est, gt, delta=2.0)


@pytest.mark.parametrize("shift", [0.0, 0.02, 0.5, -0.3])
def test_a_clock_offset_beyond_a_frame_period_is_found(tmp_path: Path, shift: float) -> None:
    """An estimate whose stamps run ``shift`` s late pairs poses of other moments: warned
    about past a frame period (1/30 s), quiet within it."""
    t = np.arange(0.0, 20.0, 0.01)
    T = np.tile(np.eye(4), (len(t), 1, 1))
    T[:, 0, 3] = np.sin(t) * (1.0 + 0.5 * np.sin(0.37 * t))  # speed that varies
    T[:, 1, 3] = np.cos(0.7 * t)
    gt = Trajectory(t, T)
    t_est = np.arange(1.0, 19.0, 1 / 30)
    write_tum_trajectory(tmp_path / "gt.txt", gt)
    write_tum_trajectory(
        tmp_path / "est.txt", Trajectory(t_est + shift, gt.interpolate(t_est, 0.1)[0])
    )
    result = evaluate_files(tmp_path / "gt.txt", tmp_path / "est.txt")
    if abs(shift) <= 1 / 30:
        assert result.time_offset_s is None and time_offset_warning(result) is None
    else:
        assert result.time_offset_s == pytest.approx(shift, abs=0.02)
        assert f"{shift:+.3f} s off" in time_offset_warning(result)


# --- evo's interface: relations, units, all pairs, time options, result zips -----------------

RELATIONS = tuple(POSE_RELATIONS)
EVO_RELATION = {
    "full": "full_transformation",
    "trans_part": "translation_part",
    "rot_part": "rotation_part",
    "angle_deg": "rotation_angle_deg",
    "angle_rad": "rotation_angle_rad",
    "point_distance": "point_distance",
}


def _eval_json(tmp_path: Path, *flags: str) -> dict:
    out = tmp_path / f"eval{len(list(tmp_path.glob('*.json')))}.json"
    result = CliRunner().invoke(
        app, ["eval", str(GT_FILE), str(EST_FILE), *flags, "--json", str(out)]
    )
    assert result.exit_code == 0, result.output
    return json.loads(out.read_text())


@pytest.mark.parametrize("relation", RELATIONS)
def test_every_pose_relation_equals_evos(
    evo: SimpleNamespace, evo_synced: Any, tmp_path: Path, relation: str
) -> None:
    """``-r RELATION`` (SE(3)-aligned APE; RPE over evo's default of one frame) as evo_ape's
    and evo_rpe's."""
    mine = _eval_json(tmp_path, "-a", "-r", relation)
    ref, est = (copy.deepcopy(x) for x in evo_synced)
    est.align(ref)
    PR = evo.metrics.PoseRelation
    ape = _evo_stats(evo.metrics.APE(PR[EVO_RELATION[relation]]), (ref, est))
    assert mine["ate"]["pose_relation"] == relation
    assert _max_diff(mine["ate"]["errors"], ape) < TOL
    rpe_evo = _evo_stats(
        evo.metrics.RPE(PR[EVO_RELATION[relation]], 1, evo.Unit.frames), (ref, est)
    )
    assert (mine["rpe"]["delta"], mine["rpe"]["delta_unit"]) == (1.0, "f")  # evo's default
    assert _max_diff(mine["rpe"]["errors"], rpe_evo) < TOL


@pytest.mark.parametrize(
    ("delta", "unit", "all_pairs"),
    [(5, "f", True), (0.2, "m", True), (10.0, "d", False), (0.2, "r", False), (10.0, "d", True)],
)
def test_rpe_by_angle_and_all_pairs_equals_evos(
    ours: tuple[Trajectory, Trajectory],
    evo: SimpleNamespace,
    evo_synced: Any,
    delta: float,
    unit: str,
    all_pairs: bool,
) -> None:
    est, gt = ours
    mine = rpe(est, gt, delta, delta_unit=unit, max_dt=MAX_DT, all_pairs=all_pairs)  # type: ignore[arg-type]
    units = {
        "f": evo.Unit.frames,
        "m": evo.Unit.meters,
        "d": evo.Unit.degrees,
        "r": evo.Unit.radians,
    }
    metric = evo.metrics.RPE(
        evo.metrics.PoseRelation.translation_part, delta, units[unit], all_pairs=all_pairs
    )
    theirs = _evo_stats(metric, evo_synced)
    assert mine.pairs == len(metric.delta_ids) > 10
    assert _max_diff(mine.translation_m, theirs) < TOL


def test_time_range_offset_and_partial_alignment_equal_evos(
    evo: SimpleNamespace, tmp_path: Path
) -> None:
    """``--t_start/--t_end`` cut the reference, ``--t_offset`` shifts the estimate's clock,
    ``--n_to_align`` fits the first poses only, ``--align_origin`` makes the first poses
    coincide: each as evo_ape does it."""
    t0 = read_tum_trajectory(GT_FILE).t[0]
    start, end, offset = t0 + 5.0, t0 + 20.0, 0.01
    flags = ["--t_start", str(start), "--t_end", str(end), "--t_offset", str(offset)]
    PR = evo.metrics.PoseRelation

    def evo_pair() -> tuple[Any, Any]:
        ref = evo.file_interface.read_tum_trajectory_file(str(GT_FILE))
        est = evo.file_interface.read_tum_trajectory_file(str(EST_FILE))
        ref.reduce_to_time_range(start, end)
        return ref.sync_with(est, max_diff=MAX_DT, offset_2=offset)

    mine = _eval_json(tmp_path, *flags, "-a", "--n_to_align", "100")
    ref, est = evo_pair()
    est.align(ref, n=100)
    theirs = _evo_stats(evo.metrics.APE(PR.translation_part), (ref, est))
    assert mine["matched"] == ref.num_poses and _max_diff(mine["ate"]["errors"], theirs) < TOL

    mine = _eval_json(tmp_path, *flags, "--align_origin", "-r", "full")
    ref, est = evo_pair()
    est.align_origin(ref)
    theirs = _evo_stats(evo.metrics.APE(PR.full_transformation), (ref, est))
    assert _max_diff(mine["ate"]["errors"], theirs) < TOL


def test_save_results_writes_a_zip_evo_res_reads(evo: SimpleNamespace, tmp_path: Path) -> None:
    zip_path = tmp_path / "ape.zip"
    args = ["eval", str(GT_FILE), str(EST_FILE), "-a", "-r", "angle_deg"]
    result = CliRunner().invoke(app, [*args, "--save_results", str(zip_path)])
    assert result.exit_code == 0, result.output
    loaded = evo.file_interface.load_res_file(str(zip_path))
    assert loaded.info["label"] == "APE (deg)" and loaded.info["est_name"] == EST_FILE.name
    errors = loaded.np_arrays["error_array"]
    assert len(errors) == len(loaded.np_arrays["timestamps"]) == 786
    assert loaded.stats["rmse"] == pytest.approx(float(np.sqrt(np.mean(errors**2))))
    again = CliRunner().invoke(app, [*args, "--save_results", str(zip_path)])
    assert again.exit_code == 1 and "exists" in again.output  # never replaced without --force
    import subprocess
    import sys

    res = Path(sys.executable).with_name("evo_res")
    shown = subprocess.run(
        [str(res), str(zip_path), "--no_warnings"], capture_output=True, text=True
    )
    assert shown.returncode == 0 and "rmse" in shown.stdout, shown.stdout + shown.stderr


def _rocking(t: np.ndarray, lag: float = 0.0) -> Trajectory:
    """A camera rocking about all three axes (fr1/rpy's kind of motion), still in place, as
    it was ``lag`` s before each of ``t``."""
    u = t - lag
    angles = np.stack([0.4 * np.sin(3.1 * u), 0.3 * np.sin(4.3 * u + 1), 0.5 * np.sin(2.2 * u)])
    R = Rotation.from_euler("xyz", angles.T).as_matrix()
    return Trajectory(t, np.array([make_pose(r, np.zeros(3)) for r in R]))


def test_the_rotation_lag_finds_images_stamped_late():
    """Poses at 30 Hz stamps 16 ms after they were taken, with 0.3 deg noise and a 0.5 s gap,
    against a 100 Hz ground truth: the lag is found to 2 ms; a camera turning evenly, whose
    turn looks alike at every lag, gives none."""
    rng = np.random.default_rng(4)
    gt = _rocking(np.arange(0.0, 12.0, 0.01))
    t = np.arange(0.2, 11.8, 1 / 30)
    t = t[(t < 5.0) | (t > 5.5)]
    est = _rocking(t, lag=0.016)
    noise = Rotation.from_rotvec(rng.normal(0.0, np.radians(0.3), (len(t), 3))).as_matrix()
    est.poses[:, :3, :3] = est.poses[:, :3, :3] @ noise
    assert rotation_lag(est, gt) == pytest.approx(0.016, abs=0.002)
    assert rotation_lag(gt, gt) == pytest.approx(0.0, abs=0.001)
    even = Rotation.from_rotvec(np.outer(np.arange(0.0, 12.0, 0.01), [0, 0, 0.5])).as_matrix()
    spin = Trajectory(gt.t, np.array([make_pose(r, np.zeros(3)) for r in even]))
    assert rotation_lag(spin, spin) is None


def test_a_runs_evaluation_interpolates_the_ground_truth_where_it_can():
    """Estimates 30 ms after a 10 Hz ground truth's samples (frames at capture times before
    their stamps) are evaluated at their own times, between the samples; against a 1 Hz
    ground truth, too sparse for that, at the samples within 20 ms of them."""
    from fusion.pipeline.metrics import trajectory_evaluation

    def moving(t: np.ndarray) -> Trajectory:
        return Trajectory(t, np.array([make_pose(np.eye(3), np.array([x, 0.0, 0.0])) for x in t]))

    t = np.arange(0.0, 5.0, 0.1)
    est = moving(t[1:] - 0.03)  # at 1 m/s: nearest association would be 3 cm off
    result = trajectory_evaluation(est, moving(t))
    assert result.ate.poses == len(est) and result.ate.position_m.rmse < 1e-9
    frames = moving(np.arange(0.0, 5.0, 1 / 30) + 0.01)
    sparse = trajectory_evaluation(frames, moving(np.arange(6.0)))
    assert sparse.ate.poses == 5 and sparse.ate.position_m.rmse == pytest.approx(0.01)

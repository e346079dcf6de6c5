"""The mapping run's pose graph: it keeps what the measurements say, closes loops, refuses a
false closure, leaves out what nothing joins, and gives the landmarks their uncertainty."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
from pydantic import ValidationError

from fusion.evaluation import align_poses, pose_errors
from fusion.slam.config import SlamConfig
from fusion.slam.graph import MappingGraph
from fusion.slam.tracker import closure_candidates
from semantic.geometry import make_pose

ODOMETRY_COV = np.diag([1e-6] * 3 + [1e-4] * 3)  # 0.06 deg, 1 cm a keyframe
CLOSURE_COV = np.diag([1e-6] * 3 + [1e-6] * 3)


def circle(n: int = 24, radius: float = 2.0) -> np.ndarray:
    """(n, 4, 4) camera poses round a circle at 1.2 m, looking outwards, z up."""
    out = []
    for k in range(n):
        a = 2 * np.pi * k / n
        forward = np.array([np.cos(a), np.sin(a), 0.0])
        R = np.stack([np.cross(forward, [0, 0, 1.0]), [0, 0, -1.0], forward], axis=1)
        out.append(make_pose(R, [radius * np.cos(a), radius * np.sin(a), 1.2]))
    return np.array(out)


def up_in(T: np.ndarray) -> np.ndarray:
    return T[:3, :3].T @ np.array([0.0, 0.0, 9.81])


def chained(
    truth: np.ndarray, drift: np.ndarray | None = None, cov: np.ndarray = ODOMETRY_COV
) -> MappingGraph:
    """A graph of ``truth``'s keyframes chained by their relative poses, each step moved by
    ``drift`` (6,) in its tangent (a biased odometry) and claiming ``cov``, with gravity on
    every keyframe."""
    graph = MappingGraph(SlamConfig())
    for k, T in enumerate(truth):
        up = up_in(T)
        if k == 0:
            graph.add_keyframe(T, None, up)
        else:
            step = np.linalg.inv(truth[k - 1]) @ T
            if drift is not None:
                step = step @ gtsam.Pose3.Expmap(drift).matrix()
            graph.add_keyframe(graph.pose(k - 1) @ step, (step, cov), up)
        graph.update()
    return graph


def ate(poses: np.ndarray, truth: np.ndarray) -> float:
    A = align_poses(poses, truth)
    return float(np.sqrt(np.mean(pose_errors(A @ poses, truth)[0] ** 2)))


def test_exact_measurements_give_the_truth_and_a_loop_closure_removes_drift():
    truth = circle()
    assert ate(chained(truth).finish().poses, truth) < 1e-6
    # a biased odometry turning 0.3 deg a keyframe too far, as uncertain as it claims
    drift = np.r_[0.0, 0.005, 0.0, 0.0, 0.0, 0.0]
    honest = np.diag([0.005**2] * 3 + [1e-4] * 3)
    before = ate(chained(truth, drift, honest).finish().poses, truth)
    closed = chained(truth, drift, honest)
    for k in (6, 12, 18):  # the start seen again from round the loop
        T = np.linalg.inv(truth[0]) @ truth[k]
        assert closed.close("icp", 0, k, T, CLOSURE_COV).accepted
    result = closed.finish()
    assert before > 0.05 and ate(result.poses, truth) < 0.3 * before
    assert result.kept.all() and result.closures[0].accepted


def test_a_false_closure_is_refused_and_one_that_passes_the_gate_cannot_bend_the_map():
    """A closure 1 m and 20 deg off what the odometry says: the gate refuses it. One 12 cm off
    but claiming 5 cm passes the gate; the robust kernel keeps it from moving any keyframe
    beyond its own uncertainty (the odometry's), far less than the 12 cm it asks for."""
    truth = circle()
    graph = chained(truth)
    wrong = (
        np.linalg.inv(truth[0])
        @ truth[12]
        @ make_pose(gtsam.Rot3.Rz(np.deg2rad(20.0)).matrix(), [1.0, 0.0, 0.0])
    )
    refused = graph.close("icp", 0, 12, wrong, CLOSURE_COV)
    assert not refused.accepted and refused.d2 > SlamConfig().closure_gate
    clean = graph.finish().poses
    sly = chained(truth)
    off = np.linalg.inv(truth[0]) @ truth[12] @ make_pose(np.eye(3), [0.12, 0.0, 0.0])
    claimed = np.diag([1e-4] * 3 + [0.05**2 / SlamConfig().closure_scale ** 2] * 3)
    assert sly.close("icp", 0, 12, off, claimed).accepted
    moved = np.linalg.norm(sly.finish().poses[:, :3, 3] - clean[:, :3, 3], axis=1)
    chain_sigma = 0.01 * np.sqrt(12)  # 1 cm a keyframe, twelve keyframes from either end
    assert moved.max() < chain_sigma and moved.max() < 0.5 * 0.12


def test_rangefinder_heights_hold_a_climbing_odometry_to_the_floor():
    """An odometry that climbs 1 cm a keyframe: the ranges to the floor (a beam straight
    down from the camera, 2 cm noisy) keep every keyframe's height within a few cm."""
    truth = circle()
    drift = np.r_[0.0, 0.0, 0.0, 0.0, -0.01, 0.0]  # the camera's -y is up
    honest = np.diag([1e-6] * 3 + [0.01**2] * 3)
    down = make_pose(np.diag([1.0, -1.0, -1.0]), [0.0, 0.0, 0.0])  # its +z along world -z
    T_camera_rf = np.linalg.inv(truth[0]) @ make_pose(np.eye(3), truth[0][:3, 3]) @ down
    rng = np.random.default_rng(3)
    heights = []
    for use_ranges in (False, True):
        graph = MappingGraph(SlamConfig())
        for k, T in enumerate(truth):
            step = np.linalg.inv(truth[k - 1]) @ T @ gtsam.Pose3.Expmap(drift).matrix()
            odometry = None if k == 0 else (step, honest)
            guess = T if k == 0 else graph.pose(k - 1) @ step
            graph.add_keyframe(guess, odometry, up_in(T))
            if use_ranges:
                graph.add_range(k, T[2, 3] + rng.normal(0.0, 0.02), T_camera_rf, 0.02, 2.0)
            graph.update()
        heights.append(np.abs(graph.finish().poses[:, 2, 3] - truth[:, 2, 3]).max())
    assert heights[0] > 0.15 and heights[1] < 0.05


def test_a_segment_nothing_joins_is_left_out_and_a_closure_brings_it_back():
    truth = circle(12)
    for join in (False, True):
        graph = MappingGraph(SlamConfig())
        for k, T in enumerate(truth):
            step = None if k in (0, 6) else (np.linalg.inv(truth[k - 1]) @ T, ODOMETRY_COV)
            initial = T if k < 6 else T @ make_pose(np.eye(3), [0.5, 0.0, 0.0])  # lost
            graph.add_keyframe(initial, step, up_in(T))
            graph.update()
        if join:
            T = np.linalg.inv(truth[5]) @ truth[6]
            assert graph.close("icp", 5, 6, T, CLOSURE_COV).accepted  # any pose: it floats
        result = graph.finish()
        assert list(result.kept) == [True] * 6 + [join] * 6
        if join:
            assert ate(result.poses, truth) < 0.01


def test_landmarks_seen_from_several_keyframes_are_placed_with_their_uncertainty():
    truth = circle(8, 1.0)
    point = np.array([0.3, 0.2, 0.8])  # in the circle's middle: every keyframe sees it behind
    graph = MappingGraph(SlamConfig(landmark_floor=0.0))
    mark = None
    for k, T in enumerate(truth):
        step = None if k == 0 else (np.linalg.inv(truth[k - 1]) @ T, ODOMETRY_COV)
        graph.add_keyframe(T, step, up_in(T))
        p = (np.linalg.inv(T) @ np.r_[point, 1.0])[:3]
        mark = graph.observe(k, mark, "chair", p, np.eye(3) * 0.02**2)
        graph.update()
    result = graph.finish()
    assert len(result.landmark_positions) == 1 and result.landmark_observations[0] == 8
    np.testing.assert_allclose(result.landmark_positions[0], point, atol=1e-3)
    sigma = np.sqrt(np.linalg.eigvalsh(result.landmark_covariances[0]))
    # eight 2 cm observations (range and bearing) and the keyframes' own uncertainty
    assert np.all(sigma < 0.02) and np.all(sigma > 0.002)


def test_gravity_levels_the_world_even_from_a_tilted_first_guess():
    """The first keyframe's prior holds its position and heading only: its roll and pitch
    are the accelerometer's, so a start guessed 10 deg off level is set right."""
    truth = circle(8)
    graph = MappingGraph(SlamConfig())
    tilt = make_pose(gtsam.Rot3.Rx(np.deg2rad(10.0)).matrix(), np.zeros(3))
    for k, T in enumerate(truth):
        step = None if k == 0 else (np.linalg.inv(truth[k - 1]) @ T, ODOMETRY_COV)
        guess = T @ tilt if k == 0 else graph.pose(k - 1) @ step[0]
        graph.add_keyframe(guess, step, up_in(T))
        graph.update()
    poses = graph.finish().poses
    world_up = np.array([0.0, 0.0, 1.0])
    for T, P in zip(truth, poses, strict=True):
        assert np.degrees(np.arccos(np.clip(P[:3, 2] @ T[:3, 2], -1, 1))) < 0.5
        assert abs(P[:3, :3].T @ world_up @ (T[:3, :3].T @ world_up) - 1.0) < 1e-4


def test_closures_are_tried_with_old_keyframes_too_not_only_the_last_few():
    """Keyframes 1 s apart, the last ten nearest: of four candidates, two are the nearest of
    those at least loop_gap old (a loop), two the nearest of the rest."""
    age = np.arange(30.0, 0.0, -1.0)  # keyframe j is 30 - j s old
    options = [(0.05 * (30 - j) if j > 20 else 0.6 + 0.01 * j, j) for j in range(30)]
    cfg = SlamConfig(closure_candidates=4, loop_candidates=2, loop_gap=10.0)
    assert closure_candidates(options, age, cfg) == [0, 1, 29, 28]
    # without loop candidates, only the last few
    assert closure_candidates(options, age, cfg.model_copy(update={"loop_candidates": 0})) == [
        29,
        28,
        27,
        26,
    ]
    # too few old ones: the rest by distance; never more than closure_candidates
    few = [(d, j) for d, j in options if j == 5 or j >= 25]
    assert closure_candidates(few, age, cfg) == [5, 29, 28, 27]
    with pytest.raises(ValidationError, match="loop_candidates"):
        SlamConfig(closure_candidates=4, loop_candidates=5)

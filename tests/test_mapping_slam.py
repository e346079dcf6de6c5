"""Mapping without ground truth, end to end: a simulated survey mapped from its own sensors
places its landmarks where the world's objects are (after the one rigid alignment a map made
in its own frame needs), and odometry broken by frames without depth leaves out what no loop
closure joins, naming the frames."""

from __future__ import annotations

import shutil
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import HALF, SPARSE_MAPPING

from fusion.config import load_config, load_simulation_config
from fusion.evaluation import align_poses
from fusion.pipeline.mapping import build_map, map_sequence, trajectory_path
from semantic.io import read_tum_trajectory
from semantic.mapping.semantic_map import SemanticMap
from semantic.sim.evaluate import map_quality
from semantic.sim.simulate import simulate
from semantic.sim.world import load_world

pytestmark = pytest.mark.slow  # simulates and maps


@pytest.fixture(scope="module")
def survey(tmp_path_factory) -> Path:
    """The office's survey, 30 s at 5 Hz, half-size images, without its ground truth beside
    it (kept as truth.txt for the checks)."""
    tmp = tmp_path_factory.mktemp("survey")
    sim = load_simulation_config(None, [*HALF, "simulation.camera.fps=5"])
    simulate("office", tmp / "office", "mapping", 30.0, 1, sim, False)
    (tmp / "office" / "groundtruth.txt").rename(tmp / "truth.txt")
    return tmp / "office"


def test_a_map_without_ground_truth_puts_its_landmarks_on_the_objects(survey: Path, tmp_path: Path):
    out = tmp_path / "office.npz"
    smap = map_sequence(survey, out, load_config(None, SPARSE_MAPPING), progress=False)
    poses = smap.info["poses"]
    assert poses["source"] == "estimated" and poses["keyframes_kept"] == poses["keyframes"]
    assert poses["closures"]["icp"]["accepted"] > 0
    assert SemanticMap.load(out).info["poses"] == poses
    estimated = read_tum_trajectory(trajectory_path(out))
    truth = read_tum_trajectory(survey.parent / "truth.txt")
    T_true, ok = truth.interpolate(estimated.t, 0.1)
    A = align_poses(estimated.poses[ok], T_true[ok])
    error = np.linalg.norm((A @ estimated.poses[ok])[:, :3, 3] - T_true[ok][:, :3, 3], axis=1)
    assert np.sqrt(np.mean(error**2)) < 0.03, np.sqrt(np.mean(error**2))
    # the world's z = 0 is the floor, as with ground truth: only a turn and shift about z
    assert abs(A[2, 3]) < 0.05 and A[2, 2] > 0.999
    aligned = SemanticMap(
        **{**smap.__dict__, "positions": smap.positions @ A[:3, :3].T + A[:3, 3], "_indexes": {}}
    )
    quality = map_quality(aligned, load_world("office"))
    # the same survey mapped at its true poses: landmarks sit on the surfaces seen, off the
    # objects' centres by as much
    truth_map = build_map(
        load_config(None, SPARSE_MAPPING).reader.open(survey),
        load_config(None, SPARSE_MAPPING),
        truth,
        progress=False,
    ).map
    reference = map_quality(truth_map, load_world("office"))
    assert quality["recall"] >= min(0.9, reference["recall"]), (quality, reference)
    slack = quality["position_error_median_m"] - reference["position_error_median_m"]
    assert slack < 0.03, (quality, reference)
    assert "poses       estimated" in smap.summary()


def test_frames_without_depth_break_the_odometry_and_are_left_out(survey: Path, tmp_path: Path):
    """Four frames in the middle with blank depth: the first is still followed by the image
    corners of the frame before (whose depth places them), the next three have nothing to
    follow: no pose for them, named in one warning; the frames after are joined back by a
    loop closure to the ones before."""
    broken = Path(shutil.copytree(survey, tmp_path / survey.name))
    lines = [ln for ln in (broken / "depth.txt").read_text().splitlines() if ln[0] != "#"]
    for ln in lines[60:64]:
        path = broken / ln.split()[1]
        cv2.imwrite(
            str(path), np.zeros(cv2.imread(str(path), cv2.IMREAD_UNCHANGED).shape, np.uint16)
        )
    cfg = load_config(None, SPARSE_MAPPING)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        built = build_map(cfg.reader.open(broken), cfg, progress=False)
    texts = [str(w.message) for w in caught if "left out of the map" in str(w.message)]
    assert len(texts) == 1 and "frames 61-63" in texts[0], texts
    assert built.graph is not None and len(set(built.graph.segment)) >= 2  # the chain broke
    assert built.map.info["poses"]["segments_kept"] == built.map.info["poses"]["segments"]
    kept_t = set(np.round(built.trajectory.t, 6))
    all_t = np.round(cfg.reader.open(broken).timestamps, 6)
    assert set(all_t[61:64]).isdisjoint(kept_t)
    assert set(all_t[:61]) | set(all_t[64:]) <= kept_t  # rejoined


def test_the_mapping_tracker_keeps_a_kernel_of_its_own():
    """Localization's ICP keeps the Gaussian bulk at full weight; mapping's frame-to-keyframe
    ICP keeps the plain Cauchy kernel (slam.icp_robust_*), which maps real fr1/rpy better."""
    from fusion.slam.tracker import SlamTracker
    from semantic.io.calibration import load_calibration

    cfg = load_config(None, ["slam.icp_robust_width=4"])
    f = cfg.frontend
    calibration = load_calibration(Path("."), "freiburg1")
    tracker = SlamTracker(
        calibration, cfg.slam, f.odometry, f.icp, f.matching, f.pose, f.max_see_through
    )
    assert (tracker.icp.robust_core, tracker.icp.robust_width) == (0.0, 4.0)
    assert (f.icp.robust_core, f.icp.robust_width) == (2.5, 1.0)
    assert tracker.icp.max_correspondence_distance == f.icp.max_correspondence_distance


def test_a_segments_first_keyframe_is_de_skewed_by_the_first_step_tracked_from_it(tum_rpy: Path):
    """The first frame has no motion to de-skew its rolling-shutter cloud by; the step to the
    next frame gives one. On real fr1/rpy frames turning at 90 deg/s the first keyframe's cloud
    then lies where the ground truth's turn de-skews it, not a readout's turn away."""
    from fusion.pipeline.mapping import given_twist
    from fusion.slam.tracker import SlamTracker
    from semantic.frontend.graph import ObjectGraph
    from semantic.frontend.icp import depth_to_cloud
    from semantic.frontend.rolling_shutter import deskew

    cfg = load_config(None, [])
    f = cfg.frontend
    sequence = cfg.reader.open(tum_rpy)
    cal = sequence.calibration
    tracker = SlamTracker(cal, cfg.slam, f.odometry, f.icp, f.matching, f.pose, f.max_see_through)
    first, second = sequence.frame(12), sequence.frame(13)

    def nothing(t: float) -> ObjectGraph:
        none = np.zeros((0, 3))
        return ObjectGraph(t, np.zeros(0, str), np.zeros(0), none, np.zeros((0, 3, 3)), [], none)

    tracker.add(first, nothing(first.timestamp))
    raw = depth_to_cloud(first.depth, cal.camera, f.icp.pixel_stride, f.icp.max_depth)
    assert np.array_equal(tracker.keyframes[0].cloud, raw)  # no motion known yet
    assert tracker.add(second, nothing(second.timestamp)).keyframe == 0
    truth = deskew(
        raw, cal.camera, given_twist(sequence.groundtruth, first, 0.05), cal.depth_readout
    )
    moved = np.linalg.norm(truth - raw, axis=1)
    left = np.linalg.norm(tracker.keyframes[0].cloud - truth, axis=1)
    assert np.median(moved) > 0.01  # m: a centimetre at the median, 3.6 at the edges
    assert np.median(left) < np.median(moved) / 3  # the odometry's turn, not the truth's


def test_a_loop_closure_by_icp_is_measured_both_ways(tum_rpy: Path):
    """ICP of one keyframe's cloud against another's errs in directions that turn over when
    the roles swap; a closure averages the two. On real fr1/rpy keyframe-like pairs (every 6th
    frame against the 1st, 2nd and 3rd such after it, clouds placed by the ground truth, ICP
    from the true relative pose) it lands nearer the ground truth's relative pose than the
    one way does: median 1.27 -> 1.09 cm."""
    from fusion.pipeline.mapping import depth_in_color_camera, given_twist
    from fusion.slam.tracker import SlamTracker, _Keyframe
    from semantic.frontend.icp import depth_to_cloud, refine
    from semantic.frontend.rolling_shutter import deskew

    cfg = load_config(None, [])
    f = cfg.frontend
    sequence = cfg.reader.open(tum_rpy)
    cal, truth = sequence.calibration, sequence.groundtruth
    tracker = SlamTracker(cal, cfg.slam, f.odometry, f.icp, f.matching, f.pose, f.max_see_through)
    T_truth, _ = truth.interpolate(sequence.timestamps, 0.05)

    def keyframe(n: int) -> _Keyframe:
        frame = sequence.frame(n)
        cloud = depth_to_cloud(frame.depth, cal.camera, f.icp.pixel_stride, f.icp.max_depth)
        cloud = deskew(cloud, cal.camera, given_twist(truth, frame, 0.05), cal.depth_readout)
        D = depth_in_color_camera(truth, T_truth[n], frame, 0.05)
        return _Keyframe(frame.timestamp, n, cloud @ D[:3, :3].T + D[:3, 3])

    keyframes = {n: keyframe(n) for n in range(0, len(sequence), 6)}
    one_way, both_ways = [], []
    for i in keyframes:
        for j in (i + 6, i + 12, i + 18):
            if j not in keyframes:
                continue
            tracker.keyframes = [keyframes[i], keyframes[j]]
            T_true = np.linalg.inv(T_truth[i]) @ T_truth[j]
            forward = refine(
                keyframes[j].cloud, tracker._target(0), T_true, tracker._residual, tracker.icp
            )
            if not forward.accepted or forward.weak_directions:
                continue
            averaged = tracker._both_ways(0, 1, forward.T, forward.covariance)
            one_way.append(np.linalg.norm(forward.T[:3, 3] - T_true[:3, 3]))
            both_ways.append(np.linalg.norm(averaged[:3, 3] - T_true[:3, 3]))
    assert len(one_way) >= 50
    assert np.median(both_ways) < 0.9 * np.median(one_way)

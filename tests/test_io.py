"""Sequence readers and writer: synthetic round trip, real TUM slices, bad input, trajectories
and colour/depth association."""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from semantic.errors import CalibrationError, InputError
from semantic.geometry import make_pose, poses_to_tum, rotation_angle
from semantic.io import (
    SequenceWriter,
    Trajectory,
    TumSequence,
    open_sequence,
    read_tum_trajectory,
    write_tum_trajectory,
)
from semantic.io.associate import associate
from semantic.io.calibration import TUM_CAMERAS
from semantic.io.textfile import read_numbers, read_table
from semantic.io.writer import FrameEncoder
from semantic.types import Calibration, CameraIntrinsics, Detection, ImuNoise, RangefinderSpec

# ---------------------------------------------------------------------------------------------
# independent helpers (no semfuse code): raw text parsing, quaternions, slerp


def raw_rows(path: Path) -> list[tuple[int, list[str]]]:
    """(line number, fields) of every data line of a TUM text file."""
    out = []
    for number, line in enumerate(path.read_text().split("\n"), start=1):
        if line.strip() and not line.lstrip().startswith("#"):
            out.append((number, line.split()))
    return out


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    x, y, z, w = np.asarray(q, float) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def slerp(q0: np.ndarray, q1: np.ndarray, u: float) -> np.ndarray:
    q0 = np.asarray(q0, float) / np.linalg.norm(q0)
    q1 = np.asarray(q1, float) / np.linalg.norm(q1)
    dot = float(q0 @ q1)
    if dot < 0.0:  # same rotation, shorter arc
        q1, dot = -q1, -dot
    theta = np.arccos(min(dot, 1.0))
    if theta < 1e-12:
        return q0
    q = (np.sin((1 - u) * theta) * q0 + np.sin(u * theta) * q1) / np.sin(theta)
    return q / np.linalg.norm(q)


def edit_line(path: Path, number: int, new: str) -> None:
    """Replace line ``number`` (1-based) of a text file."""
    lines = path.read_text().split("\n")
    lines[number - 1] = new
    path.write_text("\n".join(lines))


def data_line(path: Path, k: int) -> tuple[int, list[str]]:
    """Line number and fields of the k-th data line (0-based)."""
    return raw_rows(path)[k]


def reference_associate(a: list[float], b: list[float], max_dt: float) -> list[tuple[int, int]]:
    """TUM's associate.py, brute force: all candidates, sorted by (difference, a, b), greedy."""
    candidates = sorted(
        (abs(x - y), i, j) for i, x in enumerate(a) for j, y in enumerate(b) if abs(x - y) <= max_dt
    )
    used_a, used_b, pairs = set(), set(), []
    for _, i, j in candidates:
        if i not in used_a and j not in used_b:
            used_a.add(i)
            used_b.add(j)
            pairs.append((i, j))
    return sorted(pairs)


# ---------------------------------------------------------------------------------------------
# synthetic sequence written with SequenceWriter

W, H = 64, 48
# frame times: two fall on IMU sample times (boundary t == frame time), one is not a whole
# microsecond (the writer stamps it to 1 us, ground truth included)
FRAME_T = 1000.0 + np.array([0.1, 0.35, 0.6000004, 0.85, 1.1, 1.35])
CLASSES = ("chair", "table", "tv_monitor")


@dataclass
class Synthetic:
    folder: Path
    calibration: Calibration
    t: np.ndarray  # frame times as written (1 us)
    color: list[np.ndarray]
    depth: list[np.ndarray]
    detections: list[list[Detection]]
    poses: np.ndarray
    t_imu: np.ndarray
    gyro: np.ndarray
    accel: np.ndarray
    t_acc: np.ndarray
    acc: np.ndarray
    t_range: np.ndarray
    ranges: np.ndarray


def synthetic_calibration() -> Calibration:
    camera = CameraIntrinsics(W, H, 50.5, 51.25, 31.7, 23.9, (0.1, -0.05, 0.001, 0.002, 0.01))
    T_body_camera = make_pose(
        Rotation.from_euler("xyz", [-90, 0, -90], degrees=True).as_matrix(),
        np.array([0.05, -0.01, 0.02]),
    )
    rangefinder = RangefinderSpec(
        make_pose(Rotation.from_euler("x", 180, degrees=True).as_matrix(), [0, 0, -0.03]),
        0.05,
        8.0,
    )
    imu = ImuNoise(200.0, 1.7e-4, 2.0e-3, 1.9e-5, 3.0e-3)
    # not axis-aligned: every value in accelerometer.txt differs from the camera-frame one
    R_camera_accelerometer = Rotation.from_euler("zyx", [177.0, 2.0, -3.0], degrees=True)
    return Calibration(
        camera, T_body_camera, rangefinder, imu, 9.80665, R_camera_accelerometer.as_matrix()
    )


def write_synthetic(folder: Path, seed: int = 0) -> Synthetic:
    rng = np.random.default_rng(seed)
    calib = synthetic_calibration()
    n = len(FRAME_T)
    colors = [rng.integers(0, 256, (H, W, 3), dtype=np.uint8) for _ in range(n)]
    depths = []
    for _ in range(n):
        d = rng.uniform(0.3, 6.0, (H, W))
        d[rng.random((H, W)) < 0.2] = 0.0
        d[0, 0] = np.nan  # no measurement
        d[0, 1] = 20.0  # beyond 16-bit range at 5000/m: no measurement
        depths.append(d)
    detections = []
    for k in range(n):
        dets = []
        for _ in range(0 if k == 1 else int(rng.integers(1, 4))):
            x = np.sort(rng.uniform(0, W, 2))
            y = np.sort(rng.uniform(0, H, 2))
            box = np.array([x[0], y[0], x[1], y[1]])
            dets.append(Detection(str(rng.choice(CLASSES)), float(rng.uniform(0.2, 1.0)), box))
        detections.append(dets)
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, :3, :3] = Rotation.random(n, random_state=seed).as_matrix()
    poses[:, :3, 3] = rng.normal(0, 2, (n, 3))
    t_imu = 1000.0 + np.arange(0, 300) / 200.0  # past the last frame too
    gyro, accel = rng.normal(0, 1, (len(t_imu), 3)), rng.normal(0, 9, (len(t_imu), 3))
    t_acc = 1000.0 + 0.0025 + np.arange(0, 150) / 100.0
    acc = rng.normal(0, 9, (len(t_acc), 3))
    t_range = 1000.001 + np.arange(0, 30) / 20.0
    ranges = rng.uniform(0.1, 5.0, len(t_range))
    with SequenceWriter(folder, calib) as writer:
        writer.ensure_lists(("detections.txt",))
        done = 0
        for k in range(n):
            # sensors first, as a live recorder would: everything up to this frame's time
            upto = np.searchsorted(t_imu, FRAME_T[k], side="right")
            writer.add_imu(t_imu[done:upto], gyro[done:upto], accel[done:upto])
            done = upto
            writer.add_frame(FRAME_T[k], colors[k], depths[k], detections[k], poses[k])
        writer.add_imu(t_imu[done:], gyro[done:], accel[done:])
        writer.add_accel(t_acc, acc)
        writer.add_ranges(t_range, ranges)
    return Synthetic(
        folder,
        calib,
        np.round(FRAME_T, 6),
        colors,
        depths,
        detections,
        poses,
        np.round(t_imu, 6),
        gyro,
        accel,
        np.round(t_acc, 6),
        acc,
        np.round(t_range, 6),
        ranges,
    )


@pytest.fixture
def synthetic(tmp_path: Path) -> Synthetic:
    return write_synthetic(tmp_path / "synthetic_seq")


def test_round_trip_frames_and_images(synthetic: Synthetic) -> None:
    seq = open_sequence(synthetic.folder)
    assert len(seq) == len(FRAME_T)
    np.testing.assert_array_equal(seq.timestamps, synthetic.t)
    frames = list(seq)
    assert [f.index for f in frames] == list(range(len(FRAME_T)))
    for k, f in enumerate(frames):
        assert f.timestamp == synthetic.t[k] and f.depth_timestamp == synthetic.t[k]
        assert f.color.dtype == np.uint8 and f.color.shape == (H, W, 3)
        np.testing.assert_array_equal(f.color, synthetic.color[k])  # PNG is lossless
        assert f.depth.dtype == np.float32 and f.depth.shape == (H, W)
        d = synthetic.depth[k]
        measured = np.isfinite(d) & (d > 0) & (d * 5000 <= 65535)
        assert np.all(f.depth[~measured] == 0.0)
        assert np.all(f.depth[measured] > 0.0)
        assert np.abs(f.depth[measured] - d[measured]).max() <= 0.5 / 5000 + 1e-6


def test_round_trip_poses_detections_calibration(synthetic: Synthetic) -> None:
    seq = TumSequence(synthetic.folder)
    c = seq.calibration
    assert c.camera == synthetic.calibration.camera
    np.testing.assert_allclose(c.T_body_camera, synthetic.calibration.T_body_camera, atol=1e-12)
    assert c.imu == synthetic.calibration.imu and c.gravity == synthetic.calibration.gravity
    np.testing.assert_array_equal(
        c.R_camera_accelerometer, synthetic.calibration.R_camera_accelerometer
    )
    assert c.rangefinder.min_range == 0.05 and c.rangefinder.max_range == 8.0
    gt_poses, gt_valid = seq.groundtruth_at_frames
    assert gt_valid.all()  # frames 0.25 s apart > 0.1 s max gap: only exact times are valid
    for k, f in enumerate(seq):
        # written with 9 decimals: translation to 5e-10, quaternion components to 5e-10
        T = f.groundtruth
        assert T is not None
        np.testing.assert_allclose(T[:3, 3], synthetic.poses[k][:3, 3], rtol=0, atol=1e-9)
        R_err = T[:3, :3].T @ synthetic.poses[k][:3, :3]
        assert rotation_angle(R_err) < 3e-9
        np.testing.assert_allclose(
            poses_to_tum(T)[0, 3:], poses_to_tum(synthetic.poses[k])[0, 3:], rtol=0, atol=1e-9
        )
        want = synthetic.detections[k]
        assert f.detections is not None and len(f.detections) == len(want)
        for got, exp in zip(f.detections, want, strict=True):
            assert got.class_name == exp.class_name
            assert got.score == pytest.approx(exp.score, abs=5e-5 + 1e-12)
            np.testing.assert_allclose(got.box, exp.box, rtol=0, atol=5e-3 + 1e-9)
    assert synthetic.detections[1] == [] and seq.frame(1).detections == []


def test_round_trip_sensor_slicing(synthetic: Synthetic) -> None:
    s = synthetic
    frames = list(open_sequence(s.folder))
    prev = -np.inf
    n_imu = 0
    for f in frames:
        sel = (s.t_imu > prev) & (s.t_imu <= f.timestamp)
        np.testing.assert_allclose(f.imu.t, s.t_imu[sel], rtol=0, atol=1e-9)
        np.testing.assert_allclose(f.imu.gyro, s.gyro[sel], rtol=0, atol=5e-10)
        np.testing.assert_allclose(f.imu.accel, s.accel[sel], rtol=0, atol=5e-10)
        assert np.all(f.imu.t > prev) and np.all(f.imu.t <= f.timestamp)
        sel = (s.t_acc > prev) & (s.t_acc <= f.timestamp)
        np.testing.assert_allclose(f.accel.t, s.t_acc[sel], rtol=0, atol=1e-9)
        # written in sensor axes to 9 decimals, then rotated back: up to sqrt(3) * 5e-10
        np.testing.assert_allclose(f.accel.accel, s.acc[sel], rtol=0, atol=1e-9)
        sel = (s.t_range > prev) & (s.t_range <= f.timestamp)
        np.testing.assert_allclose(f.ranges.t, s.t_range[sel], rtol=0, atol=1e-9)
        np.testing.assert_allclose(f.ranges.range, s.ranges[sel], rtol=0, atol=5e-7)
        n_imu += len(f.imu)
        prev = f.timestamp
    # a sample at exactly a frame time belongs to that frame, not the next
    assert frames[0].imu.t[-1] == frames[0].timestamp
    assert frames[1].imu.t[-1] == frames[1].timestamp
    assert n_imu == np.count_nonzero(s.t_imu <= frames[-1].timestamp)
    # random access: the default window starts at the previous frame
    f3 = open_sequence(s.folder).frame(3)
    np.testing.assert_array_equal(f3.imu.t, frames[3].imu.t)
    # the first frame has every sample up to its time
    assert frames[0].imu.t[0] == s.t_imu[0]
    last = open_sequence(s.folder).frame(-1)
    assert last.index == len(frames) - 1
    np.testing.assert_array_equal(last.imu.t, frames[-1].imu.t)
    with pytest.raises(IndexError):
        open_sequence(s.folder).frame(len(frames))


def test_sequence_without_optional_files(synthetic: Synthetic) -> None:
    for name in ("imu.txt", "accelerometer.txt", "range.txt", "detections.txt", "groundtruth.txt"):
        (synthetic.folder / name).unlink()
    seq = open_sequence(synthetic.folder)
    assert seq.groundtruth is None and seq.detections is None
    assert seq.groundtruth_at_frames is None
    f = next(iter(seq))
    assert f.imu is None and f.accel is None and f.ranges is None
    assert f.detections is None and f.groundtruth is None


def test_empty_lists_read_as_no_samples(tmp_path: Path) -> None:
    """Header-only lists (ensure_lists writes them) are empty, not an error."""
    calib = synthetic_calibration()
    rng = np.random.default_rng(1)
    with SequenceWriter(tmp_path / "seq", calib) as writer:
        writer.ensure_lists(("detections.txt", "groundtruth.txt", "imu.txt", "range.txt"))
        writer.add_frame(5.0, rng.integers(0, 255, (H, W, 3), np.uint8), np.ones((H, W)))
    seq = open_sequence(tmp_path / "seq")
    f = next(iter(seq))
    assert f.detections == [] and f.groundtruth is None
    assert len(f.imu) == 0 and f.imu.gyro.shape == (0, 3) and len(f.ranges) == 0
    assert len(seq.groundtruth) == 0 and not seq.groundtruth_at_frames[1].any()


def test_jpeg_colour_round_trip(tmp_path: Path) -> None:
    calib = synthetic_calibration()
    yy, xx = np.mgrid[0:H, 0:W]
    color = np.stack([xx * 4, yy * 5, (xx + yy) * 2], axis=-1).astype(np.uint8)
    with SequenceWriter(tmp_path / "jpg", calib, FrameEncoder(5000.0, "jpg")) as writer:
        writer.add_frame(1.0, color, np.full((H, W), 1.5))
    assert "rgb/1.000000.jpg" in (tmp_path / "jpg" / "rgb.txt").read_text()
    f = next(iter(open_sequence(tmp_path / "jpg")))
    assert f.color.dtype == np.uint8
    assert np.abs(f.color.astype(int) - color).mean() < 3.0
    np.testing.assert_array_equal(f.depth, np.float32(1.5))


def test_a_writer_that_does_not_finish_leaves_a_partial_sequence(tmp_path: Path) -> None:
    """An interrupt mid-write: the frames written read back, with a warning that the folder
    is partial; a writer that finishes leaves no marker; two writers cannot share a folder."""
    calib = synthetic_calibration()
    color, depth = np.zeros((H, W, 3), np.uint8), np.ones((H, W))
    with pytest.raises(KeyboardInterrupt), SequenceWriter(tmp_path / "cut", calib) as writer:
        writer.add_frame(1.0, color, depth)
        writer.add_frame(2.0, color, depth)
        raise KeyboardInterrupt
    with pytest.warns(UserWarning, match="partial sequence"):
        assert len(open_sequence(tmp_path / "cut")) == 2
    with SequenceWriter(tmp_path / "whole", calib) as writer:
        writer.add_frame(1.0, color, depth)
        with pytest.raises(InputError, match="another writer"):
            SequenceWriter(tmp_path / "whole", calib)
    assert [p.name for p in (tmp_path / "whole").iterdir() if p.name.startswith(".")] == []


def test_writer_refuses_what_it_could_not_read_back(tmp_path: Path) -> None:
    calib = synthetic_calibration()
    color, depth = np.zeros((H, W, 3), np.uint8), np.ones((H, W))
    with SequenceWriter(tmp_path / "seq", calib) as writer:
        writer.add_frame(2.0, color, depth)
        with pytest.raises(ValueError, match="not after"):
            writer.add_frame(2.0000001, color, depth)  # same stamp at 1 us
        with pytest.raises(ValueError, match="white space"):
            writer.add_frame(3.0, color, depth, [Detection("tv monitor", 0.5, np.zeros(4))])
        with pytest.raises(ValueError, match="sizes differ"):
            writer.add_frame(4.0, color, np.ones((H // 2, W // 2)))
    assert len(open_sequence(tmp_path / "seq")) == 1


# ---------------------------------------------------------------------------------------------
# real TUM slices


def test_desk_calibration_association_and_images(tum_desk: Path) -> None:
    seq = open_sequence(tum_desk)
    assert len(seq) == 9 and seq.name == "tum_fr1_desk_9"
    assert seq.calibration.camera == TUM_CAMERAS["freiburg1"]
    cam = seq.calibration.camera
    assert (cam.fx, cam.fy, cam.cx, cam.cy) == (517.3, 516.5, 318.6, 255.3)
    assert cam.distortion == (0.2624, -0.9531, -0.0054, 0.0026, 1.1633)

    rgb = [(float(f[0]), f[1]) for _, f in raw_rows(tum_desk / "rgb.txt")]
    depth = [(float(f[0]), f[1]) for _, f in raw_rows(tum_desk / "depth.txt")]
    # brute force: every rgb's nearest depth, kept when within 20 ms and mutually nearest
    expected = []
    for i, (ta, _) in enumerate(rgb):
        j = min(range(len(depth)), key=lambda j: abs(depth[j][0] - ta))
        i_back = min(range(len(rgb)), key=lambda i: abs(rgb[i][0] - depth[j][0]))
        if abs(depth[j][0] - ta) <= 0.02 and i_back == i:
            expected.append((i, j))
    assert len(expected) == 9
    assert expected == reference_associate([a for a, _ in rgb], [b for b, _ in depth], 0.02)
    frames = list(seq)
    for f, (i, j) in zip(frames, expected, strict=True):
        # paired by the depth stamps, but TUM's Kinect depth counts as taken with its colour,
        # both captured fr1's latency before the colour stamp
        captured = rgb[i][0] - seq.calibration.color_latency
        assert f.timestamp == captured and f.depth_timestamp == captured
        assert seq.calibration.depth_with_color and abs(depth[j][0] - rgb[i][0]) > 0
        assert f.color.shape == (480, 640, 3) and f.color.dtype == np.uint8
        raw = cv2.imread(str(tum_desk / depth[j][1]), cv2.IMREAD_UNCHANGED)
        np.testing.assert_array_equal(f.depth, raw.astype(np.float32) / np.float32(5000))
        assert f.depth.min() == 0.0 and 0.3 < np.median(f.depth[f.depth > 0]) < 5.0
        assert f.detections is None and f.imu is None and f.ranges is None


def test_desk_groundtruth_interpolated_like_manual_slerp(tum_desk: Path) -> None:
    gt_rows = raw_rows(tum_desk / "groundtruth.txt")
    t_gt = np.array([float(f[0]) for _, f in gt_rows])
    values = np.array([[float(v) for v in f[1:]] for _, f in gt_rows])
    seq = open_sequence(tum_desk)
    assert len(seq.groundtruth) == len(gt_rows)
    for f in seq:
        k = int(np.searchsorted(t_gt, f.timestamp, side="right")) - 1
        t0, t1 = t_gt[k], t_gt[k + 1]
        assert t0 <= f.timestamp < t1 and t1 - t0 < 0.1
        u = (f.timestamp - t0) / (t1 - t0)
        position = (1 - u) * values[k, :3] + u * values[k + 1, :3]
        R = quat_to_matrix(slerp(values[k, 3:], values[k + 1, 3:], u))
        assert f.groundtruth is not None
        np.testing.assert_allclose(f.groundtruth[:3, 3], position, rtol=0, atol=1e-9)
        np.testing.assert_allclose(f.groundtruth[:3, :3], R, rtol=0, atol=1e-6)
        np.testing.assert_array_equal(f.groundtruth[3], [0, 0, 0, 1])


def test_cabinet_detections_and_keyframe_groundtruth(tum_cabinet: Path) -> None:
    seq = open_sequence(tum_cabinet)
    assert len(seq) == 58
    assert seq.calibration.camera == TUM_CAMERAS["freiburg3"]
    assert not seq.calibration.camera.is_distorted
    dets: dict[float, list[list[str]]] = {}
    for _, f in raw_rows(tum_cabinet / "detections.txt"):
        dets.setdefault(float(f[0]), []).append(f[1:])
    gt = {
        float(f[0]): [float(v) for v in f[1:]] for _, f in raw_rows(tum_cabinet / "groundtruth.txt")
    }
    n_boxes = 0
    for f in seq:
        assert f.color.shape == (480, 640, 3) and f.color.dtype == np.uint8
        want = dets.get(f.timestamp, [])
        assert len(f.detections) == len(want)
        for got, row in zip(f.detections, want, strict=True):
            assert got.class_name == row[0] and got.score == float(row[1])
            np.testing.assert_array_equal(got.box, [float(v) for v in row[2:]])
        n_boxes += len(f.detections)
        # keyframes are ~0.67 s apart, more than the 0.1 s gap: exact times still count
        row = gt[f.timestamp]
        assert f.groundtruth is not None
        np.testing.assert_allclose(f.groundtruth[:3, 3], row[:3], rtol=0, atol=1e-12)
        np.testing.assert_allclose(f.groundtruth[:3, :3], quat_to_matrix(row[3:]), atol=1e-9)
    assert n_boxes == sum(len(v) for v in dets.values()) > 0
    # between keyframes the gap is too large: not interpolated
    mid = (seq.timestamps[:-1] + seq.timestamps[1:]) / 2
    poses, valid = seq.groundtruth.interpolate(mid, 0.1)
    assert not valid.any() and np.all(poses == np.eye(4))


# ---------------------------------------------------------------------------------------------
# bad input: one InputError naming the file and the line


def expect_error(folder: Path, where: str, iterate: bool = False, **kwargs) -> InputError:
    with pytest.raises(InputError) as info:
        seq = TumSequence(folder, **kwargs)
        if iterate:
            list(seq)
    assert where in str(info.value), str(info.value)
    return info.value


def test_wrong_column_count(desk_copy: Path) -> None:
    line, fields = data_line(desk_copy / "rgb.txt", 4)
    edit_line(desk_copy / "rgb.txt", line, " ".join(fields + ["extra"]))
    err = expect_error(desk_copy, f"rgb.txt:{line}")
    assert err.line == line and "expected 2 fields, found 3" in str(err)


@pytest.mark.parametrize(("name", "column"), [("groundtruth.txt", 2), ("depth.txt", 0)])
def test_nan(desk_copy: Path, name: str, column: int) -> None:
    line, fields = data_line(desk_copy / name, 7)
    fields[column] = "nan"
    edit_line(desk_copy / name, line, " ".join(fields))
    assert "NaN" in str(expect_error(desk_copy, f"{name}:{line}"))


def test_duplicate_timestamp(desk_copy: Path) -> None:
    path = desk_copy / "depth.txt"
    _, previous = data_line(path, 4)
    line, fields = data_line(path, 5)
    edit_line(path, line, f"{previous[0]} {fields[1]}")
    assert "duplicate" in str(expect_error(desk_copy, f"depth.txt:{line}"))


def test_non_monotonic_timestamp(desk_copy: Path) -> None:
    path = desk_copy / "rgb.txt"
    line_a, a = data_line(path, 5)
    line_b, b = data_line(path, 6)
    edit_line(path, line_a, " ".join(b))
    edit_line(path, line_b, " ".join(a))
    assert "non-monotonic" in str(expect_error(desk_copy, f"rgb.txt:{line_b}"))


def test_non_monotonic_groundtruth(desk_copy: Path) -> None:
    path = desk_copy / "groundtruth.txt"
    line, fields = data_line(path, 100)
    _, earlier = data_line(path, 50)
    edit_line(path, line, " ".join([earlier[0]] + fields[1:]))
    assert "non-monotonic" in str(expect_error(desk_copy, f"groundtruth.txt:{line}"))


def test_missing_image_file(desk_copy: Path) -> None:
    line, fields = data_line(desk_copy / "rgb.txt", 7)
    (desk_copy / fields[1]).unlink()
    err = expect_error(desk_copy, f"rgb.txt:{line}")
    assert fields[1] in str(err) and "not found" in str(err)


def test_corrupt_png_is_reported_lazily(desk_copy: Path) -> None:
    line, fields = data_line(desk_copy / "rgb.txt", 5)
    (desk_copy / fields[1]).write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(range(256)) * 4)
    seq = TumSequence(desk_copy)  # opening decodes nothing
    seq.frame(4)
    with pytest.raises(InputError) as info:
        seq.frame(5)
    assert f"rgb.txt:{line}" in str(info.value) and fields[1] in str(info.value)
    assert "unreadable" in str(info.value)


def test_corrupt_depth_png(desk_copy: Path) -> None:
    line, fields = data_line(desk_copy / "depth.txt", 2)
    (desk_copy / fields[1]).write_bytes(b"not a png")
    err = expect_error(desk_copy, f"depth.txt:{line}", iterate=True)
    assert fields[1] in str(err)


def test_depth_map_listed_as_colour(desk_copy: Path) -> None:
    """A 16-bit image in rgb.txt is refused, not silently scaled to 8 bits."""
    line, fields = data_line(desk_copy / "rgb.txt", 3)
    _, depth_fields = data_line(desk_copy / "depth.txt", 3)
    edit_line(desk_copy / "rgb.txt", line, f"{fields[0]} {depth_fields[1]}")
    assert "uint16" in str(expect_error(desk_copy, f"rgb.txt:{line}", iterate=True))


def test_depth_size_differs_from_colour(desk_copy: Path) -> None:
    """Found in the header, before the pixels are decoded: the calibration is the colour's."""
    line, fields = data_line(desk_copy / "depth.txt", 3)
    cv2.imwrite(str(desk_copy / fields[1]), np.full((240, 320), 5000, np.uint16))
    err = expect_error(desk_copy, f"depth.txt:{line}", iterate=True)
    assert str(err).endswith(
        f"depth image {desk_copy / fields[1]} is 320x240, the calibration says 640x480"
    )


def test_image_size_differs_from_calibration(desk_copy: Path) -> None:
    line, fields = data_line(desk_copy / "rgb.txt", 3)
    _, depth_fields = data_line(desk_copy / "depth.txt", 3)
    cv2.imwrite(str(desk_copy / fields[1]), np.zeros((240, 320, 3), np.uint8))
    cv2.imwrite(str(desk_copy / depth_fields[1]), np.full((240, 320), 5000, np.uint16))
    err = expect_error(desk_copy, f"rgb.txt:{line}", iterate=True)
    assert str(err).endswith(
        f"image {desk_copy / fields[1]} is 320x240, the calibration says 640x480"
    )


def test_missing_rgb_list(desk_copy: Path) -> None:
    (desk_copy / "rgb.txt").unlink()
    assert "not found" in str(expect_error(desk_copy, "rgb.txt"))


def test_unknown_folder_name_without_calibration(tum_desk: Path, tmp_path: Path) -> None:
    import shutil

    folder = Path(shutil.copytree(tum_desk, tmp_path / "office_desk"))
    with pytest.raises(CalibrationError) as info:
        TumSequence(folder)
    assert "calibration.yaml" in str(info.value)
    assert TumSequence(folder, camera="fr1").calibration.camera == TUM_CAMERAS["freiburg1"]
    assert TumSequence(folder, camera="freiburg3").calibration.camera == TUM_CAMERAS["freiburg3"]
    with pytest.raises(CalibrationError, match="unknown camera"):
        TumSequence(folder, camera="freiburg4")


def test_missing_folder(tmp_path: Path) -> None:
    expect_error(tmp_path / "nowhere_fr1", "nowhere_fr1")


def test_no_association_names_depth_list(desk_copy: Path) -> None:
    assert "no depth image" in str(expect_error(desk_copy, "depth.txt", max_association_dt=1e-3))


def test_detection_errors(cabinet_copy: Path) -> None:
    path = cabinet_copy / "detections.txt"
    line, fields = data_line(path, 3)
    original = " ".join(fields)
    edit_line(path, line, " ".join([str(float(fields[0]) + 0.1)] + fields[1:]))
    assert "no colour image" in str(expect_error(cabinet_copy, f"detections.txt:{line}"))
    edit_line(path, line, " ".join(fields[:2] + ["1.5"] + fields[3:]))
    assert "outside [0, 1]" in str(expect_error(cabinet_copy, f"detections.txt:{line}"))
    edit_line(path, line, " ".join(fields[:3] + [fields[5], fields[4], fields[3], fields[6]]))
    assert "out of order" in str(expect_error(cabinet_copy, f"detections.txt:{line}"))
    edit_line(path, line, original)
    _, later = data_line(path, 10)
    edit_line(path, line, " ".join([later[0]] + fields[1:]))
    assert "non-monotonic" in str(expect_error(cabinet_copy, f"detections.txt:{line + 1}"))


def test_sensor_list_errors(synthetic: Synthetic) -> None:
    imu = synthetic.folder / "imu.txt"
    line, fields = data_line(imu, 10)
    edit_line(imu, line, " ".join(fields[:6]))
    expect_error(synthetic.folder, f"imu.txt:{line}")
    edit_line(imu, line, " ".join(fields[:3] + ["inf"] + fields[4:]))
    expect_error(synthetic.folder, f"imu.txt:{line}")
    edit_line(imu, line, " ".join(fields[:3] + ["1,5"] + fields[4:]))
    assert "not a number" in str(expect_error(synthetic.folder, f"imu.txt:{line}"))
    edit_line(imu, line, " ".join(fields))
    rng = synthetic.folder / "range.txt"
    line, fields = data_line(rng, 4)
    edit_line(rng, line, f"{fields[0]} -0.5")
    assert "negative" in str(expect_error(synthetic.folder, f"range.txt:{line}"))


def test_line_numbers_count_comments_blank_lines_and_odd_whitespace(desk_copy: Path) -> None:
    path = desk_copy / "rgb.txt"
    text = path.read_text().split("\n")
    # a form feed inside a comment must not shift the line count (str.splitlines would)
    text.insert(1, "# page\x0cbreak")
    text.insert(2, "")
    path.write_text("\n".join(text).replace("\n", "\r\n"))
    line, fields = data_line(path, 2)
    assert line == 8
    edit_line(path, line, fields[0] + " x y")
    expect_error(desk_copy, "rgb.txt:8")


# ---------------------------------------------------------------------------------------------
# trajectories


def random_trajectory(n: int, t0: float, seed: int) -> Trajectory:
    rng = np.random.default_rng(seed)
    t = t0 + np.cumsum(rng.uniform(0.01, 0.05, n)) + rng.integers(0, 1000, n) * 1e-9
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, :3, :3] = Rotation.random(n, random_state=seed).as_matrix()
    poses[:, :3, 3] = rng.normal(0, 3, (n, 3))
    return Trajectory(t, poses)


@pytest.mark.parametrize("t0", [0.0, 1_305_031_453.0])
def test_trajectory_round_trip_nine_decimals(tmp_path: Path, t0: float) -> None:
    traj = random_trajectory(50, t0, seed=3)
    path = tmp_path / "estimate.txt"
    write_tum_trajectory(path, traj, header="estimate\nof something")
    rows = raw_rows(path)
    assert len(rows) == 50
    assert all(len(f) == 8 and len(f[0].split(".")[1]) == 9 for _, f in rows)
    assert path.read_text().startswith("# estimate\n# of something\n")
    back = read_tum_trajectory(path)
    np.testing.assert_allclose(back.t, traj.t, rtol=0, atol=1e-9)
    if t0 > 0:  # float64 spacing there is > 1 ns: the 9 decimals give the exact double back
        np.testing.assert_array_equal(back.t, traj.t)
    np.testing.assert_allclose(back.poses[:, :3, 3], traj.poses[:, :3, 3], rtol=0, atol=1e-9)
    err = rotation_angle(np.swapaxes(back.poses[:, :3, :3], 1, 2) @ traj.poses[:, :3, :3])
    assert err.max() < 3e-9
    assert not (tmp_path / "estimate.txt.part").exists()


def test_trajectory_bad_quaternion(tmp_path: Path) -> None:
    path = tmp_path / "traj.txt"
    path.write_text("# t\n1.0 0 0 0 0 0 0 1\n2.0 0 0 0 0 0 0 2\n")
    with pytest.raises(InputError, match=r"traj\.txt:3: quaternion norm"):
        read_tum_trajectory(path)


def test_trajectory_interpolate_validity_at_gaps() -> None:
    t = np.array([0.0, 0.05, 0.1, 0.5, 0.55])
    poses = np.tile(np.eye(4), (5, 1, 1))
    poses[:, 0, 3] = [0.0, 1.0, 2.0, 3.0, 4.0]
    poses[:, :3, :3] = Rotation.from_euler("z", np.c_[0:50:10], degrees=True).as_matrix()
    traj = Trajectory(t, poses)
    q = np.array(
        [
            -0.01,
            -5e-7,
            0.0,
            0.025,
            0.1,
            0.3,
            0.5 - 5e-7,
            0.5,
            0.5 + 5e-7,
            0.52,
            0.55,
            0.55 + 5e-7,
            0.56,
        ]
    )
    out, valid = traj.interpolate(q, max_gap=0.1)
    expected = [False, True, True, True, True, False, True, True, True, True, True, True, False]
    assert valid.tolist() == expected
    assert np.all(out[~valid] == np.eye(4))
    assert out[3, 0, 3] == pytest.approx(0.5)
    yaw = Rotation.from_matrix(out[3, :3, :3]).as_euler("zyx", degrees=True)[0]
    assert yaw == pytest.approx(5.0)
    np.testing.assert_allclose(out[9, 0, 3], 3.4)
    np.testing.assert_allclose(out[7], poses[3], atol=1e-12)
    np.testing.assert_allclose(out[1], poses[0], atol=1e-4)  # just before the first sample
    # a larger max_gap bridges the 0.4 s hole
    _, valid = traj.interpolate(np.array([0.3]), max_gap=0.5)
    assert valid.all()


def test_trajectory_interpolate_tiny() -> None:
    out, valid = Trajectory(np.zeros(0), np.zeros((0, 4, 4))).interpolate(np.array([1.0]), 1.0)
    assert not valid.any() and np.all(out == np.eye(4))
    T = make_pose(np.eye(3), [1, 2, 3])
    one = Trajectory(np.array([2.0]), T[None])
    out, valid = one.interpolate(np.array([2.0, 2.0 + 1e-7, 2.1]), 1.0)
    assert valid.tolist() == [True, True, False]
    np.testing.assert_array_equal(out[0], T)


# ---------------------------------------------------------------------------------------------
# association


def test_associate_greedy_by_time_difference() -> None:
    # per-a nearest would give rgb 0 -> depth 0 too; TUM takes the globally smallest first
    t_rgb = np.array([0.0, 0.010])
    t_depth = np.array([0.012])
    assert associate(t_rgb, t_depth, 0.02).tolist() == [[1, 0]]
    # one-to-one: the second rgb then takes the next depth if within range
    assert associate(t_rgb, np.array([0.012, 0.025]), 0.02).tolist() == [[1, 0]]
    assert associate(t_rgb, np.array([-0.001, 0.012]), 0.02).tolist() == [[0, 0], [1, 1]]
    assert associate(np.array([0.0]), np.array([0.5]), 0.02).shape == (0, 2)
    assert associate(np.zeros(0), np.array([0.5]), 0.02).shape == (0, 2)
    # the bound itself is within
    assert associate(np.array([0.0]), np.array([0.25]), 0.25).tolist() == [[0, 0]]
    # at the bound the computed difference decides, as in the brute-force script: in doubles
    # 1464.0 - 1463.995 is 0.005000000000109, so no pair (the search window alone said yes)
    assert associate(np.array([1464.0]), np.array([1463.995]), 0.005).shape == (0, 2)
    assert associate(np.array([885.4057]), np.array([885.5057]), 0.1).shape == (0, 2)
    assert associate(np.array([1464.0]), np.array([1463.995]), 0.0050001).tolist() == [[0, 0]]


times = st.lists(st.integers(0, 400), min_size=0, max_size=25, unique=True).map(sorted)


@settings(max_examples=200, deadline=None)
@given(
    a=times,
    b=times,
    max_dt=st.sampled_from([0.0, 0.005, 0.01, 0.0125, 0.02, 0.05]),
    step=st.sampled_from([0.005, 0.0033, 1e-3]),
    base=st.sampled_from([0.0, 1.3e9]),
)
def test_associate_matches_brute_force(a, b, max_dt, step, base) -> None:
    """Grid times make equal differences (ties) common; both sides break them by (i, j)."""
    t_a = [base + k * step for k in a]
    t_b = [base + k * step + step / 3 * (k % 2) for k in b]
    got = associate(np.array(t_a, float), np.array(t_b, float), max_dt)
    assert [tuple(p) for p in got.tolist()] == reference_associate(t_a, t_b, max_dt)
    assert len(set(got[:, 0].tolist())) == len(got) == len(set(got[:, 1].tolist()))


@settings(max_examples=100, deadline=None)
@given(
    a=st.lists(st.floats(0, 10, allow_nan=False), max_size=30, unique=True).map(sorted),
    b=st.lists(st.floats(0, 10, allow_nan=False), max_size=30, unique=True).map(sorted),
    max_dt=st.floats(0, 1),
)
def test_associate_matches_brute_force_floats(a, b, max_dt) -> None:
    got = associate(np.array(a, float), np.array(b, float), max_dt)
    assert [tuple(p) for p in got.tolist()] == reference_associate(a, b, max_dt)


@pytest.mark.parametrize(
    "text",
    ["", "# only a header\n", "# h\r\n1 2\r\n\r\n2 3\r\n", "  1 2\n2 3\n", "\ufeff1 2\n\n2 3\n"],
    ids=["empty", "comments", "crlf", "indented", "bom"],
)
def test_numbers_read_fast_as_the_table_reads_them(tmp_path: Path, text: str) -> None:
    path = tmp_path / "imu.txt"
    path.write_text(text, encoding="utf-8")
    fast, slow = read_numbers(path, 2), read_table(path, 2)
    np.testing.assert_array_equal(fast.floats(slice(0, 2)), slow.floats(slice(0, 2)))
    np.testing.assert_array_equal(fast.line_numbers, slow.line_numbers)


@pytest.mark.parametrize(
    ("text", "error"),
    [
        ("1 2\n2 nan\n", "imu.txt:2: NaN or infinite value"),
        ("1 2\n\n2 x\n", "imu.txt:3: not a number"),
        ("1 2\n2 3 4\n", "imu.txt:2: expected 2 fields, found 3"),
        ("1 2 3\n4 5 6\n", "imu.txt:1: expected 2 fields, found 3"),
    ],
)
def test_numbers_that_are_not_name_their_line(tmp_path: Path, text: str, error: str) -> None:
    path = tmp_path / "imu.txt"
    path.write_text(text)
    with pytest.raises(InputError, match=error):
        read_numbers(path, 2).floats(slice(0, 2))


def test_depth_taken_with_its_colour_is_a_calibration_setting(tmp_path: Path) -> None:
    """``depth_with_color`` survives calibration.yaml (written only when set), and a
    sequence without it times each depth image by its own stamp."""
    from semantic.io.calibration import load_calibration, save_calibration

    camera = CameraIntrinsics(64, 48, 50.0, 50.0, 32.0, 24.0)
    for flag in (True, False):
        path = tmp_path / str(flag) / "calibration.yaml"
        path.parent.mkdir()
        save_calibration(path, Calibration(camera, depth_with_color=flag))
        assert ("depth_with_color" in path.read_text()) == flag
        assert load_calibration(path.parent).depth_with_color == flag


def test_a_rolling_shutters_readout_is_a_calibration_setting(tmp_path: Path) -> None:
    """``depth_readout`` survives calibration.yaml; the TUM fallbacks set a frame period (the
    Kinect's infrared camera), and a readout that is negative or longer than 0.1 s is an
    error naming the file and field."""
    from semantic.errors import ConfigError
    from semantic.io.calibration import load_calibration, save_calibration

    camera = CameraIntrinsics(64, 48, 50.0, 50.0, 32.0, 24.0)
    path = tmp_path / "calibration.yaml"
    save_calibration(path, Calibration(camera, depth_readout=0.02))
    assert load_calibration(tmp_path).depth_readout == 0.02
    assert load_calibration(tmp_path, "freiburg1").depth_readout == pytest.approx(1 / 30)
    for bad in ("-0.01", "0.5"):
        path.write_text(path.read_text().replace("depth_readout: 0.02", f"depth_readout: {bad}"))
        with pytest.raises(ConfigError, match="calibration.yaml.*depth_readout"):
            load_calibration(tmp_path)
        path.write_text(path.read_text().replace(f"depth_readout: {bad}", "depth_readout: 0.02"))


def test_a_latency_puts_frames_at_their_capture_times(desk_copy: Path, tmp_path: Path) -> None:
    """fr1's fallback calibration has its images captured 16 ms before their stamps: frames,
    their depth and the colour images without depth are at the stamps less that, the ground
    truth is taken there, detections still find their image by its stamp, and a sequence
    written from it holds capture times with no latency, so reading it back shifts nothing
    twice. A latency outside 0..0.2 s in calibration.yaml is an error naming the field.
    Without depth_with_color the depth is at its own stamp less its own latency."""
    from fusion.convert import write_sequence
    from semantic.errors import ConfigError
    from semantic.io.calibration import load_calibration, save_calibration

    latency = load_calibration(desk_copy).color_latency
    assert latency == pytest.approx(0.016)
    stamps = [float(f[0]) for _, f in raw_rows(desk_copy / "rgb.txt")]
    box = "monitor 0.9 10 20 110 220"
    (desk_copy / "detections.txt").write_text(f"{stamps[3]:.6f} {box}\n")
    seq = open_sequence(desk_copy)
    times = sorted(seq.unpaired_timestamps.tolist() + seq.timestamps.tolist())
    assert times == pytest.approx(np.array(stamps) - latency, abs=1e-9)
    frames = list(seq)
    with_box = [f for f in frames if f.detections]
    assert len(with_box) == 1 and with_box[0].timestamp == pytest.approx(stamps[3] - latency)
    assert all(f.depth_timestamp == f.timestamp for f in frames)  # depth_with_color
    gt, valid = seq.groundtruth.interpolate(seq.timestamps, 0.1)
    assert valid.all() and np.allclose(seq.groundtruth_at_frames[0], gt)

    copy = write_sequence(seq, tmp_path / "written")
    written = load_calibration(copy)
    assert written.color_latency == 0.0 and written.depth_latency == 0.0
    again = open_sequence(copy)
    assert np.allclose(again.timestamps, seq.timestamps, atol=1e-6)

    own = replace(seq.calibration, depth_with_color=False, color_latency=0.01, depth_latency=0.03)
    save_calibration(desk_copy / "calibration.yaml", own)
    seq = open_sequence(desk_copy)
    depth_stamps = {float(f[0]) for _, f in raw_rows(desk_copy / "depth.txt")}
    for f in seq:
        assert any(abs(f.depth_timestamp + 0.03 - d) < 1e-9 for d in depth_stamps)
        assert any(abs(f.timestamp + 0.01 - c) < 1e-9 for c in stamps)

    path = tmp_path / "cal" / "calibration.yaml"
    path.parent.mkdir()
    save_calibration(path, Calibration(CameraIntrinsics(64, 48, 50.0, 50.0, 32.0, 24.0)))
    for field in ("color_latency", "depth_latency"):
        for bad in ("-0.01", "0.5"):
            path.write_text(path.read_text().replace(f"{field}: 0.0", f"{field}: {bad}"))
            with pytest.raises(ConfigError, match=f"calibration.yaml.*{field}"):
                load_calibration(path.parent)
            path.write_text(path.read_text().replace(f"{field}: {bad}", f"{field}: 0.0"))


def test_a_colour_image_without_depth_goes_to_the_next_frame(desk_copy: Path) -> None:
    seq = open_sequence(desk_copy)
    # capture times (see test_a_latency_puts_frames_at_their_capture_times)
    latency = seq.calibration.color_latency
    t_rgb = [float(f[0]) - latency for _, f in raw_rows(desk_copy / "rgb.txt")]
    # every colour image without a depth partner, and only those, goes to the frame after it
    assert sorted(seq.unpaired_timestamps.tolist() + seq.timestamps.tolist()) == t_rgb
    depth_txt = desk_copy / "depth.txt"
    j_third = int(seq._pairs[2, 1])  # the third frame's depth image: gone
    data = [ln for ln in depth_txt.read_text().splitlines() if ln and not ln.startswith("#")]
    depth_txt.write_text("\n".join(ln for k, ln in enumerate(data) if k != j_third) + "\n")
    t_third = float(seq.timestamps[2])
    seq = open_sequence(desk_copy)
    assert t_third in seq.unpaired_timestamps.tolist() and t_third not in seq.timestamps
    assert sorted(seq.unpaired_timestamps.tolist() + seq.timestamps.tolist()) == t_rgb
    frames = list(seq)
    prev = -np.inf
    for k, f in enumerate(frames):
        u = seq.unpaired_timestamps
        assert f.unpaired_before == tuple(u[(u > prev) & (u < f.timestamp)].tolist())
        assert seq.frame(k).unpaired_before == f.unpaired_before
        prev = f.timestamp
    assert any(t_third in f.unpaired_before for f in frames)

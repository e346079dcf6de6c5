"""The accelerometer's axes: ``R_camera_accelerometer`` in calibration.yaml and in TUM's
fallback, checked against ground truth on tum_fr1_rpy_first_half; the writer's round trip."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

from semantic.errors import ConfigError
from semantic.geometry import rotation_angle
from semantic.io import SequenceWriter, open_sequence
from semantic.io.calibration import TUM_CALIBRATIONS, load_calibration, save_calibration
from semantic.types import AccelSamples, Calibration, CameraIntrinsics

HALF_TURN = np.diag([-1.0, -1.0, 1.0])


def unit(v: np.ndarray) -> np.ndarray:
    """(N, 3) rows scaled to length 1."""
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def median_angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    """Median angle between the (N, 3) rows of a and b."""
    cos = np.clip(np.sum(unit(a) * unit(b), axis=1), -1.0, 1.0)
    return float(np.degrees(np.median(np.arccos(cos))))


@dataclass(frozen=True)
class UpPairs:
    """Frames with accelerometer samples since the previous frame and ground truth."""

    since: np.ndarray  # (N,) previous frame's time, s
    t: np.ndarray  # (N,) frame time, s
    f_camera: np.ndarray  # (N, 3) mean Frame.accel (camera optical frame), m/s^2
    up: np.ndarray  # (N, 3) world up (+z) in the optical frame, from ground truth


@pytest.fixture(scope="module")
def rpy_pairs(tum_rpy: Path) -> UpPairs:
    """Read once through the normal reader: the first frame (every earlier sample) is left out."""
    rows = []
    previous = None
    for frame in open_sequence(tum_rpy):
        if previous is not None and frame.groundtruth is not None and len(frame.accel):
            up = frame.groundtruth[:3, :3].T @ np.array([0.0, 0.0, 1.0])
            rows.append((previous, frame.timestamp, frame.accel.accel.mean(axis=0), up))
        previous = frame.timestamp
    since, t, f, up = zip(*rows, strict=True)
    return UpPairs(np.array(since), np.array(t), np.array(f), np.array(up))


def test_reader_accelerometer_points_up_in_the_optical_frame(rpy_pairs: UpPairs) -> None:
    assert len(rpy_pairs.t) > 340  # of 361 frames: a few lack ground truth
    # at rest the specific force is +g along world up; the hand's accelerations scatter it
    assert median_angle_deg(rpy_pairs.f_camera, rpy_pairs.up) < 5.0


def test_freiburg1_rotation_is_the_wahba_fit(tum_rpy: Path, rpy_pairs: UpPairs) -> None:
    """The shipped constant is reproducible from the raw file (sensor axes) and ground truth."""
    raw = np.loadtxt(tum_rpy / "accelerometer.txt", comments="#")
    t_raw, f_raw = raw[:, 0], raw[:, 1:]
    f_sensor = np.array(
        [
            f_raw[(t_raw > a) & (t_raw <= b)].mean(axis=0)
            for a, b in zip(rpy_pairs.since, rpy_pairs.t, strict=True)
        ]
    )
    # Wahba on unit vectors: R minimising sum |up_i - R f_i|^2
    fit = Rotation.align_vectors(rpy_pairs.up, unit(f_sensor))[0].as_matrix()
    shipped = TUM_CALIBRATIONS["freiburg1"].R_camera_accelerometer
    assert np.degrees(rotation_angle(shipped.T @ fit)) < 1.0
    # the fit earns its place: the half turn alone is clearly worse
    assert median_angle_deg(f_sensor @ HALF_TURN.T, rpy_pairs.up) > 4.0
    assert median_angle_deg(f_sensor @ shipped.T, rpy_pairs.up) < 3.0
    # and the reader applied exactly the shipped rotation
    np.testing.assert_allclose(rpy_pairs.f_camera, f_sensor @ shipped.T, rtol=0, atol=1e-9)


def test_tum_fallbacks_carry_the_accelerometer_rotation(tmp_path: Path) -> None:
    for name in ("rgbd_dataset_freiburg2_xyz", "freiburg3_cabinet"):
        (tmp_path / name).mkdir()
        np.testing.assert_array_equal(
            load_calibration(tmp_path / name).R_camera_accelerometer, HALF_TURN
        )
    R = load_calibration(tmp_path, camera="fr1").R_camera_accelerometer
    np.testing.assert_allclose(R.T @ R, np.eye(3), rtol=0, atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)
    assert 3.0 < np.degrees(rotation_angle(HALF_TURN.T @ R)) < 6.0  # slightly tilted
    R[:] = 0.0  # each load is a copy: the published constant is untouched
    assert np.linalg.det(TUM_CALIBRATIONS["freiburg1"].R_camera_accelerometer) > 0.99


# ---------------------------------------------------------------------------------------------
# calibration.yaml


def small_calibration(R: np.ndarray) -> Calibration:
    return Calibration(CameraIntrinsics(64, 48, 50.0, 50.0, 32.0, 24.0), R_camera_accelerometer=R)


def test_calibration_yaml_round_trips_the_rotation(tmp_path: Path) -> None:
    R = Rotation.from_euler("zyx", [178.0, -2.5, 3.0], degrees=True).as_matrix()
    save_calibration(tmp_path / "calibration.yaml", small_calibration(R))
    np.testing.assert_array_equal(load_calibration(tmp_path).R_camera_accelerometer, R)
    data = yaml.safe_load((tmp_path / "calibration.yaml").read_text())
    del data["R_camera_accelerometer"]
    (tmp_path / "calibration.yaml").write_text(yaml.safe_dump(data))
    np.testing.assert_array_equal(load_calibration(tmp_path).R_camera_accelerometer, np.eye(3))


@pytest.mark.parametrize(
    ("R", "message"),
    [
        ([[1.1, 0, 0], [0, 1, 0], [0, 0, 1]], "3x3 rotation"),
        ([[-1, 0, 0], [0, 1, 0], [0, 0, 1]], "determinant +1"),  # a reflection
        ([[1, 0, 0], [0, 1], [0, 0, 1]], "3x3 matrix"),
        ([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]], "3x3 matrix"),
    ],
)
def test_non_rotation_is_refused_naming_file_and_key(tmp_path: Path, R, message: str) -> None:
    path = tmp_path / "calibration.yaml"
    save_calibration(path, small_calibration(np.eye(3)))
    data = yaml.safe_load(path.read_text())
    data["R_camera_accelerometer"] = R
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError) as info:
        load_calibration(tmp_path)
    assert info.value.key == "R_camera_accelerometer" and message in info.value.reason
    assert str(info.value).startswith(f"{path}: R_camera_accelerometer: ")


def test_save_calibration_refuses_non_rotation(tmp_path: Path) -> None:
    with pytest.raises(ConfigError) as info:
        save_calibration(tmp_path / "calibration.yaml", small_calibration(-np.eye(3)))
    assert info.value.key == "R_camera_accelerometer"


# ---------------------------------------------------------------------------------------------
# the writer


def test_writer_round_trip_keeps_camera_frame_and_raw_axes(tum_rpy: Path, tmp_path: Path) -> None:
    """A TUM folder written again: the same camera-frame samples, the file in sensor axes."""
    seq = open_sequence(tum_rpy)
    folder = tmp_path / "written"  # no TUM name: the rotation must come from calibration.yaml
    cam = seq.calibration.camera
    with SequenceWriter(folder, seq.calibration) as writer:
        writer.add_frame(
            float(seq.timestamps[0]),
            np.zeros((cam.height, cam.width, 3), np.uint8),
            np.ones((cam.height, cam.width)),
        )
        writer.add_accel(seq.accel.t, seq.accel.accel)
    back = open_sequence(folder)
    np.testing.assert_array_equal(
        back.calibration.R_camera_accelerometer, seq.calibration.R_camera_accelerometer
    )
    np.testing.assert_allclose(back.accel.t, seq.accel.t, rtol=0, atol=1e-9)
    np.testing.assert_allclose(back.accel.accel, seq.accel.accel, rtol=0, atol=1e-8)
    written = np.loadtxt(folder / "accelerometer.txt", comments="#")
    raw = np.loadtxt(tum_rpy / "accelerometer.txt", comments="#")
    np.testing.assert_allclose(written[:, 1:], raw[:, 1:], rtol=0, atol=1e-8)
    assert "sensor axes" in (folder / "accelerometer.txt").read_text().splitlines()[0]


def test_the_last_samples_are_those_of_the_final_window():
    """A frame after a gap holds the accelerometer's samples of the whole gap; the attitude
    comes from its final ``seconds`` only (up to the last sample)."""
    t = np.arange(0.0, 1.0, 0.002)
    samples = AccelSamples(t, np.column_stack([t, t, t]))
    last = samples.last(0.1)
    assert last.t[0] == pytest.approx(t[-1] - 0.1, abs=1e-9) and last.t[-1] == t[-1]
    assert np.array_equal(last.accel[:, 0], last.t)
    empty = AccelSamples(np.zeros(0), np.zeros((0, 3)))
    assert len(empty.last(0.1)) == 0

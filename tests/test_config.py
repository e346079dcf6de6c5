"""Config validation (errors name file and dotted key), overrides, and calibration.yaml."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from pydantic import Field
from scipy.spatial.transform import Rotation

from semantic.config import (
    StrictModel,
    apply_overrides,
    dump_yaml,
    load_yaml_model,
    read_yaml,
    validate,
)
from semantic.errors import CalibrationError, ConfigError
from semantic.geometry import make_pose
from semantic.io.calibration import TUM_CAMERAS, load_calibration, save_calibration
from semantic.types import Calibration, CameraIntrinsics, ImuNoise, RangefinderSpec


class Inner(StrictModel):
    rate: float = Field(default=10.0, gt=0)
    count: int = Field(default=3, ge=1, le=10)
    names: list[str] = Field(default_factory=list)


class Outer(StrictModel):
    inner: Inner = Field(default_factory=Inner)
    label: str = "x"
    scale: float = Field(default=1.0, gt=0)


def config_error(fn, *args) -> ConfigError:
    with pytest.raises(ConfigError) as info:
        fn(*args)
    return info.value


def test_validate_defaults_and_values() -> None:
    assert validate(Outer, None, "cfg.yaml") == Outer()
    m = validate(Outer, {"inner": {"rate": 2.5, "names": ["a"]}, "label": "y"}, "cfg.yaml")
    assert m.inner.rate == 2.5 and m.inner.names == ["a"] and m.label == "y"


@pytest.mark.parametrize(
    ("data", "key", "message"),
    [
        ({"inner": {"bogus": 1}}, "inner.bogus", "unknown key"),
        ({"bogus": 1}, "bogus", "unknown key"),
        ({"inner": {"rate": -1}}, "inner.rate", "greater than 0 (got -1)"),
        ({"inner": {"count": 11}}, "inner.count", "less than or equal to 10 (got 11)"),
        ({"inner": {"rate": "fast"}}, "inner.rate", "valid number"),
        ({"inner": {"names": ["a", 3]}}, "inner.names.1", "valid string"),
        ({"inner": 5}, "inner", "valid dictionary"),
        ({"scale": 0}, "scale", "greater than 0"),
    ],
)
def test_validate_errors_name_source_and_dotted_key(data, key: str, message: str) -> None:
    err = config_error(validate, Outer, data, "run.yaml")
    assert err.key == key and err.source == "run.yaml"
    assert message in err.reason
    assert str(err).startswith(f"run.yaml: {key}: ")


def test_load_yaml_model_errors_name_file_and_key(tmp_path: Path) -> None:
    path = tmp_path / "run.yaml"
    path.write_text("inner:\n  rate: 2\n  cnt: 4\n")
    err = config_error(load_yaml_model, Outer, path)
    assert str(err) == f"{path}: inner.cnt: unknown key"
    path.write_text("inner:\n  rate: 0\n")
    err = config_error(load_yaml_model, Outer, path)
    assert str(path) in str(err) and err.key == "inner.rate" and "greater than 0" in str(err)
    path.write_text("inner:\n  rate: 4\nlabel: z\n")
    assert load_yaml_model(Outer, path) == Outer(inner=Inner(rate=4), label="z")
    path.write_text("")  # empty file: all defaults
    assert load_yaml_model(Outer, path) == Outer()


@pytest.mark.parametrize(
    ("text", "line"),
    [
        ("inner:\n  rate: 1\n  names: [a, b\nlabel: x\n", 4),
        ("label: x\n  scale: 2\n", 2),
        ("label: x\nscale:\n\t- 1\n", 3),
    ],
)
def test_invalid_yaml_names_line(tmp_path: Path, text: str, line: int) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    err = config_error(read_yaml, path)
    assert err.key == f"line {line}" and str(path) in str(err) and "invalid YAML" in str(err)
    assert f"line {line}" in str(config_error(load_yaml_model, Outer, path))


def test_missing_and_unreadable_yaml(tmp_path: Path) -> None:
    err = config_error(read_yaml, tmp_path / "nope.yaml")
    assert "nope.yaml" in str(err) and "not found" in str(err)
    path = tmp_path / "latin.yaml"
    path.write_bytes(b"label: caf\xe9\n")
    assert "cannot read" in str(config_error(read_yaml, path))


def test_apply_overrides_nested_set() -> None:
    data = {"inner": {"rate": 1.0}, "label": "a", "empty": None}
    out = apply_overrides(
        data,
        [
            "inner.rate=2.5",
            "inner.count = 7",
            "inner.names=[a, b]",
            "label=hello world",
            "new.deep.key=true",
            "empty.x=1",
        ],
    )
    assert out is data
    assert data == {
        "inner": {"rate": 2.5, "count": 7, "names": ["a", "b"]},
        "label": "hello world",
        "new": {"deep": {"key": True}},
        "empty": {"x": 1},
    }
    data.pop("new")
    data.pop("empty")
    assert validate(Outer, data, "--set").inner.count == 7
    # overrides feed validation: a bad value is a ConfigError with the dotted key
    bad = apply_overrides({}, ["inner.rate=-3"])
    assert config_error(validate, Outer, bad, "--set").key == "inner.rate"


@pytest.mark.parametrize(
    ("item", "message"),
    [
        ("inner.rate", "section.key=value"),
        ("=3", "section.key=value"),
        ("  =3", "section.key=value"),
        ("inner..rate=3", "empty key part"),
        (".rate=3", "empty key part"),
        ("inner.rate.x=3", "is a value, not a section"),
        ("inner.names=[a, b", "cannot parse value"),
    ],
)
def test_apply_overrides_malformed(item: str, message: str) -> None:
    err = config_error(apply_overrides, {"inner": {"rate": 1.0}}, [item])
    assert err.source == "--set" and message in str(err)


def test_dump_yaml_round_trips() -> None:
    m = Outer(inner=Inner(rate=3.0, names=["q"]), label="w")
    assert validate(Outer, yaml.safe_load(dump_yaml(m)), "dump") == m


# ---------------------------------------------------------------------------------------------
# calibration.yaml


def full_calibration() -> Calibration:
    R = Rotation.from_euler("xyz", [-91.0, 1.5, -89.0], degrees=True).as_matrix()
    return Calibration(
        camera=CameraIntrinsics(
            640, 480, 517.3, 516.5, 318.6, 255.3, (0.2624, -0.9531, -0.0054, 0.0026, 1.1633), 1000.0
        ),
        T_body_camera=make_pose(R, np.array([0.1, -0.02, 0.03])),
        rangefinder=RangefinderSpec(make_pose(np.diag([1.0, -1.0, -1.0]), [0, 0, -0.05]), 0.1, 8.0),
        imu=ImuNoise(200.0, 1.7e-4, 2.0e-3, 1.9e-5, 3.0e-3),
        gravity=9.80665,
    )


def test_calibration_round_trip(tmp_path: Path) -> None:
    calib = full_calibration()
    save_calibration(tmp_path / "calibration.yaml", calib)
    back = load_calibration(tmp_path)
    assert back.camera == calib.camera and back.imu == calib.imu
    assert back.gravity == calib.gravity
    np.testing.assert_array_equal(back.T_body_camera, calib.T_body_camera)
    np.testing.assert_array_equal(
        back.rangefinder.T_body_rangefinder, calib.rangefinder.T_body_rangefinder
    )
    assert (back.rangefinder.min_range, back.rangefinder.max_range) == (0.1, 8.0)


def test_calibration_round_trip_minimal(tmp_path: Path) -> None:
    calib = Calibration(CameraIntrinsics(64, 48, 50.0, 50.0, 32.0, 24.0))
    save_calibration(tmp_path / "calibration.yaml", calib)
    text = (tmp_path / "calibration.yaml").read_text()
    assert "imu" not in text and "rangefinder" not in text
    back = load_calibration(tmp_path)
    assert back.camera == calib.camera and back.imu is None and back.rangefinder is None
    np.testing.assert_array_equal(back.T_body_camera, np.eye(4))


def write_calibration(folder: Path, edit) -> Path:
    save_calibration(folder / "calibration.yaml", full_calibration())
    data = yaml.safe_load((folder / "calibration.yaml").read_text())
    edit(data)
    (folder / "calibration.yaml").write_text(yaml.safe_dump(data))
    return folder / "calibration.yaml"


def _scale_rotation(d):
    d["T_body_camera"][0][0] *= 1.1


def _bad_last_row(d):
    d["T_body_camera"][3] = [0.0, 0.0, 0.1, 1.0]


def _ragged(d):
    d["T_body_camera"][1] = [0.0, 1.0]


def _reflection(d):
    d["rangefinder"]["T_body_rangefinder"][0][0] = -1.0


def _range_order(d):
    d["rangefinder"]["max_range"] = 0.05


def _unknown(d):
    d["camera"]["fxx"] = 1.0


def _distortion(d):
    d["camera"]["distortion"] = [0.1, 0.2]


def _negative_noise(d):
    d["imu"]["gyro_noise_density"] = -1.0


def _noiseless_depth(d):
    d["depth_noise"] = {"base": 0.0, "quadratic": 0.0}


@pytest.mark.parametrize(
    ("edit", "key", "message"),
    [
        (_scale_rotation, "T_body_camera", "rigid"),
        (_bad_last_row, "T_body_camera", "rigid"),
        (_ragged, "T_body_camera", "4x4"),
        (_reflection, "rangefinder.T_body_rangefinder", "rigid"),
        (_range_order, "rangefinder.max_range", "greater than min_range"),
        (_unknown, "camera.fxx", "unknown key"),
        (_distortion, "camera.distortion", "at least 5"),
        (_negative_noise, "imu.gyro_noise_density", "greater than or equal to 0"),
        (_noiseless_depth, "depth_noise.quadratic", "noiseless"),
    ],
)
def test_bad_calibration_names_file_and_key(tmp_path: Path, edit, key: str, message: str) -> None:
    path = write_calibration(tmp_path, edit)
    err = config_error(load_calibration, tmp_path)
    assert err.key == key and message in err.reason
    assert str(err).startswith(f"{path}: {key}: ")


def test_save_calibration_refuses_non_rigid(tmp_path: Path) -> None:
    calib = Calibration(CameraIntrinsics(64, 48, 50.0, 50.0, 32.0, 24.0), np.diag([2.0, 1, 1, 1]))
    err = config_error(save_calibration, tmp_path / "calibration.yaml", calib)
    assert err.key == "T_body_camera"


@pytest.mark.parametrize(
    ("name", "camera"),
    [
        ("rgbd_dataset_freiburg1_desk", "freiburg1"),
        ("rgbd_dataset_freiburg2_xyz", "freiburg2"),
        ("tum_fr3_cabinet_kf", "freiburg3"),
        ("FR2-pioneer", "freiburg2"),
        ("fr1", "freiburg1"),
    ],
)
def test_tum_intrinsics_from_folder_name(tmp_path: Path, name: str, camera: str) -> None:
    (tmp_path / name).mkdir()
    assert load_calibration(tmp_path / name).camera == TUM_CAMERAS[camera]


@pytest.mark.parametrize("name", ["office", "fr10_run", "transfr1", "freiburg4"])
def test_folder_name_without_tum_camera(tmp_path: Path, name: str) -> None:
    (tmp_path / name).mkdir()
    with pytest.raises(CalibrationError, match="calibration.yaml"):
        load_calibration(tmp_path / name)


def test_camera_argument_forces_tum_intrinsics(tmp_path: Path) -> None:
    save_calibration(tmp_path / "calibration.yaml", full_calibration())
    assert load_calibration(tmp_path, camera="fr2").camera == TUM_CAMERAS["freiburg2"]
    with pytest.raises(CalibrationError, match="unknown camera"):
        load_calibration(tmp_path, camera="kinect")


def test_a_config_with_paths_is_written_and_read_back(tmp_path) -> None:
    from fusion.config import load_config

    cfg = load_config(None, ["frontend.detector.model_path=/models/x.onnx"])
    path = tmp_path / "config.yaml"
    path.write_text(dump_yaml(cfg))
    assert load_config(path) == cfg


@pytest.mark.parametrize(
    ("override", "key"),
    [
        ("simulation.detector.false_positive_rate=1e12", "simulation.detector.false_positive_rate"),
        ("simulation.start_time=1e17", "simulation.start_time"),
    ],
)
def test_implausible_simulation_settings_are_refused_by_name(override: str, key: str) -> None:
    """Settings that would simulate for ever (a trillion spurious boxes a frame) or past a
    float's microsecond (times of 1e17 s) are refused before anything runs."""
    from fusion.config import load_simulation_config

    with pytest.raises(ConfigError) as info:
        load_simulation_config(None, [override])
    assert info.value.key == key and "less than or equal" in info.value.reason

"""The semantic map: building from observations, the file format and its errors."""

from __future__ import annotations

import io
import json
import zipfile
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from semantic.errors import InputError
from semantic.mapping.builder import MapBuilder, MappingConfig
from semantic.mapping.semantic_map import SemanticMap

OBJECTS = np.array([[1.0, 0.0, 0.5], [1.0, 0.8, 0.5], [3.0, 2.0, 1.0]])
CLASSES = ["chair", "chair", "plant"]


def view(yaw: float) -> np.ndarray:
    """T_world_camera at 2.5 m from the room centre looking at it."""
    centre = np.array([2.0, 1.0, 0.7])
    eye = centre + 2.5 * np.array([np.cos(yaw), np.sin(yaw), 0.0])
    z = (centre - eye) / np.linalg.norm(centre - eye)
    x = np.cross(z, [0, 0, 1.0])
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
    T[:3, 3] = eye
    return T


def build(n_views: int, rng: np.random.Generator, spurious: bool = False) -> SemanticMap:
    builder = MapBuilder(MappingConfig(min_observations=4), similarity=None)
    for k in range(n_views):
        T = view(-1.0 + 2.0 * k / n_views)
        world = OBJECTS + rng.normal(0, 0.03, OBJECTS.shape)  # view-dependent surface points
        classes = list(CLASSES)
        if spurious and k == 3:  # a false positive seen once
            world = np.vstack([world, [2.0, 1.0, 2.5]])
            classes.append("plant")
        cam = (world - T[:3, 3]) @ T[:3, :3]
        cov = np.tile(np.eye(3) * 0.03**2, (len(cam), 1, 1))
        desc = [np.zeros((0, 128), np.uint8)] * len(cam)
        builder.add_observations(T, classes, np.ones(len(cam)), cam, cov, desc)
        if builder.wants_keyframe(T):
            builder.add_keyframe(T, world)
    return builder.finish({"source": "test", "descriptor_kind": "sift"}, 128)


def test_each_object_once_and_spurious_dropped():
    smap = build(20, np.random.default_rng(0), spurious=True)
    assert len(smap) == 3
    for obj, name in zip(OBJECTS, CLASSES, strict=True):
        d = np.linalg.norm(smap.positions - obj, axis=1)
        k = int(np.argmin(d))
        assert d[k] < 0.03 and smap.classes[k] == name and smap.observations[k] == 20
    # the covariance describes the scatter of single views (3 cm) plus the floor
    assert np.sqrt(smap.covariances[0][0, 0]) == pytest.approx(np.hypot(0.03, 0.03), rel=0.35)
    assert len(smap.keyframe_poses) >= 2


def test_map_file_round_trip(tmp_path: Path):
    smap = replace(
        build(10, np.random.default_rng(1)),
        residual_scale=0.3,
        residual_floor=0.002,
        residual_shared=0.15,
    )
    path = tmp_path / "office.npz"
    smap.save(path)
    back = SemanticMap.load(path)
    assert (back.residual_scale, back.residual_floor, back.residual_shared) == (0.3, 0.002, 0.15)
    assert back.classes.tolist() == smap.classes.tolist()
    np.testing.assert_array_equal(back.positions, smap.positions)
    np.testing.assert_array_equal(back.cloud_points, smap.cloud_points)
    assert back.info["source"] == "test"
    assert "landmarks   3 (chair 2, plant 1)" in back.summary()
    with np.load(path, allow_pickle=False) as data:  # plain arrays: no pickle needed
        assert "header" in data.files


def test_bad_map_files_are_clear_errors(tmp_path: Path):
    with pytest.raises(InputError, match="map file not found"):
        SemanticMap.load(tmp_path / "none.npz")
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip")
    with pytest.raises(InputError, match=r"junk\.npz: not a semfuse map"):
        SemanticMap.load(junk)
    smap = build(10, np.random.default_rng(2))
    good = tmp_path / "good.npz"
    smap.save(good)
    with zipfile.ZipFile(good) as z:
        members = {n: z.read(n) for n in z.namelist()}

    def rewrite(name: str, replace: dict) -> Path:
        path = tmp_path / name
        with zipfile.ZipFile(path, "w") as z:
            for member, data in members.items():
                z.writestr(member, replace.get(member, data))
        return path

    header = json.loads(np.load(good)["header"].tobytes())
    header["version"] = 99
    new_header = np.frombuffer(json.dumps(header).encode(), np.uint8)
    buf = io.BytesIO()
    np.save(buf, new_header)
    with pytest.raises(InputError, match="map version 99 is not supported"):
        SemanticMap.load(rewrite("future.npz", {"header.npy": buf.getvalue()}))
    buf = io.BytesIO()
    np.save(buf, np.zeros((2, 3)))
    with pytest.raises(InputError, match="corrupt map: inconsistent positions"):
        SemanticMap.load(rewrite("cut.npz", {"positions.npy": buf.getvalue()}))
    # A residual model of 2 numbers is a map from before the shared error, of 3 from before
    # the fixes' spread: none there.
    for numbers, ok in (
        ([0.3, 0.002], True),
        ([0.3, 0.002, 0.1], True),
        ([0.3, 0.0, 0.1, 1.0], False),
    ):
        buf = io.BytesIO()
        np.save(buf, np.array(numbers))
        path = rewrite("residuals.npz", {"residual_model.npy": buf.getvalue()})
        if ok:
            old = SemanticMap.load(path)
            assert old.residual_shared == (numbers + [0.0])[2] and not old.fix_floor.any()
        else:
            with pytest.raises(InputError, match="residual_model must hold 2, 3 or 5 numbers"):
                SemanticMap.load(path)


def test_fragments_are_folded_away_and_neighbours_of_other_classes_kept():
    """A few edge-cut views of the chair 0.6 m off are merged into it; a desk box whose disc
    lands on the chair, and a cup a hand's width from it, stay landmarks of their own."""
    builder = MapBuilder(MappingConfig(min_observations=2), similarity=None)
    T = view(0.0)
    chair, desk_seen_on_chair, cup, chair_fragment = (
        np.array([1.0, 0.0, 0.5]),
        np.array([1.05, 0.05, 0.55]),
        np.array([1.0, 0.15, 0.5]),
        np.array([1.0, 0.6, 0.5]),
    )
    cov = np.eye(3)[None] * 0.03**2
    none = [np.zeros((0, 128), np.uint8)]
    for k in range(20):
        seen = [("chair", chair), ("cup", cup)] + ([("desk", desk_seen_on_chair)] if k < 5 else [])
        seen += [("chair", chair_fragment)] if k < 3 else []
        for name, p in seen:  # one object per call, so the fragment forms its own track
            cam = ((p - T[:3, 3]) @ T[:3, :3])[None]
            builder.add_observations(T, [name], np.ones(1), cam, cov, none)
    smap = builder.finish({}, 128)
    assert sorted(zip(smap.classes.tolist(), smap.observations.tolist(), strict=True)) == [
        ("chair", 23),
        ("cup", 20),
        ("desk", 5),
    ]


ESTIMATED = {
    "source": "estimated",
    "keyframes": 40,
    "keyframes_kept": 38,
    "segments": 2,
    "segments_kept": 1,
    "closures": {"icp": {"accepted": 12, "rejected": 1}, "objects": {"accepted": 1, "rejected": 0}},
    "graph_error": 31.5,
    "factors": 210,
    "landmark_sigma_m": [0.05, 0.08, 0.2],
    "ate_m": 0.011,
    "ate_deg": 0.3,
    "lag_s": 0.004,
}


def test_a_map_says_how_its_poses_were_had_and_a_corrupt_record_is_named(tmp_path: Path):
    smap = build(10, np.random.default_rng(2))
    path = tmp_path / "estimated.npz"
    replace(smap, info={**smap.info, "poses": ESTIMATED}).save(path)
    text = SemanticMap.load(path).summary()
    assert "estimated: 38 of 40 keyframes kept (1 of 2 odometry segments)" in text
    assert "icp 12 accepted / 1 rejected" in text and "1.10 cm, 0.30 deg" in text
    assert "turns as the ground truth did +4 ms before" in text
    replace(smap, info={**smap.info, "poses": {"source": "groundtruth"}}).save(path)
    assert "poses       given (groundtruth)" in SemanticMap.load(path).summary()
    for bad, field in (
        ({**ESTIMATED, "keyframes": -1}, "poses.keyframes"),
        ({**ESTIMATED, "closures": {"icp": {"accepted": "x", "rejected": 0}}}, "poses.closures"),
        ({**ESTIMATED, "ate_m": float("nan")}, "no number"),
        ({**ESTIMATED, "lag_s": "late"}, "no number"),
        ({**ESTIMATED, "landmark_sigma_m": 3}, "landmark_sigma_m"),
        ("estimated", "not an object"),
    ):
        replace(smap, info={**smap.info, "poses": bad}).save(path)
        with pytest.raises(InputError, match=field):
            SemanticMap.load(path)


def test_a_map_says_where_fixes_land_from_known_poses_and_a_corrupt_record_is_named(
    tmp_path: Path,
):
    smap = replace(build(10, np.random.default_rng(3)), fix_spread_deg=1.2, fix_spread_m=0.017)
    fit = {
        "views": 30,
        "pairs": 20000,
        "held_out": True,
        "depth_noise": [0.0012, 0.0019],
        "focal_px": 517.3,
        "pixel_stride": 4,
        "voxel_size": 0.05,
        "fix_spread_views": 28,
    }
    path = tmp_path / "spread.npz"
    replace(smap, info={**smap.info, "residual_fit": fit}).save(path)
    loaded = SemanticMap.load(path)
    assert "fix spread  1.20 deg, 1.70 cm per axis: ICP from the known poses of 28" in (
        loaded.summary()
    )
    assert np.allclose(loaded.fix_floor, [np.deg2rad(1.2)] * 3 + [0.017] * 3)
    for bad in (-1, 2.5, "28"):
        replace(smap, info={**smap.info, "residual_fit": {**fit, "fix_spread_views": bad}}).save(
            path
        )
        with pytest.raises(InputError, match="residual_fit.fix_spread_views in its header"):
            SemanticMap.load(path)

"""Simulator: worlds, trajectories, sensor models, detections, determinism."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import Rotation

from semantic.errors import ConfigError
from semantic.geometry import invert, look_at, rotation_angle
from semantic.io import open_sequence
from semantic.sim.config import DepthSim, DetectorSim, SimulationConfig
from semantic.sim.detections import simulate_detections, visible_boxes
from semantic.sim.renderer import Renderer
from semantic.sim.sensors import NoiseBank, depth_image
from semantic.sim.simulate import FrameSimulator, build_trajectory, calibration_for, simulate
from semantic.sim.world import WorldSpec, build_world, load_world
from semantic.types import CameraIntrinsics

SMALL = {
    "camera": {"width": 160, "height": 120, "fx": 131.25, "fy": 131.25, "fps": 10.0},
}


def small_config(**sections) -> SimulationConfig:
    data = {**SMALL, **sections}
    data["camera"] = {**SMALL["camera"], **sections.get("camera", {})}
    return SimulationConfig.model_validate(data)


def test_worlds_meet_their_briefs():
    office = load_world("office")
    counts = Counter(o.class_name for o in office.objects)
    assert len(office.objects) >= 30 and len(counts) >= 8
    assert sum(n >= 3 for n in counts.values()) >= 4
    assert np.allclose(office.spec.room.size, [8, 6, 3])
    assert len(load_world("living_room").objects) >= 20
    assert len(load_world("construction_site").objects) <= 5


def test_world_errors_name_the_key(tmp_path: Path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(
        "name: x\nroom: {size: [4, 4, 3]}\nfree_area: {center: [2, 2], radii: [1, 1], "
        "height: [1, 2]}\nobjects:\n  - {class: chiar, position: [1, 1, 0]}\n"
    )
    with pytest.raises(ConfigError, match=r"bad\.yaml: objects\.0.*chiar"):
        load_world(bad)
    bad.write_text(bad.read_text().replace("chiar", "chair").replace("[1, 1, 0]", "[9, 1, 0]"))
    with pytest.raises(ConfigError, match=r"objects\.0\.position"):
        load_world(bad)
    with pytest.raises(ConfigError, match="no world named"):
        load_world("atlantis")


def test_flight_has_an_aggressive_segment_and_smooth_motion():
    cfg = SimulationConfig()
    traj = build_trajectory(load_world("office"), "flight", 30.0, cfg)
    t = np.arange(0.0, 30.0, 0.002)
    yaw_rate = np.abs(traj.angular_velocity(t)[:, 2])
    assert (yaw_rate > np.deg2rad(180)).sum() * 0.002 >= 1.0
    assert np.linalg.norm(traj.velocity(t), axis=1).max() > 2.0
    # Continuous acceleration: no jumps between neighbouring samples.
    jumps = np.linalg.norm(np.diff(traj.acceleration(t), axis=0), axis=1)
    assert jumps.max() < 0.2
    altitude = traj.position(t)[:, 2]
    assert altitude.max() - altitude.min() > 0.5


def test_kidnap_jumps_the_pose_but_not_the_imu():
    cfg = SimulationConfig.model_validate({"trajectory": {"kidnap_at": 10.0}})
    traj = build_trajectory(load_world("office"), "flight", 20.0, cfg)
    before, after = traj.pose(np.array([10.0 - 1e-6, 10.0]))
    assert np.linalg.norm(after[:3, 3] - before[:3, 3]) > 0.5
    assert np.rad2deg(rotation_angle(before[:3, :3].T @ after[:3, :3])) > 170
    w = traj.angular_velocity(np.array([10.0 - 1e-3, 10.0 + 1e-3]))
    assert np.allclose(w[0], w[1], atol=0.05)


def test_noise_free_imu_integrates_to_ground_truth(tmp_path: Path):
    """Integrate the written imu.txt over 2 s of the aggressive segment: 1 mm and 0.01 deg."""
    noise_free = {
        k: 0.0
        for k in (
            "gyro_noise_density",
            "accel_noise_density",
            "gyro_random_walk",
            "accel_random_walk",
            "gyro_bias_sigma",
            "accel_bias_sigma",
        )
    }
    cfg = small_config(imu=noise_free, trajectory={"aggressive_at": 2.0})
    simulate("office", tmp_path / "seq", "flight", 5.0, seed=3, cfg=cfg, progress=False)
    seq = open_sequence(tmp_path / "seq")
    t0, t1 = cfg.start_time + 2.0, cfg.start_time + 4.0
    imu = seq.imu
    sel = (imu.t >= t0 - 1e-9) & (imu.t <= t1 + 1e-9)
    t, gyro, accel = imu.t[sel], imu.gyro[sel], imu.accel[sel]
    T_body_camera = seq.calibration.T_body_camera
    gt = seq.groundtruth
    T_start, T_end = (
        gt.poses[np.argmin(np.abs(gt.t - x))] @ invert(T_body_camera) for x in (t0, t1)
    )
    v = build_trajectory(load_world("office"), "flight", 5.0, cfg).velocity(np.array([2.0]))[0]
    R, p = T_start[:3, :3].copy(), T_start[:3, 3].copy()
    g = np.array([0.0, 0.0, -seq.calibration.gravity])
    # Second-order schemes at 200 Hz err by ~1 mm here (the 400 deg/s spin): integrate cubic
    # interpolants of the samples in sub-steps instead (4th-order accurate).
    gyro_of, accel_of = CubicSpline(t, gyro), CubicSpline(t, accel)
    fine = np.linspace(t[0], t[-1], 10 * (len(t) - 1) + 1)
    w, f = gyro_of(fine), accel_of(fine)
    for k in range(len(fine) - 1):
        h = fine[k + 1] - fine[k]
        w_mid = gyro_of(fine[k] + h / 2)
        # Rotation over the step from Simpson's rule on the rate plus the coning correction.
        R_next = (
            R
            @ Rotation.from_rotvec(
                h / 6 * (w[k] + 4 * w_mid + w[k + 1]) + h**2 / 12 * np.cross(w[k], w[k + 1])
            ).as_matrix()
        )
        R_mid = R @ Rotation.from_rotvec(h / 2 * w_mid).as_matrix()
        a0, am, a1 = R @ f[k] + g, R_mid @ accel_of(fine[k] + h / 2) + g, R_next @ f[k + 1] + g
        p = p + v * h + h**2 / 6 * (a0 + 2 * am)  # Simpson for the double integral
        v = v + h / 6 * (a0 + 4 * am + a1)
        R = R_next
    assert np.linalg.norm(p - T_end[:3, 3]) < 1e-3
    assert np.rad2deg(rotation_angle(R.T @ T_end[:3, :3])) < 0.01


def _wall_world() -> WorldSpec:
    return WorldSpec.model_validate(
        {
            "name": "wall",
            "room": {"size": [10.0, 10.0, 3.0]},
            "free_area": {"center": [5, 5], "radii": [1, 1], "height": [1, 2]},
        }
    )


def test_rendered_plane_depth_matches_noise_model():
    camera = CameraIntrinsics(160, 120, 131.25, 131.25, 79.5, 59.5)
    renderer = Renderer(build_world(_wall_world()), camera)
    distance = 3.0
    T = look_at([10.0 - distance, 5.0, 1.5], [10.0, 5.0, 1.5])  # facing the x = 10 wall
    view = renderer.render(T)
    assert np.allclose(view.depth, distance, atol=1e-4)  # z-depth of a fronto-parallel plane
    cfg = DepthSim(outlier_fraction=0.0)
    sigma = cfg.sigma_base + cfg.sigma_quadratic * distance**2
    step = cfg.quantization * distance**2  # disparity steps: 2.6 cm at 3 m
    noisy = np.stack(
        [depth_image(view, cfg, np.random.default_rng(i), NoiseBank(10**6, i)) for i in range(5)]
    )
    valid = noisy[noisy > 0]
    assert valid.size > 0.95 * noisy.size  # a plain bright wall: almost no dropouts
    # The smooth part of the noise averages over its patches only, not over pixels.
    patches = 5 * (160 / cfg.correlation_px + 1) * (120 / cfg.correlation_px + 1)
    assert abs(valid.mean() - distance) < 4 * sigma * np.sqrt(cfg.correlated_fraction / patches)
    assert valid.std() == pytest.approx(np.sqrt(sigma**2 + step**2 / 12), rel=0.1)
    steps = 1.0 / valid / cfg.quantization  # inverse depth on its grid
    assert np.allclose(steps, np.round(steps), atol=1e-3)
    # Averaging 5 x 5 pixels leaves most of the smooth variance (a real sensor's, too).
    blocks = noisy[0, :120, :160].reshape(24, 5, 32, 5).mean(axis=(1, 3))
    assert blocks.std() > 0.8 * sigma * np.sqrt(cfg.correlated_fraction)
    outliers = depth_image(
        view, DepthSim(outlier_fraction=0.05), np.random.default_rng(9), NoiseBank(10**6, 9)
    )
    far_off = np.abs(outliers - distance) > 10 * sigma
    assert 0.03 < far_off.mean() < 0.07


def test_detection_boxes_cover_their_instances():
    world = load_world("office")
    camera = CameraIntrinsics(320, 240, 262.5, 262.5, 159.5, 119.5)
    renderer = Renderer(world, camera)
    exact = DetectorSim(
        miss_rate=0,
        miss_per_occlusion=0,
        miss_per_metre=0,
        box_jitter=0,
        false_positive_rate=0,
        confusion_rate=0,
        score_threshold=0,
    )
    seen = 0
    for target in ([4.0, 0.0, 0.8], [0.0, 3.0, 0.8], [8.0, 3.0, 0.8], [4.0, 6.0, 1.0]):
        T = look_at([4.0, 3.0, 1.4], target)
        view = renderer.render(T)
        dets = simulate_detections(view.instance, world, T, camera, exact, np.random.default_rng(0))
        counts, boxes = visible_boxes(view.instance, len(world.objects))
        for det in dets:
            # A box belongs to the instance whose tight box it equals.
            k = int(np.argmin(np.abs(boxes - det.box).sum(axis=1)))
            rows, cols = np.nonzero(view.instance == k + 1)
            assert np.allclose(det.box, [cols.min(), rows.min(), cols.max() + 1, rows.max() + 1])
            assert det.class_name == world.objects[k].class_name
            seen += 1
        # Every instance large enough is reported.
        big = [
            k
            for k in range(len(counts))
            if counts[k] >= exact.min_pixels
            and min(boxes[k, 2] - boxes[k, 0], boxes[k, 3] - boxes[k, 1]) >= exact.min_box_side
        ]
        assert len(dets) == len(big)
    assert seen >= 8


def test_simulation_is_deterministic_and_readable(tmp_path: Path):
    cfg = small_config()
    for name in ("a", "b"):
        simulate("office", tmp_path / name, "mapping", 1.0, seed=5, cfg=cfg, progress=False)
    files_a = sorted(
        p.relative_to(tmp_path / "a") for p in (tmp_path / "a").rglob("*") if p.is_file()
    )
    files_b = sorted(
        p.relative_to(tmp_path / "b") for p in (tmp_path / "b").rglob("*") if p.is_file()
    )
    assert files_a == files_b and len(files_a) > 20
    for rel in files_a:
        assert (tmp_path / "a" / rel).read_bytes() == (tmp_path / "b" / rel).read_bytes(), rel
    seq = open_sequence(tmp_path / "a")
    frames = list(seq)
    assert len(frames) == 11
    assert all(f.groundtruth is not None and f.imu is not None for f in frames)
    assert sum(len(f.imu) for f in frames) == 201  # 200 Hz over 1 s, both ends
    assert frames[0].color.shape == (120, 160, 3)
    # Rangefinder at 50 Hz sees the floor about one altitude away.
    altitude = np.array([f.groundtruth[2, 3] for f in frames]).mean()
    ranges = np.concatenate([f.ranges.range for f in frames])
    assert len(ranges) > 40
    assert abs(np.median(ranges) - altitude) < 0.2
    other = tmp_path / "c"
    simulate("office", other, "mapping", 1.0, seed=6, cfg=cfg, progress=False)
    assert (other / "imu.txt").read_bytes() != (tmp_path / "a" / "imu.txt").read_bytes()


def test_simulate_refuses_a_non_empty_folder(tmp_path: Path):
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "keep.txt").write_text("mine")
    with pytest.raises(ConfigError, match="not empty"):
        simulate("office", tmp_path / "x", "flight", 1.0, cfg=small_config(), progress=False)


def test_calibration_describes_the_rig():
    calib = calibration_for(SimulationConfig())
    R = calib.T_body_camera[:3, :3]
    assert np.allclose(R @ [0, 0, 1], [np.cos(np.deg2rad(15)), 0, -np.sin(np.deg2rad(15))])
    assert np.isclose(np.linalg.det(R), 1.0)
    assert np.allclose(calib.rangefinder.T_body_rangefinder[:3, 2], [0, 0, -1])


def test_depth_images_taken_after_the_colour_images_are_rendered_and_stamped_then(
    tmp_path: Path,
):
    """depth.time_offset 15 ms: each depth image is the view from the pose 15 ms after its
    colour image's, stamped so, and the readers pair it with that colour image; colour,
    detections and ground truth are as with synchronised streams."""
    offset = 0.015
    cfg = small_config(depth={"time_offset": offset})
    simulate("office", tmp_path / "late", "flight", 1.0, seed=5, cfg=cfg, progress=False)
    simulate("office", tmp_path / "sync", "flight", 1.0, seed=5, cfg=small_config(), progress=False)
    late, sync = list(open_sequence(tmp_path / "late")), list(open_sequence(tmp_path / "sync"))
    assert len(late) == len(sync) == 11
    for a, b in zip(late, sync, strict=True):
        assert a.depth_timestamp == pytest.approx(a.timestamp + offset, abs=2e-6)
        assert (a.color == b.color).all()
        assert [(d.class_name, tuple(d.box)) for d in a.detections] == [
            (d.class_name, tuple(d.box)) for d in b.detections
        ]
        np.testing.assert_array_equal(a.groundtruth, b.groundtruth)
    assert any((a.depth != b.depth).any() for a, b in zip(late, sync, strict=True))
    # the depth file is the view from the pose at the depth time, with the frame's own noise
    world = load_world("office")
    traj = build_trajectory(world, "flight", 1.0, cfg)
    T_depth = traj.pose(np.array([0.5 + offset]))[0] @ calibration_for(cfg).T_body_camera
    images, _ = FrameSimulator(world, cfg, 5)((5, late[5].groundtruth, T_depth))
    stamp = f"{late[5].depth_timestamp:.6f}"
    assert (tmp_path / "late" / "depth" / f"{stamp}.png").read_bytes() == images.depth

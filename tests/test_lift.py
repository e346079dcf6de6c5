"""Lifting detector boxes to robust 3D object centres with covariances."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from semantic.config import validate
from semantic.errors import ConfigError
from semantic.frontend.lift import LiftConfig, lift_detections
from semantic.geometry import invert, look_at
from semantic.io import open_sequence
from semantic.io.calibration import TUM_CAMERAS
from semantic.sim.config import DepthSim
from semantic.sim.detections import visible_boxes
from semantic.sim.renderer import RenderedView, Renderer
from semantic.sim.sensors import NoiseBank, depth_image
from semantic.sim.world import World, WorldObject, load_world
from semantic.types import CameraIntrinsics, DepthNoise, Detection

CAMERA = CameraIntrinsics(640, 480, 525.0, 525.0, 319.5, 239.5)


def box_at(u: float, v: float, width: float, height: float | None = None) -> Detection:
    """A detection whose centre pixel (pinhole coordinates) is (u, v)."""
    height = width if height is None else height
    cu, cv = u + 0.5, v + 0.5  # corner coordinates of the pixel centre
    box = np.array([cu - width / 2, cv - height / 2, cu + width / 2, cv + height / 2])
    return Detection("object", 0.9, box)


def plane(z: float, sigma: float = 0.0, seed: int = 0) -> np.ndarray:
    """(480, 640) float32 fronto-parallel plane at depth ``z`` with Gaussian noise."""
    rng = np.random.default_rng(seed)
    return (z + sigma * rng.standard_normal((480, 640))).astype(np.float32)


def disc_mask(det: Detection, fraction: float = 1.0 / 3.0) -> np.ndarray:
    """(480, 640) bool: the pixels of the lifting disc of ``det``."""
    cx, cy = det.center - 0.5
    yy, xx = np.mgrid[0:480, 0:640]
    return (xx - cx) ** 2 + (yy - cy) ** 2 <= (fraction * det.short_side) ** 2


@pytest.fixture(scope="module")
def office() -> tuple[World, Renderer]:
    world = load_world("office")
    return world, Renderer(world, CAMERA)


def render_chair(
    office: tuple[World, Renderer], k: int, position: list[float], seed: int = 1
) -> tuple[RenderedView, np.ndarray, np.ndarray, np.ndarray]:
    """View, noisy depth, camera pose and tight box of object ``k`` seen from ``position``."""
    world, renderer = office
    T = look_at(position, world.objects[k].center)
    view = renderer.render(T)
    depth = depth_image(view, DepthSim(), np.random.default_rng(seed), NoiseBank(10**6, seed))
    _, boxes = visible_boxes(view.instance, len(world.objects))
    return view, depth, T, boxes[k]


def test_outliers_do_not_move_the_robust_centre():
    """30 % of the disc replaced by random depths, the centre pixel among them: within 2 cm."""
    rng = np.random.default_rng(4)
    det = box_at(320, 240, 90)
    depth = plane(2.0, sigma=0.01)
    disc = np.flatnonzero(disc_mask(det))
    bad = rng.choice(disc, int(0.3 * disc.size), replace=False)
    depth.ravel()[bad] = rng.uniform(0.3, 8.0, bad.size)
    depth[240, 320] = 6.0
    truth = np.array([(320 - 319.5) / 525.0 * 2.0, (240 - 239.5) / 525.0 * 2.0, 2.0])
    assert abs(depth[240, 320] - truth[2]) > 0.2  # the naive lift: the centre pixel
    for cfg in (
        LiftConfig(),
        LiftConfig(background_mask=True),
        LiftConfig(method="trimmed_mean", trim_fraction=0.3),
    ):
        (obs,) = lift_detections([det], depth, CAMERA, cfg)
        assert np.linalg.norm(obs.position - truth) < 0.02, cfg
        assert obs.detection is det


def T_world_centre(obj: WorldObject) -> np.ndarray:
    """(4, 4) pose of an object's bounding-box centre (its yaw, at mid-height)."""
    T = obj.T_world_object.copy()
    T[:3, 3] = obj.center
    return T


def test_rendered_chair_centre_lies_on_the_chair(office: tuple[World, Renderer]):
    world, _ = office
    for k, position in ((21, [3.5, 2.6, 1.2]), (7, [4.0, 3.0, 1.3])):
        obj = world.objects[k]
        view, depth, T, box = render_chair(office, k, position)
        det = Detection("chair", 0.9, box)
        centre_cam = (invert(T) @ np.append(obj.center, 1.0))[:3]
        (plain,) = lift_detections([det], depth, CAMERA, LiftConfig())
        (masked,) = lift_detections([det], depth, CAMERA, LiftConfig(background_mask=True))
        for obs in (plain, masked):
            # Inside the chair's bounding box, so within its half extent of its centre.
            local = invert(T_world_centre(obj)) @ T @ np.append(obs.position, 1.0)
            assert np.all(np.abs(local[:3]) <= obj.size / 2 + 0.03), (k, local)
            assert abs(obs.position[2] - centre_cam[2]) < np.linalg.norm(obj.size[:2]) / 2
        # With the background masked: on the chair's visible surface seen by the disc.
        surface = np.median(view.depth[disc_mask(det) & (view.instance == k + 1)])
        assert abs(masked.position[2] - surface) < 0.03


def test_background_mask_pulls_the_centre_onto_the_chair(office: tuple[World, Renderer]):
    """A box off to one side: most of its disc sees the floor and wall behind the chair."""
    k = 21
    view, depth, _, box = render_chair(office, k, [3.5, 2.6, 1.2])
    box = box + np.array([1, 0, 1, 0]) * 0.4 * (box[2] - box[0])
    det = Detection("chair", 0.9, box)
    disc = disc_mask(det)
    chair = disc & (view.instance == k + 1)
    assert 0.3 < chair.sum() / disc.sum() < 0.5  # the disc straddles chair and background
    surface = np.median(view.depth[chair])
    (plain,) = lift_detections([det], depth, CAMERA, LiftConfig())
    (masked,) = lift_detections([det], depth, CAMERA, LiftConfig(background_mask=True))
    assert plain.position[2] > surface + 0.5
    assert abs(masked.position[2] - surface) < 0.03
    assert masked.depth_spread < plain.depth_spread


def test_too_few_valid_pixels_are_dropped_not_guessed():
    depth = plane(2.0)
    depth[:, 400:] = 0.0  # no measurement
    depth[:, :100] = 9.0  # beyond max_depth
    depth[239:242, 519:522] = 2.0  # 9 valid pixels in an otherwise empty disc
    dets = [
        box_at(320, 240, 60),  # fine
        box_at(520, 240, 60),  # dropped: 9 valid pixels
        box_at(50, 240, 60),  # dropped: out of range
        box_at(250, 240, 4),  # dropped: a disc of a few pixels
        box_at(200, 100, 40),  # fine
    ]
    obs = lift_detections(dets, depth, CAMERA, LiftConfig(min_valid_pixels=20))
    assert [o.detection for o in obs] == [dets[0], dets[4]]
    assert all(o.n_valid >= 20 for o in obs)
    assert lift_detections([], depth, CAMERA) == []
    assert len(lift_detections(dets[3:4], depth, CAMERA, LiftConfig(min_valid_pixels=1))) == 1


def test_distorted_camera_back_projects_along_the_undistorted_ray():
    camera = TUM_CAMERAS["freiburg1"]
    pixels = np.array([[30.0, 25.0], [610.0, 40.0], [318.6, 255.3], [100.0, 450.0]])
    dets = [box_at(u, v, 40) for u, v in pixels]
    obs = lift_detections(dets, plane(2.0), camera)
    assert len(obs) == len(dets)
    rays = cv2.undistortPoints(pixels.reshape(-1, 1, 2), camera.K, np.array(camera.distortion))
    rays = rays.reshape(-1, 2)
    for o, ray in zip(obs, rays, strict=True):
        assert o.position[2] == pytest.approx(2.0, abs=1e-6)
        assert np.allclose(o.position[:2] / o.position[2], ray, atol=1e-9)
    # The distortion matters at the corners: ignoring it would be off by many pixels.
    pinhole = (pixels - [camera.cx, camera.cy]) / [camera.fx, camera.fy]
    assert np.abs(pinhole[0] - rays[0]).max() * camera.fx > 5.0


def test_covariance_follows_the_noise_model():
    cfg = LiftConfig()
    noise = DepthNoise(0.002, 0.003)
    z = 2.0
    sigma = float(noise.sigma(z))
    det = box_at(500, 100, 80, 120)  # off-centre, so the ray is oblique
    (flat,) = lift_detections([det], plane(z, sigma), CAMERA, cfg, noise)
    C = flat.covariance
    assert np.allclose(C, C.T) and np.all(np.linalg.eigvalsh(C) > 0)
    # Averaged sensor noise on a flat surface: far below one pixel's noise, not below the mean's.
    assert np.sqrt(np.pi / 2 / flat.n_valid) * sigma <= np.sqrt(C[2, 2]) < 0.3 * sigma
    assert flat.depth_spread == pytest.approx(sigma, rel=0.15)
    # Lateral: the box centre's jitter at the object's distance.
    assert np.sqrt(C[0, 0]) == pytest.approx(z * cfg.center_sigma_fraction * 80 / 525, rel=0.05)
    assert np.sqrt(C[1, 1]) == pytest.approx(z * cfg.center_sigma_fraction * 120 / 525, rel=0.05)
    # A slanted surface (5 mm per pixel): its depth extent dominates, along the viewing ray.
    ramp = plane(z) + 0.005 * (np.arange(640, dtype=np.float32) - 500)[None, :]
    (slanted,) = lift_detections([box_at(500, 100, 80, 80)], ramp, CAMERA, cfg, noise)
    # The depths along a disc have std r / 2; the interquartile estimate is 11 % above it.
    assert slanted.depth_spread == pytest.approx(0.005 * 80 / 3 / 2, rel=0.2)
    extent = slanted.depth_spread**2 - sigma**2
    noise = np.pi / 2 * sigma**2 / slanted.n_valid
    assert slanted.covariance[2, 2] == pytest.approx(extent + noise, rel=1e-6)
    _, vectors = np.linalg.eigh(slanted.covariance)
    ray = slanted.position / np.linalg.norm(slanted.position)
    assert abs(vectors[:, -1] @ ray) > 0.99


def test_config_is_validated():
    with pytest.raises(ConfigError, match="max_depth"):
        validate(LiftConfig, {"min_depth": 5.0, "max_depth": 4.0}, "lift")
    with pytest.raises(ConfigError, match="method"):
        validate(LiftConfig, {"method": "mean"}, "lift")
    assert all(f.description for f in LiftConfig.model_fields.values())


def test_real_cabinet_depth_is_plausible(tum_cabinet: Path):
    """freiburg3_cabinet keyframes: the cabinet's box lifts to 1..4 m, one place in the world."""
    seq = open_sequence(tum_cabinet)
    camera = seq.calibration.camera
    first = seq.frame(0)
    (obs,) = lift_detections(first.detections, first.depth, camera)
    assert obs.detection.class_name == "cabinet"
    assert 1.0 <= obs.position[2] <= 4.0
    valid = first.depth[first.depth > 0]
    assert np.percentile(valid, 1) <= obs.position[2] <= np.percentile(valid, 99)
    # Across the circling keyframes the lifted surface points stay on the cabinet (< 1 m wide).
    world = []
    for frame in seq:
        for o in lift_detections(frame.detections or [], frame.depth, camera):
            assert 0.9 <= o.position[2] <= 4.0
            T = frame.groundtruth
            world.append(T[:3, :3] @ o.position + T[:3, 3])
    world = np.array(world)
    assert len(world) > 40
    assert np.linalg.norm(world - np.median(world, axis=0), axis=1).max() < 0.6

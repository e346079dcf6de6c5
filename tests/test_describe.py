"""Per-box keypoint descriptors: telling same-class objects apart, serialisation, edge cases."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pytest

from semantic.config import validate
from semantic.errors import ConfigError
from semantic.frontend.describe import Describer, DescriptorConfig, match_count, similarity
from semantic.geometry import invert, look_at
from semantic.sim.config import CameraSim
from semantic.sim.detections import visible_boxes
from semantic.sim.renderer import Renderer
from semantic.sim.sensors import NoiseBank, camera_image
from semantic.sim.world import World, load_world
from semantic.types import CameraIntrinsics

CAMERA = CameraIntrinsics(640, 480, 525.0, 525.0, 319.5, 239.5)
# Two workplace chairs on the south wall, each seen from the room (north of it).
CHAIRS = (6, 8)
REFERENCE_AZIMUTH = 90.0  # deg, direction from the chair to the reference camera
N_VIEWS = 40  # per chair
SEED = 7


@dataclass(frozen=True)
class Shot:
    gray: np.ndarray  # (H, W) uint8
    box: np.ndarray  # (4,) tight box of the chair's visible pixels


def in_free_space(world: World, p: np.ndarray, clearance: float = 0.15) -> bool:
    """True when ``p`` is inside the room and outside every object's (yawed) bounding box."""
    size = np.array(world.spec.room.size)
    if np.any(p < clearance) or np.any(p > size - clearance):
        return False
    for obj in world.objects:
        local = (invert(obj.T_world_object) @ np.append(p, 1.0))[:3]
        half = obj.size[:2] / 2 + clearance
        if np.all(np.abs(local[:2]) < half) and -clearance < local[2] < obj.size[2] + clearance:
            return False
    return True


def chair_views(world: World, k: int, n: int, rng: np.random.Generator) -> list[np.ndarray]:
    """Camera poses 1-3 m from chair ``k``, within 40 deg of the reference azimuth."""
    centre = world.objects[k].center
    poses = []
    while len(poses) < n:
        azimuth = np.deg2rad(REFERENCE_AZIMUTH + rng.uniform(-40.0, 40.0))
        distance = rng.uniform(1.0, 3.0)
        p = np.array(
            [
                centre[0] + distance * np.cos(azimuth),
                centre[1] + distance * np.sin(azimuth),
                rng.uniform(0.9, 1.7),
            ]
        )
        if in_free_space(world, p):
            poses.append(look_at(p, centre + rng.uniform(-0.15, 0.15, 3)))
    return poses


def reference_pose(world: World, k: int) -> np.ndarray:
    centre = world.objects[k].center
    azimuth = np.deg2rad(REFERENCE_AZIMUTH)
    return look_at(centre + [2.0 * np.cos(azimuth), 2.0 * np.sin(azimuth), 0.85], centre)


@pytest.fixture(scope="module")
def office() -> tuple[World, Renderer]:
    world = load_world("office")
    return world, Renderer(world, CAMERA)


def shoot(
    office: tuple[World, Renderer],
    T: np.ndarray,
    k: int,
    rng: np.random.Generator,
    noise: NoiseBank,
) -> Shot:
    """Render through the camera model (blur, sensor noise) and box object ``k``."""
    world, renderer = office
    view = renderer.render(T)
    image = camera_image(view, CameraSim(), rng, noise)
    _, boxes = visible_boxes(view.instance, len(world.objects))
    return Shot(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY), boxes[k])


@pytest.fixture(scope="module")
def chair_shots(office: tuple[World, Renderer]) -> tuple[dict[int, Shot], dict[int, list[Shot]]]:
    """A reference shot and N_VIEWS other shots of each chair."""
    world, _ = office
    rng = np.random.default_rng(SEED)
    noise = NoiseBank(4 * 10**6, SEED)
    refs = {k: shoot(office, reference_pose(world, k), k, rng, noise) for k in CHAIRS}
    views = {
        k: [shoot(office, T, k, rng, noise) for T in chair_views(world, k, N_VIEWS, rng)]
        for k in CHAIRS
    }
    return refs, views


def discrimination_rate(
    chair_shots: tuple[dict[int, Shot], dict[int, list[Shot]]], cfg: DescriptorConfig
) -> float:
    """Fraction of views matching their own chair's reference better than the other's."""
    refs, views = chair_shots
    describer = Describer(cfg)
    ref = {k: describer.describe(s.gray, s.box[None])[0] for k, s in refs.items()}
    a, b = CHAIRS
    wins = []
    for own, other in ((a, b), (b, a)):
        for shot in views[own]:
            (desc,) = describer.describe(shot.gray, shot.box[None])
            same = match_count(desc, ref[own], cfg.kind, cfg.ratio)
            wins.append(same > match_count(desc, ref[other], cfg.kind, cfg.ratio))
    return float(np.mean(wins))


def test_the_two_chairs_differ_only_in_texture(office: tuple[World, Renderer]):
    world, _ = office
    a, b = (world.objects[k] for k in CHAIRS)
    assert a.class_name == b.class_name == "chair"
    assert np.allclose(a.size, b.size)


def test_sift_tells_two_chairs_apart(chair_shots):
    """The issue's test: two chairs with different textures, >= 95 % of views told apart."""
    assert discrimination_rate(chair_shots, DescriptorConfig()) >= 0.95


def test_orb_describes_and_discriminates_better_than_chance(chair_shots):
    assert discrimination_rate(chair_shots, DescriptorConfig(kind="orb")) > 0.7


def test_descriptors_shape_dtype_and_limits(chair_shots):
    refs, _ = chair_shots
    shot = refs[CHAIRS[0]]
    for kind, width in (("sift", 128), ("orb", 32)):
        describer = Describer(DescriptorConfig(kind=kind, max_keypoints=40))
        tiny = shot.box[:2].tolist() + (shot.box[:2] + 10).tolist()
        boxes = np.array([shot.box, tiny, [0, 0, 0, 0], shot.box])
        out = describer.describe(shot.gray, boxes)
        assert len(out) == 4
        assert all(d.dtype == np.uint8 and d.shape[1] == width for d in out)
        assert 20 <= len(out[0]) <= 40
        assert len(out[1]) == len(out[2]) == 0  # below min_box_side, empty
        assert np.array_equal(out[0], out[3])  # overlapping boxes share keypoints
        assert describer.describe(shot.gray, np.zeros((0, 4))) == []
    blank = np.full((480, 640), 128, np.uint8)
    (none,) = Describer().describe(blank, np.array([[100.0, 100.0, 300.0, 300.0]]))
    assert none.shape == (0, 128)


def test_sift_descriptors_are_exact_as_uint8(chair_shots):
    """OpenCV's float SIFT values are integers in 0..255: the uint8 rows lose nothing."""
    refs, _ = chair_shots
    gray = refs[CHAIRS[0]].gray
    _, raw = cv2.SIFT_create().detectAndCompute(gray, None)
    assert raw.dtype == np.float32 and raw.min() >= 0 and raw.max() <= 255
    assert np.array_equal(raw, np.round(raw))


def test_descriptors_survive_serialisation(chair_shots, tmp_path: Path):
    refs, views = chair_shots
    describer = Describer()
    boxes = np.array([refs[k].box for k in CHAIRS])
    ref = describer.describe(refs[CHAIRS[0]].gray, boxes)
    (view,) = describer.describe(views[CHAIRS[0]][0].gray, views[CHAIRS[0]][0].box[None])
    np.savez(tmp_path / "d.npz", *ref, view=view)
    with np.load(tmp_path / "d.npz") as data:
        back = [data[f"arr_{i}"] for i in range(len(ref))]
        view_back = data["view"]
    for original, restored in zip(ref, back, strict=True):
        assert restored.dtype == original.dtype and np.array_equal(restored, original)
    assert np.array_equal(view_back, view)
    for r, b in zip(ref, back, strict=True):
        assert match_count(view_back, b) == match_count(view, r)


def test_match_count_and_similarity_edge_cases():
    rng = np.random.default_rng(0)
    a = rng.integers(0, 256, (30, 128)).astype(np.uint8)
    empty = np.empty((0, 128), np.uint8)
    assert match_count(a, a) == 30  # every row finds itself, once
    assert similarity(a, a) == 1.0
    assert match_count(empty, a) == match_count(a, empty) == match_count(a, a[:1]) == 0
    assert similarity(a, empty) == similarity(empty, a) == 0.0
    # Many rows of a matched onto few rows of b still count at most once per row of b.
    b = np.repeat(a[:3], 10, axis=0)
    assert match_count(b, a[:3]) <= 3
    assert 0.0 <= similarity(b, a[:3]) <= 1.0
    orb = rng.integers(0, 256, (20, 32)).astype(np.uint8)
    assert match_count(orb, orb, kind="orb") == 20
    assert match_count(orb, rng.integers(0, 256, (20, 32)).astype(np.uint8), kind="orb") < 5
    with pytest.raises(ValueError, match="32 bytes"):
        match_count(a, a, kind="orb")


def test_grey_input_and_config_are_checked():
    with pytest.raises(ValueError, match="grey"):
        Describer().describe(np.zeros((10, 10, 3), np.uint8), np.zeros((0, 4)))
    with pytest.raises(ConfigError, match="kind"):
        validate(DescriptorConfig, {"kind": "surf"}, "describe")
    assert all(f.description for f in DescriptorConfig.model_fields.values())

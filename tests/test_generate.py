"""Generated worlds and the other depth sensors: what the robustness study flies in."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from fusion.cli import app
from semantic.geometry import look_at
from semantic.sim.config import DEPTH_MODELS, DepthSim
from semantic.sim.generate import generate_world
from semantic.sim.renderer import Renderer
from semantic.sim.sensors import NoiseBank, depth_image
from semantic.sim.world import WorldSpec, build_world, load_world
from semantic.types import CameraIntrinsics

CAMERA = CameraIntrinsics(160, 120, 131.25, 131.25, 79.5, 59.5)


def _footprint(obj) -> np.ndarray:
    w, d = obj.size[0], obj.size[1]
    yaw = np.deg2rad(obj.yaw)
    R = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
    return np.array([[-w, -d], [w, -d], [w, d], [-w, d]]) / 2.0 @ R.T + obj.position[:2]


def test_a_seed_makes_one_world_and_density_fills_it():
    assert generate_world(4, 0.5) == generate_world(4, 0.5)
    assert generate_world(4, 0.5) != generate_world(5, 0.5)
    sparse = [len(generate_world(s, 0.0).objects) for s in range(6)]
    dense = [len(generate_world(s, 1.0).objects) for s in range(6)]
    assert min(sparse) >= 3 and np.mean(dense) > 2.5 * np.mean(sparse)
    assert any(generate_world(s, 0.5).blocks for s in range(6))  # some rooms are L-shaped
    with pytest.raises(ValueError, match="density"):
        generate_world(1, 1.5)


@pytest.mark.parametrize("seed", range(8))
def test_objects_stand_in_the_room_clear_of_each_other_and_the_flight_area(seed: int):
    spec = generate_world(seed, 0.9)
    sx, sy, _ = spec.room.size
    area = spec.free_area
    floor = [
        o for o in spec.objects if o.position[2] == 0.0 or o.class_name in ("whiteboard", "tv")
    ]
    footprints = [_footprint(o) for o in floor]
    for corners in footprints:
        assert np.all(corners > 0) and np.all(corners < [sx, sy])
        # a point sample of the footprint's edges stays out of the flight ellipse
        edges = np.concatenate(
            [np.linspace(a, b, 20) for a, b in zip(corners, np.roll(corners, -1, 0), strict=True)]
        )
        assert np.all(np.sum(((edges - area.center) / area.radii) ** 2, axis=1) > 1.0)
        for block in spec.blocks:
            inside = np.all((corners > block.min) & (corners < block.max), axis=1)
            assert not inside.any()
    for i, a in enumerate(footprints):  # no footprint corner inside another footprint
        for b in footprints[i + 1 :]:
            assert not _inside(a, b).any() and not _inside(b, a).any()
    assert area.height[0] < area.height[1] < spec.room.size[2] - 0.5
    assert WorldSpec.model_validate(spec.model_dump(by_alias=True)) == spec


def _inside(points: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Points (N, 2) strictly inside the convex polygon (4, 2), counter-clockwise or not."""
    edges = np.roll(poly, -1, axis=0) - poly
    rel = points[:, None, :] - poly[None, :, :]
    cross = edges[None, :, 0] * rel[..., 1] - edges[None, :, 1] * rel[..., 0]
    return np.all(cross > 1e-9, axis=1) | np.all(cross < -1e-9, axis=1)


def test_a_generated_world_renders_with_its_own_light():
    spec = generate_world(2, 0.7)
    world = build_world(spec)
    c = np.array(spec.free_area.center)
    T = look_at([c[0], c[1], 1.4], [c[0] + 3.0, c[1], 0.8])
    view = Renderer(world, CAMERA).render(T)
    assert np.isfinite(view.depth).mean() > 0.99  # a closed room

    def lit(brightness: float):
        light = spec.light.model_copy(update={"brightness": brightness})
        return Renderer(build_world(spec.model_copy(update={"light": light})), CAMERA).render(T)

    bright, dark = lit(1.0), lit(0.5)
    assert dark.color.mean() / bright.color.mean() == pytest.approx(0.5, abs=0.05)
    np.testing.assert_array_equal(dark.instance, bright.instance)


def test_cli_writes_a_world_simulate_reads_and_never_overwrites_one(tmp_path: Path):
    out = tmp_path / "hall.yaml"
    runner = CliRunner()
    result = runner.invoke(app, ["world", "3", "-o", str(out), "--density", "0.4"])
    assert result.exit_code == 0, result.output
    assert load_world(out).spec == generate_world(3, 0.4, "hall")
    again = runner.invoke(app, ["world", "3", "-o", str(out)])
    assert again.exit_code == 1 and "not overwritten" in again.output
    bad = runner.invoke(app, ["world", "3", "-o", str(tmp_path / "x.yaml"), "--density", "2"])
    assert bad.exit_code != 0 and not (tmp_path / "x.yaml").exists()


def _edge_view():
    """A box 1 m in front of a wall 3 m away: a depth edge across the image."""
    spec = WorldSpec.model_validate(
        {
            "name": "edge",
            "room": {"size": [10.0, 10.0, 3.0]},
            "free_area": {"center": [5.0, 5.0], "radii": [1.0, 1.0], "height": [1.0, 2.0]},
            "objects": [{"class": "cabinet", "position": [9.0, 5.6, 0.0], "size": [0.6, 1.2, 3.0]}],
        }
    )
    T = look_at([7.0, 5.0, 1.5], [10.0, 5.0, 1.5])
    return Renderer(build_world(spec), CAMERA).render(T)


def test_time_of_flight_pixels_fly_between_the_surfaces_at_an_edge():
    view = _edge_view()
    truth = np.where(np.isfinite(view.depth), view.depth, 0.0)
    assert np.isclose(truth, 1.7, atol=0.05).any() and np.isclose(truth, 3.0, atol=0.05).any()

    def between(cfg: DepthSim) -> float:
        d = depth_image(view, cfg, np.random.default_rng(1), NoiseBank(10**6, 1))
        return float(np.mean((d > 1.9) & (d < 2.8)))

    kinect = between(DepthSim(outlier_fraction=0.0))  # the edge drops out or stays sharp
    tof = DepthSim.model_validate(DEPTH_MODELS["tof"] | {"outlier_fraction": 0.0})
    assert between(tof) > max(2e-3, 10 * kinect)


def test_white_depth_noise_is_uncorrelated_and_drops_pixels_at_random():
    view = _edge_view()
    white = DepthSim.model_validate(DEPTH_MODELS["white"] | {"outlier_fraction": 0.0})
    kinect = DepthSim(outlier_fraction=0.0, quantization=0.0)
    wall = np.isclose(view.depth, 3.0, atol=0.01)
    wall[:, :-1] &= wall[:, 1:]

    def neighbour_correlation(cfg: DepthSim) -> tuple[float, float]:
        d = depth_image(view, cfg, np.random.default_rng(2), NoiseBank(10**6, 2))
        both = wall[:, :-1] & (d[:, :-1] > 0) & (d[:, 1:] > 0)
        a, b = d[:, :-1][both] - 3.0, d[:, 1:][both] - 3.0
        return float(np.corrcoef(a, b)[0, 1]), float(np.mean(d[wall] == 0))

    rho_white, lost = neighbour_correlation(white)
    rho_kinect, lost_kinect = neighbour_correlation(kinect)
    assert abs(rho_white) < 0.05 and rho_kinect > 0.5
    assert lost - lost_kinect == pytest.approx(0.02, abs=0.005)  # beyond edges and dark spots

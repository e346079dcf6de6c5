"""ICP from a wide prior: the seeds spread along where the prior may be wrong, and the search
finding the basin that ICP from the prior alone misses (and accepts a wrong one for)."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation
from test_icp import CAMERA, SIM_RESIDUAL, noisy_depth, pose_error, world_cloud

from semantic.frontend.icp import IcpConfig, depth_to_cloud, make_target, refine
from semantic.frontend.prior_search import icp_from_prior, seeds_around, wide_directions
from semantic.geometry import look_at, make_pose
from semantic.sim.renderer import Renderer
from semantic.sim.world import load_world


def _covariance(rot_deg, pos_m) -> np.ndarray:
    return np.diag(np.r_[np.deg2rad(rot_deg) ** 2, np.asarray(pos_m, float) ** 2])


def test_wide_directions_are_those_beyond_the_capture_widest_first():
    narrow = _covariance([2.0, 2.0, 2.0], [0.04, 0.04, 0.04])
    assert wide_directions(narrow, 0.05, 3.0, 3).shape == (0, 6)
    assert wide_directions(np.full((6, 6), np.nan), 0.05, 3.0, 3).shape == (0, 6)
    cov = _covariance([2.0, 30.0, 2.0], [0.2, 0.04, 0.04])
    steps = wide_directions(cov, 0.05, 3.0, 3)
    assert steps.shape == (2, 6)
    np.testing.assert_allclose(np.abs(steps[0]), [0, np.deg2rad(30.0), 0, 0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(np.abs(steps[1]), [0, 0, 0, 0.2, 0, 0], atol=1e-12)
    assert wide_directions(cov, 0.05, 3.0, 1).shape == (1, 6)
    seeds = seeds_around(np.eye(4), steps)
    assert len(seeds) == 1 + 4 * 2 and np.array_equal(seeds[0], np.eye(4))
    # one and two std either way along the step (a right perturbation of the prior)
    yaws = sorted(Rotation.from_matrix(s[:3, :3]).as_rotvec()[1] for s in seeds[1:5])
    np.testing.assert_allclose(np.rad2deg(yaws), [-60.0, -30.0, 30.0, 60.0], atol=1e-9)


def test_a_search_around_a_wide_prior_finds_the_basin_icp_from_it_alone_misses():
    office = Renderer(load_world("office"), CAMERA)
    cfg = IcpConfig()
    T = look_at([4.0, 3.0, 1.4], [4.0, 0.0, 0.8])
    views = [
        T @ make_pose(Rotation.from_rotvec([0, a, 0], degrees=True).as_matrix(), np.zeros(3))
        for a in (-30, 0, 30)
    ]
    points = [world_cloud(noisy_depth(office, V, 1 + i), V) for i, V in enumerate(views)]
    target = make_target(np.concatenate(points), cfg)
    source = depth_to_cloud(noisy_depth(office, T, 9), CAMERA, cfg.pixel_stride, cfg.max_depth)
    # a prediction carried across a gap: 20 deg off about the vertical, 10 cm aside
    turn = Rotation.from_rotvec([0, 20.0, 0], degrees=True).as_matrix()
    prior = T @ make_pose(turn, np.array([0.1, 0.0, 0.0]))
    alone = refine(source, target, prior, SIM_RESIDUAL, cfg)
    assert alone.accepted and pose_error(alone.T, T)[0] > 0.5  # a wrong basin, accepted
    cov = _covariance([3.0, 20.0, 3.0], [0.1, 0.02, 0.02])
    found = icp_from_prior(source, target, prior, cov, SIM_RESIDUAL, cfg, 0.05, 3.0, 3)
    moved, turned = pose_error(found.T, T)
    assert found.accepted and moved < 0.02 and turned < 0.5
    assert found.cost < alone.cost
    # a narrow prior, or the search off, starts from the prior alone
    for c, k in ((_covariance([1.0] * 3, [0.01] * 3), 3), (cov, 0), (None, 3)):
        once = icp_from_prior(source, target, prior, c, SIM_RESIDUAL, cfg, 0.05, 3.0, k)
        np.testing.assert_allclose(once.T, alone.T)

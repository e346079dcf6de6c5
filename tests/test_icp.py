"""Point-to-plane ICP: depth lifting, target lookup, convergence (simulated and real), degenerate
geometry, poor overlap and the covariance convention."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import cv2
import gtsam
import numpy as np
import pytest
from pydantic import ValidationError
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from semantic.frontend.icp import (
    FitView,
    IcpConfig,
    TargetViews,
    associate,
    depth_to_cloud,
    fit_residual_model,
    make_target,
    pixel_rays,
    refine,
    vertex_map,
    voxel_downsample,
)
from semantic.frontend.pointplane import (
    cauchy_weights,
    constrained_step,
    covariance,
    jacobians,
    rotation_scale,
)
from semantic.frontend.residual import ResidualModel, SourceSampling
from semantic.geometry import invert, look_at, make_pose, rotation_angle
from semantic.io import open_sequence
from semantic.sim.config import DepthSim
from semantic.sim.renderer import Renderer
from semantic.sim.sensors import NoiseBank, depth_image
from semantic.sim.world import WorldSpec, build_world, load_world
from semantic.types import CameraIntrinsics, DepthNoise

CAMERA = CameraIntrinsics(640, 480, 525.0, 525.0, 319.5, 239.5)
SIM_NOISE = DepthNoise(DepthSim().sigma_base, DepthSim().sigma_quadratic)
# Most of the simulated depth noise is smooth over patches, as a structured-light sensor's
# is: the block averages ICP pairs keep it, and a target of one view carries its own.
SIM_RESIDUAL = ResidualModel(SIM_NOISE, 1.5)
# 5 cm and 3 deg off, in three different directions.
PERTURBATIONS = [
    make_pose(Rotation.from_rotvec(np.deg2rad(3.0) * np.asarray(axis)).as_matrix(), shift)
    for axis, shift in (
        ([0.6, 0.8, 0.0], [0.03, -0.04, 0.0]),
        ([0.0, 0.6, -0.8], [0.0, 0.03, 0.04]),
        ([-0.8, 0.0, 0.6], [-0.04, 0.0, -0.03]),
    )
]


def pose_error(T_est: np.ndarray, T_true: np.ndarray) -> tuple[float, float]:
    """Translation (m) and rotation (deg) of T_true^-1 T_est."""
    E = invert(T_true) @ T_est
    return float(np.linalg.norm(E[:3, 3])), float(np.degrees(rotation_angle(E[:3, :3])))


def noisy_depth(renderer: Renderer, T: np.ndarray, seed: int) -> np.ndarray:
    view = renderer.render(T)
    return depth_image(view, DepthSim(), np.random.default_rng(seed), NoiseBank(10**6, seed))


def world_cloud(depth: np.ndarray, T_world_camera: np.ndarray, camera=CAMERA) -> np.ndarray:
    p = depth_to_cloud(depth, camera, 2, IcpConfig().max_depth)
    return p @ T_world_camera[:3, :3].T + T_world_camera[:3, 3]


@pytest.fixture(scope="module")
def office() -> Renderer:
    return Renderer(load_world("office"), CAMERA)


def test_depth_to_cloud_lifts_averages_and_filters():
    z = np.full((480, 640), 2.0, np.float32)
    z[0, 0], z[0, 1], z[0, 2] = 0.0, np.nan, 9.0  # no data, invalid, too far
    pts = depth_to_cloud(z, CAMERA, 1, max_depth=4.0)
    assert len(pts) == 480 * 640 - 3 and np.allclose(pts[:, 2], 2.0)
    # Pixel (u, v) lifts onto its ray: back-projection is the pinhole model.
    uv = pts[:, :2] / pts[:, 2:] * [CAMERA.fx, CAMERA.fy] + [CAMERA.cx, CAMERA.cy]
    assert np.allclose(uv[[0, -1]], [[3.0, 0.0], [639.0, 479.0]], atol=1e-3)

    rng = np.random.default_rng(0)
    noisy = (2.0 + rng.normal(0.0, 0.01, (480, 640))).astype(np.float32)
    blocks = depth_to_cloud(noisy, CAMERA, 4)
    assert len(blocks) == 120 * 160
    assert np.std(blocks[:, 2]) == pytest.approx(0.01 / 4, rel=0.1)  # 16 pixels averaged
    # A block straddling a 1 m step is two surfaces, not one point halfway between.
    step = np.full((480, 640), 2.0, np.float32)
    step[:, 322:] = 3.0
    depths = depth_to_cloud(step, CAMERA, 4)[:, 2]
    assert len(depths) == 120 * 159 and set(np.round(depths, 6)) == {2.0, 3.0}


def test_depth_to_cloud_undoes_lens_distortion():
    cam = CameraIntrinsics(640, 480, 517.3, 516.5, 318.6, 255.3, (0.26, -0.95, -0.005, 0.003, 1.16))
    pts = depth_to_cloud(np.full((480, 640), 1.5, np.float32), cam, 1)
    uv, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), cam.K, np.array(cam.distortion))
    u, v = np.meshgrid(np.arange(640), np.arange(480))
    assert np.abs(uv.reshape(-1, 2) - np.c_[u.ravel(), v.ravel()]).max() < 0.01


def test_lookup_grid_pairs_like_a_nearest_neighbour_search():
    rng = np.random.default_rng(1)
    # A box corner: three planes, so normals and pairs span all directions.
    faces = [rng.uniform(0, 1, (4000, 3)) * m for m in ([1, 1, 0], [1, 0, 1], [0, 1, 1])]
    cfg = IcpConfig()
    target = make_target(np.vstack(faces), cfg)
    assert np.allclose(np.linalg.norm(target.normals, axis=1), 1.0)
    queries = rng.uniform(-0.1, 1.1, (3000, 3))
    i, j = associate(queries, target, np.eye(4), cfg.max_correspondence_distance)
    exact, _ = cKDTree(target.points).query(queries)
    got = np.linalg.norm(queries[i] - target.points[j], axis=1)
    reachable = exact <= cfg.max_correspondence_distance - 2 * np.sqrt(3) * target.cell
    assert np.isin(np.flatnonzero(reachable), i).all()  # nothing within reach is missed
    assert np.all(got <= cfg.max_correspondence_distance)
    assert np.all(got <= exact[i] + 2 * np.sqrt(3) * target.cell)
    assert np.median(got - exact[i]) < 0.2 * target.cell


@pytest.mark.parametrize(
    "name, T_source, T_target",
    [
        ("south wall, 3 m", ([4.0, 3.0, 1.4], [4.0, 0.0, 0.8]), ([4.3, 3.2, 1.5], [3.8, 0.0, 0.7])),
        ("corner, 2 m", ([5.8, 4.2, 1.4], [7.5, 5.6, 0.6]), ([5.6, 4.0, 1.5], [7.4, 5.8, 0.7])),
    ],
)
def test_converges_on_simulated_office(office: Renderer, name: str, T_source, T_target):
    TA, TB = look_at(*T_source), look_at(*T_target)
    cfg = IcpConfig()
    target = make_target(world_cloud(noisy_depth(office, TB, 1), TB), cfg)
    source = depth_to_cloud(noisy_depth(office, TA, 2), CAMERA, cfg.pixel_stride, cfg.max_depth)
    for dT in PERTURBATIONS:
        res = refine(source, target, TA @ dT, SIM_RESIDUAL, cfg)
        dt, dr = pose_error(res.T, TA)
        assert res.accepted, res.reason
        # Both views carry smooth noise of 1-3 cm at these ranges, the target one view's.
        assert dt < 0.02 and dr < 0.5
        assert res.fitness > 0.8 and 0.002 < res.rmse < 0.03
        assert 0.2 < res.residual_scale < cfg.max_residual_scale  # the model fits
        assert res.weak_directions == 0 and np.all(np.linalg.eigvalsh(res.covariance) > 0)


def test_converges_on_real_tum_frames(tum_desk: Path):
    """Consecutive freiburg1 frames; depth is registered to the colour image, so the colour
    frame's ground truth applies (itself good to about a centimetre)."""
    seq = open_sequence(tum_desk)
    cam = seq.calibration.camera
    cfg = IcpConfig()
    # A target of one frame at its ground-truth pose is as thick as that pose's error.
    residual = ResidualModel(seq.calibration.depth_noise, target=0.01)
    for a in (0, 3, 7):
        fa, fb = seq.frame(a), seq.frame(a + 1)
        assert fa.groundtruth is not None and fb.groundtruth is not None
        target = make_target(world_cloud(fa.depth, fa.groundtruth, cam), cfg)
        source = depth_to_cloud(fb.depth, cam, cfg.pixel_stride, cfg.max_depth)
        from_truth = refine(source, target, fb.groundtruth, residual, cfg)
        for dT in PERTURBATIONS:
            res = refine(source, target, fb.groundtruth @ dT, residual, cfg)
            dt, dr = pose_error(res.T, fb.groundtruth)
            assert res.accepted, res.reason
            assert dt < 0.03 and dr < 1.5
            # The same optimum from 5 cm / 3 deg away as from the truth.
            dt, dr = pose_error(res.T, from_truth.T)
            assert dt < 0.003 and dr < 0.1


def test_flat_wall_is_degenerate():
    spec = WorldSpec.model_validate(
        {
            "name": "wall",
            "room": {"size": [10.0, 10.0, 3.0]},
            "free_area": {"center": [5, 5], "radii": [1, 1], "height": [1, 2]},
        }
    )
    renderer = Renderer(build_world(spec), CAMERA)
    TA = look_at([8.0, 5.0, 1.5], [10.0, 5.0, 1.5])  # only the x = 10 wall in view
    TB = look_at([7.9, 5.2, 1.5], [10.0, 5.1, 1.5])
    cfg = IcpConfig()
    target = make_target(world_cloud(noisy_depth(renderer, TB, 1), TB), cfg)
    source = depth_to_cloud(noisy_depth(renderer, TA, 2), CAMERA, cfg.pixel_stride)
    init = TA @ PERTURBATIONS[0]
    res = refine(source, target, init, SIM_RESIDUAL, cfg)
    assert res.weak_directions == 3 and "covariance inflated" in res.reason
    sd = np.sqrt(np.diag(res.covariance))
    # Camera z is the wall normal: x, y translation and the rotation about z are free...
    assert sd[3] > 1.0 and sd[4] > 1.0 and sd[2] > 1.0
    # ...while depth and the two tilts are pinned down: their information is kept (the
    # inflated free directions mix into their marginals, not into their conditionals).
    conditional = 1.0 / np.sqrt(np.diag(np.linalg.inv(res.covariance)))
    assert conditional[5] < 0.01 and conditional[0] < 0.01 and conditional[1] < 0.01
    # Free directions keep the initial value rather than drifting along the wall.
    E = invert(init) @ res.T
    assert (
        np.abs(E[:2, 3]).max() < 0.005
        and abs(Rotation.from_matrix(E[:3, :3]).as_rotvec()[2]) < 1e-3
    )
    # The constrained directions are corrected: depth and tilts now match the truth.
    E = invert(TA) @ res.T
    assert (
        abs(E[2, 3]) < 0.005
        and np.degrees(np.abs(Rotation.from_matrix(E[:3, :3]).as_rotvec()[:2])).max() < 0.2
    )


def test_covariance_matches_cost_curvature(office: Renderer):
    """With pairs fixed at the solution, cost(retract(d)) + cost(retract(-d)) - 2 cost(0) =
    2 d^T H d for the weighted cost, where H = s^2 cov^-1: rotation first and right
    perturbation, as in GTSAM."""
    TA = look_at([5.8, 4.2, 1.4], [7.5, 5.6, 0.6])
    TB = look_at([5.6, 4.0, 1.5], [7.4, 5.8, 0.7])
    cfg = IcpConfig(max_source_points=100_000, robust_width=0.0)  # the plain weighted cost
    target = make_target(world_cloud(noisy_depth(office, TB, 1), TB), cfg)
    # Already voxelised, so refine works on exactly these points.
    source = voxel_downsample(depth_to_cloud(noisy_depth(office, TA, 2), CAMERA, 5), cfg.voxel_size)
    res = refine(source, target, TA @ PERTURBATIONS[0], SIM_RESIDUAL, cfg)
    assert res.accepted and res.weak_directions == 0
    i, j = associate(source, target, res.T, cfg.fine_correspondence_distance)
    assert len(i) == res.n_correspondences
    p, q, n = source[i], target.points[j], target.normals[j]
    w = 1.0 / SIM_RESIDUAL.sigma(p[:, 2]) ** 2

    def cost(T: np.ndarray) -> float:
        r = np.einsum("ki,ki->k", n, p @ T[:3, :3].T + T[:3, 3] - q)
        return float(np.sum(w * r**2))

    H = max(res.normalized_rmse, 1.0) ** 2 * np.linalg.inv(res.covariance)
    pose, c0 = gtsam.Pose3(res.T), cost(res.T)

    def curvature_error(perturb) -> float:
        worst = 0.0
        for u in np.random.default_rng(3).normal(0.0, 1.0, (20, 6)):
            d = 1e-3 * u / np.linalg.norm(u)
            second = cost(perturb(d)) + cost(perturb(-d)) - 2.0 * c0
            worst = max(worst, abs(second / (2.0 * d @ H @ d) - 1.0))
        return worst

    right = curvature_error(lambda d: pose.retract(d).matrix())
    left = curvature_error(lambda d: gtsam.Pose3.Expmap(d).matrix() @ res.T)
    swapped = curvature_error(lambda d: pose.retract(np.r_[d[3:], d[:3]]).matrix())
    assert right < 0.01
    assert left > 0.3 and swapped > 0.3


def test_source_points_the_target_never_saw_stay_unpaired():
    """Two views of the sparse lab 40 cm apart, one turned 15 deg, ICP from the true pose:
    the part of the source outside the target's view, paired with the edge of what the target
    saw, drags ICP toward more overlap by centimetres; left out, it does not."""
    lab = Renderer(load_world("sparse_lab"), CAMERA)
    TA, TB = look_at([4.0, 5.0, 1.4], [3.2, 7.5, 0.5]), look_at([4.0, 5.4, 1.4], [2.5, 7.5, 0.5])
    cfg = IcpConfig()
    errors, fitness = {}, {}
    for seen in (False, True):
        views = TargetViews(CAMERA, invert(TB)[None], cfg.max_depth) if seen else None
        for seed in range(3):
            target = make_target(world_cloud(noisy_depth(lab, TB, 2 * seed + 1), TB), cfg, views)
            depth = noisy_depth(lab, TA, 2 * seed + 2)
            source = depth_to_cloud(depth, CAMERA, cfg.pixel_stride, cfg.max_depth)
            res = refine(source, target, TA, SIM_RESIDUAL, cfg)
            assert res.accepted, res.reason
            errors.setdefault(seen, []).append(pose_error(res.T, TA)[0])
            fitness.setdefault(seen, []).append(res.fitness)
    assert np.mean(errors[True]) < 0.02 and np.mean(errors[True]) < 0.4 * np.mean(errors[False])
    # the fitness is of what the target saw: its edge paired part of the rest before
    assert np.all(np.array(fitness[True]) > 0.9) and np.all(np.array(fitness[False]) < 0.8)


def test_target_views_see_through_the_lens_model():
    """A point is seen where it projects inside the image through the distortion, within
    range and in front: the corners of a strong lens (TUM fr1) bend the frustum's edge."""
    fr1 = CameraIntrinsics(
        640, 480, 517.3, 516.5, 318.6, 255.3, (0.2624, -0.9531, -0.0054, 0.0026, 1.1633)
    )
    pixels = np.array([[2.0, 2.0], [637.0, 477.0], [320.0, 240.0], [2.0, 240.0]])
    rays = np.c_[pixel_rays(pixels, fr1), np.ones(len(pixels))]
    T_world_camera = make_pose(Rotation.from_rotvec([0.1, -0.2, 0.3]).as_matrix(), [1, 2, 3])
    views = TargetViews(fr1, invert(T_world_camera)[None], 4.0)

    def seen(points_camera):
        return views.seen(points_camera @ T_world_camera[:3, :3].T + T_world_camera[:3, 3])

    assert seen(2.0 * rays).all()
    assert not seen(2.0 * rays * [1.02, 1.02, 1.0])[:2].any()  # just past the corners
    assert not seen(5.0 * rays).any() and not seen(-2.0 * rays).any()  # too far, behind


def test_poor_overlap_is_rejected(office: Renderer):
    TA = look_at([4.0, 3.0, 1.4], [4.0, 0.0, 0.8])
    cfg = IcpConfig()
    target = make_target(world_cloud(noisy_depth(office, TA, 1), TA), cfg)
    cases = (([8.0, 1.0, 0.5], f"< {cfg.min_fitness}"), ([4.0, 6.0, 1.0], "no correspondences"))
    for look, reason in cases:
        T = look_at([4.0, 3.0, 1.4], look)
        source = depth_to_cloud(noisy_depth(office, T, 2), CAMERA, cfg.pixel_stride)
        res = refine(source, target, T, SIM_RESIDUAL, cfg)  # even from the true pose
        assert not res.accepted and reason in res.reason
    res = refine(np.zeros((0, 3)), target, TA, SIM_RESIDUAL, cfg)
    assert not res.accepted and "source points" in res.reason


def test_config_and_target_reach_are_checked():
    with pytest.raises(ValidationError, match="fine_correspondence_distance"):
        IcpConfig(fine_correspondence_distance=0.2, max_correspondence_distance=0.15)
    rng = np.random.default_rng(4)
    target = make_target(rng.uniform(0, 1, (2000, 3)) * [1, 1, 0], IcpConfig())
    wider = IcpConfig(max_correspondence_distance=0.3)
    with pytest.raises(ValueError, match="target was built for"):
        refine(rng.uniform(0, 1, (500, 3)), target, np.eye(4), SIM_RESIDUAL, wider)


def test_residuals_beyond_the_noise_are_rejected(office: Renderer):
    """The same alignment, judged by a model of a quieter sensor: its residuals are many
    times their expected std, so it is not accepted, whatever their size in millimetres."""
    TA = look_at([4.0, 3.0, 1.4], [4.0, 0.0, 0.8])
    cfg = IcpConfig()
    target = make_target(world_cloud(noisy_depth(office, TA, 1), TA), cfg)
    source = depth_to_cloud(noisy_depth(office, TA, 2), CAMERA, cfg.pixel_stride)
    assert refine(source, target, TA, SIM_RESIDUAL, cfg).accepted
    quiet = ResidualModel(SIM_NOISE, SIM_RESIDUAL.depth_scale / 100)
    res = refine(source, target, TA, quiet, cfg)
    assert not res.accepted and "expected std" in res.reason
    assert res.residual_scale > cfg.max_residual_scale and res.geometry_accepted


def test_residual_model_is_fitted_to_what_true_poses_leave(office: Renderer):
    """Views at their true poses against a target of another view: the fit finds the part of
    the pixel noise block averages keep (its smooth share, less the target's smoothing) and
    no floor; the same views
    with their poses 5 cm off along the optical axis leave clearly larger residuals."""
    TA = look_at([4.0, 3.0, 1.4], [4.0, 0.0, 0.8])
    cfg = IcpConfig()
    target = make_target(world_cloud(noisy_depth(office, TA, 1), TA), cfg)
    views = [
        FitView(target, T, depth_to_cloud(noisy_depth(office, T, 3 + k), CAMERA, cfg.pixel_stride))
        for k, T in enumerate([TA, look_at([4.1, 3.0, 1.4], [4.0, 0.0, 0.8])])
    ]
    clean = fit_residual_model(views, SIM_NOISE, cfg=cfg).model
    assert 0.1 < clean.depth_scale < 1.0 and clean.target < 0.003
    shifted = [
        replace(v, T_world_camera=v.T_world_camera @ make_pose(np.eye(3), [0, 0, 0.05]))
        for v in views
    ]
    off = fit_residual_model(shifted, SIM_NOISE, cfg=cfg).model
    at = np.array([1.5, 2.5, 3.5])  # m, the ranges the views see
    assert np.all(off.sigma(at) > 1.5 * clean.sigma(at))
    none = fit_residual_model([], SIM_NOISE, cfg=cfg)
    assert none.model == ResidualModel(SIM_NOISE) and none.pairs == 0


def test_a_residual_model_fitted_below_the_sensor_floor_is_raised_to_it(office: Renderer):
    """Views that agree with the target far better than their pixels' white noise allows
    (here: the target's own noise-free depth, a view at the same pose) fit a model of next
    to nothing; the floor - the pixel noise averaged over the pixels behind a source point -
    holds it up at every range, and a sensor-noise model with no floor would not."""
    TA = look_at([4.0, 3.0, 1.4], [4.0, 0.0, 0.8])
    cfg = IcpConfig()
    exact = office.render(TA).depth
    exact = np.where(np.isfinite(exact), exact, 0.0).astype(np.float32)
    target = make_target(world_cloud(exact, TA), cfg)
    sampling = SourceSampling.of(CAMERA, cfg.pixel_stride, cfg.voxel_size)
    view = FitView(target, TA, depth_to_cloud(exact, CAMERA, cfg.pixel_stride, cfg.max_depth))
    fit = fit_residual_model([view] * 3, SIM_NOISE, sampling, cfg)
    assert fit.pairs > 0
    z = np.array([0.8, 1.5, 2.5, 3.5, 5.0])
    floor = SIM_NOISE.sigma(z) / np.sqrt(np.maximum(64.0, (0.05 * 525.0 / z) ** 2))
    np.testing.assert_allclose(fit.model.floor_sigma(z), floor)
    assert np.all(fit.model.fitted_sigma(z) < 0.5 * floor)  # what the views alone said
    np.testing.assert_allclose(fit.model.sigma(z), floor)
    without = ResidualModel(SIM_NOISE, fit.model.depth_scale, fit.model.target)
    assert np.all(without.sigma(z) < 0.5 * floor)


def test_a_frames_vertex_map_is_made_once_for_its_odometry_and_its_icp_source():
    """The same depth image at the same settings gives back the vertex map already made
    (read-only, so no caller can spoil it for the next); another image or stride is new."""
    depth = np.full((480, 640), 2.0, np.float32)
    first = vertex_map(depth, CAMERA, 8, 4.0)
    assert vertex_map(depth, CAMERA, 8, 4.0) is first and not first.flags.writeable
    assert vertex_map(depth, CAMERA, 4, 4.0).shape == (120, 160, 3)
    again = depth.copy()
    assert vertex_map(again, CAMERA, 8, 4.0) is not first
    np.testing.assert_array_equal(vertex_map(again, CAMERA, 8, 4.0), first)
    assert len(depth_to_cloud(again, CAMERA, 8, 4.0)) == 80 * 60


def test_an_error_shared_within_a_cube_enters_the_covariance_once_per_cube():
    """A floor 2 m below the camera, its pairs' errors white plus one offset per 1 m cube
    (the map's surface off there as a whole): the covariance with the shared term matches
    the scatter of Gauss-Newton solutions over draws in the directions the floor holds (its
    tilt and height); the one that takes the pairs as independent claims far too much."""
    rng = np.random.default_rng(4)
    xy = rng.uniform(-2.0, 2.0, (800, 2))
    p = np.c_[xy, np.full(len(xy), 2.0)]  # camera frame, the floor at z = 2
    J = jacobians(p, np.tile([0.0, 0.0, 1.0], (len(p), 1)))
    white, shared_std = 0.01, 0.004
    w = np.full(len(p), 1.0 / white**2)
    cube = np.floor(xy).astype(np.int64)
    group = np.unique(cube, axis=0, return_inverse=True)[1].ravel()
    scale, ratio = rotation_scale(p), IcpConfig().degeneracy_ratio
    steps = []
    for _ in range(3000):
        r = rng.normal(0.0, white, len(p)) + rng.normal(0.0, shared_std, group.max() + 1)[group]
        steps.append(constrained_step(J, r, w, scale, ratio)[0])
    held = [0, 1, 5]  # rotation about x and y, translation along z
    scatter = np.cov(np.array(steps)[:, held].T)
    shared = (group, np.full(len(p), shared_std))
    cov, free = covariance(J, w, 1.0, scale, ratio, 10.0, shared)
    assert free == 3
    np.testing.assert_allclose(np.diag(cov)[held], np.diag(scatter), rtol=0.1)
    independent, _ = covariance(J, w, 1.0, scale, ratio, 10.0)
    assert np.all(np.diag(independent)[held] < 0.3 * np.diag(scatter))


def test_residual_model_measures_the_error_shared_within_a_cube():
    """Views of a floor at known poses whose depths carry, besides white noise, one offset
    per 1 m cube of 0.3 x the sensor's std: the fit finds that share; without the offsets
    it finds next to none."""
    rng = np.random.default_rng(5)
    noise = DepthNoise(0.01, 0.0)  # 1 cm at every range
    floor = np.c_[rng.uniform(-4.0, 4.0, (60000, 2)), np.zeros(60000)]
    cfg = IcpConfig()
    target = make_target(floor, cfg)
    down = np.diag([1.0, -1.0, -1.0])  # a camera looking straight down

    def views(share: float) -> list[FitView]:
        out = []
        for _ in range(12):
            T = make_pose(down, [rng.uniform(-1.5, 1.5), rng.uniform(-1.5, 1.5), 1.5])
            world = np.c_[T[:2, 3] + rng.uniform(-1.5, 1.5, (3000, 2)), np.zeros(3000)]
            cube = np.unique(np.floor(world), axis=0, return_inverse=True)[1].ravel()
            offset = rng.normal(0.0, share * 0.01, cube.max() + 1)[cube]
            p = (world - T[:3, 3]) @ T[:3, :3]
            p[:, 2] += rng.normal(0.0, 0.005, len(p)) + offset
            out.append(FitView(target, T, p))
        return out

    shared = fit_residual_model(views(0.3), noise, cfg=cfg).model.shared
    assert shared == pytest.approx(0.3, rel=0.2)
    assert fit_residual_model(views(0.0), noise, cfg=cfg).model.shared < 0.1


def test_the_final_stage_is_robust_to_a_few_pairs_centimetres_off():
    """A corner of floor and two walls, the source points with 1 mm noise, and 8 % of them
    (mixed pixels at edges) 4 cm off along their normal: least squares follows them by a few
    millimetres and is judged noisier than the sensor; the Cauchy stage stays within a
    millimetre and its residuals' robust std matches the model."""
    rng = np.random.default_rng(6)
    n = 4000
    floor = np.c_[rng.uniform(0.2, 3.0, (n, 2)), np.zeros(n)]
    wall_x = np.c_[np.zeros(n), rng.uniform(0.2, 3.0, n), rng.uniform(0.2, 2.5, n)]
    wall_y = np.c_[rng.uniform(0.2, 3.0, n), np.zeros(n), rng.uniform(0.2, 2.5, n)]
    world = np.concatenate([floor, wall_x, wall_y])
    normals = np.repeat(np.eye(3)[[2, 0, 1]], n, axis=0)
    cfg = IcpConfig(voxel_size=0.02, max_source_points=5000)
    target = make_target(world, cfg)
    T_true = look_at([2.6, 2.4, 1.5], [0.3, 0.3, 0.6])
    noisy = world + normals * rng.normal(0.0, 0.001, (len(world), 1))
    mixed = rng.random(len(world)) < 0.08
    noisy[mixed] += normals[mixed] * 0.04
    source = (noisy - T_true[:3, 3]) @ T_true[:3, :3]
    model = ResidualModel(DepthNoise(0.001, 0.0), 1.0)
    robust = refine(source, target, T_true, model, cfg)
    plain = refine(
        source, target, T_true, model, IcpConfig(**{**cfg.model_dump(), "robust_width": 0.0})
    )
    assert pose_error(plain.T, T_true)[0] > 0.003
    assert pose_error(robust.T, T_true)[0] < 0.001
    assert robust.residual_scale < 1.5 and plain.residual_scale > robust.residual_scale


def test_the_kernel_keeps_the_gaussian_bulk_at_full_weight():
    """The default kernel leaves pairs within its core of the residuals' robust std at weight
    1 (a plain Cauchy kernel 3 std wide takes a tenth off the bulk, and with it the few pairs
    that hold a sparse scene's weak directions) and weighs a pair 10 std off next to nothing."""
    cfg = IcpConfig()
    u = np.random.default_rng(3).normal(0.0, 1.0, 20_000)
    u[:100] = 10.0
    w = cauchy_weights(u, cfg.robust_width, cfg.robust_core)
    inside = np.abs(u) <= cfg.robust_core
    assert np.all(w[inside] == 1.0) and inside.mean() > 0.98
    assert w[100:].mean() > 0.995 and w[:100].max() < 0.05
    assert cauchy_weights(u, 3.0)[100:].mean() < 0.93  # the plain kernel, for contrast

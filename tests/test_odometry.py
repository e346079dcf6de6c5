"""Frame-to-frame depth odometry (projective point-to-plane ICP between consecutive depth
frames): accuracy on real TUM frames against ground truth, simulated views with known motion,
failure and degenerate cases, seeding, the covariance convention; and the FrontEnd that
carries the last fix forward by odometry as the localizer's prior."""

from __future__ import annotations

from dataclasses import replace
from functools import partial
from pathlib import Path

import cv2
import gtsam
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fusion.estimator.config import FusionConfig
from semantic.detect.replay import ReplayDetector
from semantic.frontend.config import FrontendConfig
from semantic.frontend.features import track_corners
from semantic.frontend.icp import depth_to_cloud, vertex_map
from semantic.frontend.localizer import SemanticLocalizer, StageTimer
from semantic.frontend.measurement import NotLocalized, PoseFix
from semantic.frontend.odometry import (
    DepthOdometry,
    OdometryConfig,
    _Corners,
    _normals,
    _project,
    _with_corners,
)
from semantic.frontend.step import FrontEnd
from semantic.geometry import invert, look_at, make_pose, rotation_angle
from semantic.io import open_sequence
from semantic.mapping.semantic_map import SemanticMap
from semantic.sim.config import CameraSim, DepthSim
from semantic.sim.renderer import Renderer
from semantic.sim.sensors import NoiseBank, camera_image, depth_image
from semantic.sim.world import WorldSpec, build_world, load_world
from semantic.types import Calibration, CameraIntrinsics, DepthNoise, Detection, Frame

CAMERA = CameraIntrinsics(640, 480, 525.0, 525.0, 319.5, 239.5)
SIM_NOISE = DepthNoise(DepthSim().sigma_base, DepthSim().sigma_quadratic)
DT = 1.0 / 30.0  # s, between frames
CORNER = ([5.8, 4.2, 1.4], [7.5, 5.6, 0.6])  # an office corner at about 2 m: all six pinned
SOUTH_WALL = ([4.0, 3.0, 1.4], [4.0, 0.0, 0.8])  # a wall and furniture at about 3 m


def pose_error(T_est: np.ndarray, T_true: np.ndarray) -> tuple[float, float]:
    """Translation (m) and rotation (deg) of T_true^-1 T_est."""
    E = invert(T_true) @ T_est
    return float(np.linalg.norm(E[:3, 3])), float(np.degrees(rotation_angle(E[:3, :3])))


def motion(rotvec_deg, shift) -> np.ndarray:
    """(4, 4) a motion: rotation vector (deg, 3) and translation (m, 3)."""
    R = Rotation.from_rotvec(np.deg2rad(np.asarray(rotvec_deg, float))).as_matrix()
    return make_pose(R, np.asarray(shift, float))


# The mechanism tests below take the simulator's pixel noise white and unquantized: its
# smooth, stepped default (a structured-light sensor's) puts bumps on a flat wall that pin
# it as a real sensor's could, and the real-data tests above measure accuracy on real noise.
WHITE = DepthSim(correlated_fraction=0.0, quantization=0.0)


def noisy_depth(renderer: Renderer, T: np.ndarray, seed: int) -> np.ndarray:
    view = renderer.render(T)
    return depth_image(view, WHITE, np.random.default_rng(seed), NoiseBank(10**6, seed))


def two_views(depth_a: np.ndarray, depth_b: np.ndarray, prediction=None, cfg=None):
    """The first step (None expected) and the step from view a to view b."""
    odo = DepthOdometry(CAMERA, SIM_NOISE, cfg)
    first = odo.step(0.0, depth_a)
    return first, odo.step(DT, depth_b, prediction)


@pytest.fixture(scope="module")
def office() -> Renderer:
    return Renderer(load_world("office"), CAMERA)


@pytest.fixture(scope="module")
def wall() -> Renderer:
    spec = WorldSpec.model_validate(
        {
            "name": "wall",
            "room": {"size": [10.0, 10.0, 3.0]},
            "free_area": {"center": [5, 5], "radii": [1, 1], "height": [1, 2]},
        }
    )
    return Renderer(build_world(spec), CAMERA)


# ---- real TUM frames against ground truth --------------------------------------------------


def run_real(folder: Path, first: int, count: int):
    """Odometry over ``count`` + 1 consecutive frames from ``first``: the steps, the ground
    truth's relative poses, and the ground truth at the ends."""
    seq = open_sequence(folder)
    gt, valid = seq.groundtruth_at_frames
    assert valid[first : first + count + 1].all()
    odo = DepthOdometry(seq.calibration.camera, seq.calibration.depth_noise)
    frame = seq.frame(first)
    assert odo.step(frame.timestamp, frame.depth) is None
    steps, truth = [], []
    for i in range(first + 1, first + count + 1):
        frame = seq.frame(i)
        steps.append(odo.step(frame.timestamp, frame.depth))
        truth.append(invert(gt[i - 1]) @ gt[i])
    return steps, truth, gt[first], gt[first + count]


def check_real(steps, truth, T_start, T_end, chain_m: float, chain_deg: float) -> None:
    assert all(s.accepted for s in steps), [s.reason for s in steps if not s.accepted]
    err = np.array([pose_error(s.T_previous_current, T) for s, T in zip(steps, truth, strict=True)])
    assert np.median(err[:, 0]) < 0.005, np.median(err[:, 0])
    assert np.median(err[:, 1]) < 0.5, np.median(err[:, 1])
    chained = np.linalg.multi_dot([np.eye(4), *[s.T_previous_current for s in steps]])
    dt, dr = pose_error(chained, invert(T_start) @ T_end)
    assert dt < chain_m and dr < chain_deg, (dt, dr)
    # Scaled by fusion.odometry_scale the reported covariance covers the errors: their
    # squared Mahalanobis distance (6 dof) has a median at most chi-square's 5.3 (the scale
    # leaves room for a keyframe's chain of alike errors), and not far below; unscaled it is
    # hundreds of times that.
    scale = FusionConfig().odometry_scale
    d2 = []
    for s, T in zip(steps, truth, strict=True):
        e = gtsam.Pose3.Logmap(gtsam.Pose3(s.T_previous_current).between(gtsam.Pose3(T)))
        d2.append(e @ np.linalg.solve(scale**2 * s.covariance, e))
    assert 0.5 < np.median(d2) < 6.0, np.median(d2)
    assert all(np.isfinite(s.covariance).all() for s in steps)
    assert all(s.fitness >= OdometryConfig().min_fitness and s.rmse < 0.02 for s in steps)
    assert np.median([s.seconds for s in steps]) < 0.05  # about 7 ms on 2 cores


def test_real_rpy_frames_match_ground_truth(tum_rpy: Path):
    """40 consecutive frames of fr1_rpy (1.3 s, 34 deg of turning): per frame about 2 mm and
    0.3 deg off the ground truth's relative pose, chained about 2 cm and 4.5 deg."""
    steps, truth, T_start, T_end = run_real(tum_rpy, 150, 40)
    assert pose_error(T_end, T_start)[1] > 25.0  # the camera did turn
    check_real(steps, truth, T_start, T_end, chain_m=0.04, chain_deg=7.0)
    # Time stamps: each step spans its two frames.
    assert all(b.t_previous == a.t for a, b in zip(steps[:-1], steps[1:], strict=True))
    assert all(0.0 < s.t - s.t_previous < 0.1 for s in steps)


def test_real_desk_frames_match_ground_truth(tum_desk: Path):
    """The 9 frames of fr1_desk: about 2 mm and 0.3 deg a frame, chained about 1 cm, 1 deg."""
    steps, truth, T_start, T_end = run_real(tum_desk, 0, 8)
    check_real(steps, truth, T_start, T_end, chain_m=0.025, chain_deg=2.5)


def test_real_prediction_and_constant_velocity_seed_a_large_motion(tum_rpy: Path):
    """Every third frame of fr1_rpy: 5.5 deg between frames, three times the usual. From the
    identity the alignment is lost (too few pairs); seeded by a prediction (here the ground
    truth's motion, as an IMU's would be) it is recovered, and the next step, seeded by that
    motion (constant velocity), is too; a lost step seeds nothing."""
    seq = open_sequence(tum_rpy)
    gt, _ = seq.groundtruth_at_frames
    idx = [150, 153, 156]
    frames = [seq.frame(i) for i in idx]
    M1, M2 = (invert(gt[a]) @ gt[b] for a, b in zip(idx[:-1], idx[1:], strict=True))
    assert pose_error(M1, np.eye(4))[1] > 5.0 and pose_error(M2, np.eye(4))[1] > 5.0

    for a, b, M in ((frames[0], frames[1], M1), (frames[1], frames[2], M2)):
        odo = DepthOdometry(seq.calibration.camera, seq.calibration.depth_noise)
        odo.step(a.timestamp, a.depth)
        lost = odo.step(b.timestamp, b.depth)
        assert not lost.accepted and "pairs" in lost.reason
        assert pose_error(lost.T_previous_current, M)[0] > 0.1
        # A lost step seeds nothing (its motion is 40 cm off): the same depth again, as
        # long after, is aligned from the identity to the identity.
        still = odo.step(2.0 * b.timestamp - a.timestamp, b.depth)
        assert still.accepted, still.reason
        dt, dr = pose_error(still.T_previous_current, np.eye(4))
        assert dt < 0.001 and dr < 0.05, (dt, dr)
    odo = DepthOdometry(seq.calibration.camera, seq.calibration.depth_noise)
    odo.step(frames[0].timestamp, frames[0].depth)
    seeded = odo.step(frames[1].timestamp, frames[1].depth, M1)
    assert seeded.accepted, seeded.reason
    dt, dr = pose_error(seeded.T_previous_current, M1)
    assert dt < 0.01 and dr < 1.0, (dt, dr)
    carried = odo.step(frames[2].timestamp, frames[2].depth)  # constant velocity
    assert carried.accepted, carried.reason
    dt, dr = pose_error(carried.T_previous_current, M2)
    assert dt < 0.01 and dr < 1.0, (dt, dr)


# ---- simulated views -----------------------------------------------------------------------


def test_first_frame_gives_none_then_a_small_motion_is_recovered(office: Renderer):
    TA = look_at(*CORNER)
    M = motion([0.6, 0.0, 0.8], [0.01, -0.005, 0.015])  # 1 deg, 1.9 cm
    first, step = two_views(noisy_depth(office, TA, 1), noisy_depth(office, TA @ M, 2))
    assert first is None
    assert step.accepted, step.reason
    assert step.t_previous == 0.0 and step.t == DT
    dt, dr = pose_error(step.T_previous_current, M)
    assert dt < 0.002 and dr < 0.1, (dt, dr)  # measured 0.7 mm, 0.04 deg
    # Not the inverse: the motion is T_previous_current, the new camera in the old frame.
    assert pose_error(step.T_previous_current, invert(M))[0] > 0.02
    assert step.weak_directions == 0 and step.iterations >= 1
    assert np.all(np.linalg.eigvalsh(step.covariance) > 0)
    assert np.allclose(step.covariance, step.covariance.T)
    sd = np.sqrt(np.diag(step.covariance))
    assert np.all(sd[:3] < 0.005) and np.all(sd[3:] < 0.005)  # rad, m
    assert 0.0 < step.rmse < 0.01 and step.seconds > 0.0


def test_no_depth_is_a_rejected_step_not_an_error(office: Renderer):
    empty = np.zeros((480, 640), np.float32)
    good = noisy_depth(office, look_at(*CORNER), 1)
    odo = DepthOdometry(CAMERA, SIM_NOISE)
    assert odo.step(0.0, empty) is None
    cases = [(empty, "valid depth blocks"), (good, "pairs"), (empty, "valid depth blocks")]
    for k, (depth, reason) in enumerate(cases, start=1):
        step = odo.step(k * DT, depth)
        assert not step.accepted and reason in step.reason, step.reason
        assert step.t_previous == (k - 1) * DT and step.t == k * DT
        assert step.fitness == 0.0 and np.isnan(step.covariance).all()
    # A NaN-filled image (an invalid depth format, say) is no depth either.
    nan = np.full((480, 640), np.nan, np.float32)
    step = odo.step(4 * DT, nan)
    assert not step.accepted and "valid depth blocks" in step.reason


def test_flat_wall_leaves_three_free_directions(wall: Renderer):
    """Only the x = 10 wall in view: the two tilts and the depth are measured; translation
    along the wall and the rotation about its normal (camera z) are free, keep the seed and
    get the degenerate std instead of a tiny one."""
    TA = look_at([8.0, 5.0, 1.5], [10.0, 5.0, 1.5])
    M = motion([0.5, -0.5, 0.3], [0.01, 0.01, -0.01])
    _, step = two_views(noisy_depth(wall, TA, 1), noisy_depth(wall, TA @ M, 2))
    assert step.weak_directions == 3
    cfg = OdometryConfig()
    sd = np.sqrt(np.diag(step.covariance))
    assert sd[3] > 0.5 * cfg.degenerate_sigma and sd[4] > 0.5 * cfg.degenerate_sigma
    assert sd[2] > 0.4 * cfg.degenerate_sigma / 2.0  # rad: the degenerate std at the wall's 2 m
    # The measured directions keep their information (conditional std: the free ones held).
    info = np.linalg.inv(step.covariance)
    conditional = 1.0 / np.sqrt(np.diag(info))
    assert conditional[5] < 0.005 and np.all(conditional[:2] < np.deg2rad(0.5)), conditional
    # Free directions stay at the seed (the identity), measured ones are corrected.
    rotvec = Rotation.from_matrix(step.T_previous_current[:3, :3]).as_rotvec()
    assert np.abs(step.T_previous_current[:2, 3]).max() < 0.002 and abs(rotvec[2]) < 1e-3
    truth = Rotation.from_matrix(M[:3, :3]).as_rotvec()
    assert abs(step.T_previous_current[2, 3] - M[2, 3]) < 0.002
    assert np.degrees(np.abs(rotvec[:2] - truth[:2])).max() < 0.1


def test_prediction_seeds_a_motion_beyond_the_capture_range(office: Renderer):
    """30 cm forward and 4 deg before a wall 3 m away (a frame or two dropped at speed):
    from the identity the alignment is lost, 30 cm off; from a prediction 1.7 cm and
    0.5 deg off it is recovered to the millimetre."""
    TA = look_at(*SOUTH_WALL)
    M = motion([1.0, 4.0, 0.0], [0.05, 0.0, 0.3])
    A, B = noisy_depth(office, TA, 1), noisy_depth(office, TA @ M, 2)
    _, lost = two_views(A, B)
    assert not lost.accepted and pose_error(lost.T_previous_current, M)[0] > 0.1
    prediction = M @ motion([0.5, 0.0, 0.0], [0.01, -0.01, 0.01])
    _, seeded = two_views(A, B, prediction)
    dt, dr = pose_error(seeded.T_previous_current, M)
    assert dt < 0.004 and dr < 0.15, (dt, dr)  # measured 1.9 mm, 0.07 deg


def test_covariance_matches_cost_curvature(office: Renderer):
    """With the pairs fixed at the solution, cost(retract(d)) + cost(retract(-d)) - 2 cost(0)
    = 2 d^T H d for the weighted cost sum w r^2, where H = s2 cov^-1 and s2 = mean(w r^2):
    the covariance is for the right perturbation T Exp(xi), rotation first (GTSAM's)."""
    TA = look_at(*CORNER)
    M = motion([0.6, 0.0, 0.8], [0.01, -0.005, 0.015])
    cfg = OdometryConfig(max_points=100_000)  # no subsampling: every vertex is a source
    odo = DepthOdometry(CAMERA, SIM_NOISE, cfg)
    odo.step(0.0, noisy_depth(office, TA, 1))
    previous = odo._previous
    depth = noisy_depth(office, TA @ M, 2)
    step = odo.step(DT, depth)
    assert step.accepted and step.weak_directions == 0, step.reason
    src = vertex_map(depth, CAMERA, cfg.pixel_stride, cfg.max_depth).astype(np.float64)
    src = src.reshape(-1, 3)
    src = src[~np.isnan(src[:, 2])]
    idx, J, r0 = _project(src, previous, CAMERA, cfg, step.T_previous_current, cfg.fine_distance)
    # The step's own pairs; its fitness leaves out points on blocks without a normal.
    assert len(idx) / len(src) <= step.fitness <= 1.0
    p = src[idx]
    R0, t0 = step.T_previous_current[:3, :3], step.T_previous_current[:3, 3]
    n = J[:, 3:] @ R0.T  # the planes' normals, previous frame (J's translation part is R^T n)
    w = 1.0 / SIM_NOISE.sigma(p[:, 2]) ** 2  # relative weights; their scale cancels in s2 H^-1
    base = np.einsum("ki,ki->k", n, p @ R0.T + t0)

    def cost(T: np.ndarray) -> float:
        r = np.einsum("ki,ki->k", n, p @ T[:3, :3].T + T[:3, 3]) - base + r0
        return float(np.sum(w * r**2))

    s2 = float(np.mean(w * r0**2))
    H = s2 * np.linalg.inv(step.covariance)
    pose, c0 = gtsam.Pose3(step.T_previous_current), cost(step.T_previous_current)

    def curvature_error(perturb) -> float:
        worst = 0.0
        for u in np.random.default_rng(3).normal(0.0, 1.0, (20, 6)):
            d = 1e-3 * u / np.linalg.norm(u)
            second = cost(perturb(d)) + cost(perturb(-d)) - 2.0 * c0
            worst = max(worst, abs(second / (2.0 * d @ H @ d) - 1.0))
        return worst

    right = curvature_error(lambda d: pose.retract(d).matrix())
    left = curvature_error(lambda d: gtsam.Pose3.Expmap(d).matrix() @ step.T_previous_current)
    swapped = curvature_error(lambda d: pose.retract(np.r_[d[3:], d[:3]]).matrix())
    assert right < 0.003, right  # measured 1e-4
    # A frame's motion is small, so the left perturbation differs only by its adjoint (a few
    # percent, measured 3.5 %); the swapped order is far off.
    assert left > 10.0 * right and swapped > 0.3, (left, swapped)
    # So the most certain eigen-direction of the covariance raises the cost most.
    lam, V = np.linalg.eigh(step.covariance)
    rise = [cost(pose.retract(1e-3 * V[:, k]).matrix()) - c0 for k in (0, 5)]
    assert rise[0] > 10.0 * rise[1]


def test_identical_views_pair_almost_every_vertex(office: Renderer):
    """Two noise draws of the same view: every source vertex lands on its own block, so the
    fitness is near 1, well above min_fitness (blocks beside a missing one have no normal:
    points landing there count neither way; counted against, it was 0.52)."""
    TA = look_at(*CORNER)
    _, same = two_views(noisy_depth(office, TA, 1), noisy_depth(office, TA, 2))
    assert pose_error(same.T_previous_current, np.eye(4))[0] < 0.001
    assert same.fitness > 0.8, same.fitness


def test_config_is_checked():
    from pydantic import ValidationError

    with pytest.raises(ValidationError, match="fine_distance"):
        OdometryConfig(fine_distance=0.2, coarse_distance=0.1)
    assert FrontendConfig().use_odometry and FrontendConfig().odometry == OdometryConfig()


# ---- the front-end: localizer prior carried by odometry -------------------------------------


def empty_map() -> SemanticMap:
    return SemanticMap(
        classes=np.zeros(0, dtype=str),
        positions=np.zeros((0, 3)),
        covariances=np.zeros((0, 3, 3)),
        observations=np.zeros(0, dtype=int),
        descriptors=np.zeros((0, 128), np.uint8),
        descriptor_offsets=np.zeros(1, dtype=int),
        keyframe_poses=np.zeros((0, 4, 4)),
        cloud_points=np.zeros((0, 3), np.float32),
        cloud_offsets=np.zeros(1, dtype=int),
    )


class FakeLocalizer:
    """Records the prior (and motion) of each call; a fix (the true pose) on the frames
    listed."""

    residual_factor = 1.0
    lifted = None  # no objects lifted

    def __init__(self, truth: dict[int, np.ndarray], fix_at: set[int]) -> None:
        self.truth, self.fix_at = truth, fix_at
        self.priors: dict[int, np.ndarray | None] = {}
        self.ages: dict[int, float] = {}
        self.covariances: dict[int, np.ndarray | None] = {}
        self.twists: dict[int, np.ndarray | None] = {}

    def localize(
        self, frame: Frame, detections, prior=None, prior_covariance=None, prior_age=0.0, twist=None
    ):
        self.priors[frame.index] = None if prior is None else prior.copy()
        self.ages[frame.index] = prior_age
        self.covariances[frame.index] = prior_covariance
        self.twists[frame.index] = twist
        if frame.index not in self.fix_at:
            return NotLocalized(frame.timestamp, "fake: no fix", 0)
        T = self.truth[frame.index]
        return PoseFix(
            frame.timestamp, T, np.eye(6) * 1e-4, 5, 5, np.zeros((0, 2), int), T, None, None
        )


@pytest.fixture(scope="module")
def walk(office: Renderer) -> tuple[list[Frame], list[np.ndarray]]:
    """Six frames of a slow turn-and-drift past the office corner (0.6 deg, 1.3 cm a frame),
    with their true T_world_camera."""
    TA = look_at(*CORNER)
    step = gtsam.Pose3.Logmap(gtsam.Pose3(motion([0.2, 0.5, 0.2], [0.01, 0.005, 0.008])))
    poses = [TA @ gtsam.Pose3.Expmap(k * step).matrix() for k in range(6)]
    color = np.zeros((480, 640, 3), np.uint8)
    frames = [
        Frame(k, 100.0 + k * DT, color, noisy_depth(office, T, 10 + k), 100.0 + k * DT)
        for k, T in enumerate(poses)
    ]
    return frames, poses


def process(frontend: FrontEnd, frame: Frame, previous: np.ndarray | None = None):
    return frontend.process(frontend.detect(frame), previous)


def test_frontend_returns_odometry_without_detections(walk):
    frames, poses = walk
    calibration = Calibration(camera=CAMERA, depth_noise=SIM_NOISE)
    frontend = FrontEnd(empty_map(), calibration, FrontendConfig(), ReplayDetector({}))
    out = [process(frontend, f) for f in frames]
    assert all(not o.result.localized and o.detections == [] for o in out)
    assert all("too few objects" in o.result.reason for o in out)
    assert out[0].odometry is None
    for k in range(1, len(frames)):
        step = out[k].odometry
        assert step is not None and step.accepted, step and step.reason
        assert step.t_previous == frames[k - 1].timestamp and step.t == frames[k].timestamp
        assert pose_error(step.T_previous_current, invert(poses[k - 1]) @ poses[k])[0] < 0.003
    off = FrontEnd(empty_map(), calibration, FrontendConfig(use_odometry=False), ReplayDetector({}))
    assert all(process(off, f).odometry is None for f in frames[:2])


def test_frontend_prior_is_the_last_fix_moved_on_by_odometry(walk):
    frames, poses = walk
    calibration = Calibration(camera=CAMERA, depth_noise=SIM_NOISE)
    frontend = FrontEnd(empty_map(), calibration, FrontendConfig(), ReplayDetector({}))
    fake = FakeLocalizer(dict(enumerate(poses)), fix_at={1})
    frontend.localizer = fake
    out = [process(frontend, f) for f in frames[:4]]
    assert fake.priors[0] is None and fake.priors[1] is None  # nothing to carry yet
    # The fix of frame 1 moved on frame by frame: T_world_1 @ T_1_2 (@ T_2_3).
    np.testing.assert_allclose(fake.priors[2], poses[1] @ out[2].odometry.T_previous_current)
    carried = poses[1] @ out[2].odometry.T_previous_current @ out[3].odometry.T_previous_current
    np.testing.assert_allclose(fake.priors[3], carried)
    for k in (2, 3):  # and so about the true pose, not the fix's
        dt, dr = pose_error(fake.priors[k], poses[k])
        assert dt < 0.005 and dr < 0.2, (k, dt, dr)
        assert pose_error(fake.priors[k], poses[1])[0] > 0.008
        # The odometry's motion into the frame is handed on, to de-skew a rolling shutter.
        span = frames[k].timestamp - frames[k - 1].timestamp
        true = gtsam.Pose3.Logmap(gtsam.Pose3(invert(poses[k - 1]) @ poses[k])) / span
        np.testing.assert_allclose(fake.twists[k], true, atol=0.005 / span)
    assert fake.twists[0] is None  # no motion measured into the first frame
    # An estimate of the previous frame, when given, is what odometry moves on.
    given = poses[3] @ motion([0.0, 0.0, 5.0], [0.1, 0.0, 0.0])
    moved = process(frontend, frames[4], given).odometry
    np.testing.assert_allclose(fake.priors[4], given @ moved.T_previous_current)
    # A frame the odometry cannot follow breaks the chain: no prior, none carried on...
    broken = Frame(5, frames[5].timestamp, frames[5].color, np.zeros((480, 640), np.float32), 0)
    out_broken = process(frontend, broken)
    assert not out_broken.odometry.accepted and fake.priors[5] is None
    # ...but the previous frame's estimate unmoved still beats none, as old as the interval
    # since the frame before (moved on by the odometry, a prior is of this frame: age 0).
    assert fake.ages[4] == 0.0
    later = Frame(6, frames[5].timestamp + 0.5, frames[5].color, frames[5].depth, 0)
    process(frontend, later, given)
    assert fake.priors[6] is not None
    np.testing.assert_allclose(fake.priors[6], given)
    assert fake.ages[6] == pytest.approx(0.5)


def test_frontend_prior_across_a_gap_is_the_estimators_prediction(walk):
    """Where the odometry does not carry the previous estimate (a gap), the prediction the
    estimator makes for the frame is the prior, with its covariance and as of this frame (age
    0); where the odometry carries it, the prediction is not asked for."""
    frames, poses = walk
    calibration = Calibration(camera=CAMERA, depth_noise=SIM_NOISE)
    frontend = FrontEnd(empty_map(), calibration, FrontendConfig(), ReplayDetector({}))
    fake = FakeLocalizer(dict(enumerate(poses)), fix_at=set())
    frontend.localizer = fake
    wide = np.diag([np.deg2rad(20.0) ** 2] * 3 + [0.3**2] * 3)
    asked: list[int] = []

    def predict(k: int):
        asked.append(k)
        return poses[k], wide

    small = np.eye(6) * 1e-4
    for k in range(3):
        frontend.process(frontend.detect(frames[k]), poses[k - 1], small, partial(predict, k))
    assert asked == [0]  # the first frame: no odometry yet
    assert fake.covariances[2] is small and fake.ages[2] == 0.0
    blank = np.zeros((480, 640), np.float32)
    gap = Frame(3, frames[3].timestamp + 0.5, frames[3].color, blank, 0)
    frontend.process(frontend.detect(gap), poses[2], small, partial(predict, 3))
    assert asked == [0, 3] and fake.ages[3] == 0.0 and fake.covariances[3] is wide
    np.testing.assert_allclose(fake.priors[3], poses[3])


def test_map_tracking_runs_only_from_a_confident_prediction(office: Renderer):
    """With no object in view, a confident prediction is tracked against the map's clouds
    (a fix of source "map", pulled back to the true pose); one too uncertain for ICP's capture
    range is not, and the frame says why, where ICP would have confirmed a drift."""
    T = look_at(*CORNER)
    depth = noisy_depth(office, T, 3)
    cloud = depth_to_cloud(noisy_depth(office, T, 4), CAMERA, 5, 4.0)
    smap = replace(
        empty_map(),
        keyframe_poses=T[None],
        cloud_points=(cloud @ T[:3, :3].T + T[:3, 3]).astype(np.float32),
        cloud_offsets=np.array([0, len(cloud)]),
    )
    calibration = Calibration(camera=CAMERA, depth_noise=SIM_NOISE)
    frame = Frame(0, 10.0, np.zeros((480, 640, 3), np.uint8), depth, 10.0)
    prior = T @ motion([0.5, 0.0, -0.5], [0.03, -0.02, 0.02])
    cfg = FrontendConfig()
    confident = np.diag([np.deg2rad(0.5) ** 2] * 3 + [0.01**2] * 3)
    fix = SemanticLocalizer(smap, calibration, cfg).localize(frame, [], prior, confident)
    assert isinstance(fix, PoseFix) and fix.source == "map" and fix.full
    assert pose_error(fix.T_world_camera, T)[0] < 0.01
    unknown = SemanticLocalizer(smap, calibration, cfg).localize(frame, [], prior, None)
    assert isinstance(unknown, PoseFix)  # no covariance known: the localizer's own chain
    wide = np.diag([np.deg2rad(0.5) ** 2] * 3 + [0.3**2] * 3)
    lost = SemanticLocalizer(smap, calibration, cfg).localize(frame, [], prior, wide)
    assert not lost.localized and "map tracking: prediction std 0.30 m > 0.05 m" in lost.reason
    turned = np.diag([np.deg2rad(10.0) ** 2] * 3 + [0.01**2] * 3)
    lost = SemanticLocalizer(smap, calibration, cfg).localize(frame, [], prior, turned)
    assert "prediction std 10.0 deg > 3.0 deg" in lost.reason
    # The same confident prior, last moved to a measured pose before a gap longer than
    # stale_prior: its covariance is that of before the gap, so it seeds no tracking.
    stale = SemanticLocalizer(smap, calibration, cfg).localize(frame, [], prior, confident, 0.5)
    assert not stale.localized
    fresh = SemanticLocalizer(smap, calibration, cfg).localize(frame, [], prior, confident, 0.1)
    assert isinstance(fresh, PoseFix) and fresh.source == "map"


def test_normals_average_out_vertex_noise():
    """A tilted plane of noisy block vertices: the averaged normals scatter far less than
    central differences alone, whose scatter reads as information along a bare floor."""
    rng = np.random.default_rng(0)
    v, u = np.mgrid[0:60, 0:80].astype(np.float64)
    x, y = (u - 40) * 0.02, (v - 30) * 0.02  # rays at z = 1
    z = 2.0 / (1.0 - 0.3 * x)  # the plane z = 2 + 0.3 X through those rays
    V = np.stack([x * z, y * z, z], axis=2)
    V += rng.normal(0.0, 0.003, V.shape) * np.array([0.0, 0.0, 1.0])
    truth = np.array([0.3, 0.0, -1.0]) / np.hypot(0.3, 1.0)  # facing the camera
    smoothed = _normals(V.astype(np.float32))
    dx, dy = V[1:-1, 2:] - V[1:-1, :-2], V[2:, 1:-1] - V[:-2, 1:-1]
    raw = np.cross(dx, dy)
    raw /= np.linalg.norm(raw, axis=2, keepdims=True)

    def median_deg(n: np.ndarray) -> float:
        n = n.reshape(-1, 3)
        n = n[np.isfinite(n[:, 0])]
        return float(np.degrees(np.median(np.arccos(np.clip(np.abs(n @ truth), 0, 1)))))

    assert np.mean(np.isfinite(smoothed[1:-1, 1:-1, 0])) > 0.9
    assert median_deg(smoothed) < 0.5 * median_deg(raw)
    assert np.all(np.einsum("hwi,i->hw", np.nan_to_num(smoothed), truth) >= 0)  # facing


# ---- image corners -------------------------------------------------------------------------


def noisy_color(renderer: Renderer, T: np.ndarray, seed: int) -> np.ndarray:
    view = renderer.render(T)
    return camera_image(view, CameraSim(), np.random.default_rng(seed), NoiseBank(10**6, seed))


def test_corner_rows_jacobian_matches_numerical_derivatives():
    """The reprojection rows' Jacobian for T @ Exp(xi), [rotation, translation], against
    central differences."""
    rng = np.random.default_rng(0)
    points = rng.uniform([-1.0, -1.0, 2.0], [1.0, 1.0, 5.0], (20, 3))
    T = gtsam.Pose3(gtsam.Rot3.Rodrigues(0.05, -0.03, 0.02), np.array([0.05, 0.02, -0.03]))
    q = (points - T.translation()) @ T.rotation().matrix()
    rays = q[:, :2] / q[:, 2:] + rng.normal(0.0, 1e-3, (20, 2))
    corners = _Corners(points, rays, np.full(20, 1.0), 1.0)

    def rows(M: np.ndarray):
        return _with_corners(lambda T, d: None, corners, 0, 0.01, M, 1.0)

    _, J, _ = rows(T.matrix())
    numerical = np.empty_like(J)
    for i in range(6):
        xi = np.zeros(6)
        xi[i] = 1e-6
        ahead = rows(T.compose(gtsam.Pose3.Expmap(xi)).matrix())[2]
        behind = rows(T.compose(gtsam.Pose3.Expmap(-xi)).matrix())[2]
        numerical[:, i] = (ahead - behind) / 2e-6
    np.testing.assert_allclose(J, numerical, atol=1e-7)


def test_tracked_corners_follow_an_image_shift():
    """A textured image moved by (3, -2) px: corners found in both, moved by the shift; none
    between images of different sizes or on a blank image."""
    rng = np.random.default_rng(1)
    texture = cv2.GaussianBlur(rng.integers(0, 255, (480, 640)).astype(np.uint8), (0, 0), 2.0)
    shifted = np.roll(texture, (-2, 3), axis=(0, 1))
    tracks = track_corners(texture, shifted, 150, 20, 0.5)
    assert len(tracks.previous) > 50
    inside = (tracks.previous[:, 0] < 630) & (tracks.previous[:, 1] > 10)
    np.testing.assert_allclose(
        tracks.current[inside] - tracks.previous[inside], [[3, -2]] * int(inside.sum()), atol=0.15
    )
    assert not len(track_corners(texture, shifted[:240], 150, 20, 0.5).previous)
    blank = np.full((480, 640), 128, np.uint8)
    assert not len(track_corners(blank, blank, 150, 20, 0.5).previous)


def test_wall_texture_holds_what_its_flat_depth_leaves_free(wall: Renderer):
    """The flat wall of the test above, with its colour images: the corners on its texture
    measure the translation along it and the turn about its normal, so nothing is left free
    and the motion is recovered whole. Without colour the step is the depth's alone."""
    TA = look_at([8.0, 5.0, 1.5], [10.0, 5.0, 1.5])
    M = motion([0.5, -0.5, 0.3], [0.01, 0.01, -0.01])
    odo = DepthOdometry(CAMERA, SIM_NOISE)
    odo.step(0.0, noisy_depth(wall, TA, 1), color=noisy_color(wall, TA, 1))
    step = odo.step(DT, noisy_depth(wall, TA @ M, 2), color=noisy_color(wall, TA @ M, 2))
    assert step.accepted and step.weak_directions == 0 and step.corners >= 12, step
    dt, dr = pose_error(step.T_previous_current, M)
    assert dt < 0.003 and dr < 0.05, (dt, dr)
    sd = np.sqrt(np.diag(step.covariance))
    assert np.all(sd[3:] < 0.01) and np.all(sd[:3] < np.deg2rad(0.2)), sd
    _, depth_only = two_views(noisy_depth(wall, TA, 1), noisy_depth(wall, TA @ M, 2))
    assert depth_only.weak_directions == 3 and depth_only.corners == 0


def test_real_rpy_corners_alone_match_ground_truth(tum_rpy: Path):
    """Depth used only for the corners' ranges (the blocks' depth limit below every
    surface, as over a floor beyond the depth's reach): on 40 real frames of fr1_rpy the
    corners alone give the motion to about 4 mm and 0.25 deg a step, and the reported
    covariance, scaled as fusion scales it, covers the errors."""
    seq = open_sequence(tum_rpy)
    gt, _ = seq.groundtruth_at_frames
    odo = DepthOdometry(
        seq.calibration.camera, seq.calibration.depth_noise, OdometryConfig(max_depth=0.35)
    )
    frame = seq.frame(150)
    odo.step(frame.timestamp, frame.depth, color=frame.color)
    scale = FusionConfig().odometry_scale
    errors, d2 = [], []
    for i in range(151, 191):
        frame = seq.frame(i)
        step = odo.step(frame.timestamp, frame.depth, color=frame.color)
        assert step.accepted and step.corners >= 30 and np.isnan(step.fitness), step.reason
        truth = invert(gt[i - 1]) @ gt[i]
        errors.append(pose_error(step.T_previous_current, truth))
        e = gtsam.Pose3.Logmap(gtsam.Pose3(step.T_previous_current).between(gtsam.Pose3(truth)))
        d2.append(e @ np.linalg.solve(scale**2 * step.covariance, e))
    errors = np.array(errors)
    assert np.median(errors[:, 0]) < 0.006 and np.median(errors[:, 1]) < 0.5, errors
    assert 0.05 < np.median(d2) < 6.0, np.median(d2)


def test_a_step_whose_depth_pairs_a_minority_takes_the_corners_when_asked():
    """The simulated lab's first mapping view (a wall and a desk, its structured-light noise)
    moved 2 cm along the wall: the depth alone pairs under 70 % of its blocks, leaves nothing
    free and is centimetres off at a millimetre std; with ``corner_min_fitness`` the corners
    join and hold the motion. Mapping asks for it (slam.corner_min_fitness)."""
    lab = Renderer(load_world("sparse_lab"), CAMERA)
    R = Rotation.from_quat([-0.561, 0.561, -0.4305, 0.4305]).as_matrix()
    TA = make_pose(R, np.array([7.28, 4.0, 1.52]))
    M = motion([0.0, 0.2, 0.0], [0.02, 0.0, 0.0])
    noise = DepthSim()

    def views(odo: DepthOdometry):
        for k, T in enumerate((TA, TA @ M)):
            depth = depth_image(lab.render(T), noise, np.random.default_rng(k), NoiseBank(10**6, k))
            step = odo.step(0.1 * k, depth, color=noisy_color(lab, T, k))
        return step

    depth_only = views(DepthOdometry(CAMERA, SIM_NOISE))
    assert depth_only.accepted and depth_only.fitness < 0.7 and depth_only.corners == 0
    joint = views(DepthOdometry(CAMERA, SIM_NOISE, OdometryConfig(corner_min_fitness=0.7)))
    assert joint.accepted and joint.corners >= 12, joint
    err_depth, err_joint = (pose_error(s.T_previous_current, M)[0] for s in (depth_only, joint))
    assert err_joint < 0.004 and err_joint < 0.5 * err_depth, (err_depth, err_joint)


def test_a_fix_at_the_depth_time_is_moved_to_the_colour_time_at_the_odometrys_velocity():
    """Constant velocity (a turn and a drift): the fix measured at the depth time, moved by
    the gap at the last odometry step's rate, is the pose at the colour time; its covariance
    grows by the step's share; synchronous streams and a missing step leave it alone."""
    import gtsam

    from semantic.frontend.measurement import PoseFix
    from semantic.frontend.odometry import OdometryStep
    from semantic.frontend.step import at_color_time

    twist = np.array([0.0, 0.0, np.deg2rad(90.0), 0.3, 0.0, 0.1])  # per second
    pose = lambda t: gtsam.Pose3.Expmap(t * twist).matrix()  # noqa: E731
    span, t_depth, t_color = 1 / 30, 1.0, 1.0 - 0.015
    step = OdometryStep(
        t_depth - span,
        t_depth,
        np.linalg.inv(pose(t_depth - span)) @ pose(t_depth),
        np.eye(6) * 1e-6,
        0.9,
        0.002,
        4,
        0,
        True,
        "",
    )
    cov = np.eye(6) * 1e-4
    fix = PoseFix(t_color, pose(t_depth), cov, 4, 4, np.zeros((0, 2), int), np.eye(4), 0.9, 0.01)
    moved = at_color_time(fix, t_color - t_depth, step, span)
    np.testing.assert_allclose(moved.T_world_camera, pose(t_color), atol=1e-9)
    assert np.trace(moved.covariance) > np.trace(cov) - 1e-12
    assert at_color_time(fix, 0.0, step, span) is fix
    assert at_color_time(fix, -0.015, None, span) is fix
    # Without a step (a turn the odometry could not follow), at the gyroscope's rate: the
    # turn is the camera's (the body's rate turned into the camera frame), the shift not.
    from semantic.frontend.step import gyro_twist
    from semantic.types import ImuSamples

    T_bc = make_pose(Rotation.from_euler("xyz", [90, 0, 90], degrees=True).as_matrix(), np.zeros(3))
    body_rate = T_bc[:3, :3] @ twist[:3]
    t_imu = np.arange(0.9, 1.0, 0.005)
    imu = ImuSamples(t_imu, np.tile(body_rate, (len(t_imu), 1)), np.zeros((len(t_imu), 3)))
    frame = Frame(0, t_color, np.zeros((2, 2, 3), np.uint8), np.zeros((2, 2)), t_depth, imu=imu)
    rate = gyro_twist(frame, T_bc)
    np.testing.assert_allclose(rate, np.r_[twist[:3], 0.0, 0.0, 0.0], atol=1e-12)
    turned = at_color_time(fix, t_color - t_depth, None, span, rate)
    turn_only = pose(t_depth) @ gtsam.Pose3.Expmap((t_color - t_depth) * rate).matrix()
    np.testing.assert_allclose(turned.T_world_camera, turn_only, atol=1e-12)
    assert gyro_twist(replace(frame, imu=None), T_bc) is None


@pytest.mark.parametrize(
    ("reason", "gated", "retried"),
    [
        ("ICP rejected: fitness 0.2 < 0.45", True, True),
        ("pose rejected: 2 inliers < min_inliers 3", True, True),
        ("ICP rejected: fitness 0.2 < 0.45", False, False),  # matched globally already
        ("no consistent set (1 of 4 candidates)", True, False),  # its own fallback ran
    ],
)
def test_a_pose_from_prior_gated_matches_that_fails_is_sought_against_the_whole_map(
    reason: str, gated: bool, retried: bool
):
    """A stale prior gates the matcher onto the wrong landmarks, whose pose ICP rejects: the
    objects are matched once more without it, and that fix is the frame's when it holds."""
    calibration = Calibration(camera=CAMERA, depth_noise=SIM_NOISE)
    localizer = SemanticLocalizer(empty_map(), calibration, FrontendConfig())
    blank = np.zeros((480, 640), np.float32)
    frame = Frame(0, 10.0, np.zeros((480, 640, 3), np.uint8), blank, 10.0)
    T = make_pose(np.eye(3), np.array([1.0, 2.0, 1.5]))
    fix = PoseFix(10.0, T, np.eye(6) * 1e-4, 4, 4, np.zeros((0, 2), int), T, None, None)
    calls = []

    def from_objects(frame, graph, prior, prior_covariance, age, timer):
        calls.append(prior)
        if prior is not None:
            return NotLocalized(frame.timestamp, reason, 4), gated
        return fix, False

    localizer._from_objects = from_objects
    result = localizer._localize_graph(frame, None, T, np.eye(6), 0.0, StageTimer())
    assert [c is None for c in calls] == ([False, True] if retried else [False])
    assert (result is fix) == retried


def test_single_objects_are_associated_only_from_a_prediction_sure_of_its_heading(
    office: Renderer,
):
    """A frame with one object and no fix: its object is associated with the map's landmark
    of its class from a confident prediction, and not from one whose heading is uncertain by
    more than ``association_max_sigma_deg`` (turned by that much, the nearest landmark of a
    class is often another)."""
    T = look_at(*CORNER)
    depth = noisy_depth(office, T, 3)
    box = np.array([280.0, 200.0, 360.0, 280.0])
    u, v = 320, 240
    z = float(np.median(depth[v - 10 : v + 10, u - 10 : u + 10]))
    centre = T @ np.array([(u - CAMERA.cx) * z / CAMERA.fx, (v - CAMERA.cy) * z / CAMERA.fy, z, 1])
    smap = replace(
        empty_map(),
        classes=np.array(["chair"]),
        positions=centre[None, :3],
        covariances=np.eye(3)[None] * 0.01**2,
        observations=np.array([5]),
    )
    calibration = Calibration(camera=CAMERA, depth_noise=SIM_NOISE)
    frame = Frame(0, 10.0, np.zeros((480, 640, 3), np.uint8), depth, 10.0)
    chair = [Detection("chair", 0.9, box)]
    cfg = FrontendConfig()
    sure = np.diag([np.deg2rad(1.0) ** 2] * 3 + [0.05**2] * 3)
    seen = SemanticLocalizer(smap, calibration, cfg).localize(frame, chair, T, sure)
    assert not seen.localized and seen.objects is not None
    assert list(seen.objects.landmarks) == [0]
    turned = np.diag([np.deg2rad(10.0) ** 2] * 3 + [0.05**2] * 3)
    unsure = SemanticLocalizer(smap, calibration, cfg).localize(frame, chair, T, turned)
    assert not unsure.localized and unsure.objects is None
    # A sure prediction nothing carried across a 0.5 s gap (the camera may have turned
    # anywhere meanwhile) associates nothing either.
    stale = SemanticLocalizer(smap, calibration, cfg).localize(frame, chair, T, sure, 0.5)
    assert not stale.localized and stale.objects is None
    # Nor does the localizer's own last fix that old.
    localizer = SemanticLocalizer(smap, calibration, cfg)
    for t, associated in ((9.5, False), (9.9, True)):
        localizer._last_fix = PoseFix(t, T, sure, 3, 3, np.zeros((0, 2), int), T, None, None)
        assert (localizer.localize(frame, chair).objects is not None) == associated

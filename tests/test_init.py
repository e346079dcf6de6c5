"""Start-up from sparse fixes: one precise fix starts the estimate, a coarse one only after the
patience for a precise one, and a start that later fixes contradict is re-localized."""

from __future__ import annotations

from dataclasses import replace

import gtsam
import numpy as np
import pytest

from fusion.estimator.config import FusionConfig, InitConfig
from fusion.estimator.ekf import EkfEstimator
from fusion.estimator.gating import FixInitializer
from fusion.estimator.isam2 import Isam2Estimator
from fusion.evaluation import pose_errors
from semantic.frontend.measurement import FrameInput, PoseFix
from semantic.frontend.odometry import OdometryStep
from semantic.sim.synthetic import synthetic_run
from semantic.types import ImuSamples


def _frame(t: float, sigma: float | None) -> FrameInput:
    fix = None
    if sigma is not None:
        cov = np.diag([1e-4] * 3 + [sigma**2] * 3)
        fix = PoseFix(t, np.eye(4), cov, 4, 4, np.zeros((0, 2), int), np.eye(4), None, None)
    return FrameInput(t, None, None, None, fix)


def _moved(frame: FrameInput, metres: float) -> FrameInput:
    T = np.eye(4)
    T[0, 3] = metres
    return replace(frame, fix=replace(frame.fix, T_world_camera=T))


def test_a_precise_fix_starts_once_a_second_agrees():
    init = FixInitializer(InitConfig())
    assert init.offer(_frame(0.0, None)) is None
    assert init.offer(_frame(0.1, 0.02)) is None  # a second opinion is waited for
    started = init.offer(_frame(0.133, 0.02))
    assert started is not None and started[0].timestamp == 0.133


def test_a_precise_fix_alone_starts_after_the_wait_with_the_frames_since():
    init = FixInitializer(InitConfig(confirm_wait=0.3))  # odometry links the frames
    assert init.offer(_frame(0.1, 0.02)) is None
    assert all(init.offer(_still(_frame(0.1 + 0.05 * k, None), 0.05)) is None for k in range(1, 6))
    started = init.offer(_still(_frame(0.4, None), 0.05))
    assert started is not None and started[0].timestamp == 0.1 and started[0].fix is not None
    assert started[-1].timestamp == 0.4  # caught up to now
    # without the wait, at once
    init = FixInitializer(InitConfig(confirm_wait=0.0))
    started = init.offer(_frame(0.1, 0.02))
    assert started is not None and started[0].timestamp == 0.1


def test_a_false_first_fix_that_the_next_contradict_does_not_start():
    init = FixInitializer(InitConfig())
    assert init.offer(_moved(_frame(0.0, 0.02), 2.0)) is None  # 2 m off the rest
    assert init.offer(_frame(0.033, 0.02)) is None  # disagrees with it: no start yet
    started = init.offer(_frame(0.067, 0.02))  # agrees with the one before
    assert started is not None and started[0].timestamp == 0.067
    assert started[0].fix.T_world_camera[0, 3] == 0.0


def test_a_lone_fix_that_another_contradicts_does_not_start_after_the_wait():
    """Fixes that all disagree (most of them false) start nothing alone; the newest waits in
    the first's place, and starts when its own wait passes uncontradicted."""
    init = FixInitializer(InitConfig(confirm_wait=0.3))
    assert init.offer(_moved(_frame(0.0, 0.02), 2.0)) is None  # false
    assert init.offer(_frame(0.1, 0.02)) is None  # contradicts it
    assert all(init.offer(_still(_frame(0.1 + 0.05 * k, None), 0.05)) is None for k in range(1, 6))
    started = init.offer(_still(_frame(0.4, None), 0.05))  # 0.3 s after the second
    assert started is not None and started[0].timestamp == 0.1
    assert started[0].fix.T_world_camera[0, 3] == 0.0


def _still(frame: FrameInput, dt: float) -> FrameInput:
    """``frame`` with odometry saying the camera did not move since ``dt`` before it."""
    t = frame.timestamp
    step = OdometryStep(t - dt, t, np.eye(4), np.eye(6) * 1e-6, 0.9, 0.002, 4, 0, True, "")
    return replace(frame, odometry=step)


def test_fixes_agree_by_the_odometry_between_them_when_there_is_one():
    """60 cm apart 0.3 s after each other: within reach at 3 m/s, but not where odometry
    says the camera stood still; the third, where the first was, agrees with it."""
    first = _frame(0.0, 0.02)
    frames = [first] + [_frame(0.1 * k, None) for k in (1, 2)] + [_moved(_frame(0.3, 0.02), 0.6)]
    init = FixInitializer(InitConfig(confirm_wait=1.0))
    assert [init.offer(f) for f in frames][-1] is not None  # by speed alone: they agree
    init = FixInitializer(InitConfig(confirm_wait=1.0))
    still = [first] + [_still(f, 0.1) for f in frames[1:]]
    assert [init.offer(f) for f in still] == [None] * 4
    started = init.offer(_still(_frame(0.4, 0.02), 0.1))
    assert started is not None and started[0].fix.T_world_camera[0, 3] == 0.0
    # a break in the odometry leaves the speed bound to judge
    init = FixInitializer(InitConfig(confirm_wait=1.0))
    broken = still[:2] + [frames[2]] + still[3:]
    assert [init.offer(f) for f in broken][-1] is not None


def test_a_gap_longer_than_the_window_after_a_waiting_fix_is_no_error():
    """The waiting fix has left the window when the next frames come 2 s later: judged by
    speed alone, and started from afresh."""
    init = FixInitializer(InitConfig(confirm_wait=0.3, window=1.5))
    assert init.offer(_frame(0.0, 0.02)) is None
    assert init.offer(_still(_moved(_frame(2.0, 0.02), 1.0), 0.033)) is None
    started = init.offer(_still(_moved(_frame(2.033, 0.02), 1.0), 0.033))
    assert started is not None and started[0].timestamp == 2.033


def test_a_coarse_fix_waits_for_a_precise_one_then_serves_with_the_frames_since():
    init = FixInitializer(InitConfig(patience=1.5))
    assert init.offer(_frame(0.0, 0.2)) is None  # 20 cm: wait for a precise one
    assert all(init.offer(_still(_frame(0.1 * k, None), 0.1)) is None for k in range(1, 15))
    started = init.offer(_still(_frame(1.5, None), 0.1))
    assert started is not None and started[0].fix is not None and started[0].timestamp == 0.0
    assert [f.timestamp for f in started[1:]][-1] == 1.5  # caught up to now
    # a precise fix within the patience starts at once instead
    init = FixInitializer(InitConfig(patience=1.5))
    assert init.offer(_frame(0.0, 0.2)) is None
    started = init.offer(_frame(0.5, 0.03))
    assert started is not None and started[0].timestamp == 0.5


def _first_fix_wrong(inputs: list[FrameInput]) -> tuple[int, list[FrameInput]]:
    """The index of the first frame with a fix, and the frames with that fix moved 1.5 m and
    turned 40 deg."""
    first = next(k for k, f in enumerate(inputs) if f.fix is not None)
    fix = inputs[first].fix
    xi = np.r_[np.deg2rad([0.0, 0.0, 40.0]), [1.5, 0.0, 0.0]]
    wrong = gtsam.Pose3(fix.T_world_camera).retract(xi).matrix()
    moved = list(inputs)
    moved[first] = replace(inputs[first], fix=replace(fix, T_world_camera=wrong))
    return first, moved


@pytest.mark.parametrize("estimator", [Isam2Estimator, EkfEstimator])
def test_a_single_wrong_first_fix_is_recovered_from(estimator):
    """The first fix is 1.5 m and 40 deg off, every later one correct: the estimate starts
    from the wrong one (nothing contradicts it yet), the gate rejects the rest; the IMU drives
    it away from them too fast for their corrections to agree, so once every fix since the
    unconfirmed start has been rejected for a short window, consistent ones restart it; from
    then on it tracks."""
    data = synthetic_run(duration=8.0, seed=2, aggressive=False)
    first, inputs = _first_fix_wrong(data.inputs)
    # alone (no wait for a second opinion), as where fixes are sparse
    alone = FusionConfig(init=InitConfig(confirm_wait=0.0))
    est = estimator(data.calibration, alone)
    out = [est.process(f) for f in inputs]
    assert out[first].event == "initialised"
    pos, _ = pose_errors(np.array([out[first].T_world_camera]), data.truth[[first]])
    assert pos[0] > 1.0  # started from the wrong fix
    back = [k for k, e in enumerate(out) if e.event in ("re-localized", "re-initialised")]
    # a start nothing confirmed gives way after init.unconfirmed_window, not the 2 s of
    # gate.relocalize_window a confirmed estimate is given (metres of IMU drift by then),
    # and init.lost_fixes consistent fixes after it (10 Hz here)
    init = alone.init
    assert back and out[back[0]].timestamp - out[first].timestamp <= init.unconfirmed_window + (
        0.1 * init.lost_fixes + 0.05
    )
    # a second after it, nearly as accurate as a run that never started wrong (the EKF,
    # restarted at rest while the drone flies at a metre a second, takes longer to converge)
    later = list(range(back[0] + 30, len(out)))
    clean = estimator(data.calibration, alone)
    reference = [clean.process(f) for f in data.inputs]

    def rmse(estimates) -> float:
        poses = np.array([estimates[k].T_world_camera for k in later])
        return float(np.sqrt(np.mean(pose_errors(poses, data.truth[later])[0] ** 2)))

    assert rmse(out) < rmse(reference) + (0.01 if estimator is Isam2Estimator else 0.05)


@pytest.mark.parametrize("estimator", [Isam2Estimator, EkfEstimator])
def test_a_wrong_first_fix_among_agreeing_ones_never_starts_the_estimate(estimator):
    """With the default wait for a second opinion, the same wrong first fix is outvoted by the
    correct ones after it: the first estimate is already close."""
    data = synthetic_run(duration=3.0, seed=2, aggressive=False)
    first, inputs = _first_fix_wrong(data.inputs)
    est = estimator(data.calibration, FusionConfig())
    out = [est.process(f) for f in inputs]
    started = [k for k, e in enumerate(out) if e.T_world_camera is not None]
    poses = np.array([out[k].T_world_camera for k in started])
    pos, _ = pose_errors(poses, data.truth[started])
    assert pos.max() < 0.2
    assert not any(e.event in ("re-localized", "re-initialised") for e in out)


def test_consistent_fixes_agree_through_false_ones_between_them():
    """Three correct fixes with false ones (each off its own way) between them are three that
    agree: a restart after a wrong start must not wait for three correct ones in a row."""
    init = FixInitializer(InitConfig(), fixes=3)
    offsets = [0.0, 2.0, 0.0, -1.5, 0.0]  # m: correct, false, correct, false, correct
    picks = [init.add(_moved(_frame(0.033 * k, 0.02), dx).fix) for k, dx in enumerate(offsets)]
    assert picks[:4] == [None] * 4
    assert picks[4] is not None and picks[4].T_world_camera[0, 3] == 0.0


def test_a_waiting_fix_is_not_carried_across_a_gap_nothing_measured():
    """A lone precise fix, then the next frame 1.3 s later with neither odometry from it nor
    a gyroscope: the motion model cannot carry the fix so far, so it starts nothing (on
    fr1/rpy's slowest frames such a start was 60 deg off), and it confirms no later fix.
    Odometry across the gap, or gyroscope samples, carry it; short unmeasured steps count
    together."""
    cfg = InitConfig(confirm_wait=0.3, max_carry_gap=0.2)
    init = FixInitializer(cfg)
    assert init.offer(_frame(0.0, 0.02)) is None
    assert init.offer(_frame(1.3, None)) is None  # not started: dropped, not waiting
    assert init.offer(_frame(1.4, 0.02)) is None  # the dropped fix does not confirm it
    init = FixInitializer(cfg)
    assert init.offer(_frame(0.0, 0.02)) is None
    started = init.offer(_still(_frame(1.3, None), 1.3))
    assert started is not None and started[0].timestamp == 0.0 and len(started) == 2
    init = FixInitializer(cfg)
    assert init.offer(_frame(0.0, 0.02)) is None
    gyro = ImuSamples(np.linspace(0.005, 1.3, 260), np.zeros((260, 3)), np.zeros((260, 3)))
    started = init.offer(replace(_frame(1.3, None), imu=gyro))
    assert started is not None and started[0].timestamp == 0.0
    # 0.1 s steps: each short, but three unmeasured ones add up to more than the limit
    init = FixInitializer(cfg)
    assert init.offer(_frame(0.0, 0.02)) is None
    assert [init.offer(_frame(0.1 * k, None)) for k in (1, 2, 3)] == [None] * 3
    init = FixInitializer(cfg)
    assert init.offer(_frame(0.0, 0.02)) is None
    assert init.offer(_frame(0.1, None)) is None  # unmeasured, within the limit
    assert init.offer(_still(_frame(0.2, None), 0.1)) is None
    started = init.offer(_still(_frame(0.3, None), 0.1))
    assert started is not None and started[0].timestamp == 0.0 and len(started) == 4

"""REP 105's odom frame: the odometry chained from the first estimate, continuous where the
estimate jumps, bridged by the estimate where the odometry fails or is far off."""

from __future__ import annotations

import numpy as np

from fusion.pipeline.odom import OdomChain
from semantic.frontend.odometry import OdometryStep
from semantic.geometry import invert, make_pose

SURE = np.eye(6) * 1e-6  # an estimate known to 1 mm and 0.06 deg
UNSURE = np.eye(6) * 0.04  # 20 cm: dead reckoning for a while


def _step(t0: float, t1: float, T: np.ndarray, accepted: bool = True) -> OdometryStep:
    return OdometryStep(t0, t1, T, np.eye(6) * 1e-6, 0.9, 0.002, 5, 0, accepted, "")


def _along_x(x: float) -> np.ndarray:
    return make_pose(np.eye(3), [x, 0.0, 0.0])


def test_a_jump_of_the_estimate_goes_to_map_to_odom_not_to_odom():
    """The camera moves 10 cm a frame; at frame 5 a fix pulls the estimate, 20 cm unsure
    before it, by 30 cm: odom keeps moving 10 cm a frame, map -> odom takes the 30 cm."""
    chain, step = OdomChain(), _along_x(0.1)
    estimates = [_along_x(0.1 * k + (0.3 if k >= 5 else 0.0)) for k in range(10)]
    covariances = [UNSURE if k < 5 else SURE for k in range(10)]
    odom = [
        chain.step(float(k), estimates[k], covariances[k], _step(k - 1.0, k, step) if k else None)
        for k in range(10)
    ]
    np.testing.assert_allclose(odom[0].T_odom_camera, estimates[0])
    for k in range(1, 10):
        moved = invert(odom[k - 1].T_odom_camera) @ odom[k].T_odom_camera
        np.testing.assert_allclose(moved, step, atol=1e-12)
        assert odom[k].step_covariance is not None
    map_to_odom = [e @ invert(o.T_odom_camera) for e, o in zip(estimates, odom, strict=True)]
    np.testing.assert_allclose(map_to_odom[4][:3, 3], 0.0, atol=1e-12)
    np.testing.assert_allclose(map_to_odom[5][:3, 3], [0.3, 0.0, 0.0], atol=1e-12)


def test_a_failed_or_far_off_step_is_bridged_by_the_estimate():
    chain = OdomChain()
    assert chain.step(0.0, None, None, None) is None  # not initialised: no odom yet
    chain.step(1.0, _along_x(0.0), SURE, None)
    failed = chain.step(2.0, _along_x(0.1), SURE, _step(1.0, 2.0, _along_x(0.1), False))
    assert failed.step_covariance is None
    np.testing.assert_allclose(failed.T_odom_camera, _along_x(0.1))
    off = chain.step(3.0, _along_x(0.2), SURE, _step(2.0, 3.0, _along_x(0.3)))  # 20 cm off
    assert off.step_covariance is None
    np.testing.assert_allclose(off.T_odom_camera, _along_x(0.2))
    gap = chain.step(4.0, _along_x(0.3), SURE, _step(2.5, 4.0, _along_x(0.1)))  # not from 3
    assert gap.step_covariance is None
    near = chain.step(5.0, _along_x(0.401), SURE, _step(4.0, 5.0, _along_x(0.1)))  # 1 mm off
    np.testing.assert_allclose(near.T_odom_camera, _along_x(0.4))
    unknown = chain.step(6.0, _along_x(0.9), None, _step(5.0, 6.0, _along_x(0.1)))
    np.testing.assert_allclose(unknown.T_odom_camera, _along_x(0.5))  # no covariance: taken

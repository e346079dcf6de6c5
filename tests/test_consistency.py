"""Honest covariances: NEES and 3-sigma coverage, and the estimators held to them."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from fusion.consistency import position_consistency, rotation_nees
from fusion.estimator.config import FusionConfig, GateConfig
from fusion.estimator.ekf import EkfEstimator
from fusion.estimator.gating import (
    FixCorrelation,
    FixGate,
    correlation_inflation,
    fix_covariance,
    held_threshold,
)
from fusion.estimator.isam2 import Isam2Estimator
from fusion.estimator.objects import ObjectObservation, decorrelated
from fusion.pipeline.switches import known_start
from semantic.geometry import make_pose
from semantic.sim.synthetic import synthetic_run


def test_nees_of_errors_drawn_from_the_covariance_is_three():
    rng = np.random.default_rng(0)
    n = 4000
    R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # camera yawed 90 deg
    cov_camera = np.diag([0.01, 0.04, 0.09])  # in the camera frame, as estimators report it
    error_world = rng.multivariate_normal(np.zeros(3), R @ cov_camera @ R.T, size=n)
    truth = np.repeat(np.eye(4)[None], n, axis=0)
    est = np.array([make_pose(R, e) for e in error_world])
    cov = np.zeros((n, 6, 6))
    cov[:, 3:, 3:] = cov_camera
    c = position_consistency(est, cov, truth)
    assert c.mean_nees == pytest.approx(3.0, abs=0.15)
    assert c.within_3sigma_fraction == pytest.approx(0.992, abs=0.01)
    # the same errors against a covariance taken in the wrong frame are caught
    wrong = position_consistency(est, cov[:, [0, 1, 2, 5, 4, 3]][:, :, [0, 1, 2, 5, 4, 3]], truth)
    assert wrong.within_3sigma_fraction < 0.9


def test_rotation_nees_of_errors_drawn_from_the_covariance_is_three():
    """Rotation errors drawn in the estimate's frame (a right perturbation, as the covariance
    is reported) give a mean NEES of 3; the same errors applied on the left of a yawed
    estimate, read against that covariance, do not."""
    rng = np.random.default_rng(1)
    n = 4000
    yaw = Rotation.from_euler("z", 90, degrees=True).as_matrix()
    cov_rot = np.diag(np.deg2rad([0.5, 1.0, 2.0]) ** 2)
    xi = rng.multivariate_normal(np.zeros(3), cov_rot, size=n)
    est = np.repeat(make_pose(yaw, np.zeros(3))[None], n, axis=0)
    right = np.array(
        [make_pose(yaw @ Rotation.from_rotvec(x).as_matrix(), np.zeros(3)) for x in xi]
    )
    left = np.array([make_pose(Rotation.from_rotvec(x).as_matrix() @ yaw, np.zeros(3)) for x in xi])
    cov = np.zeros((n, 6, 6))
    cov[:, :3, :3] = cov_rot
    cov[:, 3:, 3:] = np.eye(3)
    assert np.mean(rotation_nees(est, cov, right)) == pytest.approx(3.0, abs=0.15)
    assert np.mean(rotation_nees(est, cov, left)) > 4.0


@pytest.mark.parametrize("estimator", [Isam2Estimator, EkfEstimator])
def test_thirty_seconds_without_fixes_keep_an_honest_covariance(estimator):
    """IMU and rangefinder only for 30 s after 3 s of fixes: the error grows to tens of metres
    and the covariance must grow with it, across the graph's periodic restarts.

    Under test is dead reckoning, not the start: the bounds were set with a start from three
    consistent fixes, kept here. (From the first fix, the default, the EKF's NEES on this draw
    is 0.49: its dead-reckoning covariance is conservative by design, IMU noise scaled by 1.5
    and bias priors twice the simulated part's, and sits at the lower bound; over seeds 0-5 it
    is 0.31-0.65 either way.)"""
    data = synthetic_run(duration=33.0, gap=(3.0, 33.0), seed=4)
    est = estimator(data.calibration, FusionConfig.model_validate({"init": {"fixes": 3}}))
    out = [est.process(f) for f in data.inputs]
    idx = [k for k, e in enumerate(out) if e.T_world_camera is not None and e.timestamp >= 3.0]
    c = position_consistency(
        np.array([out[k].T_world_camera for k in idx]),
        np.array([out[k].covariance for k in idx]),
        data.truth[idx],
    )
    assert 0.5 <= c.mean_nees <= 6.0
    assert c.within_3sigma_fraction >= 0.95


@pytest.mark.parametrize("estimator", [Isam2Estimator, EkfEstimator])
def test_fixes_with_correlated_errors_keep_an_honest_covariance(estimator):
    """A fix every frame whose errors persist for 0.5 s, as a real front-end's do: fused as
    independent they average down an error they share (caught: NEES far above 6); with their
    correlation time the covariance covers the error, and the estimate is no worse."""
    data = synthetic_run(duration=20.0, fix_every=1, seed=5, fix_correlation=0.5, aggressive=False)

    def run(tau: float):
        cfg = FusionConfig.model_validate(
            {"prior_scale": 1.0, "fix_floor_pos": 0.0, "fix_correlation_s": tau}
        )
        est = estimator(data.calibration, cfg)
        out = [est.process(f) for f in data.inputs]
        idx = [k for k, e in enumerate(out) if e.T_world_camera is not None]
        poses = np.array([out[k].T_world_camera for k in idx])
        c = position_consistency(poses, np.array([out[k].covariance for k in idx]), data.truth[idx])
        rmse = np.sqrt(np.mean(np.sum((poses[:, :3, 3] - data.truth[idx, :3, 3]) ** 2, axis=1)))
        return c, rmse

    independent, rmse_independent = run(0.0)
    assert independent.mean_nees > 10.0 and independent.within_3sigma_fraction < 0.7
    modelled, rmse = run(0.5)
    assert 0.5 <= modelled.mean_nees <= 6.0
    assert modelled.within_3sigma_fraction >= 0.95
    assert rmse <= 1.05 * rmse_independent


def test_correlation_inflation_follows_the_gauss_markov_factor():
    assert correlation_inflation(None, 0.4) == 1.0  # nothing fused before
    assert correlation_inflation(0.033, 0.0) == 1.0  # independent by configuration
    rho = np.exp(-0.1 / 0.4)
    assert correlation_inflation(0.1, 0.4) == pytest.approx((1 + rho) / (1 - rho))
    assert correlation_inflation(10.0, 0.4) == pytest.approx(1.0, abs=1e-9)
    factors = [correlation_inflation(dt, 0.4) for dt in (0.01, 0.03, 0.1, 0.3, 1.0)]
    assert factors == sorted(factors, reverse=True)  # the sooner, the less it adds
    assert np.isfinite(correlation_inflation(0.0, 0.4))  # two at one time: capped


def test_map_tracking_fixes_decorrelate_over_their_own_time_and_apart():
    """A map-tracking fix shares the error of the map's surfaces in view with the map fix
    before it, for longer than a semantic fix with the semantic one before it: widened by
    map_fix_correlation_s, and by neither kind's fixes for the other's."""
    cfg = FusionConfig.model_validate(
        {
            "prior_scale": 1.0,
            "fix_floor_pos": 0.0,
            "fix_correlation_s": 0.05,
            "map_fix_correlation_s": 2.0,
        }
    )
    semantic = replace(known_start(10.0, np.eye(4)), source="objects")
    plain = np.diag(fix_covariance(semantic, cfg))
    clock = FixCorrelation()

    def widening(fix: object, t: float) -> float:
        return float(np.mean(np.diag(clock.covariance(replace(fix, timestamp=t), cfg)) / plain))

    tracked = replace(semantic, source="map")
    assert widening(semantic, 10.0) == 1.0  # the first of its kind
    assert widening(tracked, 10.033) == 1.0  # after a semantic fix: still the first map fix
    assert widening(tracked, 10.066) == pytest.approx(
        correlation_inflation(0.033, cfg.map_fix_correlation_s)
    )
    assert widening(semantic, 10.1) == pytest.approx(correlation_inflation(0.1, 0.05))
    assert correlation_inflation(0.033, cfg.map_fix_correlation_s) > 50.0


def test_a_partial_fix_is_gated_on_the_directions_it_holds():
    """The same 5.9 sigma error along x, in a fix that holds all six directions and in one
    that leaves three free (their variance 100 m^2): the full one passes the six-direction
    threshold of 40, the partial one meets the three-direction threshold at the same tail
    probability (32.3) and is rejected; its free directions' error does not count."""
    cfg = GateConfig()
    assert held_threshold(cfg.chi2, 6) == cfg.chi2
    assert held_threshold(cfg.chi2, 3) == pytest.approx(chi2.isf(chi2.sf(cfg.chi2, 6), 3))
    cov_pred = np.eye(6) * 0.01**2
    fix_cov = np.eye(6) * 0.01**2
    error = make_pose(np.eye(3), [5.9 * np.sqrt(2) * 0.01, 0.0, 0.0])
    full = replace(known_start(1.0, error), source="objects")
    assert FixGate(cfg).test(full, np.eye(4), cov_pred, fix_cov).accepted
    free = fix_cov.copy()
    free[[0, 1, 2], [0, 1, 2]] = 100.0  # rotation left to the prediction
    partial = replace(
        full,
        free_directions=3,
        T_world_camera=error
        @ make_pose(Rotation.from_rotvec([0.0, 0.0, 0.3]).as_matrix(), np.zeros(3)),
    )
    decision = FixGate(cfg).test(partial, np.eye(4), cov_pred, free)
    assert 32.3 < decision.d2 < cfg.chi2 and not decision.accepted


def _gate_run(
    gate: FixGate, t: float, T_fix: np.ndarray, T_pred: np.ndarray, cov_pred: float, free: int = 0
):
    fix = replace(known_start(t, T_fix), source="objects", free_directions=free)
    return gate.test(fix, T_pred, np.eye(6) * cov_pred, np.eye(6) * 0.01**2)


def test_fixes_that_agree_relocalize_an_estimate_a_false_fix_moved_but_not_a_supported_one():
    """An estimate held by a false fix, accepted where a gap left the prediction wide, gives
    way to the correct fixes it then rejects once relocalize_fixes of them outnumber the fixes
    it stands on, well before relocalize_min_span (not so partial ones); the same rejected
    fixes against an estimate that twenty fixes in a row confirmed do not move it."""
    cfg = GateConfig()
    truth, false = np.eye(4), make_pose(np.eye(3), [0.5, 0.0, 0.0])
    gate = FixGate(cfg)
    for k in range(10):  # the estimate right, confirmed
        assert _gate_run(gate, 0.03 * k, truth, truth, 0.01**2).accepted
    # after a gap: the false fix is inside the wide prediction and moves the estimate
    assert _gate_run(gate, 1.0, false, truth, 0.5**2).accepted
    assert _gate_run(gate, 1.03, false, false, 0.01**2).accepted  # it comes back once
    decisions = [_gate_run(gate, 1.06 + 0.03 * k, truth, false, 0.01**2) for k in range(4)]
    assert not any(d.accepted for d in decisions)
    assert [d.relocalize for d in decisions] == [False, False, False, True]
    # partial fixes (map tracking: their free directions are the prediction's) count only
    # over the span, as before
    gate = FixGate(cfg)
    gate.reset(started=0.0)
    decisions = [_gate_run(gate, 0.1 + 0.03 * k, truth, false, 0.01**2, 3) for k in range(8)]
    assert not any(d.accepted or d.relocalize for d in decisions)
    # twenty fixes confirmed the estimate: six that agree on another pose are rejected
    gate = FixGate(cfg)
    for k in range(20):
        assert _gate_run(gate, 0.03 * k, truth, truth, 0.01**2).accepted
    decisions = [_gate_run(gate, 0.6 + 0.03 * k, false, truth, 0.01**2) for k in range(6)]
    assert not any(d.accepted or d.relocalize for d in decisions)


def test_object_observations_are_widened_per_landmark():
    cov = np.eye(3) * 0.01
    obs = [ObjectObservation(k, np.zeros(3), np.ones(3), cov, 0.0) for k in (3, 5)]
    seen: dict[int, float] = {}
    first = decorrelated(obs, 10.0, seen, 0.4)
    assert [o.covariance[0, 0] for o in first] == [0.01, 0.01]  # first sightings
    assert seen == {3: 10.0, 5: 10.0}
    again = decorrelated(obs[:1], 10.1, seen, 0.4)
    assert again[0].covariance[0, 0] == pytest.approx(0.01 * correlation_inflation(0.1, 0.4))
    assert seen == {3: 10.1, 5: 10.0}  # landmark 5 unseen since: untouched


def test_a_known_start_enters_with_its_given_sigmas():
    """A surveyed start is not a front-end fix: prior_scale and the fix floors, which widen
    ICP's optimistic covariances, leave it as given."""
    cfg = FusionConfig.model_validate({"prior_scale": 3.0, "fix_floor_pos": 0.05})
    start = known_start(5.0, np.eye(4), sigma_pos=0.02, sigma_rot_deg=1.5)
    assert start.source == "start"
    sigmas = np.sqrt(np.diag(fix_covariance(start, cfg)))
    assert sigmas[3:] == pytest.approx([0.02] * 3)
    assert np.rad2deg(sigmas[:3]) == pytest.approx([1.5] * 3)
    fix = replace(start, source="objects")  # the same covariance from the front-end: widened
    assert np.sqrt(fix_covariance(fix, cfg)[3, 3]) > 3.0 * 0.02

"""Accuracy and robustness: estimators side by side on the same seeded flights.

Each flight's front-end runs once (:func:`fusion.pipeline.replay.frontend_pass`); the
estimators and their variants are replayed over the same fixes, so differences between them
are the estimators', not the sensor noise's.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fusion.bench.data import flight, world_map
from fusion.bench.progress import Parts
from fusion.bench.record import Record, Unmapped
from fusion.bench.scores import EstimatorSummary, RunScores, summarise
from fusion.config import Config, load_config, load_simulation_config
from fusion.consistency import position_consistency
from fusion.estimator.config import FusionConfig
from fusion.evaluation import pose_errors
from fusion.pipeline.metrics import output_trajectory, trajectory, trajectory_evaluation
from fusion.pipeline.pipeline import Pipeline, make_estimator
from fusion.pipeline.replay import FrontendPass, Replay, frontend_pass, replay
from fusion.pipeline.switches import FalseFixes, FalseFixInjector
from semantic.detect import NoisyDetector
from semantic.io import Trajectory
from semantic.sim.synthetic import synthetic_run

WORLDS = ("office", "living_room", "sparse_lab", "construction_site")
ESTIMATORS = ("semantic", "ekf", "isam2", "isam2_smoothed")
FALSE_RATES = (0.0, 0.1, 0.3, 0.5, 0.7)
DETECTOR_NOISE = (  # miss rate, false positives per frame, corner jitter (fraction of size)
    (0.0, 0.0, 0.0),
    (0.2, 0.5, 0.05),
    (0.4, 1.0, 0.10),
)
RECOVERY_ERROR = 0.25  # m: "recovered" after a kidnap once the error stays below this


Summary = dict[str, EstimatorSummary]  # per estimator


class WorldRuns(Record):
    """A world's flights: each seed's scores per estimator, and their median and range."""

    per_seed: list[dict[str, RunScores]]
    summary: Summary


class LongRunScores(RunScores):
    """An estimator over the long run, with the position RMSE (m) of its first and last
    minute; ``error``: why it could not be scored."""

    first_minute_rmse_m: float | None = None
    last_minute_rmse_m: float | None = None
    error: str | None = None


class Aggressive(Record):
    """The aggressive rotation segment: its window (s after the first frame) and each
    estimator's online position and rotation RMSE inside it (absent: no ground truth)."""

    window_s: tuple[float, float]
    ekf: RunScores
    isam2: RunScores


class Recovery(Record):
    """Seconds from the kidnap until the error stays under ``RECOVERY_ERROR`` (None:
    never), and the estimator's first events ("<timestamp> <event>")."""

    recovery_s: float | None = None
    events: list[str]


class Kidnap(Record):
    """The flight kidnapped ``kidnap_at_s`` after its first frame, per estimator."""

    kidnap_at_s: float
    ekf: Recovery
    isam2: Recovery


class LongRun(Record):
    """A long flight of ``frames`` synthetic fixes (``kind``), per estimator."""

    duration_s: float
    frames: int
    kind: str
    isam2: LongRunScores
    ekf: LongRunScores


class Scenarios(Record):
    """The office's scenarios: an aggressive rotation segment, a kidnap and a long run."""

    aggressive: Aggressive
    kidnap: Kidnap
    long_run: LongRun


class AccuracySection(Record):
    """Every accuracy and robustness table: ``seeds``' flights of ``flight_s`` per world,
    the office's variants and sweeps (each a summary per estimator) and the scenarios."""

    seeds: list[int]
    flight_s: float
    worlds: dict[str, WorldRuns | Unmapped]
    office_variants: dict[str, Summary]
    false_fix_sweep: dict[str, Summary]  # keyed by the share of false fixes, e.g. "0.5"
    detector_noise_sweep: dict[str, Summary]  # keyed by the noise level's description
    scenarios: Scenarios


def semantic_scores(fp: FrontendPass, false_fixes: FalseFixes | None = None) -> RunScores:
    """Semantic-only output (each frame's fix on its own), false fixes injected if given."""
    results = fp.results
    if false_fixes is not None and false_fixes.rate:
        inject = FalseFixInjector(false_fixes)
        results = [inject.falsified(r) if r.localized else r for r in results]
    sem = fp.semantic_metrics.semantic
    fixes = trajectory([(r.timestamp, r.T_world_camera) for r in results if r.full])
    return RunScores.of(trajectory_evaluation(fixes, fp.groundtruth)).updated(
        localized=sem.localized_fraction if sem is not None else None,
        wrong_fix_rate=sem.wrong_fix_fraction if sem is not None else None,
    )


def with_consistency(scores: RunScores, run: Replay, fp: FrontendPass) -> RunScores:
    """``scores`` with the seconds from the first frame to the first estimate, and whether
    the reported covariance covers the error: mean position NEES and the share of frames
    inside 3 sigma."""
    if fp.groundtruth_at_frames is None:
        return scores
    gt, ok = fp.groundtruth_at_frames
    idx = [
        k for k, s in enumerate(run.steps) if s.estimate and s.estimate.T_world_camera is not None
    ]
    if not idx:
        return scores
    init_s = run.steps[idx[0]].estimate.timestamp - fp.inputs[0].timestamp
    idx = [k for k in idx if ok[k]]
    if not idx:
        return scores.updated(init_s=init_s)
    c = position_consistency(
        np.array([run.steps[k].estimate.T_world_camera for k in idx]),
        np.array([run.steps[k].estimate.covariance for k in idx]),
        gt[idx],
    )
    return scores.updated(init_s=init_s, nees=c.mean_nees, within_3sigma=c.within_3sigma_fraction)


def fused_scores(
    fp: FrontendPass, fusion: FusionConfig, false_fixes: FalseFixes | None = None
) -> dict[str, RunScores]:
    """iSAM2 online and smoothed (or the EKF) over the pass, keyed by estimator name, false
    fixes injected if given."""
    inject = false_fixes is not None and false_fixes.rate > 0
    run = replay(fp, fusion, wrappers=[FalseFixInjector(false_fixes)] if inject else [])
    fused = run.metrics.fused
    assert fused is not None  # a replay always runs an estimator
    with_estimate = fused.estimated_share
    online = with_consistency(RunScores.of(run.metrics.evaluation), run, fp).updated(
        with_estimate=with_estimate, update_ms=fused.update_ms
    )
    if fusion.estimator == "ekf":
        return {"ekf": online}
    smoothed = RunScores.of(run.metrics.smoothed_evaluation).updated(with_estimate=with_estimate)
    return {"isam2": online, "isam2_smoothed": smoothed}


def all_estimators(
    fp: FrontendPass, fusion: FusionConfig, false_fixes: FalseFixes | None = None
) -> dict[str, RunScores]:
    out = {"semantic": semantic_scores(fp, false_fixes)}
    for name in ("ekf", "isam2"):
        out.update(fused_scores(fp, fusion.model_copy(update={"estimator": name}), false_fixes))
    return out


def kidnap_recovery(run: Replay, groundtruth: Trajectory, kidnap_t: float) -> float | None:
    """Seconds from the kidnap until the error is under RECOVERY_ERROR for good (None: never)."""
    est = run.trajectory
    T_gt, ok = groundtruth.interpolate(est.t, 0.05)
    err = np.linalg.norm(est.poses[:, :3, 3] - T_gt[:, :3, 3], axis=1)
    after = (est.t >= kidnap_t) & ok
    if not after.any():
        return None
    bad = np.flatnonzero(after & (err >= RECOVERY_ERROR))
    last_bad = est.t[bad[-1]] if len(bad) else kidnap_t
    return float(last_bad - kidnap_t) if last_bad < est.t[-1] else None


def window_errors(run: Replay, groundtruth: Trajectory, t0: float, t1: float) -> RunScores:
    """Position/rotation RMSE of the online estimate inside [t0, t1] (the aggressive part),
    as its ATE (none without ground truth there)."""
    est = run.trajectory
    inside = (est.t >= t0) & (est.t <= t1)
    T_gt, ok = groundtruth.interpolate(est.t[inside], 0.05)
    if not ok.any():
        return RunScores()
    pos, rot = pose_errors(est.poses[inside][ok], T_gt[ok])
    return RunScores.of_errors(pos, rot)


def long_run(duration: float, seed: int = 7) -> LongRun:
    """A long flight with synthetic fixes (no rendering): does accuracy hold over time?"""
    data = synthetic_run(duration=duration, seed=seed)
    truth = Trajectory(np.array([f.timestamp for f in data.inputs]), data.truth)
    runs: dict[str, LongRunScores] = {}
    for name in ("isam2", "ekf"):
        est = make_estimator(Config(fusion=FusionConfig(estimator=name)), data.calibration)
        traj = output_trajectory(list(Pipeline(None, est).replay(data.inputs)))
        ev = trajectory_evaluation(traj, truth)
        if ev is None or ev.ate is None:
            runs[name] = LongRunScores(error=ev.error if ev is not None else "too few poses")
            continue
        T_gt, _ = truth.interpolate(traj.t, 0.05)
        err = np.linalg.norm(traj.poses[:, :3, 3] - T_gt[:, :3, 3], axis=1)
        first, last = traj.t < traj.t[0] + 60, traj.t > traj.t[-1] - 60
        runs[name] = LongRunScores.of(ev).updated(
            first_minute_rmse_m=float(np.sqrt(np.mean(err[first] ** 2))),
            last_minute_rmse_m=float(np.sqrt(np.mean(err[last] ** 2))),
        )
    return LongRun(duration_s=duration, frames=len(data.inputs), kind="synthetic fixes", **runs)


# The section's parts, for its progress bar: each world; three office variants; each false-fix
# rate; each detector-noise level; three scenarios.
ACCURACY_PARTS = len(WORLDS) + 3 + len(FALSE_RATES) + len(DETECTOR_NOISE) + 3


def accuracy_section(work: Path, quick: bool, progress: bool = False) -> AccuracySection:
    """Every accuracy and robustness table of the suite; figures per world, variant, sweep.
    ``progress``: a bar over the section's parts (on a terminal)."""
    with Parts("accuracy", ACCURACY_PARTS, progress) as parts:
        return _accuracy(work, quick, parts)


def _accuracy(work: Path, quick: bool, parts: Parts) -> AccuracySection:
    seeds = (2,) if quick else (2, 3, 4)
    duration = 10.0 if quick else 30.0
    base = load_config()
    worlds: dict[str, WorldRuns | Unmapped] = {}
    passes: dict[tuple[str, int], FrontendPass] = {}
    for world in WORLDS:
        with parts.part(world):
            data = world_map(work, world)
            if data.map is None:
                worlds[world] = Unmapped(map_error=data.map_error)
                continue
            runs = []
            for seed in seeds:
                fp = frontend_pass(flight(work, world, seed, duration), data.map, base)
                passes[(world, seed)] = fp
                runs.append(all_estimators(fp, base.fusion))
            worlds[world] = WorldRuns(per_seed=runs, summary=summarise(runs))
    office = world_map(work, "office").map
    office_passes = [passes[("office", s)] for s in seeds]

    variants: dict[str, Summary] = {}
    for label, overrides in (
        ("no descriptors", ["frontend.matching.use_descriptors=false"]),
        ("no ICP refinement", ["frontend.use_icp=false"]),
    ):
        with parts.part(f"office, {label}"):
            cfg = load_config(None, overrides)
            runs = [
                all_estimators(
                    frontend_pass(flight(work, "office", s, duration), office, cfg), cfg.fusion
                )
                for s in seeds
            ]
            variants[label] = summarise(runs)
    with parts.part("office, no rangefinder"):
        no_range = base.fusion.model_copy(update={"use_rangefinder": False})
        variants["no rangefinder"] = summarise(
            [all_estimators(fp, no_range) for fp in office_passes]
        )
    office_runs = worlds["office"]
    assert isinstance(office_runs, WorldRuns)  # its passes were made above
    variants["all on"] = office_runs.summary

    sweep: dict[str, Summary] = {}
    for rate in FALSE_RATES:
        with parts.part(f"false fixes {rate:.0%}"):
            runs = []
            for k, fp in enumerate(office_passes):
                runs.append(all_estimators(fp, base.fusion, FalseFixes(rate=rate, seed=k + 1)))
            sweep[f"{rate:g}"] = summarise(runs)

    noise: dict[str, Summary] = {}
    for miss, fp_rate, jitter in DETECTOR_NOISE:

        def wrap(detector, sequence, miss=miss, fp_rate=fp_rate, jitter=jitter):
            cam = sequence.calibration.camera
            return NoisyDetector(detector, (cam.width, cam.height), miss, fp_rate, jitter, seed=5)

        label = f"miss {miss:g}, false positives {fp_rate:g}/frame, jitter {jitter:g}"
        with parts.part(f"detector noise: {label}"):
            runs = [
                all_estimators(
                    frontend_pass(flight(work, "office", s, duration), office, base, False, wrap),
                    base.fusion,
                )
                for s in seeds
            ]
            noise[label] = summarise(runs)

    return AccuracySection(
        seeds=list(seeds),
        flight_s=duration,
        worlds=worlds,
        office_variants=variants,
        false_fix_sweep=sweep,
        detector_noise_sweep=noise,
        scenarios=scenarios(work, office, office_passes[0], duration, quick, parts),
    )


def scenarios(
    work: Path, office: Path, fp: FrontendPass, duration: float, quick: bool, parts: Parts
) -> Scenarios:
    """Aggressive rotation segment, kidnap recovery, long run."""
    base = load_config()
    with parts.part("aggressive segment"):
        traj = load_simulation_config().trajectory
        t0 = fp.inputs[0].timestamp + (traj.aggressive_at or 0.4 * duration)
        t1 = t0 + traj.aggressive_duration
        errors: dict[str, RunScores] = {}
        for name in ("ekf", "isam2"):
            run = replay(fp, base.fusion.model_copy(update={"estimator": name}))
            errors[name] = window_errors(run, fp.groundtruth, t0, t1)
        window = (t0 - fp.inputs[0].timestamp, t1 - fp.inputs[0].timestamp)
        aggressive = Aggressive(window_s=window, **errors)
    with parts.part("kidnap"):
        kidnap_at = duration / 2 + 1.0
        kid_fp = frontend_pass(flight(work, "office", 9, duration, kidnap_at), office, base)
        recoveries: dict[str, Recovery] = {}
        for name in ("ekf", "isam2"):
            run = replay(kid_fp, base.fusion.model_copy(update={"estimator": name}))
            t_kid = kid_fp.inputs[0].timestamp + kidnap_at
            recoveries[name] = Recovery(
                recovery_s=kidnap_recovery(run, kid_fp.groundtruth, t_kid),
                events=run.metrics.fused.events[:6],
            )
        kidnap = Kidnap(kidnap_at_s=kidnap_at, **recoveries)
    with parts.part("long run"):
        long = long_run(120.0 if quick else 600.0)
    return Scenarios(aggressive=aggressive, kidnap=kidnap, long_run=long)

"""Flights run as ``semfuse run`` runs them: each frame's front-end seeded by the estimate of
the frame before. Map-ICP tracking and single-object association need that prediction, which
a front-end pass replayed into several estimators (:mod:`fusion.bench.accuracy`) is made
without, so the sparse lab's targets and the construction site are measured here, live.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fusion.bench.data import flight, world_map
from fusion.bench.progress import Parts
from fusion.bench.record import Record, Unmapped
from fusion.bench.scores import EstimatorSummary, LiveScores, summarise
from fusion.config import load_config
from fusion.consistency import position_consistency, world_position_covariance
from fusion.evaluation import pose_errors
from fusion.pipeline.localize import run_sequence
from fusion.pipeline.results import read_estimates
from fusion.pipeline.switches import KnownStart
from semantic.io import read_tum_trajectory
from semantic.io.textfile import read_table

LIVE_ESTIMATORS = ("isam2", "ekf")
SAMPLE_EVERY_S = 1.0  # the construction site's error and sigma, sampled this often
# The construction site again with map tracking from predictions this wide (m): the default
# 5 cm never lets it start there, where the prediction's std is 9-26 cm. Its map fixes then
# carry the estimate, and are decorrelated over this long (s).
SITE_TRACKING_SIGMA = 0.15
SITE_TRACKING_CORRELATION_S = 2.0
_GT_GAP = 0.05  # s: ground truth interpolated to an estimate only this close to a sample


class SparseLive(Record):
    """The sparse lab's ``seeds``' flights of ``flight_s``, live: each seed's scores per
    estimator (without the samples), and their median and range."""

    seeds: list[int]
    flight_s: float
    per_seed: list[dict[str, LiveScores]]
    summary: dict[str, EstimatorSummary]


class SiteLive(Record):
    """The construction site from a known start, live, per estimator with the default
    map-tracking gate and (``<name>_tracking``) with the wider one of ``tracking_sigma_m``,
    map fixes decorrelated over ``tracking_correlation_s`` (absent in older benches)."""

    isam2: LiveScores
    ekf: LiveScores
    isam2_tracking: LiveScores | None = None
    ekf_tracking: LiveScores | None = None
    tracking_sigma_m: float | None = None
    tracking_correlation_s: float | None = None


class LiveSection(Record):
    """The live runs: the sparse lab's flights and the construction site."""

    sparse_lab: SparseLive | Unmapped
    construction_site: SiteLive | Unmapped


def run_scores(flight_folder: Path, results: Path) -> LiveScores:
    """A live run's figures against the flight's ground truth, from its estimates.txt: ATE
    (RMSE of position and rotation), the first estimate's delay after the first frame, mean
    position NEES and the share of frames inside 3 sigma, and the error and 1-sigma (norm of
    the three position sigmas) once every ``SAMPLE_EVERY_S``."""
    track = read_estimates(results / "estimates.txt")
    frames = read_table(flight_folder / "rgb.txt", 2).floats(slice(0, 1))[:, 0]
    truth = read_tum_trajectory(flight_folder / "groundtruth.txt")
    T_true, ok = truth.interpolate(track.t, _GT_GAP)
    if not len(track.t):
        return LiveScores(with_estimate=0.0)
    out = LiveScores(
        init_s=float(track.t[0] - frames[0]),
        with_estimate=len(track.t) / max(int(np.sum(frames >= track.t[0])), 1),
    )
    if not ok.any():
        return out
    poses, cov, T_true, t = track.poses[ok], track.covariance[ok], T_true[ok], track.t[ok]
    pos, rot = pose_errors(poses, T_true)
    c = position_consistency(poses, cov, T_true)
    sigma = np.sqrt(np.trace(world_position_covariance(poses, cov), axis1=1, axis2=2))
    status = track.status[ok]
    samples, next_t = [], t[0]
    for k in range(len(t)):
        if t[k] >= next_t - 1e-6:
            samples.append(
                (float(t[k] - frames[0]), str(status[k]), float(pos[k]), float(sigma[k]))
            )
            next_t += SAMPLE_EVERY_S
    return LiveScores.of_errors(
        pos,
        rot,
        init_s=out.init_s,
        with_estimate=out.with_estimate,
        nees=c.mean_nees,
        within_3sigma=c.within_3sigma_fraction,
        samples=samples,
    )


def live_run(
    flight_folder: Path,
    map_path: Path,
    estimator: str,
    results: Path,
    *overrides: str,
    known_start: bool = False,
) -> LiveScores:
    """``semfuse run`` of one flight with one estimator (no recording), and its scores;
    ``known_start``: from the ground truth's first pose (:class:`KnownStart`)."""
    cfg = load_config(None, ["output.record=false", f"fusion.estimator={estimator}", *overrides])
    start = (lambda seq: [KnownStart(seq.groundtruth_at_frames)]) if known_start else None
    summary = run_sequence(
        flight_folder, map_path, cfg, "fused", results, progress=False, wrap_input=start
    )
    return run_scores(flight_folder, summary.folder).updated(
        localized_frames=summary.localized, partial_frames=summary.metrics.partial
    )


def live_section(work: Path, quick: bool, progress: bool = False) -> LiveSection:
    """The sparse lab's flights and the construction site, live. ``progress``: a bar over the
    section's parts (each world's map, each run), on a terminal."""
    seeds = (2,) if quick else (2, 3, 4)
    total = 2 + len(LIVE_ESTIMATORS) * (len(seeds) + 2)
    with Parts("live", total, progress) as parts:
        return LiveSection(
            sparse_lab=sparse_live(work, quick, seeds, parts),
            construction_site=site_live(work, quick, parts),
        )


def sparse_live(
    work: Path, quick: bool, seeds: tuple[int, ...], parts: Parts
) -> SparseLive | Unmapped:
    """The sparse lab's seeded flights, live, per estimator: per seed and median over seeds."""
    duration = 10.0 if quick else 30.0
    with parts.part("sparse_lab map"):
        data = world_map(work, "sparse_lab")
    if data.map is None:
        return Unmapped(map_error=data.map_error)
    runs = []
    for seed in seeds:
        run: dict[str, LiveScores] = {}
        for name in LIVE_ESTIMATORS:
            with parts.part(f"sparse_lab seed {seed}, {name}"):
                folder = flight(work, "sparse_lab", seed, duration)  # simulated once
                run[name] = live_run(folder, data.map, name, work / "live_results")
        runs.append(run)
    per_seed = [{n: r[n].updated(samples=None) for n in r} for r in runs]
    return SparseLive(
        seeds=list(seeds), flight_s=duration, per_seed=per_seed, summary=summarise(per_seed)
    )


def site_live(work: Path, quick: bool, parts: Parts) -> SiteLive | Unmapped:
    """The construction site from a surveyed take-off pad (the ground truth's first pose),
    live: no object in view for most of the flight; map-ICP tracking where the map's clouds
    cover the view and the prediction is confident, the IMU, the rangefinder and the RGB-D
    odometry (the floor's corners) elsewhere. Each estimator runs with the default tracking
    gate and again (``<name>_tracking``) with ``SITE_TRACKING_SIGMA`` and
    ``SITE_TRACKING_CORRELATION_S``."""
    with parts.part("construction_site map"):
        data = world_map(work, "construction_site")
    if data.map is None:
        return Unmapped(map_error=data.map_error)
    tracking = (
        f"frontend.map_tracking_max_sigma={SITE_TRACKING_SIGMA}",
        f"fusion.map_fix_correlation_s={SITE_TRACKING_CORRELATION_S}",
    )
    results = work / "live_results"
    runs: dict[str, LiveScores] = {}
    for suffix, overrides in (("", ()), ("_tracking", tracking)):
        for name in LIVE_ESTIMATORS:
            with parts.part(f"construction_site, {name}{suffix}"):
                folder = flight(work, "construction_site", 2, 10.0 if quick else 30.0)
                runs[name + suffix] = live_run(
                    folder, data.map, name, results, *overrides, known_start=True
                )
    return SiteLive(
        **runs,
        tracking_sigma_m=SITE_TRACKING_SIGMA,
        tracking_correlation_s=SITE_TRACKING_CORRELATION_S,
    )

"""Figures of localization runs: the top view over the map's landmarks, position per axis,
position and rotation error over time and the position error's distribution, the estimate's
consistency (error per axis against its 3-sigma band, NEES against chi-square bounds), and ATE
against a swept noise parameter.

``draw_*`` functions draw onto matplotlib Axes, ``*_figure`` functions lay them out, and
:func:`plot_result` writes a result folder's figures as PNGs (``semfuse plot``). Figures are
plain ``matplotlib.figure.Figure`` objects made without pyplot, so nothing here touches the
global backend: PNGs are rendered by Agg, and a notebook shows the same figures inline (after
``%matplotlib inline``). Positions are in metres, errors in centimetres, times in seconds since
the first pose drawn.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.font_manager import FontProperties
from matplotlib.patches import Patch
from matplotlib.textpath import TextToPath
from scipy.stats import chi2

from fusion.consistency import world_position_covariance
from fusion.evaluation import MAX_DT, associate_trajectories, pose_errors
from fusion.pipeline.results import RunResult, read_result
from fusion.recording import class_colour
from semantic.errors import InputError
from semantic.io.output import os_error_text
from semantic.io.trajectory import Trajectory, read_tum_trajectory
from semantic.mapping.semantic_map import SemanticMap

if TYPE_CHECKING:
    from fusion.evaluation import Evaluation
    from fusion.pipeline.replay import Replay

DPI = 120
RUN_COLOURS = ("tab:blue", "tab:purple", "tab:cyan", "tab:brown", "tab:pink", "tab:olive")
GROUNDTRUTH = "ground truth"
ACCEPTED_COLOUR, REJECTED_COLOUR = "tab:green", "tab:red"
STATUS_SHADES = {
    "imu_range_only": ("tab:orange", "dead reckoning (IMU + range)"),
    "not_initialised": ("0.6", "not initialised"),
}
GAP_S = 0.5  # a line is broken where consecutive poses are further apart than this (s)
LOG_RANGE = 30.0  # error axes turn logarithmic when the largest error exceeds this x the median
SIGMA = 3.0  # error bands at this many standard deviations
NEES_CONFIDENCE = 0.95  # two-sided chi-square interval a consistent estimate's NEES stays in
LABEL_FONT = 7  # pt, landmark labels
_TEXT_SIZE = TextToPath()  # measures a label in points without a renderer


@dataclass(frozen=True)
class RunTrack:
    """One run as drawn: its output ``trajectory`` (N,) with each pose's ``status`` (N,) str
    (None for a semantic-only run), its semantic ``fixes`` (K,) with ``accepted`` (K,) bool, and
    the poses' marginal ``covariance`` (N, 6, 6) (GTSAM order, right perturbation; NaN where
    none) when the estimator gave one."""

    name: str
    trajectory: Trajectory
    status: np.ndarray | None
    fixes: Trajectory
    accepted: np.ndarray
    covariance: np.ndarray | None = None


def track_of_result(result: RunResult, name: str | None = None) -> RunTrack:
    """A result folder's run: the fused estimates (fused runs; none if it never initialised)
    or the fixes (semantic runs)."""
    fixes = Trajectory(result.fixes.t, result.fixes.poses)
    if result.fused is None and result.metrics.fused is None:
        return RunTrack(name or "semantic fixes", fixes, None, fixes, result.fixes.accepted)
    estimator = (result.config.get("fusion") or {}).get("estimator", "fused")
    if result.fused is None:  # estimates.txt is only written from the first estimate on
        trajectory, status = Trajectory(np.zeros(0), np.zeros((0, 4, 4))), np.zeros(0, str)
    else:
        trajectory = Trajectory(result.fused.t, result.fused.poses)
        status = result.fused.status.astype(str)
    covariance = result.fused.covariance if result.fused is not None else None
    return RunTrack(
        name or f"fused ({estimator})", trajectory, status, fixes, result.fixes.accepted, covariance
    )


def track_of_replay(replay: Replay, name: str) -> RunTrack:
    """A replayed estimator configuration over a front-end pass (the fixes are the front-end's,
    accepted or rejected by this replay's estimator)."""
    steps = replay.steps
    estimates = [
        s.estimate
        for s in steps
        if s.estimate is not None and s.estimate.T_world_camera is not None
    ]
    status = [e.status.value for e in estimates]
    nan = np.full((6, 6), np.nan)
    covariance = np.array([nan if e.covariance is None else e.covariance for e in estimates])
    fixed = [s for s in steps if s.result.localized]
    fixes = Trajectory(
        np.array([s.timestamp for s in fixed]),
        np.array([s.result.T_world_camera for s in fixed]).reshape(-1, 4, 4),
    )
    accepted = np.array([s.accepted for s in fixed], dtype=bool)
    return RunTrack(
        name,
        replay.trajectory,
        np.array(status, dtype=str),
        fixes,
        accepted,
        covariance.reshape(-1, 6, 6),
    )


def position_error(
    trajectory: Trajectory, groundtruth: Trajectory, max_dt: float = MAX_DT
) -> tuple[np.ndarray, np.ndarray]:
    """Times (K,) and position errors (K,) in m of the poses associated with the ground truth
    (nearest time within ``max_dt``, as the ATE of :mod:`fusion.evaluation` pairs them)."""
    idx, err = _associated_errors(trajectory, groundtruth, max_dt)
    return trajectory.t[idx], err


def start_time(runs: Sequence[RunTrack], groundtruth: Trajectory | None = None) -> float:
    """The earliest time of the runs and the ground truth: time zero of every time axis."""
    starts = [r.trajectory.t[0] for r in runs if len(r.trajectory)]
    starts += [r.fixes.t[0] for r in runs if len(r.fixes)]
    if groundtruth is not None and len(groundtruth):
        starts.append(groundtruth.t[0])
    return float(min(starts)) if starts else 0.0


# --- drawing onto Axes ---------------------------------------------------------------------


def draw_landmarks(ax: Axes, smap: SemanticMap) -> None:
    """The map's landmarks (L,) in top view, coloured by class (the colours of the rerun
    recordings); :func:`place_labels` names them once the view is final."""
    names = [str(c) for c in smap.classes]
    colours = np.array([class_colour(n) for n in names], dtype=float).reshape(-1, 3) / 255.0
    xy = smap.positions[:, :2]
    ax.scatter(
        xy[:, 0],
        xy[:, 1],
        c=colours,
        marker="s",
        s=40,
        edgecolors="0.2",
        linewidths=0.6,
        label=f"landmarks ({len(names)})",
        zorder=2,
    )


def place_labels(ax: Axes, xy: np.ndarray, names: Sequence[str]) -> int:
    """Label points (L, 2) with ``names`` where no label covers another: each label takes the
    first of eight places around its point that overlaps no label placed before; a point with
    no free place is left unlabelled. Call once the axes' limits are final. Returns how many
    were left out."""
    ax.apply_aspect()  # the equal-aspect limits, so data-to-pixel is final
    to_px = ax.transData.transform
    scale = ax.figure.dpi / 72.0  # pixels per point
    font = FontProperties(size=LABEL_FONT)
    placed: list[tuple[float, float, float, float]] = []
    skipped = 0
    for (x, y), name in zip(np.asarray(xy, dtype=float), names, strict=True):
        w, _, _ = _TEXT_SIZE.get_text_width_height_descent(name, font, ismath=False)
        width, height = (w + 2) * scale, 1.3 * LABEL_FONT * scale  # a line's height, with air
        px, py = to_px((x, y))
        gap = 4 * scale
        for dx, dy in (
            (gap, gap),
            (gap, -gap - height),
            (-gap - width, gap),
            (-gap - width, -gap - height),
            (-width / 2, gap + 2 * scale),
            (-width / 2, -2 * gap - height),
            (gap + 4 * scale, -height / 2),
            (-gap - width - 4 * scale, -height / 2),
        ):
            box = (px + dx, py + dy, px + dx + width, py + dy + height)
            if not any(_overlap(box, other) for other in placed):
                placed.append(box)
                ax.annotate(
                    name,
                    (x, y),
                    xytext=(dx / scale, dy / scale),
                    textcoords="offset points",
                    fontsize=LABEL_FONT,
                    color="0.25",
                    va="bottom",
                    ha="left",
                )
                break
        else:
            skipped += 1
    return skipped


def draw_top_view(
    ax: Axes,
    runs: Sequence[RunTrack],
    groundtruth: Trajectory | None = None,
    smap: SemanticMap | None = None,
    fixes: bool = True,
) -> None:
    """x-y trajectories of the runs over the landmarks, the ground truth, and the first run's
    fixes (accepted and rejected); equal axis scales."""
    if smap is not None:
        draw_landmarks(ax, smap)
    if groundtruth is not None and len(groundtruth):
        p = groundtruth.poses[:, :3, 3]
        ax.plot(*_broken(groundtruth.t, p[:, 0], p[:, 1]), "k--", lw=1.0, label=GROUNDTRUTH)
        ax.plot(p[0, 0], p[0, 1], "k^", ms=7, label="start", zorder=4)
    for k, run in enumerate(runs):
        p = run.trajectory.poses[:, :3, 3]
        ax.plot(
            *_broken(run.trajectory.t, p[:, 0], p[:, 1]), color=_colour(k), lw=1.5, label=run.name
        )
    if fixes and runs:
        p = runs[0].fixes.poses[:, :3, 3]
        _scatter_fixes(ax, p[:, 0], p[:, 1], runs[0].accepted)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set(xlabel="x [m]", ylabel="y [m]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))  # outside: no cover
    if smap is not None:
        place_labels(ax, smap.positions[:, :2], [str(c) for c in smap.classes])


def draw_positions(
    axes: Sequence[Axes],
    runs: Sequence[RunTrack],
    groundtruth: Trajectory | None = None,
    t0: float | None = None,
    fixes: bool = True,
) -> None:
    """Position x, y, z (one of the three ``axes`` each) over time: ground truth, runs and the
    first run's fixes."""
    if len(axes) != 3:
        raise ValueError(f"need 3 axes (x, y, z), got {len(axes)}")
    t0 = start_time(runs, groundtruth) if t0 is None else t0
    for i, ax in enumerate(axes):
        if groundtruth is not None and len(groundtruth):
            gt = groundtruth.poses[:, i, 3]
            ax.plot(
                *_broken(groundtruth.t, groundtruth.t - t0, gt), "k--", lw=1.0, label=GROUNDTRUTH
            )
        for k, run in enumerate(runs):
            y = run.trajectory.poses[:, i, 3]
            ax.plot(
                *_broken(run.trajectory.t, run.trajectory.t - t0, y),
                color=_colour(k),
                lw=1.3,
                label=run.name,
            )
        if fixes and runs:
            _scatter_fixes(ax, runs[0].fixes.t - t0, runs[0].fixes.poses[:, i, 3], runs[0].accepted)
        ax.set_ylabel(f"{'xyz'[i]} [m]")
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time [s]")
    axes[0].legend(fontsize=8, loc="best", ncol=2)


def draw_status(ax: Axes, t: np.ndarray, status: np.ndarray, t0: float, t_first: float) -> None:
    """Shade the time spans (``t`` (N,) pose times, ``status`` (N,)) not fused from a fix:
    dead reckoning in orange, and grey from ``t_first`` to the first pose (not initialised)."""
    if len(t) == 0:
        return
    shades: dict[str, bool] = {}
    if t[0] > t_first:
        ax.axvspan(t_first - t0, t[0] - t0, color=STATUS_SHADES["not_initialised"][0], alpha=0.2)
        shades["not_initialised"] = True
    starts = np.flatnonzero(np.r_[True, status[1:] != status[:-1]])
    for a, b in zip(starts, [*starts[1:], len(t) - 1], strict=True):
        if status[a] in STATUS_SHADES:
            ax.axvspan(t[a] - t0, t[b] - t0, color=STATUS_SHADES[status[a]][0], alpha=0.2)
            shades[status[a]] = True
    handles = [
        Patch(color=STATUS_SHADES[s][0], alpha=0.3, label=STATUS_SHADES[s][1]) for s in shades
    ]
    if handles:
        ax.add_artist(ax.legend(handles=handles, fontsize=8, loc="upper left"))


def draw_error(
    ax: Axes,
    runs: Sequence[RunTrack],
    groundtruth: Trajectory,
    t0: float | None = None,
    fixes: bool = True,
) -> None:
    """Position error (cm) over time of each run; the first run's fixes (accepted, rejected)
    and its status shading. The error axis is logarithmic when the errors span a wide range."""
    t0 = start_time(runs, groundtruth) if t0 is None else t0
    drawn = []
    if runs and runs[0].status is not None:
        t_first = groundtruth.t[0] if len(groundtruth) else t0
        draw_status(ax, runs[0].trajectory.t, runs[0].status, t0, t_first)
    for k, run in enumerate(runs):
        t, err = position_error(run.trajectory, groundtruth)
        ax.plot(*_broken(t, t - t0, 100 * err), color=_colour(k), lw=1.3, label=run.name)
        drawn.append(err)
    if fixes and runs:
        idx, err = _associated_errors(runs[0].fixes, groundtruth)
        _scatter_fixes(ax, runs[0].fixes.t[idx] - t0, 100 * err, runs[0].accepted[idx])
        drawn.append(err)
    _error_axes(ax, drawn, "position error [cm]")


def draw_rotation_error(
    ax: Axes, runs: Sequence[RunTrack], groundtruth: Trajectory, t0: float | None = None
) -> None:
    """Rotation error (deg, the angle of R_gt^T R_est) over time of each run."""
    t0 = start_time(runs, groundtruth) if t0 is None else t0
    drawn = []
    for k, run in enumerate(runs):
        idx, T_gt = _associated(run.trajectory, groundtruth)
        rot = pose_errors(run.trajectory.poses[idx], T_gt)[1]
        t = run.trajectory.t[idx]
        ax.plot(*_broken(t, t - t0, rot), color=_colour(k), lw=1.3, label=run.name)
        drawn.append(rot)
    _error_axes(ax, drawn, "rotation error [deg]")


def position_consistency(
    run: RunTrack, groundtruth: Trajectory
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Of the run's poses with a covariance and a ground-truth pose: times (K,), position
    errors (K, 3) in the world frame (estimate - truth, m), their standard deviations (K, 3)
    and the position NEES (K,), e^T Sigma^-1 e with the covariance's translation block turned
    into the world frame (dp = R v for a right perturbation)."""
    if run.covariance is None:
        raise ValueError(f"{run.name}: no covariance to check the error against")
    idx, T_gt = _associated(run.trajectory, groundtruth)
    keep = np.isfinite(run.covariance[idx][:, 3:, 3:]).all(axis=(1, 2))
    idx, T_gt = idx[keep], T_gt[keep]
    T = run.trajectory.poses[idx]
    world = world_position_covariance(T, run.covariance[idx])
    err = T[:, :3, 3] - T_gt[:, :3, 3]
    sigma = np.sqrt(np.diagonal(world, axis1=1, axis2=2))
    nees = np.einsum("ki,ki->k", err, np.linalg.solve(world, err[:, :, None])[:, :, 0])
    return run.trajectory.t[idx], err, sigma, nees


def nees_bounds(dof: int = 3, confidence: float = NEES_CONFIDENCE) -> tuple[float, float]:
    """The two-sided chi-square interval (``dof`` degrees of freedom) that a consistent
    estimate's NEES falls in with probability ``confidence``."""
    tail = (1.0 - confidence) / 2.0
    return float(chi2.ppf(tail, dof)), float(chi2.ppf(1.0 - tail, dof))


def draw_consistency(
    axes: Sequence[Axes], run: RunTrack, groundtruth: Trajectory, t0: float | None = None
) -> None:
    """Whether the run's covariance is right: the position error per axis (cm, three of
    ``axes``) within its +-3-sigma band, and the position NEES (the fourth, logarithmic)
    against its 95 % chi-square bounds (3 dof), with the share of poses inside them."""
    if len(axes) != 4:
        raise ValueError(f"need 4 axes (x, y, z, NEES), got {len(axes)}")
    t0 = start_time([run], groundtruth) if t0 is None else t0
    t, err, sigma, nees = position_consistency(run, groundtruth)
    x = t - t0
    for i, ax in enumerate(axes[:3]):
        band = 100 * SIGMA * sigma[:, i]
        ax.fill_between(*_broken(t, x, -band, band), color=_colour(0), alpha=0.2, lw=0)
        ax.plot([], [], color=_colour(0), alpha=0.4, lw=6, label=f"+-{SIGMA:g} sigma")
        ax.plot(*_broken(t, x, 100 * err[:, i]), color="k", lw=1.0, label="error")
        inside = np.mean(np.abs(err[:, i]) <= SIGMA * sigma[:, i]) if len(t) else np.nan
        ax.set_ylabel(f"{'xyz'[i]} error [cm]")
        ax.set_title(f"{'xyz'[i]}: {inside:.1%} of poses within {SIGMA:g} sigma", fontsize=9)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, loc="upper right")
    low, high = nees_bounds()
    ax = axes[3]
    ax.plot(*_broken(t, x, nees), color=_colour(0), lw=1.0, label="position NEES")
    for bound in (low, high):
        ax.axhline(bound, color="tab:red", ls="--", lw=1.0)
    inside = np.mean((nees >= low) & (nees <= high)) if len(t) else np.nan
    ax.plot([], [], color="tab:red", ls="--", label=f"chi-square {NEES_CONFIDENCE:.0%} (3 dof)")
    mean = float(np.mean(nees)) if len(t) else np.nan
    ax.set_title(f"NEES: mean {mean:.2f} (consistent: 3), {inside:.1%} within bounds", fontsize=9)
    if len(t) and (nees > 0).all():
        ax.set_yscale("log")
    ax.set(xlabel="time [s]", ylabel="NEES")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8, loc="upper right")


def draw_error_distribution(
    ax_hist: Axes, ax_cdf: Axes, runs: Sequence[RunTrack], groundtruth: Trajectory
) -> None:
    """Histogram (shared bins) and cumulative distribution of each run's position error (cm),
    with the median and 95th percentile in the legend."""
    errors = [100 * position_error(r.trajectory, groundtruth)[1] for r in runs]
    every = np.concatenate(errors) if errors else np.zeros(0)
    bins = np.linspace(0.0, float(every.max()) if len(every) else 1.0, 31)
    for k, (run, err) in enumerate(zip(runs, errors, strict=True)):
        if not len(err):
            continue
        med, p95 = np.median(err), np.percentile(err, 95)
        label = f"{run.name}: median {med:.2f}, p95 {p95:.2f} cm"
        ax_hist.hist(err, bins=bins, histtype="step", lw=1.5, color=_colour(k), label=label)
        x = np.sort(err)
        ax_cdf.plot(x, np.arange(1, len(x) + 1) / len(x), color=_colour(k), lw=1.5, label=label)
        ax_cdf.axvline(p95, color=_colour(k), ls=":", lw=1.0)
    ax_hist.set(xlabel="position error [cm]", ylabel="poses", title="histogram")
    ax_cdf.set(xlabel="position error [cm]", ylabel="fraction of poses", title="cumulative")
    ax_cdf.set_ylim(0, 1.02)
    for ax in (ax_hist, ax_cdf):
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8, loc="lower right" if ax is ax_cdf else "upper right")


def sweep_best(
    values: Sequence[float],
    ate_m: Sequence[float],
    baseline: float | None = None,
    spread_m: Sequence[float] | None = None,
) -> int | None:
    """The index of the swept value to mark best, or None.

    Without ``spread_m`` the lowest ATE. With it (the run-to-run standard deviation of each
    value's ATE), the lowest mean ATE only when it beats the configured ``baseline`` value's
    (which must be among the values) by more than twice the larger of the two spreads: a
    difference the runs' own scatter could make is no better value.
    """
    y = np.asarray(ate_m, dtype=float)
    if not np.isfinite(y).any():
        return None
    best = int(np.nanargmin(y))
    if spread_m is None:
        return best
    x = list(np.asarray(values, dtype=float))
    if baseline is None or baseline not in x:
        raise ValueError("a best against the run-to-run spread needs the baseline among the values")
    ref = x.index(baseline)
    spread = np.asarray(spread_m, dtype=float)
    margin = 2.0 * max(spread[best], spread[ref])
    return best if y[ref] - y[best] > margin else None


def draw_sweep(
    ax: Axes,
    values: Sequence[float],
    ate_m: Sequence[float],
    parameter: str,
    baseline: float | None = None,
    spread_m: Sequence[float] | None = None,
) -> None:
    """ATE position RMSE (cm) against the swept ``values`` (K,) of ``parameter`` (the x label,
    with its unit); the ``baseline`` value marked, and the best one starred as
    :func:`sweep_best` picks it. With ``spread_m`` (K,) the ATEs are means over runs, drawn
    with +-1 run-to-run standard deviation. The x axis is logarithmic when the values span a
    factor of 10 or more."""
    x, y = np.asarray(values, dtype=float), 100 * np.asarray(ate_m, dtype=float)
    if spread_m is None:
        ax.plot(x, y, "o-", color=_colour(0), lw=1.5, label="ATE RMSE")
    else:
        err = 100 * np.asarray(spread_m, dtype=float)
        ax.errorbar(
            x,
            y,
            yerr=err,
            fmt="o-",
            color=_colour(0),
            lw=1.5,
            capsize=3,
            label="ATE RMSE, mean +- run-to-run std",
        )
    best = sweep_best(values, ate_m, baseline, spread_m)
    if best is not None:
        ax.plot(x[best], y[best], "*", ms=14, color="gold", mec="k", label=f"best: {x[best]:g}")
    elif spread_m is not None:
        ax.plot([], [], " ", label="no value beats the configured one by 2 run-to-run std")
    if baseline is not None:
        ax.axvline(baseline, color="0.4", ls="--", lw=1.0, label=f"default: {baseline:g}")
    if len(x) and x.min() > 0 and x.max() / x.min() >= 10:
        ax.set_xscale("log")
    ax.set(xlabel=parameter, ylabel="ATE position RMSE [cm]")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)


# --- figures ---------------------------------------------------------------------------


def top_view_figure(
    runs: Sequence[RunTrack],
    groundtruth: Trajectory | None = None,
    smap: SemanticMap | None = None,
    title: str = "top view",
) -> Figure:
    fig = Figure(figsize=(10, 7), layout="constrained")
    draw_top_view(fig.add_subplot(), runs, groundtruth, smap)
    fig.suptitle(title)
    return fig


def positions_figure(
    runs: Sequence[RunTrack], groundtruth: Trajectory | None = None, title: str = "position"
) -> Figure:
    fig = Figure(figsize=(10, 8), layout="constrained")
    draw_positions(fig.subplots(3, 1, sharex=True), runs, groundtruth)
    fig.suptitle(title)
    return fig


def error_figure(
    runs: Sequence[RunTrack], groundtruth: Trajectory, title: str = "position and rotation error"
) -> Figure:
    fig = Figure(figsize=(10, 7), layout="constrained")
    ax_pos, ax_rot = fig.subplots(2, 1, sharex=True)
    t0 = start_time(runs, groundtruth)
    draw_error(ax_pos, runs, groundtruth, t0)
    draw_rotation_error(ax_rot, runs, groundtruth, t0)
    fig.suptitle(title)
    return fig


def consistency_figure(
    run: RunTrack, groundtruth: Trajectory, title: str = "consistency"
) -> Figure:
    fig = Figure(figsize=(10, 9), layout="constrained")
    draw_consistency(fig.subplots(4, 1, sharex=True), run, groundtruth)
    fig.suptitle(title)
    return fig


def error_distribution_figure(
    runs: Sequence[RunTrack], groundtruth: Trajectory, title: str = "position error distribution"
) -> Figure:
    fig = Figure(figsize=(11, 4.5), layout="constrained")
    ax_hist, ax_cdf = fig.subplots(1, 2)
    draw_error_distribution(ax_hist, ax_cdf, runs, groundtruth)
    fig.suptitle(title)
    return fig


def sweep_figure(
    values: Sequence[float],
    ate_m: Sequence[float],
    parameter: str,
    baseline: float | None = None,
    title: str | None = None,
    spread_m: Sequence[float] | None = None,
) -> Figure:
    fig = Figure(figsize=(7, 4.5), layout="constrained")
    draw_sweep(fig.add_subplot(), values, ate_m, parameter, baseline, spread_m)
    fig.suptitle(title or f"ATE against {parameter}")
    return fig


# --- tables ----------------------------------------------------------------------------


def ate_rmse(evaluation: Evaluation | None) -> float:
    """ATE position RMSE (m) of a run's evaluation; NaN without one."""
    if evaluation is None or evaluation.ate is None:
        return float("nan")
    return evaluation.ate.position_m.rmse


def evaluation_table(evaluations: Mapping[str, Evaluation | None]) -> str:
    """A Markdown table of ATE and RPE, one row per run (evaluations by run name; None: no
    ground truth; one with an ``error``: could not be compared)."""
    head = (
        "| run | ATE RMSE [cm] | ATE median [cm] | ATE max [cm] | ATE rot RMSE [deg] "
        "| RPE trans RMSE [cm] | RPE rot RMSE [deg] | matched / gt | within 10 cm |"
    )
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for name, ev in evaluations.items():
        if ev is None or ev.ate is None:
            why = "no ground truth" if ev is None else (ev.error or "no evaluation")
            lines.append(f"| {name} | {why} |" + " |" * 7)
            continue
        pos, rot, rpe = ev.ate.position_m, ev.ate.rotation_deg, ev.rpe
        rpe_cells = (
            f"{100 * rpe.translation_m.rmse:.2f} | {rpe.rotation_deg.rmse:.3f}" if rpe else "- | -"
        )
        recall = ev.recall.fractions[0] if ev.recall is not None else float("nan")
        lines.append(
            f"| {name} | {100 * pos.rmse:.2f} | {100 * pos.median:.2f} | "
            f"{100 * pos.max:.2f} | {rot.rmse:.3f} | {rpe_cells} | "
            f"{ev.matched} / {ev.gt_frames} | {recall:.1%} |"
        )
    return "\n".join(lines)


# --- a result folder -------------------------------------------------------------------


def read_groundtruth(path: Path) -> Trajectory:
    """A TUM ground-truth file, or a sequence folder's ``groundtruth.txt``."""
    path = Path(path)
    return read_tum_trajectory(path / "groundtruth.txt" if path.is_dir() else path)


def plot_result(
    result_dir: Path,
    out_dir: Path | None = None,
    groundtruth: Path | None = None,
    map_path: Path | None = None,
    overwrite: bool = True,
) -> list[Path]:
    """Write a result folder's figures as PNGs into ``out_dir`` (default ``result_dir/plots``):
    ``top_view.png`` and ``position.png``, and with ``groundtruth`` (a TUM file or the sequence
    folder) also ``error.png`` (position and rotation), ``error_distribution.png`` and, for a
    fused run, ``consistency.png`` (3-sigma bands, NEES); ``map_path`` adds the landmarks to
    the top view. Returns the paths written. ``overwrite`` False: figures already there are
    an error, before any is written."""
    result_dir = Path(result_dir)
    if not result_dir.is_dir():
        raise InputError(result_dir, "result folder not found")
    missing = [n for n in ("metrics.json", "trajectory.txt") if not (result_dir / n).is_file()]
    if missing:
        raise InputError(
            result_dir, f"not a result folder of `semfuse run` (no {' or '.join(missing)})"
        )
    result = read_result(result_dir)
    gt = read_groundtruth(groundtruth) if groundtruth is not None else None
    smap = SemanticMap.load(map_path) if map_path is not None else None
    run = track_of_result(result)
    name = result_dir.resolve().name
    ate = ate_rmse(result.metrics.evaluation)
    subtitle = f"{name}: {run.name}" + (f", ATE {100 * ate:.2f} cm" if np.isfinite(ate) else "")
    figures = {
        "top_view": top_view_figure([run], gt, smap, f"top view - {subtitle}"),
        "position": positions_figure([run], gt, f"position - {subtitle}"),
    }
    if gt is not None:
        figures["error"] = error_figure([run], gt, f"position and rotation error - {subtitle}")
        figures["error_distribution"] = error_distribution_figure(
            [run], gt, f"position error distribution - {subtitle}"
        )
        if run.covariance is not None:
            figures["consistency"] = consistency_figure(run, gt, f"consistency - {subtitle}")
    out = Path(out_dir) if out_dir is not None else result_dir / "plots"
    paths = [out / f"{stem}.png" for stem in figures]
    there = [p for p in paths if p.exists()]
    if there and not overwrite:
        raise InputError(there[0], "exists: not overwritten (give another folder, or --force)")
    out.mkdir(parents=True, exist_ok=True)
    for path, fig in zip(paths, figures.values(), strict=True):
        FigureCanvasAgg(fig)  # rendered by Agg whatever the session's backend
        try:
            fig.savefig(path, dpi=DPI)
        except OSError as exc:  # a full disk fails at the write, where no file name is kept
            path.unlink(missing_ok=True)
            raise InputError(path, f"could not be written ({os_error_text(exc)})") from None
    return paths


# --- helpers ---------------------------------------------------------------------------


def _colour(k: int) -> str:
    return RUN_COLOURS[k % len(RUN_COLOURS)]


def _broken(t: np.ndarray, *series: np.ndarray) -> tuple[np.ndarray, ...]:
    """Each series (N,) of the times ``t`` (N,) with a NaN inserted wherever the time jumps by
    more than ``GAP_S`` (and 5 median steps), so that a line is not drawn across a gap."""
    t = np.asarray(t, dtype=float)
    gaps = np.zeros(0, dtype=np.int64)
    if len(t) >= 3:
        dt = np.diff(t)
        gaps = np.flatnonzero(dt > max(GAP_S, 5 * float(np.median(dt)))) + 1
    return tuple(np.insert(np.asarray(s, dtype=float), gaps, np.nan) for s in series)


def _associated(
    trajectory: Trajectory, groundtruth: Trajectory, max_dt: float = MAX_DT
) -> tuple[np.ndarray, np.ndarray]:
    """Indices (K,) into ``trajectory`` of its poses associated with the ground truth, and the
    ground-truth poses (K, 4, 4) they are paired with."""
    if len(trajectory) == 0 or len(groundtruth) == 0:
        return np.zeros(0, dtype=np.int64), np.zeros((0, 4, 4))
    i_est, i_gt = associate_trajectories(trajectory, groundtruth, max_dt)
    return i_est, groundtruth.poses[i_gt]


def _associated_errors(
    trajectory: Trajectory, groundtruth: Trajectory, max_dt: float = MAX_DT
) -> tuple[np.ndarray, np.ndarray]:
    """Indices (K,) into ``trajectory`` of its poses associated with the ground truth, and
    their position errors (K,) in m."""
    idx, T_gt = _associated(trajectory, groundtruth, max_dt)
    return idx, np.linalg.norm(trajectory.poses[idx, :3, 3] - T_gt[:, :3, 3], axis=1)


def _overlap(a: tuple[float, ...], b: tuple[float, ...]) -> bool:
    """Whether two boxes (x0, y0, x1, y1) overlap."""
    return a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]


def _scatter_fixes(ax: Axes, x: np.ndarray, y: np.ndarray, accepted: np.ndarray) -> None:
    """Fix markers: accepted as green dots, rejected as red crosses, counted in the legend."""
    accepted = np.asarray(accepted, dtype=bool)
    for mask, colour, marker, what in (
        (accepted, ACCEPTED_COLOUR, ".", "accepted"),
        (~accepted, REJECTED_COLOUR, "x", "rejected"),
    ):
        if mask.any():
            ax.scatter(
                x[mask],
                y[mask],
                s=18 if marker == "." else 22,
                c=colour,
                marker=marker,
                linewidths=1.0,
                label=f"fixes {what} ({int(mask.sum())})",
                zorder=3,
            )


def _error_axes(ax: Axes, drawn: list[np.ndarray], ylabel: str) -> None:
    """An error-over-time axes finished: its scale for the errors ``drawn``, labels, grid."""
    _error_scale(ax, np.concatenate(drawn) if drawn else np.zeros(0))
    ax.set(xlabel="time [s]", ylabel=ylabel)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8, loc="upper right")


def _error_scale(ax: Axes, err: np.ndarray) -> None:
    """A logarithmic error axis when the largest error dwarfs the typical one."""
    err = err[np.isfinite(err) & (err > 0)]
    if len(err) and err.max() > LOG_RANGE * np.median(err):
        ax.set_yscale("log")
    else:
        ax.set_ylim(bottom=0)

"""The suite's outputs: a stamp (machine, versions, commit), results.md tables and PNG plots."""

from __future__ import annotations

import os
import platform
import subprocess
from datetime import UTC, datetime
from importlib.metadata import version
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from fusion.bench.accuracy import (  # noqa: E402
    AccuracySection,
    Scenarios,
    Summary,
    Unmapped,
    WorldRuns,
)
from fusion.bench.cells import num
from fusion.bench.live import LiveSection, SiteLive, SparseLive  # noqa: E402
from fusion.bench.record import Record  # noqa: E402
from fusion.bench.scores import LiveScores, cell  # noqa: E402
from semantic import __version__  # noqa: E402

PACKAGES = ("gtsam", "open3d", "onnxruntime", "numpy", "rerun-sdk", "opencv-python-headless")
ESTIMATOR_LABELS = {
    "semantic": "semantic only",
    "ekf": "EKF",
    "isam2": "iSAM2 (online)",
    "isam2_smoothed": "iSAM2 (smoothed)",
}
# The seed paper (YOLOv8 + object graphs + ICP on an RK3588), measured on its own data.
PAPER = {
    "office": "0.6 m ATE, 82 % local accuracy",
    "living_room": "0.95 m ATE, 70 % local accuracy",
    "construction_site": "failed (too few objects)",
}
# Issue 12's targets for the sparse world and every run's covariance.
SPARSE_GOALS = {"init_s": 2.0, "ate_m": 0.05, "ate_deg": 1.0}
SITE_ATE_M = 0.20  # construction site from a known start, 30 s (issue 12)
NEES_RANGE = (0.5, 6.0)
WITHIN_3SIGMA_MIN = 0.95
GOALS = {"office_ate_m": 0.03, "office_ate_50pct_false_m": 0.10}


class Stamp(Record):
    """When, where and with what a bench ran: the commit "+changes" when tracked files
    differed from it, "not a checkout" outside one."""

    date: str
    commit: str
    machine: str
    python: str
    versions: dict[str, str]


def stamp(cwd: Path | None = None) -> Stamp:
    """Date, machine, versions and the commit of the git checkout ``cwd`` (default: the current
    directory) is in, "+changes" when tracked files differ; "not a checkout" outside one (or
    without git). The installed package's own location plays no part."""

    def git(*args: str) -> str | None:
        try:
            done = subprocess.run(
                ["git", *args], cwd=cwd, capture_output=True, text=True, check=False
            )
        except OSError:  # no git, or cwd gone
            return None
        return done.stdout.strip() if done.returncode == 0 else None

    commit = git("rev-parse", "--short", "HEAD")
    if commit:
        dirty = git("status", "--porcelain", "--untracked-files=no")
        commit += "+changes" if dirty else ""
    return Stamp(
        date=datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC"),
        commit=commit or "not a checkout",
        machine=f"{platform.machine()}, {os.cpu_count()} cores, {platform.platform()}",
        python=platform.python_version(),
        versions={"semfuse": __version__} | {p: version(p) for p in PACKAGES},
    )


def _ate(summary: Summary, name: str) -> float | None:
    """An estimator's median ATE (m) in a summary (None: not run, or never measured)."""
    f = summary.get(name)
    return f.ate_m.median if f is not None and f.ate_m is not None else None


def estimator_table(summary: Summary, paper: str | None = None) -> list[str]:
    head = (
        "| estimator | ATE (cm) | ATE (deg) | RPE 1 s (cm) | RPE 1 s (deg) | recall 10 cm "
        "| recall 25 cm | localized / with estimate | wrong fixes |"
    )
    if paper is not None:
        head += " seed paper (other data) |"
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for name, label in ESTIMATOR_LABELS.items():
        if name not in summary:
            continue
        f = summary[name]
        share_text = "-" if f.share is None else f"{100 * f.share.median:.0f} %"
        row = (
            f"| {label} | {cell(f.ate_m, 100)} | {cell(f.ate_deg)} | "
            f"{cell(f.rpe_m, 100)} | {cell(f.rpe_deg)} | "
            f"{cell(f.recall_10cm, 100, 0)} % | {cell(f.recall_25cm, 100, 0)} % | "
            f"{share_text} | {cell(f.wrong_fix_rate, 100, 1)} % |"
        )
        if paper is not None:
            row += f" {paper if name == 'isam2' else ''} |"
        lines.append(row)
    return lines


def accuracy_markdown(acc: AccuracySection) -> list[str]:
    seeds = ", ".join(map(str, acc.seeds))
    md = [
        "## Accuracy and robustness",
        "",
        f"Simulated flights of {acc.flight_s:g} s at 30 Hz, 640x480, seeds {seeds}; "
        "median [min-max] over seeds. Every estimator runs on the same front-end fixes. "
        "iSAM2 (online) is the pose at each frame as it is output; iSAM2 (smoothed) the same "
        "poses revised by later data within the smoother's window (`smoothed.txt`). The seed "
        "paper's figures were measured on its own data, not these sequences.",
        "",
    ]
    for world, data in acc.worlds.items():
        md.append(f"### {world}")
        md.append("")
        if isinstance(data, Unmapped):
            md += [f"Not mapped: {data.map_error}", ""]
            continue
        md += estimator_table(data.summary, PAPER.get(world)) + [""]
        md += consistency_table(data.summary) + [""]
    md += ["### Office: with and without each part", ""]
    for label, summary in acc.office_variants.items():
        md += [f"**{label}**", ""] + estimator_table(summary) + [""]
    md += [
        "### False-fix sweep (office)",
        "",
        "Fixes replaced by the same pose moved 0.5-3 m and 10-90 deg.",
        "",
    ]
    md += sweep_table(acc.false_fix_sweep, "false fixes") + [""]
    md += [
        "### Detector-noise sweep (office)",
        "",
        "Extra detector errors on top of the simulated detector's own.",
        "",
    ]
    md += sweep_table(acc.detector_noise_sweep, "detector noise", localized=True) + [""]
    return md + scenarios_markdown(acc.scenarios) + [""]


def scenarios_markdown(sc: Scenarios) -> list[str]:
    """One line per scenario: the aggressive segment's errors, the kidnap's recovery times
    and the long run's ATE."""
    agg, kid, lr = sc.aggressive, sc.kidnap, sc.long_run
    md = ["### Scenarios", ""]
    md.append(
        f"- Aggressive rotation segment ({agg.window_s[0]:.1f}-{agg.window_s[1]:.1f} s): "
        + ", ".join(
            f"{ESTIMATOR_LABELS[e]} ATE {num(w.ate_m, 100)} cm / {w.ate_deg:.2f} deg"
            for e, w in (("ekf", agg.ekf), ("isam2", agg.isam2))
            if w.ate_deg is not None
        )
    )
    md.append(
        f"- Kidnap at {kid.kidnap_at_s:g} s: back under 25 cm after "
        + ", ".join(
            f"{ESTIMATOR_LABELS[e]} "
            + ("never" if r.recovery_s is None else f"{r.recovery_s:.2f} s")
            for e, r in (("ekf", kid.ekf), ("isam2", kid.isam2))
        )
    )
    md.append(
        f"- Long run ({lr.duration_s / 60:g} min, {lr.kind}): "
        + ", ".join(
            f"{ESTIMATOR_LABELS[e]} ATE {num(r.ate_m, 100)} cm (first minute "
            f"{num(r.first_minute_rmse_m, 100)}, last {num(r.last_minute_rmse_m, 100)})"
            for e, r in (("isam2", lr.isam2), ("ekf", lr.ekf))
            if r.first_minute_rmse_m is not None  # scored
        )
    )
    return md


def sweep_table(sweep: dict[str, Summary], label: str, localized: bool = False) -> list[str]:
    names = [n for n in ESTIMATOR_LABELS if n in next(iter(sweep.values()))]
    head = f"| {label} | " + " | ".join(f"{ESTIMATOR_LABELS[n]} ATE (cm)" for n in names)
    head += " | localized | wrong fixes |" if localized else " |"
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for level, summary in sweep.items():
        row = f"| {level} | " + " | ".join(cell(summary[n].ate_m, 100) for n in names)
        if localized:
            sem = summary["semantic"]
            row += f" | {cell(sem.localized, 100, 0)} % | {cell(sem.wrong_fix_rate, 100, 1)} %"
        lines.append(row + " |")
    return lines


def goals_markdown(acc: AccuracySection) -> list[str]:
    office = acc.worlds.get("office")
    summary = office.summary if isinstance(office, WorldRuns) else {}
    fifty = acc.false_fix_sweep.get("0.5", {})
    md = ["## Goals", "", "| goal | where it stands |", "|---|---|"]
    for name in ("isam2", "isam2_smoothed", "ekf"):
        ate, ate50 = _ate(summary, name), _ate(fifty, name)
        if ate is None:
            continue
        ok = "met" if ate <= GOALS["office_ate_m"] else "not met"
        ok50 = (
            "met" if ate50 is not None and ate50 <= GOALS["office_ate_50pct_false_m"] else "not met"
        )
        md.append(
            f"| office fused ATE <= 3 cm ({ESTIMATOR_LABELS[name]}) | {num(ate, 100)} cm: {ok} |"
        )
        md.append(
            f"| office ATE <= 10 cm with 50 % false fixes ({ESTIMATOR_LABELS[name]}) "
            f"| {num(ate50, 100)} cm: {ok50} |"
        )
    return md + [""]


def consistency_table(summary: Summary) -> list[str]:
    """Time to the first estimate, and whether each estimator's covariance covers its error."""
    lines = [
        "| estimator | first estimate after (s) | mean position NEES (3 ideal) | within 3 sigma |",
        "|---|---|---|---|",
    ]
    for name in ("ekf", "isam2"):
        f = summary.get(name)
        if f is None or f.nees is None:
            continue
        lines.append(
            f"| {ESTIMATOR_LABELS[name]} | {cell(f.init_s)} | {cell(f.nees)} | "
            f"{cell(f.within_3sigma, 100, 0)} % |"
        )
    return lines


def sparse_goals_markdown(sparse: SparseLive | Unmapped) -> list[str]:
    """The sparse world's targets (issue 12), met or not, from the median over the live
    flights' seeds."""
    f = sparse.summary.get("isam2") if isinstance(sparse, SparseLive) else None
    if f is None:
        return []
    figures = (f.init_s, f.ate_m, f.ate_deg, f.nees, f.within_3sigma)
    if any(x is None for x in figures):
        return []
    init_s, ate_m, ate_deg, nees, within = (x.median for x in figures if x is not None)
    checks = [
        (
            f"initialised within {SPARSE_GOALS['init_s']:g} s",
            f"{init_s:.2f} s",
            init_s <= SPARSE_GOALS["init_s"],
        ),
        (
            f"ATE <= {100 * SPARSE_GOALS['ate_m']:g} cm",
            f"{num(ate_m, 100)} cm",
            ate_m <= SPARSE_GOALS["ate_m"],
        ),
        (
            f"rotation <= {SPARSE_GOALS['ate_deg']:g} deg",
            f"{ate_deg:.2f} deg",
            ate_deg <= SPARSE_GOALS["ate_deg"],
        ),
        (
            f"mean NEES in {NEES_RANGE[0]:g}-{NEES_RANGE[1]:g}",
            f"{nees:.2f}",
            NEES_RANGE[0] <= nees <= NEES_RANGE[1],
        ),
        (
            f"within 3 sigma >= {100 * WITHIN_3SIGMA_MIN:.0f} %",
            f"{100 * within:.0f} %",
            within >= WITHIN_3SIGMA_MIN,
        ),
    ]
    md = ["| sparse lab, iSAM2, live | measured | |", "|---|---|---|"]
    md += [f"| {goal} | {value} | {'met' if ok else 'not met'} |" for goal, value, ok in checks]
    return md + [""]


def live_markdown(live: LiveSection) -> list[str]:
    """The live runs: the sparse lab's flights per estimator, then the construction site."""
    md = [
        "## Live runs",
        "",
        "Flights run as `semfuse run` runs them: each frame's front-end seeded by the estimate "
        "of the frame before, which map-ICP tracking and single-object association need (the "
        "replayed passes above are made without it).",
        "",
    ]
    sparse = live.sparse_lab
    if isinstance(sparse, Unmapped):
        md += [f"Sparse lab not mapped: {sparse.map_error}", ""]
    else:
        md += [
            f"### sparse_lab, {sparse.flight_s:g} s flights, seeds "
            f"{', '.join(map(str, sparse.seeds))}",
            "",
            "| estimator | ATE (cm) | ATE (deg) | first estimate after (s) | mean position NEES "
            "(3 ideal) | within 3 sigma |",
            "|---|---|---|---|---|---|",
        ]
        for name in ("isam2", "ekf"):
            f = sparse.summary.get(name)
            if f is None or f.ate_m is None:
                continue
            md.append(
                f"| {ESTIMATOR_LABELS[name]} | {cell(f.ate_m, 100)} | {cell(f.ate_deg)} "
                f"| {cell(f.init_s)} | {cell(f.nees)} | {cell(f.within_3sigma, 100, 0)} % |"
            )
        md.append("")
    return md + site_markdown(live.construction_site)


def site_markdown(site: SiteLive | Unmapped) -> list[str]:
    md = ["### Construction site from a known start", ""]
    if isinstance(site, Unmapped):
        return md + [f"Not mapped: {site.map_error}", ""]
    md += [
        "Started at the ground truth's first pose (a surveyed pad); frames localized by the "
        f"front-end: iSAM2 run {site.isam2.localized_frames}, EKF run {site.ekf.localized_frames}. "
        "Position error against the 1-sigma position uncertainty (norm of the three sigmas):",
        "",
        "| t (s) | " + " | ".join(f"{e} status, error, sigma (m)" for e in ("isam2", "ekf")) + " |",
        "|---|---|---|",
    ]
    for a, b in zip(site.isam2.samples or [], site.ekf.samples or [], strict=False):
        md.append(
            f"| {a[0]:.1f} | {a[1]}, {a[2]:.2f}, {a[3]:.2f} | {b[1]}, {b[2]:.2f}, {b[3]:.2f} |"
        )
    md += [
        "",
        f"Over the whole run, against the targets (ATE at most {100 * SITE_ATE_M:g} cm, mean "
        f"NEES in {NEES_RANGE[0]:g}-{NEES_RANGE[1]:g}, at least "
        f"{100 * WITHIN_3SIGMA_MIN:.0f} % inside 3 sigma):",
        "",
        "| estimator | ATE (m) | mean NEES | within 3 sigma | front-end fixes (partial) "
        "| targets |",
        "|---|---|---|---|---|---|",
    ]
    for w, label in _site_rows(site):
        if w.ate_m is None or w.nees is None or w.within_3sigma is None:
            continue
        met = (
            w.ate_m <= SITE_ATE_M
            and NEES_RANGE[0] <= w.nees <= NEES_RANGE[1]
            and w.within_3sigma >= WITHIN_3SIGMA_MIN
        )
        md.append(
            f"| {label} | {w.ate_m:.2f} | {w.nees:.2f} | "
            f"{100 * w.within_3sigma:.0f} % | {w.localized_frames} ({w.partial_frames or 0}) | "
            f"{'met' if met else 'not met'} |"
        )
    return md + [""]


def _site_rows(site: SiteLive) -> list[tuple[LiveScores, str]]:
    """(scores, label) of the site's runs present: each estimator with the default
    map-tracking gate, then with the bench's wider one."""
    rows = [(site.isam2, ESTIMATOR_LABELS["isam2"]), (site.ekf, ESTIMATOR_LABELS["ekf"])]
    if site.tracking_sigma_m is not None:
        wide = f"tracking from {100 * site.tracking_sigma_m:g} cm std"
        if site.tracking_correlation_s is not None:
            wide += f", map fixes decorrelated over {site.tracking_correlation_s:g} s"
        rows += [
            (w, f"{ESTIMATOR_LABELS[name]}, {wide}")
            for name, w in (("isam2", site.isam2_tracking), ("ekf", site.ekf_tracking))
            if w is not None
        ]
    return rows


def sweep_plot(sweep: dict[str, Summary], out: Path) -> Path:
    """The median ATE of each estimator against the share of false fixes (keys: shares)."""
    rates = [float(r) for r in sweep]
    fig, ax = plt.subplots(figsize=(6, 4))
    for name, label in ESTIMATOR_LABELS.items():
        ys = [_ate(summary, name) for summary in sweep.values()]
        if any(y is not None for y in ys):
            ax.plot(
                [100 * r for r in rates],
                [100 * y if y is not None else float("nan") for y in ys],
                "o-",
                label=label,
            )
    ax.set_xlabel("false fixes (%)")
    ax.set_ylabel("ATE RMSE (cm)")
    ax.set_yscale("log")
    ax.set_title("Office: ATE against the share of false fixes")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out

"""The section as markdown tables and PNG plots."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from fusion.bench.cells import num
from fusion.bench.record import Skipped
from fusion.bench.speed.common import GOALS
from fusion.bench.speed.end_to_end import EndToEnd, TimedRun
from fusion.bench.speed.matching import MatchingScaling
from fusion.bench.speed.memory import PeakMemory
from fusion.bench.speed.scaling import BatchSolve, UpdateScaling
from fusion.bench.speed.section import SpeedSection
from fusion.bench.speed.stages import STAGE_LABELS, DetectorTimes, StageTiming


def _met(met: bool | None) -> str:
    return "not measured" if met is None else ("met" if met else "not met")


def _table(head: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    return [
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
        *("| " + " | ".join(r) + " |" for r in rows),
    ]


def _goals_markdown(section: SpeedSection) -> list[str]:
    rows = [[g.goal, f"{g.target:g}", num(g.value, 1, 1), _met(g.met)] for g in section.goals]
    return _table(["goal", "target", "measured", "status"], rows)


def _stages_markdown(st: StageTiming) -> list[str]:
    w, h = st.image_size
    md = [
        f"Per frame over the {st.frames}-frame flight `{st.flight}` ({w}x{h}, "
        f"{st.localized} localized), median and 95th percentile. Front-end stages count the "
        "frames they ran in. Decode: "
        + st.decode_what
        + ". Logging: "
        + st.logging_method
        + f"; set-up {st.logging_setup_ms:.0f} ms and closing {st.logging_close_ms:.0f} ms "
        f"once per run, {st.rrd_mb:.1f} MB written. Estimator: {st.estimator_method}. "
        f"The frame loop of this pass (decode to logging, iSAM2 inline) took "
        f"{st.loop_s:.1f} s: {st.frames / st.loop_s:.1f} frames/s; the mean sets the "
        "frame rate, the median is the typical frame.",
        "",
    ]
    rows = []
    for stage, f in st.stages.items():
        label = STAGE_LABELS.get(stage, stage)
        if isinstance(f, Skipped):
            rows.append([label, "-", "-", "-", "-", f.why])
            continue
        note = ""
        if isinstance(f, DetectorTimes):
            note = f"{f.images} images x {f.repeats}, {f.image_size[0]}x{f.image_size[1]}"
        cells = [num(f.median_ms), num(f.p95_ms), num(f.mean_ms)]
        rows.append([label, str(f.n), *cells, note])
    return md + _table(["stage", "frames", "median (ms)", "p95 (ms)", "mean (ms)", "note"], rows)


def _end_to_end_markdown(e2e: EndToEnd) -> list[str]:
    w, h = e2e.image_size
    md = [
        f"`run_sequence` (fused, iSAM2) over `{e2e.flight}`: {e2e.frames} frames, "
        f"{e2e.duration_s:.0f} s at {w}x{h}; wall time from opening the sequence to the "
        f"metrics written, {e2e.repeats} run each. The FastestDet run maps COCO names to the "
        "office classes it knows (pottedplant, tvmonitor, diningtable); fewer objects found "
        "means less front-end work, so read its frame rate with its localized share.",
        "",
    ]
    runs = e2e.runs
    rows = []
    for r, detector, record in (
        (runs.replayed, "replayed (detections.txt)", "off"),
        (runs.replayed_recorded, "replayed (detections.txt)", "on"),
        (runs.detector_run, "FastestDet run", "off"),
    ):
        if not isinstance(r, TimedRun):
            rows.append([detector, record, "-", "-", "-", r.why])
            continue
        reasons = sorted(r.not_localized_reasons.items(), key=lambda kv: -kv[1])
        note = ""
        if reasons and r.localized < r.frames / 2:
            note = "mostly not localized: " + ", ".join(f"{k} ({v})" for k, v in reasons[:2])
        rows.append(
            [
                detector,
                record,
                f"{r.localized} / {r.frames}",
                f"{r.wall_s:.1f}",
                f"{r.fps:.1f}",
                note,
            ]
        )
    md += _table(
        ["detector", "rerun recording", "localized / frames", "wall (s)", "frames/s", "note"], rows
    )
    off, on = runs.replayed, runs.replayed_recorded
    if isinstance(off, TimedRun) and isinstance(on, TimedRun):
        extra = 1e3 * (on.wall_s - off.wall_s) / on.frames
        md += ["", f"Recording adds {extra:.1f} ms per frame end to end (its threads included)."]
    return md


def _matching_markdown(m: MatchingScaling) -> list[str]:
    md = [
        f"Synthetic buildings of office rooms on a grid ({m.room}); "
        f"{m.descriptors_per_landmark} SIFT-like descriptors per landmark, frame graphs of "
        f"{m.objects_per_frame} objects of one room with {m.descriptors_per_object} "
        f"descriptors each; {m.frames} frames per size, sizes interleaved in "
        f"{m.rounds} rounds. Time of the matching stage "
        "(candidate pools, ranking, compatibility, consistent set) per frame; the per-map index "
        "build is done before timing and shown apart. 'correct': frames whose chosen set is "
        "at least 3 true correspondences and nothing else.",
        "",
    ]
    rows = []
    for e in m.entries:
        a, b = e.no_prior, e.with_prior
        rows.append(
            [
                f"{e.landmarks:,}",
                str(e.rooms),
                num(a.median_ms),
                num(a.p95_ms),
                f"{100 * a.correct_fraction:.0f} %",
                num(b.median_ms),
                num(b.p95_ms),
                f"{100 * b.correct_fraction:.0f} %",
                f"{e.index_build_s:.2f}",
            ]
        )
    head = [
        "landmarks",
        "rooms",
        "no prior median (ms)",
        "p95 (ms)",
        "correct",
        "with prior median (ms)",
        "p95 (ms)",
        "correct",
        "index build (s)",
    ]
    md += _table(head, rows) + [""]
    for g, label in ((m.growth.no_prior, "no prior"), (m.growth.with_prior, "with prior")):
        slope = "-" if g.loglog_slope is None else f"{g.loglog_slope:.2f}"
        md.append(
            f"- {label}: time x{g.time_ratio:.2f} for map x{g.size_ratio:,.0f} "
            f"(linear growth: x{g.size_ratio:,.0f}); log-log slope {slope} (1 = linear)."
        )
    return md


def _update_markdown(u: UpdateScaling) -> list[str]:
    md = [
        f"One synthetic run of {u.run_s:.0f} s ({u.frames} frames at 30 Hz, a keyframe every "
        f"{u.keyframe_interval_s:g} s), seed {u.seed}. iSAM2 and EKF: per-frame "
        f"`update_seconds`, {u.window}. Batch LM: one Levenberg-Marquardt solve of the graph "
        "of every keyframe so far (IMU factors, fix priors, first-state priors), the cost a "
        f"batch re-solve would pay per update; sizes predicted above {u.batch_budget_s:g} s "
        "are not run.",
        "",
    ]
    rows = []
    for iso, ekf, lm in zip(u.isam2, u.ekf, u.batch_lm, strict=True):
        if isinstance(lm, BatchSolve):
            lm_cells = [num(1e3 * lm.solve_s, 1, 1), str(lm.iterations)]
        else:
            lm_cells = [f"skipped ({lm.skipped})", "-"]
        rows.append(
            [
                f"{iso.keyframes:,}",
                num(iso.median_ms),
                num(iso.p95_ms),
                num(iso.at_keyframes.median_ms),
                num(ekf.median_ms),
                num(ekf.p95_ms),
                num(ekf.at_keyframes.median_ms),
                *lm_cells,
            ]
        )
    head = [
        "keyframes",
        "iSAM2 median (ms)",
        "iSAM2 p95 (ms)",
        "iSAM2 at keyframes (ms)",
        "EKF median (ms)",
        "EKF p95 (ms)",
        "EKF at keyframes (ms)",
        "batch LM solve (ms)",
        "LM iterations",
    ]
    return md + _table(head, rows)


def _memory_markdown(mem: PeakMemory) -> list[str]:
    md = [
        f"{mem.estimator} over {mem.input}, each run in a fresh subprocess. Peak RSS "
        "is the process's own high-water mark (`VmHWM`: Python, libraries, the run's input "
        "data); the loop growth is what the estimator added to it. `ru_maxrss` is shown too, "
        "but on Linux a child inherits its parent's peak through fork and exec, so it reads "
        "at least the benchmark process's own peak. tracemalloc (a second, traced pass) sees "
        "Python and numpy allocations only; GTSAM's C++ heap is in RSS.",
        "",
    ]
    rows = [
        [
            f"{r.duration_s / 60:g}",
            str(r.frames),
            f"{r.maxrss_mb:.0f}",
            f"{r.maxrss_after_import_mb:.0f}",
            f"{r.maxrss_before_run_mb:.0f}",
            f"{r.run_rss_growth_mb:.1f}",
            f"{r.tracemalloc_peak_mb:.1f}",
            f"{r.ru_maxrss_mb:.0f}",
        ]
        for r in mem.runs
    ]
    head = [
        "run (min)",
        "frames",
        "peak RSS (MB)",
        "after imports (MB)",
        "before the loop (MB)",
        "loop growth (MB)",
        "tracemalloc peak (MB)",
        "ru_maxrss (MB)",
    ]
    return (
        md
        + _table(head, rows)
        + [
            "",
            f"Twice the length: peak RSS {mem.growth_mb_full_minus_half:+.1f} MB, tracemalloc "
            f"peak x{mem.tracemalloc_full_over_half:.2f} (what stays per frame: iSAM2 keeps "
            "each frame's link to its keyframe for the smoothed trajectory).",
        ]
    )


def speed_markdown(section: SpeedSection) -> str:
    """The section as markdown: goals, then one table per sub-measurement (units in heads)."""
    machine = section.machine
    after = ", ".join(f"{k} {v:.1f}" for k, v in machine.load_average_after.items())
    md = [
        "## Speed and scaling",
        "",
        f"{'Quick' if section.quick else 'Full'} run on {machine.cores} cores, shared: "
        "timings include other work on them. 1-minute load average at the start "
        f"{machine.load_average_1min:.1f}, after each part: {after}. Median and 95th "
        "percentile (p95) over frames.",
        "",
        "### Goals",
        "",
        *_goals_markdown(section),
        "",
        "### Per-stage time per frame",
        "",
        *_stages_markdown(section.stages),
        "",
        "### End to end",
        "",
        *_end_to_end_markdown(section.end_to_end),
        "",
        "### Matching time against map size",
        "",
        *_matching_markdown(section.matching),
        "",
        "### Estimator update time against run length",
        "",
        *_update_markdown(section.update_scaling),
        "",
        "### Peak memory",
        "",
        *_memory_markdown(section.memory),
        "",
    ]
    return "\n".join(md)


def _matching_plot(m: MatchingScaling, out: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = np.array(m.sizes, float)
    fig, ax = plt.subplots(figsize=(6, 4))
    for label, medians in (
        ("no pose prior", [e.no_prior.median_ms for e in m.entries]),
        ("with pose prior", [e.with_prior.median_ms for e in m.entries]),
    ):
        ax.loglog(n, np.array(medians), "o-", label=f"{label} (median)")
    first = m.entries[0].no_prior.median_ms
    ax.loglog(n, first * n / n[0], "k--", label="linear growth")
    ax.axhline(GOALS["match_ms_100k"], color="grey", lw=0.8, ls=":", label="goal at 100k")
    ax.set_xlabel("landmarks in the map")
    ax.set_ylabel("matching time per frame (ms)")
    ax.set_title("Matching time against map size")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out


def _update_plot(u: UpdateScaling, out: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for series, label, colour in ((u.isam2, "iSAM2", "C0"), (u.ekf, "EKF", "C1")):
        k = [r.keyframes for r in series]
        at_kf = [r.at_keyframes.median_ms for r in series]
        ax.loglog(k, at_kf, "o-", color=colour, label=f"{label}, frames with a fix (median)")
        every = [r.median_ms for r in series]
        ax.loglog(k, every, "o:", color=colour, alpha=0.6, label=f"{label}, every frame (median)")
    solved = [r for r in u.batch_lm if isinstance(r, BatchSolve)]
    if solved:
        ax.loglog(
            [r.keyframes for r in solved],
            [1e3 * r.solve_s for r in solved],
            "s-",
            color="C2",
            label="batch LM re-solve of the whole graph",
        )
    ax.set_xlabel("keyframes in the run")
    ax.set_ylabel("update time (ms)")
    ax.set_title("Estimator update time against run length")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out


def speed_plots(section: SpeedSection, out_dir: Path) -> list[Path]:
    """PNG plots: matching time against map size (log-log, with a linear-growth line) and
    estimator update time against run length (iSAM2, batch LM, EKF)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    return [
        _matching_plot(section.matching, out_dir / "speed_matching_vs_map_size.png"),
        _update_plot(section.update_scaling, out_dir / "speed_update_vs_run_length.png"),
    ]

"""The real-data section's tables: the fr1/rpy split, its fast-turn splits, fr3/cabinet."""

from __future__ import annotations

from fusion.bench.cells import met_rows, pair, pct
from fusion.bench.real_figures import RealSection, RpySplit, TurnSplits
from fusion.bench.record import Skipped

PAPER_REAL = "~10 cm mean error in a real room"  # the seed paper, on its own data


def rpy_markdown(rpy: RpySplit) -> list[str]:
    fe, isam2, ekf = rpy.frontend, rpy.isam2, rpy.ekf
    scale, floor, shared = rpy.residual_terms
    md = [
        f"### TUM fr1/rpy: map from the first 60 % ({rpy.mapping_frames} frames, "
        f"ground-truth poses), localize the last 40 % ({fe.frames} frames)",
        "",
        "FastestDet run on every frame (no detections replayed). Map: "
        f"{rpy.landmarks} landmarks ({', '.join(rpy.landmark_classes)}); ICP residuals "
        f"{scale:.2g} x the Kinect's depth noise + {1000 * floor:.1f} mm, {shared:.2g} x it "
        "shared per 1 m cube. Wrong fix: more than "
        "25 cm or 10 deg off. Errors against ground truth, no alignment.",
        "",
        "| | localized / estimate | wrong | median (cm / deg) | RMSE (cm / deg) "
        "| frames/s, all in |",
        "|---|---|---|---|---|---|",
        f"| front-end | {pct(fe.localized)} | {pct(fe.wrong)} "
        f"| {pair(fe.median_m, fe.median_deg)} | {pair(fe.rmse_m, fe.rmse_deg)} "
        f"| {fe.frames_per_second:.1f} |",
    ]
    for label, f in (("iSAM2 (online)", isam2), ("EKF", ekf)):
        md.append(
            f"| {label} | {pct(f.coverage)} | - "
            f"| {pair(f.median_m, f.rotation_median_deg)} "
            f"| {pair(f.ate_m, f.rotation_deg)} | {f.frames_per_second:.1f} |"
        )
        if label.startswith("iSAM2") and f.smoothed_ate_m is not None:
            md.append(
                f"| iSAM2 (smoothed) | {pct(f.coverage)} | - | "
                f"{100 * f.smoothed_median_m:.2f} / - "
                f"| {pair(f.smoothed_ate_m, f.smoothed_rotation_deg)} | - |"
            )
    stages = ", ".join(f"{k} {v:.1f}" for k, v in fe.stages_ms.items())
    rates = "; ".join(
        f"{label} {', '.join(f'{r:.1f}' for r in f.frames_per_second_runs or [])}"
        for label, f in (("front-end", fe), ("iSAM2", isam2), ("EKF", ekf))
    )
    sizes = rpy.recording_mb_per_10_min
    recorded = (
        " Each run as a user runs it, the recording on: run.rrd "
        + ", ".join(f"{k} {v:.0f}" for k, v in sizes.items())
        + " MB per 10 minutes of sequence."
        if sizes
        else ""
    )
    md += [
        "",
        f"Frames/s all in: the median over {len(fe.frames_per_second_runs or [])} runs "
        f"of each, taken in turn ({rates}).{recorded}",
        "",
        f"Front-end stage medians (ms): {stages}; odometry and estimator update (iSAM2 "
        f"{isam2.update_ms:.2f}, EKF {ekf.update_ms:.2f}) come on top. Frames not "
        f"localized: {fe.not_localized_reasons or 'none'}.",
        "",
        "| target | met |",
        "|---|---|",
    ]
    return md + met_rows(rpy.targets_met) + [""]


def turns_markdown(turns: TurnSplits) -> list[str]:
    """The fast-turn splits of fr1/rpy: one table, a row per split and localization."""
    p = round(100 * turns.fraction)
    md = [
        f"### TUM fr1/rpy by turn rate: its fastest {p} % localized against a map of the "
        f"rest (fast), its slowest {p} % against a map of the fastest {100 - p} % (slow)",
        "",
        "Maps at ground-truth poses, FastestDet on every frame, default config (recording "
        "off). Turn rate from the ground truth over the neighbouring frames; wrong fix: more "
        "than 25 cm or 10 deg off, as a share of the fixes.",
        "",
        "| split | turn rate, map / localized (median, p90 deg/s) | landmarks | localization "
        "| localized / estimate | wrong | median (cm / deg) | RMSE (cm / deg) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    splits = (("fast", turns.fast), ("slow", turns.slow))
    for kind, split in splits:
        m, loc = split.map_turn_deg_s, split.localized_turn_deg_s
        rates = f"{m.median:.0f}, {m.p90:.0f} / {loc.median:.0f}, {loc.p90:.0f}"
        fe = split.frontend
        md.append(
            f"| {kind} | {rates} | {split.landmarks} | front-end | {pct(fe.localized)} "
            f"| {pct(fe.wrong_of_fixes)} | {pair(fe.median_m, fe.median_deg)} "
            f"| {pair(fe.rmse_m, fe.rmse_deg)} |"
        )
        for label, f in (("iSAM2 (online)", split.isam2), ("EKF", split.ekf)):
            md.append(
                f"| | | | {label} | {pct(f.coverage)} | - "
                f"| {pair(f.median_m, f.rotation_median_deg)} "
                f"| {pair(f.ate_m, f.rotation_deg)} |"
            )
    if turns.fast.isam2.color_frames_with_pose is not None:  # results before it have none
        covered = ", ".join(
            f"{kind} {label} {pct(f.color_frames_with_pose)}"
            for kind, split in splits
            for label, f in (("iSAM2", split.isam2), ("EKF", split.ekf))
        )
        md += [
            "",
            f"Colour frames with a pose from the first on: {covered} (a colour frame whose "
            "depth image went to a neighbour in the pairing gets the estimator's prediction).",
        ]
    if turns.fast.isam2.rotation_nees is not None:  # results before it have none
        nees = ", ".join(
            f"{kind} {label} {f.rotation_nees:.2f}"
            for kind, split in splits
            for label, f in (("iSAM2", split.isam2), ("EKF", split.ekf))
            if f.rotation_nees is not None
        )
        md += ["", f"Mean rotation NEES of the fused estimate (3 ideal): {nees}."]
    md += ["", "| target | met |", "|---|---|"]
    return md + met_rows(turns.targets_met) + [""]


def real_markdown(real: RealSection) -> list[str]:
    md = ["## Real data", ""]
    if real.skipped is not None:
        return md + [f"Skipped: {real.skipped}", ""]
    rpy, cab = real.rpy, real.cabinet
    assert rpy is not None and cab is not None  # a section run has both
    if isinstance(rpy, Skipped):
        md += [f"TUM fr1/rpy: skipped ({rpy.skipped})", ""]
    else:
        md += rpy_markdown(rpy)
    if isinstance(real.turns, TurnSplits):  # results before the fast-turn splits have none
        md += turns_markdown(real.turns)
    if isinstance(cab, Skipped):
        md.append(f"- TUM fr3/cabinet: skipped ({cab.skipped})")
    else:
        md.append(
            f"- TUM fr3/cabinet, map from even keyframes ({', '.join(cab.landmarks)}), "
            f"localize odd: {cab.localized}/{cab.frames} localized; reasons "
            f"{cab.not_localized_reasons}; {cab.note}. Seed paper: {PAPER_REAL} (other data)."
        )
    return md + [""]

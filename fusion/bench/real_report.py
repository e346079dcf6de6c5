"""The real-data section's tables: the fr1/rpy split, its fast-turn splits, fr3/cabinet."""

from __future__ import annotations

from fusion.bench.real import targets_met, turn_targets_met

PAPER_REAL = "~10 cm mean error in a real room"  # the seed paper, on its own data


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.1f} %"


def _pair(a: float | None, b: float | None, scale: float = 100.0) -> str:
    return "-" if a is None or b is None else f"{scale * a:.2f} / {b:.2f}"


def rpy_markdown(rpy: dict) -> list[str]:
    fe, isam2, ekf = rpy["frontend"], rpy["isam2"], rpy["ekf"]
    scale, floor, shared = (*rpy["residual_model"], 0.0)[:3]  # results before it had 2
    md = [
        f"### TUM fr1/rpy: map from the first 60 % ({rpy['mapping_frames']} frames, "
        f"ground-truth poses), localize the last 40 % ({fe['frames']} frames)",
        "",
        "FastestDet run on every frame (no detections replayed). Map: "
        f"{rpy['landmarks']} landmarks ({', '.join(rpy['landmark_classes'])}); ICP residuals "
        f"{scale:.2g} x the Kinect's depth noise + {1000 * floor:.1f} mm, {shared:.2g} x it "
        "shared per 1 m cube. Wrong fix: more than "
        "25 cm or 10 deg off. Errors against ground truth, no alignment.",
        "",
        "| | localized / estimate | wrong | median (cm / deg) | RMSE (cm / deg) "
        "| frames/s, all in |",
        "|---|---|---|---|---|---|",
        f"| front-end | {_pct(fe['localized'])} | {_pct(fe['wrong'])} "
        f"| {_pair(fe['median_m'], fe['median_deg'])} | {_pair(fe['rmse_m'], fe['rmse_deg'])} "
        f"| {fe['frames_per_second']:.1f} |",
    ]
    for label, f in (("iSAM2 (online)", isam2), ("EKF", ekf)):
        md.append(
            f"| {label} | {_pct(f['coverage'])} | - "
            f"| {_pair(f['median_m'], f['rotation_median_deg'])} "
            f"| {_pair(f['ate_m'], f['rotation_deg'])} | {f['frames_per_second']:.1f} |"
        )
        if label.startswith("iSAM2") and "smoothed_ate_m" in f:
            md.append(
                f"| iSAM2 (smoothed) | {_pct(f['coverage'])} | - | "
                f"{100 * f['smoothed_median_m']:.2f} / - "
                f"| {_pair(f['smoothed_ate_m'], f['smoothed_rotation_deg'])} | - |"
            )
    stages = ", ".join(f"{k} {v:.1f}" for k, v in fe["stages_ms"].items())
    rates = "; ".join(
        f"{label} {', '.join(f'{r:.1f}' for r in f.get('frames_per_second_runs', []))}"
        for label, f in (("front-end", fe), ("iSAM2", isam2), ("EKF", ekf))
    )
    sizes = rpy.get("recording_mb_per_10_min")
    recorded = (
        " Each run as a user runs it, the recording on: run.rrd "
        + ", ".join(f"{k} {v:.0f}" for k, v in sizes.items())
        + " MB per 10 minutes of sequence."
        if sizes
        else ""
    )
    md += [
        "",
        f"Frames/s all in: the median over {len(fe.get('frames_per_second_runs', []))} runs "
        f"of each, taken in turn ({rates}).{recorded}",
        "",
        f"Front-end stage medians (ms): {stages}; odometry and estimator update (iSAM2 "
        f"{isam2['update_ms']:.2f}, EKF {ekf['update_ms']:.2f}) come on top. Frames not "
        f"localized: {fe['not_localized_reasons'] or 'none'}.",
        "",
        "| target | met |",
        "|---|---|",
    ]
    md += [f"| {name} | {'yes' if ok else '**no**'} |" for name, ok in targets_met(rpy).items()]
    return md + [""]


def turns_markdown(turns: dict) -> list[str]:
    """The fast-turn splits of fr1/rpy: one table, a row per split and localization."""
    pct = round(100 * turns["fraction"])
    md = [
        f"### TUM fr1/rpy by turn rate: its fastest {pct} % localized against a map of the "
        f"rest (fast), its slowest {pct} % against a map of the fastest {100 - pct} % (slow)",
        "",
        "Maps at ground-truth poses, FastestDet on every frame, default config (recording "
        "off). Turn rate from the ground truth over the neighbouring frames; wrong fix: more "
        "than 25 cm or 10 deg off, as a share of the fixes.",
        "",
        "| split | turn rate, map / localized (median, p90 deg/s) | landmarks | localization "
        "| localized / estimate | wrong | median (cm / deg) | RMSE (cm / deg) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for kind in ("fast", "slow"):
        split = turns[kind]
        m, loc = split["map_turn_deg_s"], split["localized_turn_deg_s"]
        rates = f"{m['median']:.0f}, {m['p90']:.0f} / {loc['median']:.0f}, {loc['p90']:.0f}"
        fe = split["frontend"]
        md.append(
            f"| {kind} | {rates} | {split['landmarks']} | front-end | {_pct(fe['localized'])} "
            f"| {_pct(fe['wrong_of_fixes'])} | {_pair(fe['median_m'], fe['median_deg'])} "
            f"| {_pair(fe['rmse_m'], fe['rmse_deg'])} |"
        )
        for label, name in (("iSAM2 (online)", "isam2"), ("EKF", "ekf")):
            f = split[name]
            md.append(
                f"| | | | {label} | {_pct(f['coverage'])} | - "
                f"| {_pair(f['median_m'], f['rotation_median_deg'])} "
                f"| {_pair(f['ate_m'], f['rotation_deg'])} |"
            )
    covered = ", ".join(
        f"{kind} {label} {_pct(turns[kind][name].get('color_frames_with_pose'))}"
        for kind in ("fast", "slow")
        for label, name in (("iSAM2", "isam2"), ("EKF", "ekf"))
    )
    if "color_frames_with_pose" in turns["fast"]["isam2"]:  # results before it have none
        md += [
            "",
            f"Colour frames with a pose from the first on: {covered} (a colour frame whose "
            "depth image went to a neighbour in the pairing gets the estimator's prediction).",
        ]
    md += ["", "| target | met |", "|---|---|"]
    md += [f"| {k} | {'yes' if ok else '**no**'} |" for k, ok in turn_targets_met(turns).items()]
    return md + [""]


def real_markdown(real: dict) -> list[str]:
    md = ["## Real data", ""]
    if "skipped" in real:
        return md + [f"Skipped: {real['skipped']}", ""]
    rpy = real["rpy"]
    if "skipped" in rpy:
        md += [f"TUM fr1/rpy: skipped ({rpy['skipped']})", ""]
    else:
        md += rpy_markdown(rpy)
    turns = real.get("turns")  # results before the fast-turn splits have none
    if turns is not None and "skipped" not in turns:
        md += turns_markdown(turns)
    cab = real["cabinet"]
    if "skipped" in cab:
        md.append(f"- TUM fr3/cabinet: skipped ({cab['skipped']})")
    else:
        md.append(
            f"- TUM fr3/cabinet, map from even keyframes ({', '.join(cab['landmarks'])}), "
            f"localize odd: {cab['localized']}/{cab['frames']} localized; reasons "
            f"{cab['not_localized_reasons']}; {cab['note']}. Seed paper: {PAPER_REAL} (other data)."
        )
    return md + [""]

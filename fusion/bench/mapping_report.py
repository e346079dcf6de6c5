"""results.md's section on maps made without ground truth."""

from __future__ import annotations

from fusion.bench.cells import met_rows, pair
from fusion.bench.mapping import MappingRun, MappingSection
from fusion.bench.scores import RunScores


def _cm_deg(e: RunScores | None) -> str:
    return "-" if e is None else pair(e.ate_m, e.ate_deg)


def _row(name: str, r: MappingRun) -> str:
    icp, objects = r.closures.icp, r.closures.objects
    closures = f"{icp.accepted} / {icp.rejected}, {objects.accepted} / {objects.rejected}"
    return (
        f"| {name} | {r.frames} | {_cm_deg(r.semfuse)} | "
        f"{_cm_deg(r.open3d_odometry)} | {_cm_deg(r.open3d_pose_graph)} | "
        f"{r.frames_per_second:.1f} | {closures} | "
        f"{_cm_deg(r.fused_estimated_map)} | {_cm_deg(r.fused_groundtruth_map)} |"
    )


def mapping_markdown(section: MappingSection) -> list[str]:
    t = section.targets
    md = [
        "## Maps without ground truth",
        "",
        "Mapping runs whose poses semfuse estimates from their own sensors (`semfuse map "
        "--poses estimate`: RGB-D odometry and ICP against keyframes, gravity, loop closures "
        "by ICP and by objects seen again, objects as landmarks of one GTSAM graph), beside "
        "Open3D's RGB-D odometry chained frame to frame and its pose graph with loop closures "
        "between keyframes (`registration.global_optimization`) on the same runs; then an "
        "iSAM2 flight localized live against the estimated map and against the map built at "
        "ground-truth poses. Every error (RMSE, cm / deg) after one rigid alignment of the "
        "whole trajectory onto the ground truth by positions and rotations together. Frames/s: "
        "semfuse's mapping, end to end.",
        "",
        "| run | frames | semfuse mapping | Open3D odometry | Open3D pose graph | frames/s | "
        "closures ICP, objects (accepted / rejected) | fused, estimated map | fused, "
        "ground-truth map |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for world, r in section.simulated.items():
        md.append(_row(f"{world} ({r.mapping_s:g} s at {r.mapping_fps:g} Hz)", r))
    real = section.real
    if isinstance(real, MappingRun):
        md.append(_row("TUM fr1/rpy, first 60 % (FastestDet)", real))
    else:
        md.append(f"| fr1/rpy first 60 % | skipped: {real.skipped} | | | | | | | |")
    md += [
        "",
        f"Targets: fr1/rpy mapping at most {100 * t.real_mapping_m:g} cm and "
        f"{t.real_mapping_deg:g} deg, fused at most {100 * t.real_fused_m:g} cm and "
        f"{t.real_fused_deg:g} deg and {t.real_fused_ratio:g} x the error with the "
        f"ground-truth map; simulated mapping at most {100 * t.sim_mapping_m:g} cm, fused "
        f"within {t.sim_fused_ratio:g} x; semfuse's mapping better than both of Open3D's; "
        f"at least {t.frames_per_second_min:g} frames/s.",
        "",
        "| target | met |",
        "|---|---|",
    ]
    md += met_rows(section.targets_met)
    md.append("")
    return md

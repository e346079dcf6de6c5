"""results.md's robustness-study section: the targets met, the distribution, every world."""

from __future__ import annotations

from fusion.bench.cells import num, yes
from fusion.bench.worlds import WorldRecord, WorldsSection


def _q(q: list[float] | None, scale: float = 1.0, digits: int = 2) -> str:
    return "-" if q is None else " / ".join(num(v, scale, digits) for v in q)


def worlds_markdown(section: WorldsSection) -> list[str]:
    s, t = section.summary, section.targets
    lo, hi = t.nees_range
    n = s.worlds
    md = [
        "## Robustness: generated worlds",
        "",
        f"{n} worlds made by the simulator's generator (room size and shape, objects from sparse "
        "to dense, textures, lighting), each flown with one of three depth-noise models "
        "(Kinect-like correlated, white per pixel, time of flight with flying pixels) and two "
        f"detector-noise levels; one mapping run ({section.mapping_fps:g} Hz, two loops) and "
        f"one {section.flight_s:g} s flight each, default config, never tuned per world, run "
        "live as `semfuse map` and `semfuse run` do. Coverage: frames with a fused estimate; "
        "ATE: fused position RMSE against ground truth, no alignment; wrong fixes: the "
        "front-end's full fixes more than 25 cm or 10 deg off, as a share of them (taken: of "
        "those the estimator accepted).",
        "",
        "| target | measured | met |",
        "|---|---|---|",
        f"| at least {100 * t.good_share:.0f} % of worlds with coverage >= "
        f"{100 * t.coverage_min:.0f} % and ATE <= {100 * t.ate_max_m:.0f} cm | "
        f"{100 * s.good_share:.0f} % | {yes(s.met.coverage_and_ate)} |",
        f"| no world with more than {100 * t.wrong_max:.0f} % wrong fixes | worst "
        f"{num(s.worst_wrong_fixes, 100, 1)} %, {s.failed} failed | "
        f"{yes(s.met.wrong_fixes)} |",
        f"| first estimate within {t.first_estimate_max_s:g} s where two or more objects are "
        f"in view at the start | {s.quick_start} of {s.seen_at_start} | "
        f"{yes(s.met.first_estimate)} |",
        f"| mean NEES in {lo}-{hi} in at least {100 * t.nees_share:.0f} % of worlds | "
        f"{100 * s.nees_share:.0f} % | {yes(s.met.nees)} |",
        "",
        "Distribution over worlds (10th / 50th / 90th percentile): coverage "
        f"{_q(s.coverage_q, 100, 0)} %, ATE {_q(s.ate_q, 100, 1)} cm, first estimate "
        f"{_q(s.first_estimate_q, 1, 1)} s, NEES {_q(s.nees_q)}.",
        "",
        "| world | noise (depth / detector) | room (m) | objects (in view at start) | "
        "coverage | localized | ATE (cm) | wrong (taken) | first estimate / correct fix (s) | "
        "NEES | residual rescale |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    md += [_world_row(r) for r in section.worlds]
    md.append("")
    return md


def _world_row(r: WorldRecord) -> str:
    room = "x".join(f"{v:.1f}" for v in r.room_m or []) + (" L" if r.l_shaped else "")
    if r.error is not None:
        objects = "-" if r.objects is None else r.objects
        return f"| {r.world} | {r.noise} | {room} | {objects} | failed: {r.error} | | | | | | |"
    return (
        f"| {r.world} | {r.noise} | {room} | {r.objects} ({r.objects_at_start}) | "
        f"{100 * r.coverage:.0f} % | {100 * r.localized:.0f} % | "
        f"{num(r.ate_m, 100, 1)} | {num(r.wrong_fixes, 100, 1)} % "
        f"({num(r.wrong_accepted, 100, 1)} %) | "
        f"{num(r.first_estimate_s, 1, 1)} / {num(r.first_correct_fix_s, 1, 1)} | "
        f"{num(r.nees)} | {num(r.residual_rescale)} |"
    )

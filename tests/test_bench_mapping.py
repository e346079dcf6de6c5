"""The maps-without-ground-truth section's bookkeeping: which targets a section meets, and its
table, for a fr1/rpy run made or skipped and Open3D's anchors measured or not."""

from __future__ import annotations

from fusion.bench.mapping import (
    TARGETS,
    MappingRun,
    MappingSection,
    SimulatedMappingRun,
)
from fusion.bench.mapping_report import mapping_markdown
from fusion.bench.record import Skipped
from fusion.bench.scores import RunScores


def _errors(cm: float, deg: float = 0.2) -> RunScores:
    return RunScores(ate_m=cm / 100, ate_deg=deg)


def _run(mapping_cm: float, fused_cm: float, truth_map_cm: float, anchors: bool) -> dict:
    """The fields of a mapped and flown run, Open3D's errors at 50 cm when ``anchors``."""
    closures = {"icp": {"accepted": 20, "rejected": 1}, "objects": {"accepted": 1, "rejected": 0}}
    anchored = {"open3d_odometry": _errors(50), "open3d_pose_graph": _errors(40)}
    return {
        "frames": 600,
        "frames_per_second": 25.0,
        "semfuse": _errors(mapping_cm),
        "keyframes": 100,
        "closures": closures,
        "segments": 1,
        "landmarks": 30,
        "fused_estimated_map": _errors(fused_cm).model_copy(update={"with_estimate": 0.99}),
        "fused_groundtruth_map": _errors(truth_map_cm),
    } | (anchored if anchors else {})


def _section(real: MappingRun | Skipped, anchors: bool = True) -> MappingSection:
    office = SimulatedMappingRun(**_run(0.6, 0.9, 0.8, anchors), mapping_s=60.0, mapping_fps=10.0)
    return MappingSection(targets=TARGETS, simulated={"office": office}, real=real)


def test_the_targets_met_say_which_runs_were_measured():
    real = MappingRun(**_run(3.1, 2.0, 2.1, anchors=True))
    met = _section(real).targets_met
    assert met == {
        "fr1/rpy mapping ATE": False,  # 3.1 cm, the target 1.5
        "fr1/rpy fused ATE": True,
        "fr1/rpy fused within 1.2 x the ground-truth map's": True,
        "simulated mapping ATE": True,
        "simulated fused within 1.5 x the ground-truth map's": True,
        "beats Open3D's odometry and pose graph": True,
        "mapping frame rate": True,
    }
    # without fr1/rpy or Open3D (a quick run) those targets are not measured, not failed
    quick = _section(Skipped(skipped="no data"), anchors=False).targets_met
    assert list(quick) == [
        "simulated mapping ATE",
        "simulated fused within 1.5 x the ground-truth map's",
        "mapping frame rate",
    ]


def test_the_table_has_a_row_per_run_and_says_why_one_was_skipped():
    section = _section(Skipped(skipped="/data/rpy not found"), anchors=False)
    md = "\n".join(mapping_markdown(section))
    assert "| office (60 s at 10 Hz) | 600 | 0.60 / 0.20 | - | - | 25.0 | 20 / 1, 1 / 0 |" in md
    assert "| fr1/rpy first 60 % | skipped: /data/rpy not found |" in md
    assert "| mapping frame rate | yes |" in md and "**no**" not in md
    # results.json keeps a skipped run as its reason alone, and reads it back as skipped
    saved = section.dump()
    assert saved["real"] == {"skipped": "/data/rpy not found"}
    assert "open3d_odometry" not in saved["simulated"]["office"]
    assert MappingSection.model_validate(saved) == section

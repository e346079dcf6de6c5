"""The shipped FastestDet as the default detector, end to end on real TUM frames, and the
front-end's ignore_classes filter (classes that move make no landmarks)."""

from __future__ import annotations

import json
from importlib.resources import files
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from fusion.cli import app
from semantic.frontend.config import FrontendConfig
from semantic.frontend.localizer import ObjectGraphBuilder, StageTimer
from semantic.mapping.semantic_map import SemanticMap
from semantic.types import Calibration, CameraIntrinsics, Detection, Frame

runner = CliRunner()
CAMERA = CameraIntrinsics(640, 480, 525.0, 525.0, 319.5, 239.5)
SHIPPED_NAMES = (
    (files("semantic.detect") / "models" / "fastestdet" / "coco.names")
    .read_text(encoding="utf-8")
    .splitlines()
)


@pytest.mark.slow
def test_map_then_run_without_detections_or_model(tum_desk: Path, tmp_path: Path) -> None:
    assert not (tum_desk / "detections.txt").exists()
    before = sorted(p.name for p in tum_desk.iterdir())
    smap_path = tmp_path / "desk.npz"
    result = runner.invoke(
        app, ["map", str(tum_desk), "-o", str(smap_path), "--set", "mapping.min_observations=2"]
    )
    assert result.exit_code == 0, result.output
    classes = set(SemanticMap.load(smap_path).classes.tolist())
    assert classes and classes <= set(SHIPPED_NAMES)  # landmarks named by the shipped model
    assert not classes & set(FrontendConfig().ignore_classes)

    results = tmp_path / "results"
    args = ["run", str(tum_desk), "--map", str(smap_path), "--mode", "semantic", "-o"]
    result = runner.invoke(app, [*args, str(results), "--set", "output.record=false"])
    assert result.exit_code == 0, result.output
    assert "/9 frames localized" in result.output
    metrics = json.loads((results / "latest" / "metrics.json").read_text())
    assert metrics["frames"] == 9
    # A run that leaves frames unlocalized says why on the terminal, most frequent first.
    reasons = sorted(metrics["not_localized_reasons"].items(), key=lambda kv: -kv[1])
    if reasons:
        assert f"(not localized: {reasons[0][0]}: {reasons[0][1]}" in result.output
    rows = [
        line.split()
        for line in (results / "latest" / "measurements.txt").read_text().splitlines()
        if not line.startswith("#")
    ]
    assert len(rows) == 9
    assert all(int(row[3]) >= 3 for row in rows)  # every frame had objects from the detector
    assert sorted(p.name for p in tum_desk.iterdir()) == before  # nothing written beside it


def graph_classes(detections: list[Detection], **settings) -> list[str]:
    """Classes of the graph built from ``detections`` on a flat wall 2 m away."""
    cfg = FrontendConfig.model_validate(settings)
    frame = Frame(
        index=0,
        timestamp=0.0,
        color=np.zeros((480, 640, 3), np.uint8),
        depth=np.full((480, 640), 2.0, np.float32),
        depth_timestamp=0.0,
    )
    builder = ObjectGraphBuilder(Calibration(CAMERA), cfg)
    return builder.build(frame, detections, StageTimer(), describe=False).classes.tolist()


def test_ignore_classes_drop_moving_objects_after_class_map() -> None:
    def det(name: str, x: float) -> Detection:
        return Detection(name, 0.9, np.array([x, 200.0, x + 80.0, 280.0]))

    dets = [det("person", 50), det("chair", 200), det("human", 350), det("tvmonitor", 500)]
    assert graph_classes(dets) == ["chair", "human", "tvmonitor"]
    # names are compared after class_map: renamed to "person" is dropped, renamed away is kept
    renamed = {"human": "person", "person": "mannequin", "tvmonitor": "monitor"}
    kept = graph_classes(dets, detector={"class_map": renamed})
    assert kept == ["mannequin", "chair", "monitor"]
    assert graph_classes(dets, ignore_classes=[]) == ["person", "chair", "human", "tvmonitor"]
    assert graph_classes(dets, ignore_classes=["chair"]) == ["person", "human", "tvmonitor"]


def test_default_ignore_classes_cover_the_shipped_models_spelling() -> None:
    # coco.names spells two of them the VOC way (motorbike, aeroplane); YOLO exports do not
    moving = [*SHIPPED_NAMES[0:9], *SHIPPED_NAMES[14:24]]  # person..boat, bird..giraffe
    assert len(moving) == 19 and {"motorbike", "aeroplane", "giraffe"} <= set(moving)
    ignored = set(FrontendConfig().ignore_classes)
    assert set(moving) <= ignored and {"motorcycle", "airplane"} <= ignored
    assert not ignored & {"chair", "tvmonitor", "keyboard", "mouse", "cup", "book"}

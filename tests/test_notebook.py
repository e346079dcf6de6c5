"""notebooks/tune_noise.ipynb: committed without outputs, executed headless on the simulated
office flight so that it cannot rot; and the in-memory rerun recording of a replay it shows."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import nbformat
import numpy as np
import pytest
from nbclient import NotebookClient
from rerun.chunk import RrdReader

from fusion.config import load_config
from fusion.pipeline.replay import frontend_pass, record_replay, replay
from semantic.mapping.semantic_map import SemanticMap

NOTEBOOK = Path(__file__).resolve().parents[1] / "notebooks" / "tune_noise.ipynb"
TIMEOUT_S = 120  # per cell


def _code_cells(nb: nbformat.NotebookNode) -> list[nbformat.NotebookNode]:
    return [c for c in nb.cells if c.cell_type == "code"]


def _tagged(nb: nbformat.NotebookNode, tag: str) -> nbformat.NotebookNode:
    (cell,) = [c for c in _code_cells(nb) if tag in c.metadata.get("tags", [])]
    return cell


def _data(cell: nbformat.NotebookNode, mime: str) -> list:
    return [o["data"][mime] for o in cell.outputs if mime in o.get("data", {})]


def test_committed_without_outputs() -> None:
    nb = nbformat.read(NOTEBOOK, as_version=4)
    nbformat.validate(nb)
    cells = _code_cells(nb)
    assert len(cells) >= 8
    for cell in cells:
        assert cell.outputs == [], cell.source[:60]
        assert cell.execution_count is None, cell.source[:60]
    assert "widgets" not in nb.metadata  # no saved widget state either
    first = cells[0]
    assert "parameters" in first.metadata["tags"]
    for name in ("SEMFUSE_SEQUENCE", "SEMFUSE_MAP", "make demo"):
        assert name in first.source


@pytest.fixture(scope="module")
def executed(office, tmp_path_factory: pytest.TempPathFactory) -> nbformat.NotebookNode:
    """The notebook run in a fresh kernel from its own folder on the office flight and map."""
    nb = nbformat.read(NOTEBOOK, as_version=4)
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("SEMFUSE_SEQUENCE", str(office.flight))
        mp.setenv("SEMFUSE_MAP", str(office.map))
        mp.delenv("SEMFUSE_CONFIG", raising=False)
        mp.setenv("MPLCONFIGDIR", str(tmp_path_factory.mktemp("mpl")))
        client = NotebookClient(
            nb,
            timeout=TIMEOUT_S,
            kernel_name="python3",
            resources={"metadata": {"path": str(NOTEBOOK.parent)}},
        )
        client.execute()  # raises CellExecutionError naming the failing cell
    return nb


@pytest.mark.slow
def test_runs_headless_without_errors(executed: nbformat.NotebookNode) -> None:
    kinds = Counter(o.output_type for c in _code_cells(executed) for o in c.outputs)
    assert kinds["error"] == 0
    figures = sum(len(_data(c, "image/png")) for c in _code_cells(executed))
    assert figures >= 7  # top view, per axis, errors, distribution, 2 x consistency, sweep
    params = "".join(o.get("text", "") for o in _code_cells(executed)[0].outputs)
    assert "config   defaults" in params
    # no progress bars (no terminal) and no library banners: stdout holds our prints only
    streams = [o for c in _code_cells(executed) for o in c.outputs if o.output_type == "stream"]
    assert all(o["name"] == "stdout" for o in streams), [o["text"][:80] for o in streams]
    text = "".join(o["text"] for o in streams)
    assert "Open3D" not in text and "it/s" not in text and "frame/s" not in text


@pytest.mark.slow
def test_ate_table_has_a_row_per_run(executed: nbformat.NotebookNode) -> None:
    (table,) = _data(_tagged(executed, "ate-table"), "text/markdown")
    rows = [ln for ln in table.splitlines() if ln.startswith("| ") and "ATE" not in ln]
    assert len(rows) == 4 and rows[0].startswith("| baseline | ")
    for row in rows:
        ate_cm = float(row.split("|")[2])
        assert 0 < ate_cm < 10, row  # the office flight localizes to about a centimetre


@pytest.mark.slow
def test_sweep_plots_ate_against_the_values(executed: nbformat.NotebookNode) -> None:
    cell = _tagged(executed, "sweep")
    assert len(_data(cell, "image/png")) == 1
    (table,) = _data(cell, "text/markdown")
    rows = [ln for ln in table.splitlines() if ln.startswith("| prior_scale = ")]
    assert len(rows) == 6
    assert "over all 3 runs the ATE is" in table  # the run-to-run spread the best is judged by


@pytest.mark.slow
def test_consistency_shows_the_error_bands_and_the_nees(executed: nbformat.NotebookNode) -> None:
    cell = _tagged(executed, "consistency")
    assert len(_data(cell, "image/png")) == 2  # the baseline and the loose fixes
    assert "consistency_figure" in cell.source


@pytest.mark.slow
def test_sliders_make_a_widget(executed: nbformat.NotebookNode) -> None:
    cell = _tagged(executed, "sliders")
    assert _data(cell, "application/vnd.jupyter.widget-view+json")


@pytest.mark.slow
def test_one_inline_viewer_per_run(executed: nbformat.NotebookNode) -> None:
    cell = _tagged(executed, "recordings")
    names = _data(cell, "text/markdown")
    assert len(names) == 4 and names[0] == "**baseline**"
    widgets = _data(cell, "application/vnd.jupyter.widget-view+json")
    assert len(widgets) >= 4


@pytest.mark.slow
def test_record_replay_in_memory(office, tmp_path: Path) -> None:
    cfg = load_config()
    fp = frontend_pass(office.flight, office.map, cfg)
    run = replay(fp, cfg.fusion)
    smap = SemanticMap.load(office.map)
    rec = record_replay(fp, run, smap, "baseline")
    path = tmp_path / "replay.rrd"
    path.write_bytes(rec.memory_recording().drain_as_bytes())  # what a viewer would receive

    reader = RrdReader(path)
    rows: Counter[str] = Counter()
    static: dict[str, list] = {}
    for chunk in reader.stream().collect().stream():
        entity = chunk.entity_path.lstrip("/")
        if chunk.is_static:
            static.setdefault(entity, []).append(chunk.to_record_batch())
        else:
            rows[entity] += chunk.to_record_batch().num_rows
    (landmarks,) = [
        b["Points3D:positions"].to_pylist()[-1]
        for b in static["world/map/landmarks"]
        if "Points3D:positions" in b.schema.names
    ]
    np.testing.assert_allclose(landmarks, smap.positions, rtol=1e-6)
    assert "world/groundtruth" in static
    with_pose = sum(e.T_world_camera is not None for e in run.estimates)
    accepted = [
        bool(e.fix_accepted) for r, e in zip(fp.results, run.estimates, strict=True) if r.localized
    ]
    assert rows["world/fused"] == with_pose - 1  # a segment between consecutive estimates
    assert rows["world/fixes/accepted"] == sum(accepted)
    assert rows["world/fixes/rejected"] == len(accepted) - sum(accepted)
    # The error of the estimate, or before initialisation of the fix (as a live run logs it).
    located = sum(
        e.T_world_camera is not None or r.localized
        for r, e in zip(fp.results, run.estimates, strict=True)
    )
    assert rows["metrics/position_error_m"] == located
    assert rows["metrics/update_ms"] == len(run.estimates)
    assert not any(e.startswith("world/camera/image") for e in rows)

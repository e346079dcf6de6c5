"""``semfuse bench``: the whole suite, writing results.json, results.md and PNG plots.

results.json is rewritten after every section, so a suite that fails late keeps the sections
it finished. The simulated sequences go to a work folder (a temporary one unless given) and
are reused when it is given again.

Nothing here depends on where the package is installed: the real data comes from the
``shared_data`` folder given (``semfuse bench --shared-data``, by default
:func:`default_shared_data`) and the stamp names the commit of the checkout the current
directory is in, if any.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from pydantic import Field

from fusion.bench import report
from fusion.bench.accuracy import AccuracySection, accuracy_section
from fusion.bench.data import flight, world_map
from fusion.bench.live import LiveSection, live_section
from fusion.bench.mapping import MappingSection, mapping_section
from fusion.bench.mapping_report import mapping_markdown
from fusion.bench.real import real_section
from fusion.bench.real_figures import RealSection
from fusion.bench.real_report import real_markdown
from fusion.bench.record import Record
from fusion.bench.report import Stamp
from fusion.bench.speed import SpeedSection, speed_markdown, speed_plots, speed_section
from fusion.bench.worlds import WorldsSection, worlds_section
from fusion.bench.worlds_report import worlds_markdown

SECTIONS = ("accuracy", "live", "real", "mapping", "worlds", "speed")


def default_shared_data(cwd: Path | None = None) -> Path:
    """Where the real TUM slices are by default: ``shared/data`` beside the top level of the
    git checkout that ``cwd`` (the current directory) is in, else ``./shared/data``."""
    cwd = Path.cwd() if cwd is None else Path(cwd)
    try:
        top = subprocess.run(
            ["git", "rev-parse", "--show-toplevel"],
            cwd=cwd,
            capture_output=True,
            text=True,
            check=False,
        )
    except OSError:  # no git at all
        top = None
    if top is not None and top.returncode == 0 and top.stdout.strip():
        return Path(top.stdout.strip()).parent / "shared" / "data"
    return cwd / "shared" / "data"


class BenchResults(Record):
    """Everything one ``semfuse bench`` measured; results.json is its dump and results.md
    its report (:func:`markdown`). A section not run is absent."""

    quick: bool
    stamp: Stamp
    seconds: dict[str, float] = Field(default_factory=dict)  # each section's wall time
    accuracy: AccuracySection | None = None
    live: LiveSection | None = None
    real: RealSection | None = None
    mapping: MappingSection | None = None
    worlds: WorldsSection | None = None
    speed: SpeedSection | None = None
    plots: list[str] = Field(default_factory=list)  # PNG files beside results.md


def _write(out_dir: Path, results: BenchResults) -> None:
    text = json.dumps(results.dump(), indent=2)
    (out_dir / "results.json").write_text(text + "\n", encoding="utf-8")
    (out_dir / "results.md").write_text(markdown(results), encoding="utf-8")


def markdown(results: BenchResults) -> str:
    s = results.stamp
    versions = ", ".join(f"{k} {v}" for k, v in s.versions.items())
    md = [
        "# semfuse benchmark results",
        "",
        f"{'Quick' if results.quick else 'Full'} suite, {s.date}, commit {s.commit}.  ",
        f"Machine: {s.machine}, Python {s.python}.  ",
        f"Versions: {versions}.  ",
        "Sections took: " + ", ".join(f"{k} {v:.0f} s" for k, v in results.seconds.items()) + ".",
        "",
        "Regenerate with `make bench` (full) or `semfuse bench --quick`.",
        "",
    ]
    acc, live = results.accuracy, results.live
    if acc is not None:
        md += report.goals_markdown(acc)
    if live is not None:
        md += report.sparse_goals_markdown(live.sparse_lab)
    if acc is not None:
        md += report.accuracy_markdown(acc)
    if live is not None:
        md += report.live_markdown(live)
    if results.real is not None:
        md += real_markdown(results.real)
    if results.mapping is not None:
        md += mapping_markdown(results.mapping)
    if results.worlds is not None:
        md += worlds_markdown(results.worlds)
    if results.speed is not None:
        md.append(speed_markdown(results.speed))
    return "\n".join(md) + "\n"


def run_bench(
    out_dir: Path,
    quick: bool = False,
    shared_data: Path | None = None,
    work: Path | None = None,
    sections: tuple[str, ...] = SECTIONS,
    progress: Callable[[str], None] = print,
    ray_address: str | None = None,
    bars: bool = False,
) -> BenchResults:
    """Run the suite's ``sections`` and write ``out_dir``/results.{json,md} and plots.

    ``shared_data``: the folder of the real TUM slices (``../shared/data``; the FastestDet
    model is looked for in ``models/`` beside it); None or absent: the real section and the
    detector timings are skipped with a note. ``ray_address``: run the generated worlds as Ray
    tasks there (None: one after the other here). ``progress`` gets a line as each section
    starts and one with its wall time as it ends; ``bars``: a bar over each section's parts
    as well (on a terminal)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    keep = work is not None
    work = Path(work) if work is not None else Path(tempfile.mkdtemp(prefix="semfuse-bench-"))
    work.mkdir(parents=True, exist_ok=True)
    results = BenchResults(quick=quick, stamp=report.stamp())
    plots: list[Path] = []
    try:
        for k, section in enumerate(sections, 1):
            progress(f"bench: {section} ({k}/{len(sections)}) ...")
            started = time.perf_counter()
            if section == "accuracy":
                results.accuracy = accuracy_section(work, quick, bars)
                sweep = results.accuracy.false_fix_sweep
                plots.append(report.sweep_plot(sweep, out_dir / "false_fix_sweep.png"))
            elif section == "live":
                results.live = live_section(work, quick, bars)
            elif section == "real":
                results.real = real_section(shared_data, work, quick, bars)
            elif section == "mapping":
                results.mapping = mapping_section(work, quick, shared_data, bars)
            elif section == "worlds":
                results.worlds = worlds_section(work, quick, ray_address, bars)
            elif section == "speed":
                office = world_map(work, "office").map
                seq = flight(work, "office", 2, 10.0 if quick else 60.0)
                results.speed = speed_section(
                    work / "speed", quick, shared_data, bars, flight=(seq, office)
                )
                plots += speed_plots(results.speed, out_dir)
            else:
                raise ValueError(f"unknown section {section!r}")
            results.seconds[section] = time.perf_counter() - started
            results.plots = [p.name for p in plots]
            _write(out_dir, results)
            progress(f"bench: {section} took {results.seconds[section]:.0f} s")
        if len(sections) > 1:
            total = sum(results.seconds.values())
            progress(f"bench: {len(sections)} sections took {total:.0f} s")
    finally:
        if not keep:
            shutil.rmtree(work, ignore_errors=True)
    return results

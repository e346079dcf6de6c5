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

from fusion.bench import report
from fusion.bench.accuracy import accuracy_section
from fusion.bench.data import flight, world_map
from fusion.bench.live import live_section
from fusion.bench.real import real_section
from fusion.bench.record import Record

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


def _write(out_dir: Path, results: dict) -> None:
    (out_dir / "results.json").write_text(
        json.dumps(
            {k: v.dump() if isinstance(v, Record) else v for k, v in results.items()}, indent=2
        )
        + "\n",
        encoding="utf-8",
    )


def markdown(results: dict) -> str:
    s = results["stamp"]
    versions = ", ".join(f"{k} {v}" for k, v in s["versions"].items())
    md = [
        "# semfuse benchmark results",
        "",
        f"{'Quick' if results['quick'] else 'Full'} suite, {s['date']}, commit {s['commit']}.  ",
        f"Machine: {s['machine']}, Python {s['python']}.  ",
        f"Versions: {versions}.  ",
        "Sections took: "
        + ", ".join(f"{k} {v:.0f} s" for k, v in results.get("seconds", {}).items())
        + ".",
        "",
        "Regenerate with `make bench` (full) or `semfuse bench --quick`.",
        "",
    ]
    if "accuracy" in results:
        md += report.goals_markdown(results["accuracy"])
    if "live" in results:
        md += report.sparse_goals_markdown(results["live"]["sparse_lab"])
    if "accuracy" in results:
        md += report.accuracy_markdown(results["accuracy"])
    if "live" in results:
        md += report.live_markdown(results["live"])
    if "real" in results:
        from fusion.bench.real_report import real_markdown

        md += real_markdown(results["real"])
    if "mapping" in results:
        from fusion.bench.mapping import MappingSection
        from fusion.bench.mapping_report import mapping_markdown

        md += mapping_markdown(MappingSection.model_validate(results["mapping"]))
    if "worlds" in results:
        from fusion.bench.worlds import WorldsSection
        from fusion.bench.worlds_report import worlds_markdown

        md += worlds_markdown(WorldsSection.model_validate(results["worlds"]))
    if "speed" in results:
        from fusion.bench.speed import speed_markdown

        md.append(speed_markdown(results["speed"]))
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
) -> dict:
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
    results: dict = {"quick": quick, "stamp": report.stamp(), "seconds": {}}
    plots: list[Path] = []
    try:
        for k, section in enumerate(sections, 1):
            progress(f"bench: {section} ({k}/{len(sections)}) ...")
            started = time.perf_counter()
            if section == "accuracy":
                results["accuracy"] = accuracy_section(work, quick, bars)
                plots.append(
                    report.sweep_plot(
                        results["accuracy"]["false_fix_sweep"], out_dir / "false_fix_sweep.png"
                    )
                )
            elif section == "live":
                results["live"] = live_section(work, quick, bars)
            elif section == "real":
                results["real"] = real_section(shared_data, work, quick, bars)
            elif section == "mapping":
                from fusion.bench.mapping import mapping_section

                results["mapping"] = mapping_section(work, quick, shared_data, bars)
            elif section == "worlds":
                from fusion.bench.worlds import worlds_section

                results["worlds"] = worlds_section(work, quick, ray_address, bars)
            elif section == "speed":
                from fusion.bench.speed import speed_plots, speed_section

                office = world_map(work, "office").map
                seq = flight(work, "office", 2, 10.0 if quick else 60.0)
                results["speed"] = speed_section(
                    work / "speed", quick, shared_data, bars, flight=(seq, office)
                )
                plots += speed_plots(results["speed"], out_dir)
            else:
                raise ValueError(f"unknown section {section!r}")
            results["seconds"][section] = time.perf_counter() - started
            results["plots"] = [p.name for p in plots]
            _write(out_dir, results)
            (out_dir / "results.md").write_text(markdown(results), encoding="utf-8")
            progress(f"bench: {section} took {results['seconds'][section]:.0f} s")
        if len(sections) > 1:
            total = sum(results["seconds"].values())
            progress(f"bench: {len(sections)} sections took {total:.0f} s")
    finally:
        if not keep:
            shutil.rmtree(work, ignore_errors=True)
    return results

"""Peak memory of iSAM2 runs, each measured in a fresh Python subprocess."""

from __future__ import annotations

import resource
import subprocess
import sys
import tracemalloc

from fusion.bench.record import Record
from fusion.bench.speed.common import MB
from fusion.estimator.config import FusionConfig
from fusion.estimator.isam2 import Isam2Estimator
from fusion.pipeline.pipeline import Pipeline
from semantic.sim.synthetic import synthetic_run


class MemoryRun(Record):
    """One iSAM2 run of ``duration_s`` (s, ``frames`` frames) in a fresh process (MB): peak
    RSS after the imports, before the loop and at its end, the loop's growth, ``ru_maxrss``
    (which inherits the parent's peak), and tracemalloc's peak and retained memory in a
    second, traced pass."""

    duration_s: float
    frames: int
    maxrss_after_import_mb: float
    maxrss_before_run_mb: float
    maxrss_mb: float
    run_rss_growth_mb: float
    ru_maxrss_mb: float
    tracemalloc_peak_mb: float
    tracemalloc_retained_mb: float


class PeakMemory(Record):
    """Peak memory of an ``estimator`` over ``input``: a run and one twice as long (``runs``:
    half, full), the growth of peak RSS between them (MB) and the ratio of their tracemalloc
    peaks."""

    estimator: str
    input: str
    runs: tuple[MemoryRun, MemoryRun]
    growth_mb_full_minus_half: float
    tracemalloc_full_over_half: float


def _ru_maxrss_mb() -> float:
    """``ru_maxrss`` of this process (MB; Linux reports KiB). On Linux it carries over the
    parent's peak through fork and exec, so a child's value is at least its parent's."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _peak_rss_mb() -> float:
    """Peak resident set size of this process's own memory so far (MB): ``VmHWM``, which
    exec resets; ``ru_maxrss`` where /proc is missing."""
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            line = next(ln for ln in f if ln.startswith("VmHWM:"))
        return int(line.split()[1]) / 1024.0
    except (OSError, StopIteration, ValueError):
        return _ru_maxrss_mb()


def memory_run(duration_s: float, seed: int = 11) -> MemoryRun:
    """In this process: iSAM2 over a synthetic run of ``duration_s``, untraced (peak RSS), then
    again traced (tracemalloc peak of the Python and numpy allocations made during the loop;
    GTSAM's C++ heap is in RSS only). Meant to run in a fresh subprocess."""
    after_import = _peak_rss_mb()
    run = synthetic_run(duration_s, seed=seed, aggressive=False)
    before = _peak_rss_mb()
    for _ in Pipeline(None, Isam2Estimator(run.calibration, FusionConfig())).replay(run.inputs):
        pass  # the steps are dropped, as a run writes them out
    peak, ru_maxrss = _peak_rss_mb(), _ru_maxrss_mb()
    tracemalloc.start()
    for _ in Pipeline(None, Isam2Estimator(run.calibration, FusionConfig())).replay(run.inputs):
        pass
    current, traced_peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return MemoryRun(
        duration_s=duration_s,
        frames=len(run.inputs),
        maxrss_after_import_mb=after_import,
        maxrss_before_run_mb=before,
        maxrss_mb=peak,
        run_rss_growth_mb=peak - before,
        ru_maxrss_mb=ru_maxrss,
        tracemalloc_peak_mb=traced_peak / MB,
        tracemalloc_retained_mb=current / MB,
    )


def memory_subprocess(duration_s: float, seed: int = 11) -> MemoryRun:
    """:func:`memory_run` in a fresh Python process, so nothing measured before counts; it
    prints the run as JSON on its last line."""
    code = (
        "import json, sys; from fusion.bench.speed.memory import memory_run; "
        "print(json.dumps(memory_run(float(sys.argv[1]), int(sys.argv[2])).dump()))"
    )
    done = subprocess.run(
        [sys.executable, "-c", code, repr(duration_s), str(seed)],
        capture_output=True,
        text=True,
        check=True,
    )
    return MemoryRun.model_validate_json(done.stdout.strip().splitlines()[-1])


def peak_memory(minutes: float = 10.0) -> PeakMemory:
    """Peak memory of an iSAM2 run of ``minutes`` and of one half as long (to show whether
    it grows with length), each in its own subprocess."""
    full, half = memory_subprocess(60.0 * minutes), memory_subprocess(30.0 * minutes)
    return PeakMemory(
        estimator="isam2",
        input="semantic.sim.synthetic.synthetic_run (30 Hz frames, 200 Hz IMU, fixes 10 Hz)",
        runs=(half, full),
        growth_mb_full_minus_half=full.maxrss_mb - half.maxrss_mb,
        tracemalloc_full_over_half=full.tracemalloc_peak_mb / half.tracemalloc_peak_mb,
    )

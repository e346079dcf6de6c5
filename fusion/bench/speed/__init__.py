"""Speed and scaling (issue 5): where each frame's time goes, end-to-end frame rate, and how
matching, estimator updates and memory grow with map size and run length.

Every figure is a measurement of the code as the pipeline runs it, stamped with what was
measured (frames, sizes, durations). Nothing here asserts a speed: the goals are reported
as met or not met. Per-frame figures are the median and 95th percentile over frames.

One module per job: ``common`` (goals, sizes, shared helpers), ``stages`` (per-stage timing),
``end_to_end`` (frame rate of whole runs), ``matching`` (matching time against map size),
``scaling`` (estimator update time against run length, batch LM), ``memory`` (peak memory in
a subprocess), ``section`` (the whole section) and ``report`` (markdown and plots).
"""

from fusion.bench.speed.common import GOALS, SpeedSizes, shared_paths
from fusion.bench.speed.matching import frame_case, match_once, synthetic_building
from fusion.bench.speed.memory import memory_run
from fusion.bench.speed.report import speed_markdown, speed_plots
from fusion.bench.speed.scaling import batch_series
from fusion.bench.speed.section import SpeedSection, speed_section
from fusion.bench.speed.stages import STAGES

__all__ = [
    "GOALS",
    "STAGES",
    "SpeedSection",
    "SpeedSizes",
    "batch_series",
    "frame_case",
    "match_once",
    "memory_run",
    "shared_paths",
    "speed_markdown",
    "speed_plots",
    "speed_section",
    "synthetic_building",
]

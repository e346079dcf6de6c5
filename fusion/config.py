"""The complete run configuration: every section, loaded from YAML with ``--set`` overrides."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field

from fusion.estimator.config import FusionConfig
from fusion.slam.config import SlamConfig
from semantic.config import StrictModel, load_model
from semantic.frontend.config import FrontendConfig, MappingConfig
from semantic.io import SequenceReader, open_sequence
from semantic.io.rosbag_config import BagTopics, RosFrames
from semantic.resources import config_path
from semantic.sim.config import SimulationConfig, SimulationFile

# Every setting with its unit, written from the models by fusion/defaults.py; shipped in the
# package (semantic.configs), in a checkout the repository's configs/ folder: the run's
# settings, and the simulator's (semfuse simulate).
DEFAULT_CONFIG = config_path("default.yaml")
DEFAULT_SIMULATION = config_path("simulation.yaml")


class ReaderConfig(StrictModel):
    max_association_dt: float = Field(
        0.02, gt=0, le=1.0, description="colour/depth pairing tolerance (s)"
    )
    groundtruth_max_gap: float = Field(
        0.1, gt=0, le=10.0, description="longest ground-truth gap interpolated across (s)"
    )
    camera: Literal["freiburg1", "freiburg2", "freiburg3"] | None = Field(
        None, description="force TUM intrinsics instead of calibration.yaml / the folder name"
    )
    bag: BagTopics = Field(BagTopics(), description="ROS bag topics (null: guessed by type)")

    def open(self, path: Path) -> SequenceReader:
        """The sequence at ``path`` (TUM folder or ROS 2 bag) read with these settings."""
        return open_sequence(
            path, self.max_association_dt, self.groundtruth_max_gap, self.camera, self.bag
        )


class OutputConfig(StrictModel):
    record: bool = Field(True, description="write run.rrd (rerun) into the result folder")
    image_every: int = Field(
        1, ge=1, description="colour and depth images recorded every n-th frame (long runs: 5-10)"
    )
    image_mb_per_min: float = Field(
        70.0,
        ge=0,
        description="images in run.rrd thinned to this many MB per minute of the sequence, "
        "depth first (MB/min; 0: every image)",
    )
    frames: RosFrames = Field(RosFrames(), description="TF frame names of result bags (REP 105)")


class Config(StrictModel):
    reader: ReaderConfig = ReaderConfig()
    frontend: FrontendConfig = FrontendConfig()
    mapping: MappingConfig = MappingConfig()
    slam: SlamConfig = SlamConfig()
    fusion: FusionConfig = FusionConfig()
    output: OutputConfig = OutputConfig()


def load_config(path: Path | None = None, overrides: list[str] | None = None) -> Config:
    """Defaults, then the YAML file (if any), then ``section.key=value`` overrides."""
    return load_model(Config, path, overrides)


def load_simulation_config(
    path: Path | None = None, overrides: list[str] | None = None
) -> SimulationConfig:
    """The simulator's settings, as :func:`load_config`: a file of one section,
    ``simulation``, overrides ``simulation.key=value``."""
    return load_model(SimulationFile, path, overrides).simulation

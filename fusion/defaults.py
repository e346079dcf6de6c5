"""Writes configs/default.yaml and configs/simulation.yaml from the config models, so the files
can never drift from them."""

from __future__ import annotations

from fusion.config import DEFAULT_CONFIG, DEFAULT_SIMULATION, Config
from semantic.config import dump_yaml
from semantic.sim.config import SimulationFile

HEADER = "# semfuse defaults: every setting with its unit. Copy and edit, or override with --set.\n"
SIMULATION_HEADER = (
    "# semfuse simulate's defaults: every setting with its unit. Copy and edit (--config), or\n"
    "# override with --set simulation.key=value.\n"
)


def default_config_text() -> str:
    return HEADER + dump_yaml(Config())


def simulation_config_text() -> str:
    return SIMULATION_HEADER + dump_yaml(SimulationFile())


if __name__ == "__main__":
    DEFAULT_CONFIG.write_text(default_config_text(), encoding="utf-8")
    DEFAULT_SIMULATION.write_text(simulation_config_text(), encoding="utf-8")

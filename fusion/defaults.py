"""Writes configs/default.yaml from the config models, so the file can never drift from them."""

from __future__ import annotations

from fusion.config import DEFAULT_CONFIG, Config
from semantic.config import dump_yaml

HEADER = "# semfuse defaults: every setting with its unit. Copy and edit, or override with --set.\n"


def default_config_text() -> str:
    return HEADER + dump_yaml(Config())


if __name__ == "__main__":
    DEFAULT_CONFIG.write_text(default_config_text(), encoding="utf-8")

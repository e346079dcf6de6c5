"""Every command-line flag a message or help text names is one the CLI has."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import typer.main

from fusion.cli import app
from semantic.errors import CalibrationError
from semantic.io.calibration import load_calibration

ROOT = Path(__file__).resolve().parents[1]
FLAG = re.compile(r"(?<![\w-])--[a-z][a-z0-9_-]*")


def _cli_flags() -> set[str]:
    command = typer.main.get_command(app)
    params = [p for sub in command.commands.values() for p in sub.params] + command.params
    return {o for p in params for o in (*p.opts, *p.secondary_opts) if o.startswith("--")}


def test_every_flag_named_exists() -> None:
    flags = _cli_flags()
    unknown = []
    for source in sorted([*ROOT.glob("semantic/**/*.py"), *ROOT.glob("fusion/**/*.py")]):
        for number, line in enumerate(source.read_text(encoding="utf-8").splitlines(), 1):
            if "git" in line:  # git's own flags (bench reports call git)
                continue
            unknown += [
                f"{source.relative_to(ROOT)}:{number}: {flag}"
                for flag in FLAG.findall(line)
                if flag not in flags
            ]
    assert not unknown, unknown


def test_the_unknown_camera_hint_names_the_setting(tmp_path: Path) -> None:
    with pytest.raises(CalibrationError, match="give --set reader.camera=freiburgN"):
        load_calibration(tmp_path, None)

"""The command line: --version, info and simulate, as a user runs them."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from fusion.cli import app
from fusion.config import (
    DEFAULT_CONFIG,
    DEFAULT_SIMULATION,
    Config,
    load_config,
    load_simulation_config,
)
from fusion.defaults import default_config_text, simulation_config_text
from semantic.errors import ConfigError
from semantic.sim.config import SimulationConfig

runner = CliRunner()
SMALL = [
    arg
    for key in ("width=160", "height=120", "fx=131.25", "fy=131.25")
    for arg in ("--set", f"simulation.camera.{key}")
]


def test_version_imports_the_native_dependencies():
    out = subprocess.run(
        [sys.executable, "-m", "fusion.cli", "--version"], capture_output=True, text=True
    )
    assert out.returncode == 0, out.stderr
    for name in ("semfuse", "gtsam", "open3d", "onnxruntime"):
        assert name in out.stdout


def test_every_command_has_help():
    for command in ([], ["simulate"], ["info"]):
        result = runner.invoke(app, [*command, "--help"])
        assert result.exit_code == 0 and "Usage" in result.output


def test_simulate_then_info(tmp_path: Path):
    seq = tmp_path / "office_flight"
    result = runner.invoke(
        app, ["simulate", "office", "-o", str(seq), "--duration", "1", "--fps", "10", *SMALL]
    )
    assert result.exit_code == 0, result.output
    assert "wrote 11 frames" in result.output
    result = runner.invoke(app, ["info", str(seq)])
    assert result.exit_code == 0, result.output
    for text in (
        "11 colour/depth pairs at 10.0 Hz",
        "imu ",
        "200.0 Hz",
        "range ",
        "detections",
        "160x120",
        "groundtruth",
    ):
        assert text in result.output


def test_info_on_real_tum_data(shared_data: Path):
    result = runner.invoke(app, ["info", str(shared_data / "tum_fr1_desk_9")])
    assert result.exit_code == 0, result.output
    assert "9 colour/depth pairs" in result.output and "fx 517.3" in result.output


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["info", "/nonexistent/seq"], "/nonexistent/seq: sequence folder not found"),
        (["simulate", "atlantis", "-o", "X"], "no world named 'atlantis'"),
        (
            ["simulate", "office", "-o", "X", "--set", "simulation.camera.fps=-3"],
            "simulation.camera.fps: Input should be greater than 0",
        ),
        (
            ["simulate", "office", "-o", "X", "--set", "simulation.camera.fsp=3"],
            "simulation.camera.fsp: unknown key",
        ),
    ],
)
def test_errors_are_one_line(args: list[str], message: str, tmp_path: Path):
    args = [str(tmp_path / a) if a == "X" else a for a in args]
    result = runner.invoke(app, args)
    assert result.exit_code == 1
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0]


def test_default_config_files_match_the_models():
    assert load_config(DEFAULT_CONFIG) == Config()
    assert load_simulation_config(DEFAULT_SIMULATION) == SimulationConfig()
    # every setting is listed: regenerate with `python -m fusion.defaults`
    assert DEFAULT_CONFIG.read_text() == default_config_text()
    assert DEFAULT_SIMULATION.read_text() == simulation_config_text()


def test_the_run_config_holds_no_simulator_settings():
    """The simulator's settings are its own file's: a run config naming them is refused."""
    with pytest.raises(ConfigError, match="simulation"):
        load_config(None, ["simulation.camera.fps=10"])


def test_ctrl_c_while_the_cli_loads_is_one_line(monkeypatch, capsys) -> None:
    """The console script imports the CLI (its libraries: a second or so) inside the guard."""
    import importlib.abc
    import sys

    import pytest

    from fusion.entry import main

    class Interrupting(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name == "fusion.cli":
                raise KeyboardInterrupt
            return None

    monkeypatch.delitem(sys.modules, "fusion.cli", raising=False)
    monkeypatch.setattr(sys, "meta_path", [Interrupting(), *sys.meta_path])
    with pytest.raises(SystemExit) as info:
        main()
    assert info.value.code == 130
    assert capsys.readouterr().err == "error: interrupted\n"


def test_ctrl_c_after_the_command_finished_is_one_line() -> None:
    """An interrupt while the interpreter shuts down (here from an exit hook, as a user's
    Ctrl-C just after "wrote ..."): one line saying the command had finished, status 130."""
    import subprocess
    import sys

    script = (
        "import atexit, os, signal, sys, time\n"
        "atexit.register(lambda: (os.kill(os.getpid(), signal.SIGINT), time.sleep(5)))\n"
        "sys.argv = ['semfuse', '--help']\n"
        "from fusion.entry import main\n"
        "main()\n"
    )
    proc = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 130
    assert "Usage" in proc.stdout  # the command's own output is all there
    assert proc.stderr == "error: interrupted while exiting; the command had finished\n"

"""Packaging: a regular (non-editable) install carries and reads its configs and runs outside
the checkout; the benchmark needs no checkout; the build requirements fit the metadata.

The slow test builds the wheel, installs it into a fresh virtual environment in a temporary
folder and runs ``simulate``, ``map``, ``run`` and ``tune`` there. The heavy dependencies are
not reinstalled: a ``.pth`` file in the new environment lists this environment's
site-packages. A ``.pth`` line only adds a path (the ``.pth`` files inside it are not run), so
the editable install's finder, which would import the checkout, stays inactive; the test
asserts that ``semantic`` and ``fusion`` come from the new environment.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import sysconfig
import tomllib
import zipfile
from importlib.metadata import version
from pathlib import Path

import pytest
from typer.testing import CliRunner

from fusion.bench.report import stamp
from fusion.bench.suite import default_shared_data
from fusion.cli import app

REPO = Path(__file__).resolve().parents[1]
# Top-level entries of the checkout that are no build input (the wheel is built from a copy:
# an in-tree build keeps a build/ folder whose stale files would end up in the wheel).
NOT_BUILD_INPUTS = {"build", "dist", "out", "results", "bench", "notebooks", "tests"}
FASTESTDET = [
    "semantic/detect/models/fastestdet/FastestDet.onnx",
    "semantic/detect/models/fastestdet/coco.names",
    "semantic/detect/models/fastestdet/LICENSE.md",
]
TIMEOUT_S = 300


def _in_git_checkout(folder: Path) -> bool:
    done = subprocess.run(
        ["git", "rev-parse", "--show-toplevel"], cwd=folder, capture_output=True, check=False
    )
    return done.returncode == 0


# -- fast checks -----------------------------------------------------------------------------


def test_build_requires_a_setuptools_that_takes_the_spdx_licence():
    """`license = "Apache-2.0"` (an SPDX string) needs setuptools 77; older ones reject it."""
    pyproject = tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))
    assert isinstance(pyproject["project"]["license"], str)
    (req,) = [r for r in pyproject["build-system"]["requires"] if r.startswith("setuptools")]
    low = re.fullmatch(r"setuptools>=(\d+)(\.\d+)*", req.replace(" ", ""))
    assert low is not None and int(low.group(1)) >= 77, req


def test_shipped_configs_are_the_repository_files_in_a_checkout():
    """In the editable install the package's configs are the repository's configs/ files:
    fusion/defaults.py rewrites configs/default.yaml, and a world added there is found."""
    import semantic.configs

    from fusion.config import DEFAULT_CONFIG
    from semantic.resources import config_path, shipped_names

    if Path(semantic.configs.__file__).resolve().parent != REPO / "configs":
        pytest.skip("semfuse is not installed in editable mode from this checkout")
    assert DEFAULT_CONFIG.resolve() == REPO / "configs" / "default.yaml"
    assert config_path("tune", "space.yaml").resolve() == REPO / "configs" / "tune" / "space.yaml"
    worlds = sorted(p.stem for p in (REPO / "configs" / "worlds").glob("*.yaml"))
    assert shipped_names("worlds") == worlds and "office" in worlds


def test_bench_computes_no_path_from_its_own_location():
    sources = sorted((REPO / "fusion" / "bench").rglob("*.py"))
    assert sources
    for source in sources:
        assert "__file__" not in source.read_text(encoding="utf-8"), source


def test_stamp_names_the_current_checkouts_commit_and_never_fails(tmp_path: Path, monkeypatch):
    if _in_git_checkout(tmp_path):
        pytest.skip(f"{tmp_path} is inside a git checkout")
    assert stamp(tmp_path).commit == "not a checkout"
    monkeypatch.chdir(tmp_path)
    assert stamp().commit == "not a checkout"
    if _in_git_checkout(REPO):
        head = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=REPO, capture_output=True, text=True
        ).stdout.strip()
        assert stamp(REPO).commit.removesuffix("+changes") == head
    monkeypatch.setenv("PATH", str(tmp_path))  # no git at all
    assert stamp(REPO).commit == "not a checkout"


def test_default_shared_data_is_beside_the_current_checkout(tmp_path: Path, monkeypatch):
    if _in_git_checkout(tmp_path):
        pytest.skip(f"{tmp_path} is inside a git checkout")
    assert default_shared_data(tmp_path) == tmp_path / "shared" / "data"
    checkout = tmp_path / "project"
    (checkout / "sub").mkdir(parents=True)
    subprocess.run(["git", "init", "-q", str(checkout)], check=True)
    assert default_shared_data(checkout / "sub").resolve() == (tmp_path / "shared" / "data")
    monkeypatch.chdir(checkout / "sub")
    assert default_shared_data().resolve() == tmp_path.resolve() / "shared" / "data"
    monkeypatch.setenv("PATH", str(tmp_path))  # no git: the current directory's shared/data
    assert default_shared_data() == checkout / "sub" / "shared" / "data"


def test_bench_takes_the_shared_data_folder_as_an_option(tmp_path: Path):
    runner = CliRunner()
    result = runner.invoke(app, ["bench", "--help"])
    assert result.exit_code == 0 and "--shared-data" in result.output
    result = runner.invoke(app, ["bench", "--shared-data", str(tmp_path / "nowhere")])
    message = " ".join(re.sub("[│╭╮╰╯─]", " ", result.output).split())  # unwrap the error box
    assert result.exit_code == 2 and "nowhere: no such folder" in message, result.output


# -- the wheel, installed outside the checkout ---------------------------------------------


def _skip_non_inputs(folder: str, names: list[str]) -> set[str]:
    skipped = {n for n in names if n == "__pycache__" or n.endswith(".egg-info")}
    if Path(folder) == REPO:
        skipped |= {n for n in names if n.startswith(".") or n in NOT_BUILD_INPUTS}
    return skipped


def _dependency_dirs() -> list[str]:
    """The site-packages folders this interpreter imports the dependencies from: its own, and
    any other environment's that a .pth put on its path (never the checkout's source root)."""
    here = sysconfig.get_paths()
    found = [here["purelib"], here["platlib"]]
    found += [p for p in sys.path if Path(p).name in ("site-packages", "dist-packages")]
    return [p for p in dict.fromkeys(found) if Path(p).is_dir()]


def _run(args: list, cwd: Path, env: dict[str, str]) -> subprocess.CompletedProcess:
    done = subprocess.run(
        [str(a) for a in args],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=TIMEOUT_S,
        check=False,
    )
    assert done.returncode == 0, f"{' '.join(map(str, args))}:\n{done.stdout}\n{done.stderr}"
    return done


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """The wheel built from (a copy of) this checkout, without build isolation (no network)."""
    if int(version("setuptools").split(".")[0]) < 77:
        pytest.fail("this environment needs setuptools>=77 to build the wheel: run make dev")
    tmp = tmp_path_factory.mktemp("wheel")
    source = tmp / "source"
    shutil.copytree(REPO, source, ignore=_skip_non_inputs)
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTHON")}
    _run(
        [
            sys.executable,
            *("-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--no-index", "-q"),
            *("-w", tmp / "dist", source),
        ],
        tmp,
        env,
    )
    (built,) = (tmp / "dist").glob("semfuse-*.whl")
    return built


@pytest.mark.slow
def test_wheel_carries_the_configs_and_the_shipped_model(wheel: Path):
    names = set(zipfile.ZipFile(wheel).namelist())
    configs = sorted((REPO / "configs").rglob("*.yaml"))
    assert len(configs) >= 5  # default, tune/space, three worlds
    for path in configs:
        assert f"semantic/configs/{path.relative_to(REPO / 'configs').as_posix()}" in names
    assert "semantic/configs/__init__.py" in names
    assert {"semantic/configs/tune/space.yaml", "semantic/configs/worlds/office.yaml"} <= names
    for name in FASTESTDET:
        assert name in names
    assert "fusion/cli.py" in names and "fusion/bench/suite.py" in names
    assert not [n for n in names if n.split("/")[0] in ("configs", "tests", "bench")]


@pytest.mark.slow
def test_installed_wheel_runs_outside_the_checkout(wheel: Path, tmp_path: Path):
    venv = tmp_path / "venv"
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTHON")}
    env.pop("VIRTUAL_ENV", None)
    _run([sys.executable, "-m", "venv", "--without-pip", venv], tmp_path, env)
    python, semfuse_script = venv / "bin" / "python", venv / "bin" / "semfuse"
    # Install before the dependencies are made visible, so pip sees only the fresh environment.
    pip = [sys.executable, "-m", "pip", "--python", python]
    _run([*pip, "install", "--no-deps", "--no-index", "-q", wheel], tmp_path, env)
    purelib = "import sysconfig; print(sysconfig.get_path('purelib'))"
    site = Path(_run([python, "-c", purelib], tmp_path, env).stdout.strip())
    (site / "semfuse_test_dependencies.pth").write_text(
        "".join(f"{p}\n" for p in _dependency_dirs()), encoding="utf-8"
    )

    # The package, its configs and its model come from the new environment, not the checkout.
    probe = (
        "import sys, semantic, fusion, semantic.configs\n"
        "from fusion.config import DEFAULT_CONFIG\n"
        "from fusion.tune import DEFAULT_SPACE\n"
        "from fusion.bench.report import stamp\n"
        "from semantic.detect.builtin import shipped_model_dir\n"
        "print(semantic.__file__, fusion.__file__, semantic.configs.__file__, DEFAULT_CONFIG,"
        " DEFAULT_SPACE, shipped_model_dir(), sep='\\n')\n"
        "print(any('__editable__' in m for m in sys.modules))\n"
        "print(stamp().commit)\n"
    )
    lines = _run([python, "-c", probe], tmp_path, env).stdout.splitlines()
    *paths, editable, commit = lines
    for path in paths:
        assert Path(path).is_relative_to(site), (path, site)
        assert not Path(path).resolve().is_relative_to(REPO), path
    assert Path(paths[3]).is_file() and Path(paths[4]).is_file()
    assert (Path(paths[5]) / "FastestDet.onnx").is_file()
    assert editable == "False"
    if not _in_git_checkout(tmp_path):
        assert commit == "not a checkout"

    # The four commands, small: a 3 s survey at 4 Hz is enough for a map the 2 s flight
    # localizes in (seeded, so the same each time).
    work = tmp_path / "work"
    work.mkdir()

    def semfuse(*args: str) -> str:
        return _run([semfuse_script, *args], work, env).stdout

    mapping = ("simulate", "office", "-o", "mapping", "--trajectory", "mapping")
    out = semfuse(*mapping, "--duration", "3", "--fps", "4")
    assert "wrote" in out and (work / "mapping" / "groundtruth.txt").is_file()
    semfuse("simulate", "office", "-o", "flight", "--seed", "2", "--duration", "2", "--fps", "10")
    assert (work / "flight" / "imu.txt").is_file()
    semfuse("map", "mapping", "-o", "office.npz", "--set", "mapping.min_observations=2")
    assert (work / "office.npz").is_file()
    run = ("run", "flight", "--map", "office.npz", "-o", "results")
    out = semfuse(*run, "--set", "output.record=false")
    latest = work / "results" / "latest"
    assert (latest / "metrics.json").is_file() and not (latest / "run.rrd").exists()
    assert (latest / "trajectory.txt").read_text().strip(), out  # poses were estimated
    semfuse("tune", "flight:office.npz", "--trials", "2", "-o", "tune")
    assert (work / "tune" / "best.yaml").is_file() and (work / "tune" / "trials.json").is_file()

"""The ``semfuse`` command line: thin wrappers over library functions, one-line errors."""

from __future__ import annotations

import functools
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any

import typer

from fusion.config import Config, load_config
from semantic import __version__
from semantic.errors import SemfuseError

app = typer.Typer(
    help="Semantic indoor localization of drones: simulate, inspect, map, localize.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

ConfigOption = Annotated[
    Path | None, typer.Option("--config", "-c", help="YAML config file (see configs/).")
]
SetOption = Annotated[
    list[str] | None,
    typer.Option("--set", help="Override a config value: section.key=value (repeatable)."),
]


def _versions() -> str:
    # Importing the native dependencies here makes a broken install show at once.
    import importlib
    from importlib.metadata import version

    names = ("gtsam", "open3d", "onnxruntime", "numpy")
    for name in names:
        importlib.import_module(name)
    return f"semfuse {__version__} (" + ", ".join(f"{n} {version(n)}" for n in names) + ")"


def _version_callback(value: bool) -> None:
    if value:
        typer.echo(_versions())
        raise typer.Exit()


@app.callback()
def main(
    version: Annotated[
        bool,
        typer.Option(
            "--version",
            callback=_version_callback,
            is_eager=True,
            help="Show versions (semfuse and its native dependencies) and exit.",
        ),
    ] = False,
) -> None:
    """semfuse: localize from object semantics, fused with IMU and rangefinder."""


def one_line_errors(command: Callable[..., Any]) -> Callable[..., Any]:
    """Turn the project's own errors into one line on stderr and exit status 1."""

    @functools.wraps(command)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return command(*args, **kwargs)
        except SemfuseError as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(1) from None

    return wrapper


def _config(path: Path | None, overrides: list[str] | None) -> Config:
    return load_config(path, overrides or [])


@app.command()
@one_line_errors
def simulate(
    world: Annotated[str, typer.Argument(help="World name in configs/worlds/ or a YAML path.")],
    output: Annotated[Path, typer.Option("--output", "-o", help="Sequence folder to write.")],
    trajectory: Annotated[
        str, typer.Option(help="Path kind: 'mapping' (slow survey) or 'flight'.")
    ] = "flight",
    duration: Annotated[float, typer.Option(help="Length of the run (s).")] = 20.0,
    seed: Annotated[int, typer.Option(help="Seed of all sensor noise.")] = 0,
    fps: Annotated[float | None, typer.Option(help="Camera rate (Hz); config default 30.")] = None,
    kidnap_at: Annotated[
        float | None, typer.Option(help="Inject a kidnap (pose jump) at this time (s).")
    ] = None,
    config: ConfigOption = None,
    set_: SetOption = None,
) -> None:
    """Simulate a run through a world and write it in the sequence format."""
    from semantic.sim.simulate import simulate as run_simulation

    overrides = list(set_ or [])
    if fps is not None:
        overrides.append(f"simulation.camera.fps={fps}")
    if kidnap_at is not None:
        overrides.append(f"simulation.trajectory.kidnap_at={kidnap_at}")
    cfg = _config(config, overrides)
    if trajectory not in ("mapping", "flight"):
        raise typer.BadParameter("must be 'mapping' or 'flight'", param_hint="--trajectory")
    summary = run_simulation(world, output, trajectory, duration, seed, cfg.simulation)  # type: ignore[arg-type]
    typer.echo(
        f"wrote {summary.frames} frames, {summary.imu_samples} IMU and {summary.range_samples} "
        f"range samples to {summary.folder} in {summary.elapsed:.1f} s "
        f"({summary.frames_per_second:.1f} frames/s)"
    )


@app.command()
@one_line_errors
def info(
    path: Annotated[Path, typer.Argument(help="A sequence folder or a semantic map (.npz).")],
    config: ConfigOption = None,
    set_: SetOption = None,
) -> None:
    """Summarise a sequence (frames, rates, time span, sensors, calibration) or a map."""
    if path.suffix == ".npz":
        from semantic.semantic_map import SemanticMap

        typer.echo(SemanticMap.load(path).summary())
        return
    from fusion.info import describe_sequence

    cfg = _config(config, set_)
    typer.echo(describe_sequence(path, cfg.reader).format())


@app.command("map")
@one_line_errors
def map_command(
    sequence: Annotated[Path, typer.Argument(help="A mapping run (sequence folder).")],
    output: Annotated[Path, typer.Option("--output", "-o", help="Map file to write (.npz).")],
    poses: Annotated[
        Path | None, typer.Option(help="TUM trajectory of the run; default its ground truth.")
    ] = None,
    config: ConfigOption = None,
    set_: SetOption = None,
) -> None:
    """Build a semantic map from a mapping run with known poses."""
    from fusion.pipeline.mapping import map_sequence

    smap = map_sequence(sequence, output, _config(config, set_), poses)
    typer.echo(f"wrote {output}\n{smap.summary()}")


@app.command()
@one_line_errors
def run(
    sequence: Annotated[Path, typer.Argument(help="A sequence folder to localize.")],
    map_path: Annotated[Path, typer.Option("--map", "-m", help="Semantic map (.npz).")],
    mode: Annotated[
        str, typer.Option(help="'fused' (estimator) or 'semantic' (front-end fixes only).")
    ] = "fused",
    estimator: Annotated[
        str | None, typer.Option(help="'isam2' or 'ekf' (default: fusion.estimator).")
    ] = None,
    output: Annotated[
        Path, typer.Option("--output", "-o", help="Folder that receives the result folders.")
    ] = Path("results"),
    config: ConfigOption = None,
    set_: SetOption = None,
) -> None:
    """Localize a sequence against a map; writes results/<sequence>_<time>/ and results/latest."""
    from fusion.pipeline.localize import run_sequence

    overrides = list(set_ or [])
    if estimator is not None:
        overrides.append(f"fusion.estimator={estimator}")
    summary = run_sequence(sequence, map_path, _config(config, overrides), mode, output)
    line = f"{summary.localized}/{summary.frames} frames localized"
    sem = summary.metrics.get("semantic", {})
    if "position_median_m" in sem:
        line += (
            f", median error {100 * sem['position_median_m']:.1f} cm / "
            f"{sem['rotation_median_deg']:.2f} deg, wrong fixes {sem['wrong_fixes']}"
        )
    fused = summary.metrics.get("fused", {})
    if "position_rmse_m" in fused:
        line += (
            f"\nfused: {fused['frames_with_estimate']}/{fused['frames']} frames, position RMSE "
            f"{100 * fused['position_rmse_m']:.1f} cm, update {fused['update_ms']['median']:.2f} ms"
        )
    typer.echo(f"{line}\nresults in {summary.folder}")


@app.command("eval")
@one_line_errors
def eval_command(
    estimate: Annotated[Path, typer.Argument(help="Estimated trajectory (TUM format).")],
    groundtruth: Annotated[Path, typer.Argument(help="Ground-truth trajectory (TUM format).")],
    align: Annotated[bool, typer.Option(help="SE(3)-align the estimate first (Umeyama).")] = False,
    delta: Annotated[float, typer.Option(help="RPE interval (s).")] = 1.0,
    max_dt: Annotated[float, typer.Option(help="Timestamp association tolerance (s).")] = 0.02,
    json_out: Annotated[
        Path | None, typer.Option("--json", help="Also write the figures to this JSON file.")
    ] = None,
) -> None:
    """ATE, RPE over a fixed interval and recall of an estimate against ground truth."""
    import json

    from fusion.evaluation import evaluate_files, format_report

    result = evaluate_files(estimate, groundtruth, align=align, delta=delta, max_dt=max_dt)
    typer.echo(format_report(result))
    if json_out is not None:
        json_out.write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")


if __name__ == "__main__":
    app()

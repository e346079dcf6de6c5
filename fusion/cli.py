"""The ``semfuse`` command line: thin wrappers over library functions, one-line errors."""

from __future__ import annotations

import os

# The pipeline's matrices are small (tens of rows): OpenBLAS's thread pool only adds
# contention on a small CPU, which made matching 10-50x slower in bursts. Set before numpy
# loads it; a user's own setting wins.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
# rerun's native writer logs its own failures (a full disk) to stderr, beside the one line
# the recorder's check gives for them. Set before rerun loads; a user's own setting wins.
os.environ.setdefault("RUST_LOG", "off")

import contextlib  # noqa: E402
import functools  # noqa: E402
import signal  # noqa: E402
import threading  # noqa: E402
import warnings  # noqa: E402
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Annotated, Any

import typer

from fusion.config import Config, load_config, load_simulation_config
from semantic import __version__
from semantic.errors import ConfigError, InputError, Interrupted, SemfuseError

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
    """Turn the project's own errors, a file system's refusal (an output that is a file, lies
    under one, is read-only) and Ctrl-C into one line on stderr and exit status 1 (130 for
    an interrupt). Python warnings (numpy's and other libraries') are held back: after an
    error only its line shows, after success each warning once, on a line of its own."""

    @functools.wraps(command)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        with warnings.catch_warnings(record=True) as caught, _stops_as_interrupts():
            result = _one_line(command, args, kwargs)
        held = (
            f"warning: {w.category.__name__}: {' '.join(str(w.message).split())}" for w in caught
        )
        for line in dict.fromkeys(held):
            typer.echo(line, err=True)
        return result

    return wrapper


_STOPS = ("SIGTERM", "SIGHUP")  # what a service manager or a closed terminal sends
_stopped_by: list[int] = []  # the signal that stopped the command, if one did


@contextlib.contextmanager
def _stops_as_interrupts() -> Iterator[None]:
    """SIGTERM and SIGHUP stop a command as Ctrl-C does (the run keeps what it did and says
    so in one line), with the shell's exit status for that signal (128 + its number)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def stop(signum: int, _frame: object) -> None:
        _stopped_by.append(signum)
        raise KeyboardInterrupt

    numbers = [getattr(signal, name) for name in _STOPS if hasattr(signal, name)]
    previous = {n: signal.signal(n, stop) for n in numbers}
    _stopped_by.clear()
    try:
        yield
    finally:
        for n, handler in previous.items():
            signal.signal(n, handler)


def _interrupt_exit() -> tuple[str, int]:
    """The interrupt's name for the error line ("" for Ctrl-C) and its exit status."""
    if not _stopped_by:
        return "", Interrupted.exit_code
    signum = _stopped_by[-1]
    return f" ({signal.Signals(signum).name})", 128 + signum


def _one_line_text(text: str) -> str:
    """The error as one line whatever it quotes (a folder name with a newline in it)."""
    return text.replace("\r", "\\r").replace("\n", "\\n")


def _one_line(command: Callable[..., Any], args: tuple, kwargs: dict) -> Any:
    try:
        return command(*args, **kwargs)
    except SemfuseError as exc:
        notes = "".join(f"; {note}" for note in getattr(exc, "__notes__", ()))
        code = getattr(exc, "exit_code", 1)
        if isinstance(exc, Interrupted):
            name, code = _interrupt_exit()
            notes += name
        typer.echo(_one_line_text(f"error: {exc}{notes}"), err=True)
        raise typer.Exit(code) from None
    except OSError as exc:
        from semantic.io.output import os_error_text

        where = exc.filename if exc.filename is not None else "-"
        typer.echo(_one_line_text(f"error: {where}: {os_error_text(exc)}"), err=True)
        raise typer.Exit(1) from None
    except KeyboardInterrupt:
        name, code = _interrupt_exit()
        typer.echo(f"error: interrupted{name}", err=True)
        raise typer.Exit(code) from None


def _warn_if_incomplete(folder: Path) -> None:
    """One line on stderr when a result folder holds a run that failed or was interrupted."""
    from fusion.pipeline.results import incomplete_note

    if (folder / "metrics.json").is_file():  # a result folder, not a sequence
        note = incomplete_note(folder)
        if note is not None:
            typer.echo(f"warning: {note}", err=True)


ForceOption = Annotated[bool, typer.Option("--force", help="Replace what is there already.")]


def _refuse_overwrite(path: Path, force: bool) -> None:
    """A file the command would replace: refused unless ``--force`` (never in silence)."""
    if path.exists() and not path.is_dir() and not force:  # a folder: an error of its own
        raise InputError(path, "exists: not overwritten (give another name, or --force)")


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
    sim = load_simulation_config(config, overrides)
    if trajectory not in ("mapping", "flight"):
        raise typer.BadParameter("must be 'mapping' or 'flight'", param_hint="--trajectory")
    summary = run_simulation(world, output, trajectory, duration, seed, sim)  # type: ignore[arg-type]
    typer.echo(
        f"wrote {summary.frames} frames, {summary.imu_samples} IMU and {summary.range_samples} "
        f"range samples to {summary.folder} in {summary.elapsed:.1f} s "
        f"({summary.frames_per_second:.1f} frames/s)"
    )


@app.command()
@one_line_errors
def world(
    seed: Annotated[int, typer.Argument(help="Seed of the room, its objects, textures and light.")],
    output: Annotated[Path, typer.Option("--output", "-o", help="World file to write (YAML).")],
    density: Annotated[
        float, typer.Option(help="0 (a few objects) to 1 (densely furnished).")
    ] = 0.5,
) -> None:
    """Generate a random world (room size and shape, objects, textures, lighting) for simulate."""
    import yaml

    from semantic.io.output import check_output_file
    from semantic.io.textfile import write_text_atomic
    from semantic.sim.generate import generate_world

    if not 0.0 <= density <= 1.0:
        raise typer.BadParameter("must lie in [0, 1]", param_hint="--density")
    if seed < 0:
        raise typer.BadParameter("must be 0 or more", param_hint="SEED")
    if output.exists():
        raise InputError(output, "exists: not overwritten (give another name)")
    check_output_file(output)
    spec = generate_world(seed, density, output.stem)
    text = yaml.safe_dump(spec.model_dump(mode="json", by_alias=True), sort_keys=False)
    write_text_atomic(output, text)
    typer.echo(
        f"wrote {output}: {spec.room.size[0]:.1f} x {spec.room.size[1]:.1f} m"
        f"{', L-shaped' if spec.blocks else ''}, {len(spec.objects)} objects"
    )


@app.command()
@one_line_errors
def info(
    path: Annotated[
        Path, typer.Argument(help="A sequence folder, a ROS bag, or a semantic map (.npz).")
    ],
    config: ConfigOption = None,
    set_: SetOption = None,
) -> None:
    """Summarise a sequence (frames, rates, time span, sensors, calibration) or a map."""
    from semantic.io import is_rosbag

    if path.is_file() and not is_rosbag(path):  # a map, whatever its name ends with
        from semantic.mapping.semantic_map import SemanticMap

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
        str | None,
        typer.Option(
            help="TUM trajectory of the run, or 'estimate': estimate them from the run's own "
            "sensors even with ground truth. Default: its ground truth, else estimated."
        ),
    ] = None,
    config: ConfigOption = None,
    set_: SetOption = None,
    force: ForceOption = False,
) -> None:
    """Build a semantic map from a mapping run, at its known poses or at poses estimated from
    its RGB-D odometry, gravity, loop closures and objects (written beside the map)."""
    from fusion.pipeline.mapping import ESTIMATE, map_sequence, trajectory_path

    _refuse_overwrite(output, force)
    source: Path | str | None = poses if poses in (None, ESTIMATE) else Path(poses)
    smap = map_sequence(sequence, output, _config(config, set_), source)
    typer.echo(f"wrote {output}\n{smap.summary()}")
    if smap.info.get("poses", {}).get("source") == "estimated":
        typer.echo(f"estimated mapping poses in {trajectory_path(output)}")


@app.command()
@one_line_errors
def run(
    sequence: Annotated[Path, typer.Argument(help="A sequence folder or ROS bag to localize.")],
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
    rerun: Annotated[
        str,
        typer.Option(
            help="The recording: 'save' (run.rrd in the result folder), 'spawn' (also to a "
            "viewer started for the run), 'connect' (also to a running viewer, see --url) or "
            "'serve' (also served over gRPC, --url's port or 9876, with a web viewer on 9090, "
            "for viewers on other machines)."
        ),
    ] = "save",
    url: Annotated[
        str | None,
        typer.Option(
            help="With --rerun connect: the viewer's URL (default: rerun's local one); with "
            "serve: the gRPC port's."
        ),
    ] = None,
    config: ConfigOption = None,
    set_: SetOption = None,
) -> None:
    """Localize a sequence against a map; writes results/<sequence>_<time>/ and results/latest."""
    from fusion.pipeline.localize import run_sequence
    from fusion.recording import Viewer

    if rerun not in ("save", "spawn", "connect", "serve"):
        raise ConfigError(
            "--rerun", "rerun", f"{rerun!r} is not 'save', 'spawn', 'connect' or 'serve'"
        )
    viewer = None if rerun == "save" else Viewer(rerun, url)  # type: ignore[arg-type]
    overrides = list(set_ or [])
    if estimator is not None:
        overrides.append(f"fusion.estimator={estimator}")
    cfg = _config(config, overrides)
    summary = run_sequence(sequence, map_path, cfg, mode, output, viewer=viewer)
    line = f"{summary.localized}/{summary.frames} frames localized"
    metrics = summary.metrics
    if metrics.partial:
        line += f", {metrics.partial} partial fixes"
    if metrics.not_localized_reasons:  # the main ones first: a run that localizes nothing says why
        ranked = sorted(metrics.not_localized_reasons.items(), key=lambda kv: (-kv[1], kv[0]))
        line += " (not localized: " + ", ".join(f"{k}: {n}" for k, n in ranked) + ")"
    if summary.class_overlap is not None:
        line += f" [{summary.class_overlap.split(':')[0]}: see the warning]"
    sem = metrics.semantic
    if sem is not None and sem.position_median_m is not None:
        line += (
            f", median error {100 * sem.position_median_m:.1f} cm / "
            f"{sem.rotation_median_deg:.2f} deg, wrong fixes {sem.wrong_fixes}"
        )
    fused = metrics.fused
    if fused is not None and fused.position_rmse_m is not None:
        update = fused.update_ms.median if fused.update_ms is not None else float("nan")
        line += (
            f"\nfused: {fused.frames_with_estimate}/{fused.frames} frames, position RMSE "
            f"{100 * fused.position_rmse_m:.1f} cm, update {update:.2f} ms"
        )
    rescale = metrics.residual_rescale
    if rescale is not None:
        line += (
            f"\nthe map's ICP residual model was too optimistic for this sequence's depth: "
            f"scaled x{rescale.factor:.2f} from {rescale.since:.3f} s on (metrics.json: "
            "residual_rescale)"
        )
    typer.echo(f"{line}\nresults in {summary.folder}")


@app.command("eval")
@one_line_errors
def eval_command(
    groundtruth: Annotated[
        Path, typer.Argument(help="Reference (ground-truth) trajectory, TUM format.")
    ],
    estimate: Annotated[Path, typer.Argument(help="Estimated trajectory, TUM format.")],
    align: Annotated[
        bool, typer.Option("--align", "-a", help="SE(3)-align the estimate first (Umeyama).")
    ] = False,
    correct_scale: Annotated[
        bool,
        typer.Option(
            "--correct-scale", "-s", help="Correct the scale; with --align: Sim(3) alignment."
        ),
    ] = False,
    delta: Annotated[float, typer.Option(help="RPE interval, in --delta_unit.")] = 1.0,
    delta_unit: Annotated[
        str,
        typer.Option(
            "--delta_unit",
            "--delta-unit",
            help="RPE interval unit as evo's: f (frames), m (metres of path), d / r (degrees "
            "/ radians of rotation); or s (seconds).",
        ),
    ] = "f",
    pose_relation: Annotated[
        str,
        typer.Option(
            "--pose_relation",
            "-r",
            help="The errors' relation as evo's: full, trans_part, rot_part, angle_deg, "
            "angle_rad, point_distance.",
        ),
    ] = "trans_part",
    all_pairs: Annotated[
        bool, typer.Option("--all_pairs", help="RPE over all pairs delta apart (evo's).")
    ] = False,
    t_offset: Annotated[
        float, typer.Option("--t_offset", help="Added to the estimate's timestamps (s).")
    ] = 0.0,
    t_start: Annotated[
        float | None, typer.Option("--t_start", help="Reference poses from this time on (s).")
    ] = None,
    t_end: Annotated[
        float | None, typer.Option("--t_end", help="Reference poses up to this time (s).")
    ] = None,
    n_to_align: Annotated[
        int | None, typer.Option("--n_to_align", help="Align by the first N poses only.")
    ] = None,
    align_origin: Annotated[
        bool, typer.Option("--align_origin", help="Make the first poses coincide.")
    ] = False,
    max_dt: Annotated[
        float,
        typer.Option("--max-dt", "--t_max_diff", help="Timestamp association tolerance (s)."),
    ] = 0.02,
    json_out: Annotated[
        Path | None, typer.Option("--json", help="Also write the figures to this JSON file.")
    ] = None,
    save_results: Annotated[
        Path | None,
        typer.Option("--save_results", help="The APE as an evo result zip (evo_res reads it)."),
    ] = None,
    force: ForceOption = False,
) -> None:
    """ATE, RPE and recall of an estimate against the reference, evo's way (reference first,
    as evo_ape tum REF EST; the same figures, and evo's options)."""
    import json

    from fusion.evaluation import (
        DELTA_UNITS,
        EvoOptions,
        ape_series,
        evaluate_files,
        format_report,
        time_offset_warning,
    )
    from fusion.evo_interface import POSE_RELATIONS, write_result_zip
    from semantic.io.trajectory import read_tum_trajectory

    if delta_unit not in DELTA_UNITS:
        raise typer.BadParameter("must be one of f, m, d, r, s", param_hint="--delta_unit")
    if pose_relation not in POSE_RELATIONS:
        raise typer.BadParameter(f"must be one of {', '.join(POSE_RELATIONS)}", param_hint="-r")
    for path in (json_out, save_results):
        if path is not None:
            _refuse_overwrite(path, force)
    options = EvoOptions(
        pose_relation=pose_relation,  # type: ignore[arg-type]
        all_pairs=all_pairs,
        t_offset=t_offset,
        t_start=t_start,
        t_end=t_end,
        n_to_align=n_to_align,
        align_origin=align_origin,
    )
    result = evaluate_files(
        groundtruth,
        estimate,
        align=align,
        delta=delta,
        delta_unit=delta_unit,  # type: ignore[arg-type]
        correct_scale=correct_scale,
        max_dt=max_dt,
        options=options,
    )
    if save_results is not None:
        est, gt = read_tum_trajectory(estimate), read_tum_trajectory(groundtruth)
        t, errors = ape_series(est, gt, result, max_dt, options)
        assert result.ate is not None
        how = "not aligned" if result.ate.alignment is None else "aligned"
        names = (groundtruth.name, estimate.name)
        write_result_zip(save_results, "APE", options.pose_relation, how, names, errors, t)
    warning = time_offset_warning(result)
    if warning is not None:
        typer.echo(f"warning: {estimate}: {warning}", err=True)
    typer.echo(format_report(result))
    if json_out is not None:
        from semantic.io.output import os_error_text

        try:
            json_out.write_text(json.dumps(result.to_json(), indent=2) + "\n", encoding="utf-8")
        except OSError as exc:  # a full disk fails at the write, where no file name is kept
            raise InputError(json_out, f"cannot be written ({os_error_text(exc)})") from None


@app.command("plot")
@one_line_errors
def plot_command(
    result: Annotated[Path, typer.Argument(help="A result folder (e.g. results/latest).")],
    groundtruth: Annotated[
        Path | None,
        typer.Option("--groundtruth", "-g", help="Ground truth: a TUM file or the sequence."),
    ] = None,
    map_path: Annotated[
        Path | None, typer.Option("--map", "-m", help="Semantic map (.npz): landmarks shown.")
    ] = None,
    output: Annotated[
        Path | None, typer.Option("--output", "-o", help="PNG folder; default RESULT/plots.")
    ] = None,
    force: ForceOption = False,
) -> None:
    """Draw a run as PNGs: top view over the map, position per axis, error and its spread."""
    from fusion.plot import plot_result

    _warn_if_incomplete(result)
    for path in plot_result(result, output, groundtruth, map_path, overwrite=force):
        typer.echo(f"wrote {path}")


@app.command("tune")
@one_line_errors
def tune_command(
    sequences: Annotated[
        list[str], typer.Argument(help="SEQ:MAP (a sequence folder and its map), or SEQ and --map.")
    ],
    space: Annotated[
        Path | None, typer.Option(help="Search-space YAML; default configs/tune/space.yaml.")
    ] = None,
    trials: Annotated[int, typer.Option("--trials", "-n", min=1, help="Trials to run.")] = 50,
    rpe_weight: Annotated[
        float, typer.Option(min=0.0, help="Objective: ATE RMSE + W * RPE(1 s) RMSE (m).")
    ] = 1.0,
    map_path: Annotated[
        Path | None, typer.Option("--map", "-m", help="Map of the sequences given without :MAP.")
    ] = None,
    seed: Annotated[int, typer.Option(help="Seed of the sampler (TPE).")] = 0,
    ray: Annotated[
        str | None,
        typer.Option(help="Trials on Ray: ADDRESS, 'auto' or 'local' (needs the 'ray' extra)."),
    ] = None,
    storage: Annotated[
        str | None,
        typer.Option(help="Optuna storage URL to keep and resume the study (sqlite:///f.db)."),
    ] = None,
    output: Annotated[
        Path, typer.Option("--output", "-o", help="Folder for trials.txt, trials.json, best.yaml.")
    ] = Path("results/tune"),
    config: ConfigOption = None,
    set_: SetOption = None,
) -> None:
    """Search the fusion noise settings over sequences (Optuna); writes the best as a config."""
    import optuna

    from fusion.tune import (
        DEFAULT_SPACE,
        TuneOptions,
        format_table,
        load_space,
        sequence_pairs,
        tune,
        write_results,
    )

    optuna.logging.set_verbosity(optuna.logging.WARNING)  # the table says it all
    pairs = sequence_pairs(sequences, map_path)
    options = TuneOptions(
        space=load_space(space or DEFAULT_SPACE),
        config=_config(config, set_),
        trials=trials,
        rpe_weight=rpe_weight,
        seed=seed,
        ray_address=ray,
        storage=storage,
        progress=True,
    )
    result = tune(pairs, options)
    written = write_results(result, output)
    typer.echo(format_table(result))
    if result.best is None:
        notes = [r.note for r in result.trials if r.note]
        why = f": {notes[0]}" if notes else ""
        raise SemfuseError(f"no trial scored an estimate{why} (see {written[0]})")
    typer.echo(f"best {result.best.summary()}\nwrote " + ", ".join(str(p) for p in written))


@app.command()
@one_line_errors
def convert(
    bag: Annotated[Path, typer.Argument(help="A ROS bag: ROS 2 folder, .db3, .mcap; ROS 1 .bag.")],
    output: Annotated[Path, typer.Option("--output", "-o", help="Sequence folder to write.")],
    config: ConfigOption = None,
    set_: SetOption = None,
) -> None:
    """Convert a ROS 2 or ROS 1 bag into the sequence format (topics: reader.bag, or guessed)."""
    from fusion.convert import convert_bag

    folder = convert_bag(bag, output, _config(config, set_).reader)
    typer.echo(f"wrote {folder}")


@app.command()
@one_line_errors
def export(
    folder: Annotated[Path, typer.Argument(help="A result folder, or a sequence to export.")],
    output: Annotated[Path, typer.Option("--output", "-o", help="Bag folder to write.")],
    storage: Annotated[
        str, typer.Option(help="'sqlite3' or 'mcap' (ROS 2), or 'ros1' (a ROS 1 .bag).")
    ] = "sqlite3",
    image_encoding: Annotated[
        str, typer.Option(help="Sequences: colour as bgr8, rgb8, jpeg or png.")
    ] = "bgr8",
    depth_encoding: Annotated[
        str, typer.Option(help="Sequences: depth as 16UC1, mono16, 32FC1 or compressedDepth.")
    ] = "16UC1",
    sequence: Annotated[
        Path | None,
        typer.Option(help="Results: the sequence run, whose camera mount places base_link."),
    ] = None,
    config: ConfigOption = None,
    set_: SetOption = None,
) -> None:
    """Write a ROS bag: a run's results (nav_msgs/Path, PoseWithCovarianceStamped; REP 105's
    /tf and nav_msgs/Odometry, frames in output.frames) for RViz, or a sequence (images,
    CameraInfo, Imu, Range, ground truth, detections)."""
    from fusion.convert import export_folder

    choices = {
        "--storage": (storage, ("sqlite3", "mcap", "ros1")),
        "--image-encoding": (image_encoding, ("bgr8", "rgb8", "jpeg", "png")),
        "--depth-encoding": (depth_encoding, ("16UC1", "mono16", "32FC1", "compressedDepth")),
    }
    for hint, (value, allowed) in choices.items():
        if value not in allowed:
            raise typer.BadParameter(f"must be one of {', '.join(allowed)}", param_hint=hint)
    _warn_if_incomplete(folder)
    cfg = _config(config, set_)
    bag = export_folder(
        folder,
        output,
        storage,  # type: ignore[arg-type]
        image_encoding,  # type: ignore[arg-type]
        depth_encoding,  # type: ignore[arg-type]
        cfg.reader,
        cfg.output.frames,
        sequence,
    )
    typer.echo(f"wrote {bag}")


@app.command("bench")
@one_line_errors
def bench_command(
    output: Annotated[
        Path, typer.Option("--output", "-o", help="Folder for results.md, results.json, plots.")
    ] = Path("bench"),
    quick: Annotated[
        bool, typer.Option(help="Fewer seeds and shorter runs; every table is still filled.")
    ] = False,
    work: Annotated[
        Path | None,
        typer.Option(help="Keep the simulated sequences here (reused on the next run)."),
    ] = None,
    section: Annotated[
        list[str] | None,
        typer.Option(help="Only these: accuracy, live, real, mapping, worlds, speed (repeatable)."),
    ] = None,
    shared_data: Annotated[
        Path | None,
        typer.Option(
            file_okay=False,
            help="Folder of the real TUM slices (the FastestDet model is looked for in "
            "models/fastestdet/ beside it) for the real section and the detector timings. "
            "Default: ../shared/data from the top level of the git checkout the current "
            "directory is in, else ./shared/data; when absent, those parts are skipped with "
            "a note.",
        ),
    ] = None,
    ray: Annotated[
        str | None,
        typer.Option(
            help="Run the generated worlds as Ray tasks on the cluster at this address ('auto': "
            "the one this machine is part of, 'local': start one here; pip install "
            "'semfuse[ray]'). The work folder must be reachable from every node."
        ),
    ] = None,
) -> None:
    """Run the benchmark suite: accuracy and robustness tables, real data, generated worlds,
    speed and scaling. Prints a line as each section starts and its wall time as it ends,
    with a progress bar over its parts on a terminal.

    Needs no source checkout: results are stamped with the commit of the checkout the current
    directory is in ("not a checkout" otherwise)."""
    from fusion.bench.suite import SECTIONS, default_shared_data, run_bench

    chosen = tuple(section or SECTIONS)
    unknown = [s for s in chosen if s not in SECTIONS]
    if unknown:
        raise typer.BadParameter(f"unknown section {unknown[0]!r}", param_hint="--section")
    if shared_data is None:
        shared_data = default_shared_data()
    elif not shared_data.is_dir():
        raise typer.BadParameter(f"{shared_data}: no such folder", param_hint="--shared-data")
    run_bench(
        output,
        quick,
        shared_data=shared_data,
        work=work,
        sections=chosen,
        progress=typer.echo,
        ray_address=ray,
        bars=True,
    )
    typer.echo(f"wrote {output / 'results.md'} and {output / 'results.json'}")


if __name__ == "__main__":
    app()

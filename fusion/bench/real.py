"""Real data: TUM fr1/rpy (a handheld Kinect turning over an office desk) mapped from its first
60 % with ground-truth poses and localized over the rest, front-end and both estimators side by
side, FastestDet run on every frame; and the TUM fr3/cabinet keyframes (map from the even
ones, localize the odd ones). Skipped with a note when ../shared is absent."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fusion.bench.progress import Parts
from fusion.bench.real_figures import (
    TARGETS,
    TURN_TARGETS,
    Cabinet,
    FrontendFigures,
    FusedFigures,
    RealSection,
    RpySplit,
    Skipped,
    TurnRate,
    TurnSplit,
    TurnSplits,
)
from fusion.config import load_config
from fusion.consistency import rotation_nees
from fusion.pipeline.localize import RunSummary, run_semantic, run_sequence
from fusion.pipeline.mapping import map_sequence
from fusion.pipeline.metrics import RunMetrics
from fusion.pipeline.results import read_estimates
from semantic.geometry import rotation_angle
from semantic.io import open_sequence, read_tum_trajectory
from semantic.io.textfile import read_table

CABINET = "tum_fr3_cabinet_kf"
RPY = "tum_fr1_rpy_first_half"
MAP_FRACTION = 0.6
# Text files cut at the split, and how far each side reaches across it (s): ground truth is
# interpolated to frame times, and a first frame takes the sensor samples up to it.
SPLIT_FILES = {"rgb.txt": 0.0, "depth.txt": 0.0, "groundtruth.txt": 0.1, "accelerometer.txt": 0.1}
# The fast-turn splits: localize the fastest-turning TURN_FRACTION of the colour frames against a
# map of the rest, and the slowest TURN_FRACTION against a map of the rest (the fastest).
TURN_FRACTION = 0.4
# Runs of each localization whose frame rates are reported by their median: one 141-frame
# run lasts 4 s, and other work on the two shared cores moves a single one by a quarter.
REPEATS = 3


def _data_lines(path: Path) -> list[str]:
    return [ln for ln in path.read_text().splitlines() if ln.strip() and not ln.startswith("#")]


def _link_images(src: Path, folder: Path) -> None:
    for sub in ("rgb", "depth"):
        if not (folder / sub).exists():
            (folder / sub).symlink_to(src.resolve() / sub)


def split_keyframes(src: Path, work: Path) -> tuple[Path, Path]:
    """Two TUM folders of the even and odd keyframes of ``src`` (images linked, not copied)."""
    stamps = sorted(ln.split()[0] for ln in _data_lines(src / "rgb.txt"))
    folders = []
    for name, parity in (("freiburg3_even", 0), ("freiburg3_odd", 1)):
        folder = work / name
        folder.mkdir(parents=True, exist_ok=True)
        keep = set(stamps[parity::2])
        for f in ("rgb.txt", "depth.txt", "groundtruth.txt", "detections.txt"):
            if (src / f).is_file():
                rows = [ln for ln in _data_lines(src / f) if ln.split()[0] in keep]
                (folder / f).write_text("\n".join(rows) + "\n")
        _link_images(src, folder)
        folders.append(folder)
    return folders[0], folders[1]


def split_sequence(src: Path, work: Path, fraction: float, prefix: str) -> tuple[Path, Path]:
    """Two TUM folders: the first ``fraction`` of ``src``'s colour frames and the rest, every
    text file cut at the time between them (images linked, not copied). ``prefix`` names the
    folders (``freiburg1_...`` keeps TUM's intrinsics)."""
    t_rgb = np.sort(read_table(src / "rgb.txt", 2).floats(slice(0, 1))[:, 0])
    k = int(round(fraction * len(t_rgb)))
    if not 0 < k < len(t_rgb):
        raise ValueError(f"a split at {fraction} leaves one side of {src} without frames")
    t_split = 0.5 * (t_rgb[k - 1] + t_rgb[k])
    folders = (work / f"{prefix}_map", work / f"{prefix}_localize")
    for folder, before in zip(folders, (True, False), strict=True):
        folder.mkdir(parents=True, exist_ok=True)
        for name, reach in SPLIT_FILES.items():
            if not (src / name).is_file():
                continue
            t = [float(ln.split()[0]) for ln in _data_lines(src / name)]
            keep = [(ti < t_split + reach) if before else (ti >= t_split - reach) for ti in t]
            rows = [ln for ln, k in zip(_data_lines(src / name), keep, strict=True) if k]
            (folder / name).write_text("\n".join(rows) + "\n")
        _link_images(src, folder)
    return folders


def turn_rates(src: Path) -> tuple[np.ndarray, np.ndarray]:
    """(N,) colour frame times of ``src`` and the camera's turn rate at each (deg/s), from the
    ground truth over the frame before to the frame after (frames without it: NaN)."""
    t = np.sort(read_table(src / "rgb.txt", 2).floats(slice(0, 1))[:, 0])
    poses, ok = read_tum_trajectory(src / "groundtruth.txt").interpolate(t, 0.1)
    R = poses[:, :3, :3]
    rate = np.full(len(t), np.nan)
    angle = rotation_angle(np.einsum("nji,njk->nik", R[:-2], R[2:]))  # R_prev^T R_next
    rate[1:-1] = np.degrees(angle) / (t[2:] - t[:-2])
    rate[1:-1][~(ok[:-2] & ok[2:])] = np.nan
    return t, rate


def split_by_turn_rate(
    src: Path, work: Path, fraction: float, fastest: bool, prefix: str
) -> tuple[Path, Path]:
    """Two TUM folders of ``src``'s colour frames: the map's and the localized ones, the
    ``fraction`` that turn fastest (``fastest``) or slowest, by :func:`turn_rates`. Only
    rgb.txt (and detections.txt) are cut; depth, IMU and ground truth are kept whole, so each
    colour frame pairs with its nearest depth image as in the full sequence."""
    t, rate = turn_rates(src)
    known = np.flatnonzero(np.isfinite(rate))
    order = known[np.argsort(rate[known])]  # slowest first
    n = int(round(fraction * len(known)))
    chosen = order[-n:] if fastest else order[:n]
    localized = {f"{ti:.6f}" for ti in t[chosen]}
    folders = (work / f"{prefix}_map", work / f"{prefix}_localize")
    for folder, keep_localized in zip(folders, (False, True), strict=True):
        folder.mkdir(parents=True, exist_ok=True)
        for name in ("rgb.txt", "detections.txt"):
            if (src / name).is_file():
                rows = [
                    ln
                    for ln in _data_lines(src / name)
                    if (f"{float(ln.split()[0]):.6f}" in localized) == keep_localized
                ]
                (folder / name).write_text("\n".join(rows) + "\n")
        for name in ("depth.txt", "groundtruth.txt", "accelerometer.txt"):
            if (src / name).is_file() and not (folder / name).exists():
                (folder / name).symlink_to((src / name).resolve())
        _link_images(src, folder)
    return folders


def turn_split(src: Path, work: Path, fastest: bool) -> TurnSplit:
    """One fast-turn split, mapped at ground-truth poses and localized by the front-end and
    both estimators (FastestDet on every frame, recording off): errors, wrong fixes, the
    share of frames with a pose, and the turn rates of both sides."""
    kind = "fast" if fastest else "slow"
    mapping, localize = split_by_turn_rate(
        src, work / f"turns_{kind}", TURN_FRACTION, fastest, "freiburg1_rpy"
    )
    cfg = load_config(None, ["output.record=false"])
    smap = map_sequence(mapping, work / f"turns_{kind}.npz", cfg, progress=False)
    results = work / f"turns_{kind}_results"

    def localized(mode: str, estimator: str) -> RunSummary:
        run_cfg = load_config(None, ["output.record=false", f"fusion.estimator={estimator}"])
        return run_sequence(localize, work / f"turns_{kind}.npz", run_cfg, mode, results, False)

    frontend = FrontendFigures.of([localized("semantic", "isam2").metrics])
    frontend.wrong_of_fixes = _wrong_of_fixes(frontend)
    fused: dict[str, FusedFigures] = {}
    for estimator in ("isam2", "ekf"):
        summary = localized("fused", estimator)
        fused[estimator] = FusedFigures.of([summary.metrics])
        fused[estimator].color_frames_with_pose = _color_coverage(localize, summary.folder)
        fused[estimator].rotation_nees = _rotation_nees(localize, summary.folder)
    t, rate = turn_rates(src)

    def turn_rate(folder: Path) -> TurnRate:
        times = {round(float(ln.split()[0]), 6) for ln in _data_lines(folder / "rgb.txt")}
        mine = rate[[round(float(ti), 6) in times for ti in t]]
        return TurnRate(median=float(np.nanmedian(mine)), p90=float(np.nanpercentile(mine, 90)))

    return TurnSplit(
        landmarks=len(smap),
        frontend=frontend,
        isam2=fused["isam2"],
        ekf=fused["ekf"],
        map_turn_deg_s=turn_rate(mapping),
        localized_turn_deg_s=turn_rate(localize),
    )


def _color_coverage(sequence: Path, results: Path) -> float:
    """The share of the sequence's colour frames from the first output pose on that have a
    pose in trajectory.txt (those whose depth went to a neighbour in the pairing: the
    prediction)."""
    seq = open_sequence(sequence)  # its frame times: capture times, as trajectory.txt's
    t_color = np.concatenate([seq.timestamps, seq.unpaired_timestamps])
    posed = np.array([float(ln.split()[0]) for ln in _data_lines(results / "trajectory.txt")])
    if not len(posed):
        return 0.0
    after = t_color[t_color >= posed.min() - 1e-6]
    return float(np.isin(np.round(after, 6), np.round(posed, 6)).mean())


def _rotation_nees(sequence: Path, results: Path) -> float | None:
    """The mean rotation NEES of a fused run's estimates.txt over the frames with ground truth
    and a covariance (None: none)."""
    estimates = read_estimates(results / "estimates.txt")
    truth, ok = read_tum_trajectory(sequence / "groundtruth.txt").interpolate(estimates.t, 0.05)
    ok &= np.all(np.isfinite(estimates.covariance), axis=(1, 2))
    if not ok.any():
        return None
    return float(np.mean(rotation_nees(estimates.poses[ok], estimates.covariance[ok], truth[ok])))


def _wrong_of_fixes(fe: FrontendFigures) -> float | None:
    """Wrong fixes as a share of the fixes (the front-end's figure is of all frames)."""
    if fe.wrong is None or not fe.localized:
        return None
    return fe.wrong / fe.localized


def turn_splits(shared_data: Path, work: Path, parts: Parts) -> TurnSplits | Skipped:
    """fr1/rpy's fastest-turning 40 % localized against a map of the rest, and its slowest 40 %
    against a map of the fastest 60 %."""
    src = shared_data / RPY
    if not (src / "groundtruth.txt").is_file():
        return Skipped(skipped=f"{src} not found")
    with parts.part("fr1/rpy, fastest turns"):
        fast = turn_split(src, work, fastest=True)
    with parts.part("fr1/rpy, slowest turns"):
        slow = turn_split(src, work, fastest=False)
    return TurnSplits(fast=fast, slow=slow, fraction=TURN_FRACTION, targets=TURN_TARGETS)


def cabinet(shared_data: Path, work: Path) -> Cabinet | Skipped:
    """fr3/cabinet's keyframes: a map from the even ones, the odd ones localized on it."""
    src = shared_data / CABINET
    if not (src / "rgb.txt").is_file():
        return Skipped(skipped=f"{src} not found")
    even, odd = split_keyframes(src, work / "cabinet")
    cfg = load_config(None, ["mapping.min_observations=3", "output.record=false"])
    smap = map_sequence(even, work / "cabinet.npz", cfg, progress=False)
    summary = run_semantic(odd, work / "cabinet.npz", cfg, work / "cabinet_results", progress=False)
    return Cabinet(
        landmarks=smap.classes.tolist(),
        frames=summary.frames,
        localized=summary.localized,
        not_localized_reasons=summary.metrics.not_localized_reasons,
        note="the slice shows one object per frame; the method needs three",
    )


def rpy_split(shared_data: Path, work: Path, repeats: int = REPEATS) -> RpySplit | Skipped:
    """Map fr1/rpy's first 60 % with ground-truth poses, localize the rest: the front-end on
    its own, then fused by iSAM2 and by the EKF, FastestDet run on every frame, each with the
    default config (its recording on: the size per 10 minutes is reported). Each runs
    ``repeats`` times in turn: errors from the first (the runs are deterministic), frame
    rates the median of all."""
    src = shared_data / RPY
    if not (src / "rgb.txt").is_file():
        return Skipped(skipped=f"{src} not found")
    mapping, localize = split_sequence(src, work / "rpy", MAP_FRACTION, "freiburg1_rpy")
    smap = map_sequence(
        mapping, work / "rpy.npz", load_config(None, ["output.record=false"]), progress=False
    )
    results = work / "rpy_results"
    # as a user runs them: the default config, the recording on
    modes = {
        name: (load_config(None, [f"fusion.estimator={name}"]), "fused")
        for name in ("isam2", "ekf")
    }
    modes = {"frontend": (load_config(), "semantic")} | modes
    runs: dict[str, list[RunMetrics]] = {name: [] for name in modes}
    recorded: dict[str, list[int]] = {name: [] for name in modes}
    for _ in range(repeats):  # interleaved, so a slow spell of the machine hits all alike
        for name, (run_cfg, mode) in modes.items():
            summary = run_sequence(localize, work / "rpy.npz", run_cfg, mode, results, False)
            runs[name].append(summary.metrics)
            recorded[name].append((summary.folder / "run.rrd").stat().st_size)
    t = [float(line.split()[0]) for line in _data_lines(localize / "rgb.txt")]
    per_10_min = 600.0 / (t[-1] - t[0]) / 1e6
    return RpySplit(
        mapping_frames=len(_data_lines(mapping / "rgb.txt")),
        landmarks=len(smap),
        landmark_classes=sorted({str(c) for c in smap.classes}),
        residual_model=[smap.residual_scale, smap.residual_floor, smap.residual_shared],
        frontend=FrontendFigures.of(runs["frontend"]),
        isam2=FusedFigures.of(runs["isam2"]),
        ekf=FusedFigures.of(runs["ekf"]),
        recording_mb_per_10_min={
            name: per_10_min * float(np.median(sizes)) for name, sizes in recorded.items()
        },
        targets=TARGETS,
    )


def real_section(
    shared_data: Path | None, work: Path, quick: bool = False, progress: bool = False
) -> RealSection:
    """fr1/rpy's split, its turn splits and fr3/cabinet. ``progress``: a bar over the four
    parts, on a terminal."""
    if shared_data is None or not shared_data.is_dir():
        return RealSection(skipped="no ../shared/data beside the repository")
    with Parts("real", 4, progress) as parts:
        with parts.part("fr1/rpy, mapped 60 %, localized 40 %"):
            rpy = rpy_split(shared_data, work, 1 if quick else REPEATS)
        turns = turn_splits(shared_data, work, parts)
        with parts.part("fr3/cabinet"):
            cabinet_figures = cabinet(shared_data, work)
    return RealSection(rpy=rpy, turns=turns, cabinet=cabinet_figures)

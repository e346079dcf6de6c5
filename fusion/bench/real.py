"""Real data: TUM fr1/rpy (a handheld Kinect turning over an office desk) mapped from its first
60 % with ground-truth poses and localized over the rest, front-end and both estimators side by
side, FastestDet run on every frame; and the TUM fr3/cabinet keyframes (map from the even
ones, localize the odd ones). Skipped with a note when ../shared is absent."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fusion.bench.progress import Parts
from fusion.config import load_config
from fusion.pipeline.localize import run_semantic, run_sequence
from fusion.pipeline.mapping import map_sequence
from fusion.pipeline.metrics import RunMetrics
from semantic.geometry import rotation_angle
from semantic.io import read_tum_trajectory
from semantic.io.textfile import read_table

CABINET = "tum_fr3_cabinet_kf"
RPY = "tum_fr1_rpy_first_half"
MAP_FRACTION = 0.6
# Text files cut at the split, and how far each side reaches across it (s): ground truth is
# interpolated to frame times, and a first frame takes the sensor samples up to it.
SPLIT_FILES = {"rgb.txt": 0.0, "depth.txt": 0.0, "groundtruth.txt": 0.1, "accelerometer.txt": 0.1}
# The targets on this split (frames, metres, degrees, frames per second).
TARGETS = {
    "frontend_localized_min": 0.75,
    "frontend_wrong_max": 0.01,
    "frontend_median_m_max": 0.03,
    "frontend_median_deg_max": 2.0,
    "fused_ate_m_max": 0.05,
    "fused_rotation_deg_max": 2.0,
    "frames_per_second_min": 30.0,
    "recording_mb_per_10_min_max": 1000.0,
}
# The fast-turn splits: localize the fastest-turning TURN_FRACTION of the colour frames against a
# map of the rest, and the slowest TURN_FRACTION against a map of the rest (the fastest). What
# the fast-motion issue asks of them (metres, degrees, fractions of fixes).
TURN_FRACTION = 0.4
TURN_TARGETS = {
    "fast_fused_rotation_deg_max": 2.0,
    "fast_fused_ate_m_max": 0.03,
    "slow_frontend_wrong_max": 0.01,
    "slow_fused_rotation_deg_max": 2.0,
    "slow_fused_ate_m_max": 0.03,
}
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


def turn_split(src: Path, work: Path, fastest: bool) -> dict:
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
    out: dict = {"landmarks": len(smap)}
    for name, mode, estimator in (
        ("frontend", "semantic", "isam2"),
        ("isam2", "fused", "isam2"),
        ("ekf", "fused", "ekf"),
    ):
        run_cfg = load_config(None, ["output.record=false", f"fusion.estimator={estimator}"])
        summary = run_sequence(localize, work / f"turns_{kind}.npz", run_cfg, mode, results, False)
        figures = _frontend_figures if mode == "semantic" else _fused_figures
        out[name] = figures([summary.metrics])
        if mode == "fused":
            out[name]["color_frames_with_pose"] = _color_coverage(localize, summary.folder)
    out["frontend"]["wrong_of_fixes"] = _wrong_of_fixes(out["frontend"])
    t, rate = turn_rates(src)
    for side, folder in (("map", mapping), ("localized", localize)):
        times = {round(float(ln.split()[0]), 6) for ln in _data_lines(folder / "rgb.txt")}
        mine = rate[[round(float(ti), 6) in times for ti in t]]
        out[f"{side}_turn_deg_s"] = {
            "median": float(np.nanmedian(mine)),
            "p90": float(np.nanpercentile(mine, 90)),
        }
    return out


def _color_coverage(sequence: Path, results: Path) -> float:
    """The share of the sequence's colour frames from the first output pose on that have a
    pose in trajectory.txt (those whose depth went to a neighbour in the pairing: the
    prediction)."""
    t_color = np.array([float(ln.split()[0]) for ln in _data_lines(sequence / "rgb.txt")])
    posed = np.array([float(ln.split()[0]) for ln in _data_lines(results / "trajectory.txt")])
    if not len(posed):
        return 0.0
    after = t_color[t_color >= posed.min() - 1e-6]
    return float(np.isin(np.round(after, 6), np.round(posed, 6)).mean())


def _wrong_of_fixes(fe: dict) -> float | None:
    """Wrong fixes as a share of the fixes (the front-end's figure is of all frames)."""
    if fe["wrong"] is None or not fe["localized"]:
        return None
    return fe["wrong"] / fe["localized"]


def turn_splits(shared_data: Path, work: Path, parts: Parts) -> dict:
    """fr1/rpy's fastest-turning 40 % localized against a map of the rest, and its slowest 40 %
    against a map of the fastest 60 %."""
    src = shared_data / RPY
    if not (src / "groundtruth.txt").is_file():
        return {"skipped": f"{src} not found"}
    with parts.part("fr1/rpy, fastest turns"):
        fast = turn_split(src, work, fastest=True)
    with parts.part("fr1/rpy, slowest turns"):
        slow = turn_split(src, work, fastest=False)
    return {"fast": fast, "slow": slow, "fraction": TURN_FRACTION, "targets": TURN_TARGETS}


def turn_targets_met(turns: dict) -> dict[str, bool]:
    t, fast, slow = turns["targets"], turns["fast"], turns["slow"]

    def fused_ok(split: dict, kind: str) -> bool:
        f = split["isam2"]
        return (
            f["rotation_deg"] <= t[f"{kind}_fused_rotation_deg_max"]
            and f["ate_m"] <= t[f"{kind}_fused_ate_m_max"]
        )

    wrong = slow["frontend"]["wrong_of_fixes"]
    return {
        "fast turns localized: iSAM2 rotation and position": fused_ok(fast, "fast"),
        "map of fast views: front-end wrong fixes": wrong is not None
        and wrong <= t["slow_frontend_wrong_max"],
        "map of fast views: iSAM2 rotation and position": fused_ok(slow, "slow"),
        "a pose for every paired frame after initialisation": all(
            split[e]["estimate_after_init"] for split in (fast, slow) for e in ("isam2", "ekf")
        ),
    } | (
        {
            "a pose for every colour frame after initialisation": all(
                split[e]["color_frames_with_pose"] >= 1.0
                for split in (fast, slow)
                for e in ("isam2", "ekf")
            )
        }
        if "color_frames_with_pose" in fast["isam2"]  # results before it have none
        else {}
    )


def cabinet(shared_data: Path, work: Path) -> dict:
    src = shared_data / CABINET
    if not (src / "rgb.txt").is_file():
        return {"skipped": f"{src} not found"}
    even, odd = split_keyframes(src, work / "cabinet")
    cfg = load_config(None, ["mapping.min_observations=3", "output.record=false"])
    smap = map_sequence(even, work / "cabinet.npz", cfg, progress=False)
    summary = run_semantic(odd, work / "cabinet.npz", cfg, work / "cabinet_results", progress=False)
    return {
        "landmarks": smap.classes.tolist(),
        "frames": summary.frames,
        "localized": summary.localized,
        "not_localized_reasons": summary.metrics.not_localized_reasons,
        "note": "the slice shows one object per frame; the method needs three",
    }


def _frame_rates(runs: list[RunMetrics]) -> dict:
    """The median all-in frame rate over repeated runs, and each run's."""
    loops = [m.frame_loop for m in runs if m.frame_loop is not None]
    rates = [loop.frames_per_second for loop in loops if loop.frames_per_second is not None]
    return {
        "frames_per_second": float(np.median(rates)) if rates else None,
        "frames_per_second_runs": rates,
    }


def _frontend_figures(runs: list[RunMetrics]) -> dict:
    metrics = runs[0]
    sem = metrics.semantic
    return {
        "frames": metrics.frames,
        "localized": sem.localized_fraction if sem is not None else 0.0,
        "wrong": sem.wrong_fix_fraction_of_frames if sem is not None else None,
        "median_m": sem.position_median_m if sem is not None else None,
        "median_deg": sem.rotation_median_deg if sem is not None else None,
        "rmse_m": sem.position_rmse_m if sem is not None else None,
        "rmse_deg": sem.rotation_rmse_deg if sem is not None else None,
        "not_localized_reasons": metrics.not_localized_reasons,
        "stages_ms": {k: v.median for k, v in metrics.timing_ms.items()},
    } | _frame_rates(runs)


def _fused_figures(runs: list[RunMetrics]) -> dict:
    metrics = runs[0]
    fused = metrics.fused
    assert fused is not None  # a fused run's
    ate = metrics.evaluation.ate if metrics.evaluation is not None else None
    after_init = fused.frames - fused.status.get("not_initialised", 0)
    out = {
        "coverage": (fused.frames_with_estimate or 0) / max(fused.frames, 1),
        "estimate_after_init": fused.frames_with_estimate == after_init,
        "ate_m": ate.position_m.rmse if ate is not None else None,
        "median_m": ate.position_m.median if ate is not None else None,
        "rotation_deg": ate.rotation_deg.rmse if ate is not None else None,
        "rotation_median_deg": ate.rotation_deg.median if ate is not None else None,
        "status": fused.status,
        "fixes_rejected": fused.fixes_rejected,
        "update_ms": fused.update_ms.median if fused.update_ms is not None else None,
    } | _frame_rates(runs)
    smoothed = metrics.smoothed_evaluation.ate if metrics.smoothed_evaluation else None
    if smoothed is not None:
        out["smoothed_ate_m"] = smoothed.position_m.rmse
        out["smoothed_median_m"] = smoothed.position_m.median
        out["smoothed_rotation_deg"] = smoothed.rotation_deg.rmse
    return out


def rpy_split(shared_data: Path, work: Path, repeats: int = REPEATS) -> dict:
    """Map fr1/rpy's first 60 % with ground-truth poses, localize the rest: the front-end on
    its own, then fused by iSAM2 and by the EKF, FastestDet run on every frame, each with the
    default config (its recording on: the size per 10 minutes is reported). Each runs
    ``repeats`` times in turn: errors from the first (the runs are deterministic), frame
    rates the median of all."""
    src = shared_data / RPY
    if not (src / "rgb.txt").is_file():
        return {"skipped": f"{src} not found"}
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
    return {
        "mapping_frames": int(len(_data_lines(mapping / "rgb.txt"))),
        "landmarks": len(smap),
        "landmark_classes": sorted({str(c) for c in smap.classes}),
        "residual_model": [smap.residual_scale, smap.residual_floor, smap.residual_shared],
        "frontend": _frontend_figures(runs["frontend"]),
        "isam2": _fused_figures(runs["isam2"]),
        "ekf": _fused_figures(runs["ekf"]),
        "recording_mb_per_10_min": {
            name: per_10_min * float(np.median(sizes)) for name, sizes in recorded.items()
        },
        "targets": TARGETS,
    }


def targets_met(rpy: dict) -> dict[str, bool]:
    """Each target of the split, met or not."""
    fe, isam2, ekf = rpy["frontend"], rpy["isam2"], rpy["ekf"]
    t = rpy["targets"]
    rate = min(r["frames_per_second"] for r in (fe, isam2, ekf))
    return {
        "front-end localized": fe["localized"] >= t["frontend_localized_min"],
        "front-end wrong fixes": fe["wrong"] <= t["frontend_wrong_max"],
        "front-end median": fe["median_m"] <= t["frontend_median_m_max"]
        and fe["median_deg"] <= t["frontend_median_deg_max"],
        "iSAM2 estimate every frame after initialisation": isam2["estimate_after_init"],
        "iSAM2 ATE and rotation": isam2["ate_m"] <= t["fused_ate_m_max"]
        and isam2["rotation_deg"] <= t["fused_rotation_deg_max"],
        "iSAM2 better than the front-end (RMSE and median)": isam2["ate_m"] < fe["rmse_m"]
        and isam2["median_m"] < fe["median_m"],
        "iSAM2 better than the EKF": isam2["ate_m"] < ekf["ate_m"],
        "all-in frame rate (default run, recording on)": rate >= t["frames_per_second_min"],
        "recording under 1 GB per 10 minutes": max(
            rpy.get("recording_mb_per_10_min", {"-": float("inf")}).values()
        )
        <= t.get("recording_mb_per_10_min_max", 1000.0),
    }


def real_section(
    shared_data: Path | None, work: Path, quick: bool = False, progress: bool = False
) -> dict:
    """fr1/rpy's split, its turn splits and fr3/cabinet. ``progress``: a bar over the four
    parts, on a terminal."""
    if shared_data is None or not shared_data.is_dir():
        return {"skipped": "no ../shared/data beside the repository"}
    with Parts("real", 4, progress) as parts:
        with parts.part("fr1/rpy, mapped 60 %, localized 40 %"):
            rpy = rpy_split(shared_data, work, 1 if quick else REPEATS)
        turns = turn_splits(shared_data, work, parts)
        with parts.part("fr3/cabinet"):
            cabinet_figures = cabinet(shared_data, work)
    return {"rpy": rpy, "turns": turns, "cabinet": cabinet_figures}

"""Maps without ground truth: mapping runs whose poses semfuse estimates from their own sensors
(``semfuse map --poses estimate``), beside Open3D's RGB-D odometry and pose graph on the same
runs, and flights localized against those maps beside the same flights against the maps built
at ground-truth poses. Every trajectory is judged after one rigid alignment of the whole run
onto the ground truth, by positions and rotations together (a map made without ground truth
has its own frame; fr1/rpy hardly translates, so positions alone leave the fit ill posed)."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from fusion.bench.anchors import open3d_mapping
from fusion.bench.data import MAPPING_FPS, MAPPING_SECONDS, flight, world_map
from fusion.bench.progress import Parts
from fusion.bench.real import MAP_FRACTION, RPY, split_sequence
from fusion.bench.record import Record, Skipped
from fusion.bench.scores import RunScores
from fusion.config import load_config
from fusion.estimator.base import Status
from fusion.evaluation import align_poses, pose_errors
from fusion.pipeline.localize import run_sequence
from fusion.pipeline.mapping import build_map
from fusion.pipeline.results import read_estimates
from semantic.io import Trajectory, read_tum_trajectory

WORLDS = ("office", "living_room", "sparse_lab")
FLIGHT_SEED, FLIGHT_S, QUICK_FLIGHT_S = 2, 30.0, 10.0


class MappingTargets(Record):
    """The targets: errors in m and deg, ratios to the error of the same flight on the map
    built at ground-truth poses."""

    real_mapping_m: float
    real_mapping_deg: float
    real_fused_m: float
    real_fused_deg: float
    real_fused_ratio: float
    sim_mapping_m: float
    sim_fused_ratio: float
    frames_per_second_min: float


TARGETS = MappingTargets(
    real_mapping_m=0.015,
    real_mapping_deg=1.0,
    real_fused_m=0.03,
    real_fused_deg=2.0,
    real_fused_ratio=1.2,  # at most this times the error with the ground-truth map
    sim_mapping_m=0.01,
    sim_fused_ratio=1.5,
    frames_per_second_min=15.0,
)


class Closures(Record):
    """Loop closures of one kind the mapping graph tried, accepted and rejected."""

    accepted: int
    rejected: int


class LoopClosures(Record):
    """Loop closures by ICP against keyframes and by objects seen again."""

    icp: Closures
    objects: Closures


class MappedRun(Record):
    """A run mapped at estimated poses: its frames, semfuse's mapping rate end to end
    (frames/s), the trajectory's error after one rigid alignment (semfuse's, and Open3D's
    when measured), and the graph's keyframes, closures, segments and landmarks."""

    frames: int
    frames_per_second: float
    semfuse: RunScores
    keyframes: int
    closures: LoopClosures
    segments: int
    landmarks: int
    open3d_odometry: RunScores | None = None
    open3d_pose_graph: RunScores | None = None


class MappingRun(MappedRun):
    """A mapped run and one flight localized against its estimated map and against the map
    built at ground-truth poses (errors after one rigid alignment)."""

    fused_estimated_map: RunScores
    fused_groundtruth_map: RunScores


class SimulatedMappingRun(MappingRun):
    """A simulated world's mapping run, of ``mapping_s`` seconds at ``mapping_fps`` Hz."""

    mapping_s: float
    mapping_fps: float


def aligned_error(trajectory: Trajectory, truth: Trajectory) -> RunScores:
    """RMSE of position (m) and rotation (deg) after one rigid alignment by both."""
    T_true, ok = truth.interpolate(trajectory.t, 0.05)
    if ok.sum() < 3:
        return RunScores()
    A = align_poses(trajectory.poses[ok], T_true[ok])
    pos, rot = pose_errors(A @ trajectory.poses[ok], T_true[ok])
    return RunScores.of_errors(pos, rot)


def map_without_truth(mapping: Path, out: Path, anchors: bool = True) -> MappedRun:
    """The run mapped at estimated poses (saved to ``out``), timed, its trajectory's error,
    and Open3D's on the same run."""
    cfg = load_config(None, ["output.record=false"])
    sequence = cfg.reader.open(mapping)
    started = time.perf_counter()
    built = build_map(sequence, cfg, progress=False, estimate=True)
    seconds = time.perf_counter() - started
    built.map.save(out)
    truth = sequence.groundtruth
    assert truth is not None  # the bench's runs have it, to judge by
    poses = built.map.info["poses"]
    record = MappedRun(
        frames=len(sequence),
        frames_per_second=len(sequence) / seconds,
        semfuse=aligned_error(built.trajectory, truth),
        keyframes=poses["keyframes"],
        closures=poses["closures"],
        segments=poses["segments"],
        landmarks=len(built.map),
    )
    if anchors:
        odometry, pose_graph = open3d_mapping(sequence)
        record.open3d_odometry = aligned_error(odometry, truth)
        record.open3d_pose_graph = aligned_error(pose_graph, truth)
    return record


def localized(flight_folder: Path, map_path: Path, results: Path) -> RunScores:
    """A live iSAM2 run of the flight against the map: its error after one rigid alignment,
    and the share of its frames with an estimate (colour frames without depth, which get a
    predicted pose too, not counted)."""
    cfg = load_config(None, ["output.record=false"])
    summary = run_sequence(flight_folder, map_path, cfg, "fused", results, progress=False)
    track = read_estimates(summary.folder / "estimates.txt")
    truth = read_tum_trajectory(flight_folder / "groundtruth.txt")
    scores = aligned_error(Trajectory(track.t, track.poses), truth)
    scores.with_estimate = int(np.sum(track.status != Status.PREDICTED)) / max(summary.frames, 1)
    return scores


def simulated(
    work: Path, worlds: tuple[str, ...], quick: bool, parts: Parts
) -> dict[str, SimulatedMappingRun]:
    out = {}
    for world in worlds:
        with parts.part(f"{world}, mapped without ground truth"):
            data = world_map(work, world)  # the mapping run and its ground-truth map
            mapping = work / f"{world}_mapping"
            estimated = work / f"{world}_estimated.npz"
            mapped = map_without_truth(mapping, estimated, anchors=not quick)
        results = work / "mapping_results"
        with parts.part(f"{world}, flight on the estimated map"):
            seq = flight(work, world, FLIGHT_SEED, QUICK_FLIGHT_S if quick else FLIGHT_S)
            on_estimated = localized(seq, estimated, results)
        with parts.part(f"{world}, flight on the ground-truth map"):
            on_truth = localized(seq, data.map, results)
        out[world] = SimulatedMappingRun(
            **dict(mapped),
            fused_estimated_map=on_estimated,
            fused_groundtruth_map=on_truth,
            mapping_s=MAPPING_SECONDS[world],
            mapping_fps=MAPPING_FPS,
        )
    return out


def real(shared_data: Path | None, work: Path, quick: bool, parts: Parts) -> MappingRun | Skipped:
    """fr1/rpy's first 60 % mapped without ground truth, the rest localized against that map
    and against the one built at ground-truth poses (FastestDet on every frame)."""
    src = shared_data / RPY if shared_data is not None else None
    if src is None or not (src / "rgb.txt").is_file():
        return Skipped(skipped=f"{src} not found")
    mapping, localize = split_sequence(src, work / "rpy_slam", MAP_FRACTION, "freiburg1_rpy")
    estimated = work / "rpy_estimated.npz"
    with parts.part("fr1/rpy, mapped without ground truth"):
        mapped = map_without_truth(mapping, estimated, anchors=not quick)
    truth_map = work / "rpy_truth.npz"
    with parts.part("fr1/rpy, mapped at ground truth"):
        cfg = load_config(None, ["output.record=false"])
        built = build_map(cfg.reader.open(mapping), cfg, progress=False)
        built.map.save(truth_map)
    results = work / "rpy_slam_results"
    with parts.part("fr1/rpy, flight on the estimated map"):
        on_estimated = localized(localize, estimated, results)
    with parts.part("fr1/rpy, flight on the ground-truth map"):
        on_truth = localized(localize, truth_map, results)
    return MappingRun(
        **dict(mapped), fused_estimated_map=on_estimated, fused_groundtruth_map=on_truth
    )


class MappingSection(Record):
    """The simulated worlds (by name) and fr1/rpy mapped without ground truth and flown on
    those maps, and the targets."""

    targets: MappingTargets
    simulated: dict[str, SimulatedMappingRun]
    real: MappingRun | Skipped

    @property
    def targets_met(self) -> dict[str, bool]:
        """Each target measured, met or not."""
        t = self.targets
        out: dict[str, bool] = {}
        runs: list[MappingRun] = list(self.simulated.values())
        if isinstance(self.real, MappingRun):
            m, f, g = (
                self.real.semfuse,
                self.real.fused_estimated_map,
                self.real.fused_groundtruth_map,
            )
            out["fr1/rpy mapping ATE"] = (
                m.ate_m <= t.real_mapping_m and m.ate_deg <= t.real_mapping_deg
            )
            out["fr1/rpy fused ATE"] = f.ate_m <= t.real_fused_m and f.ate_deg <= t.real_fused_deg
            out["fr1/rpy fused within 1.2 x the ground-truth map's"] = (
                f.ate_m <= t.real_fused_ratio * g.ate_m
            )
            runs.append(self.real)
        sims = self.simulated.values()
        out["simulated mapping ATE"] = all(r.semfuse.ate_m <= t.sim_mapping_m for r in sims)
        out["simulated fused within 1.5 x the ground-truth map's"] = all(
            r.fused_estimated_map.ate_m <= t.sim_fused_ratio * r.fused_groundtruth_map.ate_m
            for r in sims
        )
        if all(r.open3d_pose_graph is not None for r in runs):
            out["beats Open3D's odometry and pose graph"] = all(
                r.semfuse.ate_m < min(r.open3d_odometry.ate_m, r.open3d_pose_graph.ate_m)
                for r in runs
            )
        out["mapping frame rate"] = all(
            r.frames_per_second >= t.frames_per_second_min for r in runs
        )
        return out


def mapping_section(
    work: Path, quick: bool, shared_data: Path | None, progress: bool = False
) -> MappingSection:
    """The simulated surveys and fr1/rpy mapped without ground truth, and flights on those
    maps. ``progress``: a bar over the section's parts (three per world, four for fr1/rpy),
    on a terminal."""
    worlds = WORLDS[:1] if quick else WORLDS
    with Parts("mapping", 3 * len(worlds) + 4, progress) as parts:
        return MappingSection(
            targets=TARGETS,
            simulated=simulated(work, worlds, quick, parts),
            real=real(shared_data, work, quick, parts),
        )

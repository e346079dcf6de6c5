"""Runs a simulation and writes it as a sequence folder (the only part of sim/ that does I/O)."""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import yaml
from tqdm import tqdm

from semantic.config import dump_yaml
from semantic.errors import ConfigError
from semantic.geometry import make_pose
from semantic.io.writer import EncodedFrame, FrameEncoder, SequenceWriter
from semantic.progress import bar_disabled
from semantic.sim.config import SimulationConfig
from semantic.sim.detections import simulate_detections
from semantic.sim.renderer import Renderer
from semantic.sim.sensors import (
    NoiseBank,
    camera_image,
    depth_image,
    imu_measurements,
    range_measurements,
)
from semantic.sim.trajectory import BodyTrajectory, flight_path, kidnap_about, mapping_path
from semantic.sim.world import World, load_world
from semantic.types import (
    Calibration,
    CameraIntrinsics,
    DepthNoise,
    Detection,
    ImuNoise,
    RangefinderSpec,
)

TrajectoryKind = Literal["mapping", "flight"]

# Independent random streams, so changing one sensor's settings leaves the others' noise alone.
_STREAM_IMU, _STREAM_RANGE, _STREAM_IMAGE, _STREAM_DEPTH, _STREAM_DETECT = range(5)


# The path's splines need a few knots (0.1 s has too few); a day is longer than any flight.
MIN_DURATION_S, MAX_DURATION_S = 0.5, 86_400.0


@dataclass(frozen=True)
class SimulationSummary:
    folder: Path
    frames: int
    duration: float  # s of simulated time
    elapsed: float  # s of wall time
    imu_samples: int
    range_samples: int

    @property
    def frames_per_second(self) -> float:
        return self.frames / self.elapsed if self.elapsed > 0 else float("inf")


def calibration_for(cfg: SimulationConfig) -> Calibration:
    """The simulated rig: forward camera pitched down, downward rangefinder, body-frame IMU."""
    c = cfg.camera
    camera = CameraIntrinsics(
        c.width,
        c.height,
        c.fx,
        c.fy,
        (c.width - 1) / 2.0,
        (c.height - 1) / 2.0,
        depth_scale=cfg.depth.depth_scale,
    )
    p = np.deg2rad(c.pitch_deg)
    # Optical axes in the body (x forward, y left, z up): z forward and pitched down.
    z_cam = np.array([np.cos(p), 0.0, -np.sin(p)])
    x_cam = np.array([0.0, -1.0, 0.0])
    R_body_camera = np.stack([x_cam, np.cross(z_cam, x_cam), z_cam], axis=1)
    rf = cfg.rangefinder
    R_body_rf = np.diag([1.0, -1.0, -1.0])  # +z of the sensor points down
    imu = cfg.imu
    return Calibration(
        camera=camera,
        T_body_camera=make_pose(R_body_camera, np.array(c.offset)),
        rangefinder=RangefinderSpec(
            make_pose(R_body_rf, np.array(rf.offset)), rf.min_range, rf.max_range
        ),
        imu=ImuNoise(
            imu.rate_hz,
            imu.gyro_noise_density,
            imu.accel_noise_density,
            imu.gyro_random_walk,
            imu.accel_random_walk,
        ),
        gravity=cfg.gravity,
        depth_noise=DepthNoise(cfg.depth.sigma_base, cfg.depth.sigma_quadratic),
        depth_readout=cfg.depth.readout,
        color_latency=cfg.camera.latency,
        depth_latency=cfg.camera.latency,
    )


def build_trajectory(
    world: World, kind: TrajectoryKind, duration: float, cfg: SimulationConfig
) -> BodyTrajectory:
    area = world.spec.free_area
    if kind == "mapping":
        t, samples = mapping_path(area, duration)
    elif kind == "flight":
        tr = cfg.trajectory
        start = tr.aggressive_at if tr.aggressive_at is not None else 0.4 * duration
        fits = start + tr.aggressive_duration <= duration
        t, samples = flight_path(area, duration, start if fits else None, tr.aggressive_duration)
    else:
        raise ConfigError("--trajectory", "trajectory", f"unknown kind {kind!r}")
    kidnap = None
    if cfg.trajectory.kidnap_at is not None:
        if not 0 < cfg.trajectory.kidnap_at < duration:
            raise ConfigError("simulation", "trajectory.kidnap_at", "must lie inside the run")
        kidnap = kidnap_about(area, cfg.trajectory.kidnap_at, cfg.trajectory.kidnap_yaw_deg)
    return BodyTrajectory(t, samples, cfg.gravity, kidnap)


class FrameSimulator:
    """Renders and senses one frame at a time; noise comes from (seed, stream, frame), so a
    frame's data do not depend on which frames were made before it."""

    def __init__(self, world: World, cfg: SimulationConfig, seed: int, n_threads: int = 0) -> None:
        self.world = world
        self.cfg = cfg
        self.seed = seed
        self.calibration = calibration_for(cfg)
        self.renderer = Renderer(world, self.calibration.camera, n_threads=n_threads)
        n_pixels = cfg.camera.width * cfg.camera.height
        self.noise = NoiseBank(8 * n_pixels, seed)
        self.encoder = FrameEncoder(
            cfg.depth.depth_scale, cfg.camera.color_format, cfg.camera.jpeg_quality
        )

    def __call__(
        self, job: tuple[int, np.ndarray, np.ndarray | None]
    ) -> tuple[EncodedFrame, list[Detection]]:
        """Frame ``index`` seen from T_world_camera (4, 4); its depth image from the second
        pose (4, 4) when given (streams not synchronised) or from one per row (H, 4, 4: a
        rolling shutter), else from the same view."""
        index, T_world_camera, T_depth = job

        def rng(stream: int) -> np.random.Generator:
            return np.random.default_rng([self.seed, stream, index])

        view = self.renderer.render(T_world_camera)
        depth_view = view if T_depth is None else self.renderer.render(T_depth)
        color = camera_image(view, self.cfg.camera, rng(_STREAM_IMAGE), self.noise)
        depth = depth_image(depth_view, self.cfg.depth, rng(_STREAM_DEPTH), self.noise)
        detections = simulate_detections(
            view.instance,
            self.world,
            T_world_camera,
            self.calibration.camera,
            self.cfg.detector,
            rng(_STREAM_DETECT),
        )
        return self.encoder.encode(color, depth), detections


def simulate(
    world_source: str | Path,
    folder: Path,
    kind: TrajectoryKind = "flight",
    duration: float = 20.0,
    seed: int = 0,
    cfg: SimulationConfig | None = None,
    progress: bool = True,
) -> SimulationSummary:
    """Simulate a run of ``duration`` seconds in a world and write it to ``folder``.

    The same arguments give byte-identical files. Frames stream to disk as they are made, so
    an interrupted run leaves a valid, shorter sequence.
    """
    cfg = cfg or SimulationConfig()
    if not np.isfinite(duration) or not MIN_DURATION_S <= duration <= MAX_DURATION_S:
        raise ConfigError(
            "--duration",
            "duration",
            f"must lie in [{MIN_DURATION_S:g}, {MAX_DURATION_S:g}] s (got {duration:g})",
        )
    if seed < 0:  # numpy's seed sequences take none
        raise ConfigError("--seed", "seed", f"must be 0 or more (got {seed})")
    world = load_world(world_source)
    folder = Path(folder)
    if folder.exists() and any(folder.iterdir()):
        raise ConfigError("-o", str(folder), "output folder exists and is not empty")
    started = time.perf_counter()
    traj = build_trajectory(world, kind, duration, cfg)
    calib = calibration_for(cfg)
    n_frames = int(np.floor(duration * cfg.camera.fps + 1e-9)) + 1
    t_frames = np.arange(n_frames) / cfg.camera.fps
    T_world_camera = traj.pose(t_frames) @ calib.T_body_camera  # the ground truth
    latency = cfg.camera.latency
    # images are captured ``latency`` before their stamps, none before the run starts
    T_captured = T_world_camera
    if latency:
        T_captured = traj.pose(np.clip(t_frames - latency, 0.0, duration)) @ calib.T_body_camera
    offset, readout = cfg.depth.time_offset, cfg.depth.readout
    t_depth = t_frames + offset  # stamps
    T_depth = None
    if offset or readout:
        # each row of a depth image at its own time (a rolling shutter: the stamp is the
        # middle row's); the first (or last) one no earlier (later) than the run
        rows = (np.arange(calib.camera.height) / calib.camera.height - 0.5) * readout
        t_rows = np.clip(t_depth[:, None] - latency + rows[None, :], 0.0, duration)
        T_rows = traj.pose(t_rows.ravel()) @ calib.T_body_camera
        T_depth = T_rows.reshape(n_frames, len(rows), 4, 4)
    t_imu = np.arange(int(np.floor(duration * cfg.imu.rate_hz + 1e-9)) + 1) / cfg.imu.rate_hz
    gyro, accel, _, _ = imu_measurements(
        traj, t_imu, cfg.imu, np.random.default_rng([seed, _STREAM_IMU])
    )
    n_range = int(np.floor(duration * cfg.rangefinder.rate_hz + 1e-9)) + 1
    frames = FrameSimulator(world, cfg, seed)
    t_range, ranges = range_measurements(
        traj,
        np.arange(n_range) / cfg.rangefinder.rate_hz,
        calib.rangefinder.T_body_rangefinder,
        cfg.rangefinder,
        frames.renderer.cast,
        np.random.default_rng([seed, _STREAM_RANGE]),
    )

    def stamp(t: np.ndarray) -> np.ndarray:  # whole microseconds, as written
        return np.round(cfg.start_time + t, 6)

    jobs = [(k, T, None if T_depth is None else T_depth[k]) for k, T in enumerate(T_captured)]
    encoder = FrameEncoder(cfg.depth.depth_scale, cfg.camera.color_format, cfg.camera.jpeg_quality)
    with SequenceWriter(folder, calib, encoder) as writer:  # claims the folder first
        _write_metadata(folder, world_source, kind, duration, seed, cfg)
        writer.ensure_lists(("rgb.txt", "depth.txt", "detections.txt", "groundtruth.txt"))
        i_imu = i_range = 0
        # Two frames in flight: ray casting, numpy and image encoding release the GIL, so one
        # frame's encoding overlaps the next one's rendering. Results come back in order.
        with ThreadPoolExecutor(max_workers=2) as pool:
            results = pool.map(frames, jobs)
            bar = tqdm(
                results,
                total=n_frames,
                desc=f"simulate {kind}",
                unit="frame",
                disable=bar_disabled(progress),
            )
            try:
                for (index, _, _), (images, detections) in zip(jobs, bar, strict=True):
                    t = t_frames[index]
                    j_imu = np.searchsorted(t_imu, t, side="right")
                    writer.add_imu(stamp(t_imu[i_imu:j_imu]), gyro[i_imu:j_imu], accel[i_imu:j_imu])
                    j_range = np.searchsorted(t_range, t, side="right")
                    writer.add_ranges(stamp(t_range[i_range:j_range]), ranges[i_range:j_range])
                    i_imu, i_range = j_imu, j_range
                    t_color = float(stamp(np.array(t)))
                    depth_at = float(stamp(np.array(t_depth[index]))) if offset else None
                    writer.add_encoded(t_color, images, detections, T_world_camera[index], depth_at)
            except BaseException:
                # Every frame was queued at once: an interrupt or error must not wait for
                # the ones behind it (on a loaded machine Ctrl-C took over a minute).
                pool.shutdown(wait=True, cancel_futures=True)
                raise
    return SimulationSummary(
        folder, n_frames, duration, time.perf_counter() - started, len(t_imu), len(t_range)
    )


def _write_metadata(
    folder: Path, world: str | Path, kind: str, duration: float, seed: int, cfg: SimulationConfig
) -> None:
    """``simulation.yaml``: what made this sequence, so evaluation can find the world."""
    meta = {"world": str(world), "trajectory": kind, "duration": duration, "seed": seed}
    settings = "".join(f"  {line}\n" for line in dump_yaml(cfg).splitlines())
    text = yaml.safe_dump(meta, sort_keys=False) + "simulation:\n" + settings
    (folder / "simulation.yaml").write_text(text, encoding="utf-8")

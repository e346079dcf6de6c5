"""Test switches, kept out of the product's configuration: wrappers of the estimator's input
that a harness (the bench, the tests) puts into a pipeline
(:class:`fusion.pipeline.pipeline.Pipeline`), each called with a frame's index and input and
returning what the estimator is given instead."""

from __future__ import annotations

from dataclasses import dataclass, replace

import gtsam
import numpy as np

from semantic.frontend.measurement import FrameInput, PoseFix


def known_start(
    t: float, T_world_camera: np.ndarray, sigma_pos: float = 0.02, sigma_rot_deg: float = 1.0
) -> PoseFix:
    """A start pose given from outside the front-end, as a fix with std devs ``sigma_pos``
    (m) and ``sigma_rot_deg`` (deg)."""
    sigmas = np.array([np.deg2rad(sigma_rot_deg)] * 3 + [sigma_pos] * 3)
    T = np.asarray(T_world_camera, dtype=float)
    return PoseFix(
        t, T, np.diag(sigmas**2), 0, 0, np.zeros((0, 2), int), T, None, None, source="start"
    )


class KnownStart:
    """The ground truth's first pose in place of that frame's fix (a surveyed take-off pad)."""

    def __init__(self, groundtruth_at_frames: tuple[np.ndarray, np.ndarray] | None) -> None:
        if groundtruth_at_frames is None or not groundtruth_at_frames[1].any():
            raise ValueError("a known start needs the sequence's ground truth")
        self.index = int(np.argmax(groundtruth_at_frames[1]))
        self.T_world_camera = groundtruth_at_frames[0][self.index]

    def __call__(self, index: int, fed: FrameInput) -> FrameInput:
        if index != self.index:
            return fed
        return replace(fed, fix=known_start(fed.timestamp, self.T_world_camera), start=True)


@dataclass(frozen=True)
class FalseFixes:
    """A share ``rate`` of the fixes replaced by false ones, moved by ``offset`` (m) and
    turned by ``angle`` (deg), each drawn uniformly from its range."""

    rate: float
    seed: int = 0
    offset: tuple[float, float] = (0.5, 3.0)
    angle: tuple[float, float] = (10.0, 90.0)

    def __post_init__(self) -> None:
        if not 0.0 <= self.rate <= 1.0:
            raise ValueError(f"a false-fix rate is a share, not {self.rate}")


class FalseFixInjector:
    """Replaces a share of fixes by the same pose moved by a random offset."""

    def __init__(self, cfg: FalseFixes) -> None:
        self.cfg = cfg
        self.rng = np.random.default_rng(cfg.seed)
        self.injected: list[float] = []  # the times of the fixes replaced

    def __call__(self, index: int, fed: FrameInput) -> FrameInput:
        if fed.fix is None or fed.start:
            return fed
        return replace(fed, fix=self.falsified(fed.fix))

    def falsified(self, fix: PoseFix) -> PoseFix:
        """``fix``, or (at the configured rate) a false one in its place."""
        if self.rng.random() >= self.cfg.rate:
            return fix
        axis, direction = self.rng.normal(size=3), self.rng.normal(size=3)
        xi = np.concatenate(
            [
                axis / np.linalg.norm(axis) * np.deg2rad(self.rng.uniform(*self.cfg.angle)),
                direction / np.linalg.norm(direction) * self.rng.uniform(*self.cfg.offset),
            ]
        )
        self.injected.append(fix.timestamp)
        false_pose = gtsam.Pose3(fix.T_world_camera).retract(xi).matrix()
        return replace(fix, T_world_camera=false_pose)

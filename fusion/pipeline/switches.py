"""Test switches: wrappers of the estimator's input that a harness puts into a pipeline
(:class:`fusion.pipeline.pipeline.Pipeline`), each called with a frame's index and input and
returning what the estimator is given instead."""

from __future__ import annotations

from dataclasses import replace

import gtsam
import numpy as np

from fusion.estimator.config import FalseFixes, InitConfig
from fusion.estimator.gating import known_start
from semantic.errors import ConfigError
from semantic.frontend.measurement import FrameInput, PoseFix


class KnownStart:
    """The ground truth's first pose in place of that frame's fix (a surveyed take-off pad)."""

    def __init__(
        self, init: InitConfig, groundtruth_at_frames: tuple[np.ndarray, np.ndarray] | None
    ) -> None:
        if groundtruth_at_frames is None or not groundtruth_at_frames[1].any():
            raise ConfigError(
                "config", "fusion.init.start_from_groundtruth", "the sequence has no ground truth"
            )
        self.init = init
        self.index = int(np.argmax(groundtruth_at_frames[1]))
        self.T_world_camera = groundtruth_at_frames[0][self.index]

    def __call__(self, index: int, fed: FrameInput) -> FrameInput:
        if index != self.index:
            return fed
        fix = known_start(fed.timestamp, self.T_world_camera, self.init)
        return replace(fed, fix=fix, start=True)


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

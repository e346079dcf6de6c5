"""Observers of the per-frame step: the rerun recording of a run (and its do-nothing stand-in).

The recorder itself (:mod:`fusion.recording`) takes arrays and core types only; this is where
a step becomes what it logs.
"""

from __future__ import annotations

from pathlib import Path
from types import TracebackType
from typing import Self

import numpy as np
import rerun as rr

from fusion.pipeline.step import FrameStep
from fusion.recording import RunRecorder
from semantic.io import Trajectory
from semantic.mapping.semantic_map import SemanticMap
from semantic.types import CameraIntrinsics


class Recording:
    """Records every step: the estimate with its status and uncertainty, the fix accepted or
    rejected, the camera image with its boxes (every ``image_every``-th frame, when the step
    has images) and the metric series."""

    def __init__(
        self,
        path: Path | None,
        name: str,
        camera: CameraIntrinsics,
        smap: SemanticMap | None,
        groundtruth: Trajectory | None,
        groundtruth_at_frames: tuple[np.ndarray, np.ndarray] | None,
        image_every: int = 10,
        camera_view: bool = True,
    ) -> None:
        self.recorder = RunRecorder(
            path, recording_name=name, image_every=image_every, camera_view=camera_view
        )
        self.camera = camera
        self.truth = groundtruth_at_frames
        if smap is not None:
            self.recorder.log_map(smap)
        if groundtruth is not None and len(groundtruth):
            self.recorder.log_groundtruth(groundtruth.t, groundtruth.poses)

    @property
    def stream(self) -> rr.RecordingStream:
        return self.recorder.stream

    def on_step(self, step: FrameStep) -> None:
        rec, t, result, estimate = self.recorder, step.timestamp, step.result, step.estimate
        T = None
        if estimate is not None and estimate.T_world_camera is not None:
            T = estimate.T_world_camera
            rec.log_estimate(t, T, estimate.status.value, estimate.covariance)
        if result.localized:
            rec.log_semantic(t, result.T_world_camera, step.accepted)
            T = T if T is not None else result.T_world_camera
        if step.frame is not None:
            rec.log_frame(t, step.frame.color, step.output.detections, self.camera, T)
        values: dict[str, float | None] = {
            "inliers": float(result.n_inliers) if result.localized else None,
            "update_ms": 1e3 * estimate.update_seconds if estimate is not None else None,
            "innovation": estimate.innovation if estimate is not None else None,
            "frontend_ms": 1e3 * sum(result.timings.values()),
        }
        if T is not None and self.truth is not None and self.truth[1][step.index]:
            truth = self.truth[0][step.index]
            values["position_error_m"] = float(np.linalg.norm(T[:3, 3] - truth[:3, 3]))
        rec.log_scalars(t, values)

    def close(self) -> None:
        self.recorder.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


class NoRecording:
    """The stand-in when recording is off: takes every step, does nothing."""

    def on_step(self, step: FrameStep) -> None:
        pass

    def close(self) -> None:
        pass

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        pass

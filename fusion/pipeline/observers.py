"""Observers of the per-frame step: the rerun recording of a run (and its do-nothing stand-in).

The recorder itself (:mod:`fusion.recording`) takes arrays and core types only; this is where
a step becomes what it logs.
"""

from __future__ import annotations

import queue
import threading
from contextlib import AbstractContextManager
from pathlib import Path

import numpy as np
import rerun as rr

from fusion.pipeline.frame_step import FrameStep
from fusion.recording import RunRecorder, Viewer
from semantic.io import Trajectory
from semantic.mapping.semantic_map import SemanticMap
from semantic.types import CameraIntrinsics

QUEUE_FRAMES = 16  # steps waiting for the writer (each holds its frame's images, ~2 MB)


def status_text(step: FrameStep) -> str:
    """What the frame came to, in words: the estimate's status, the fix and its fate, or why
    there is none."""
    result, estimate = step.result, step.estimate
    lines = [f"**frame {step.index}** at {step.timestamp:.3f} s"]
    if estimate is not None:
        event = f" ({estimate.event})" if estimate.event else ""
        lines.append(f"- estimate: {estimate.status.value}{event}")
    if result.localized:
        fate = "accepted" if step.accepted else "rejected by the estimator"
        lines.append(f"- fix: {result.n_inliers} inliers of {result.n_objects} objects, {fate}")
    else:
        lines.append(f"- no fix: {result.reason}")
    if step.output.residual_factor != 1.0:
        lines.append(f"- ICP residual model scaled x{step.output.residual_factor:.2f} online")
    return "\n".join(lines)


class Recording(AbstractContextManager["Recording"]):
    """Records every step: the camera pose, the estimate with its status and uncertainty, the
    status in words, the fix accepted or rejected, and, when the step has images, the colour
    and depth images with the boxes (every ``image_every``-th frame), the lifted objects and
    their matches to the map (as the localizer lifted them), and the metric series."""

    def __init__(
        self,
        path: Path | None,
        name: str,
        camera: CameraIntrinsics,
        smap: SemanticMap | None,
        groundtruth: Trajectory | None,
        groundtruth_at_frames: tuple[np.ndarray, np.ndarray] | None,
        image_every: int = 1,
        camera_view: bool = True,
        viewer: Viewer | None = None,
        image_mb_per_min: float = 0.0,
    ) -> None:
        self.recorder = RunRecorder(
            path,
            recording_name=name,
            image_every=image_every,
            camera_view=camera_view,
            viewer=viewer,
            image_mb_per_min=image_mb_per_min,
        )
        self.camera = camera
        self.truth = groundtruth_at_frames
        if smap is not None:
            self.recorder.log_map(smap)
        if groundtruth is not None and len(groundtruth):
            self.recorder.log_groundtruth(groundtruth.t, groundtruth.poses)

        # Encoding and logging run on a thread of their own, off the per-frame path (the
        # image encoders and rerun's batcher let the GIL go); a full queue holds the run back
        # rather than dropping frames or growing without bound.
        self._queue: queue.Queue[FrameStep | None] = queue.Queue(maxsize=QUEUE_FRAMES)
        self._failure: BaseException | None = None
        self._writer = threading.Thread(target=self._write, name="recording", daemon=True)
        self._writer.start()

    @property
    def stream(self) -> rr.RecordingStream:
        return self.recorder.stream

    def on_step(self, step: FrameStep) -> None:
        """Queue the step for the writer thread; its failure is raised here, at the next."""
        self._raise_failure()
        self._queue.put(step)

    def _write(self) -> None:
        while (step := self._queue.get()) is not None:
            if self._failure is not None:
                continue  # drain: the run stops at its next step
            try:
                self._record(step)
            except BaseException as exc:  # the run's thread raises it
                self._failure = exc

    def _raise_failure(self) -> None:
        if self._failure is not None:
            failure, self._failure = self._failure, None
            raise failure

    def _record(self, step: FrameStep) -> None:
        rec, result, estimate = self.recorder, step.result, step.estimate
        T = step.pose
        if T is None and result.localized:  # not yet initialised: the fix places the camera
            T = result.T_world_camera
        rec.begin_frame(step.index, step.timestamp, T)
        if estimate is not None and estimate.T_world_camera is not None:
            rec.log_estimate(estimate.T_world_camera, estimate.status.value, estimate.covariance)
        rec.log_status(status_text(step))
        if result.localized:
            rec.log_semantic(result.T_world_camera, step.accepted)
        if step.frame is not None:
            rec.log_frame(step.frame.color, step.frame.depth, step.output.detections, self.camera)
        objects = step.output.objects
        if objects is not None:  # as the localizer lifted them
            matches = result.correspondences if result.localized else np.zeros((0, 2))
            classes = list(objects.classes)
            rec.log_objects(objects.positions, objects.covariances, classes, matches, step.accepted)
        values: dict[str, float | None] = {
            "inliers": float(result.n_inliers) if result.localized else None,
            "update_ms": 1e3 * estimate.update_seconds if estimate is not None else None,
            "innovation": estimate.innovation if estimate is not None else None,
            "frontend_ms": 1e3 * sum(result.timings.values()),
        }
        if T is not None and self.truth is not None and self.truth[1][step.index]:
            truth = self.truth[0][step.index]
            values["position_error_m"] = float(np.linalg.norm(T[:3, 3] - truth[:3, 3]))
        rec.log_scalars(values)
        rec.end_frame()

    def close(self) -> None:
        """Write what is queued, then close the recorder (idempotent); a step the writer
        could not record is raised here."""
        if self._writer.is_alive():
            self._queue.put(None)
            self._writer.join()
        try:
            self._raise_failure()
        finally:
            self.recorder.close()

    def __exit__(self, *exc_info: object) -> None:
        self.close()


class NoRecording(AbstractContextManager["NoRecording"]):
    """The stand-in when recording is off: takes every step, does nothing."""

    def on_step(self, step: FrameStep) -> None:
        pass

    def close(self) -> None:
        pass

    def __exit__(self, *exc_info: object) -> None:
        pass

"""Rerun recording of a run: map, trajectories, camera, detections and metrics in one ``.rrd``.

Each :class:`RunRecorder` owns an explicit ``rr.RecordingStream`` writing to its own file (no
global recording, no viewer, no network), so a notebook can hold several runs at once; without a
file the stream keeps its data in memory until a sink is attached, e.g. an inline notebook
viewer (``stream.notebook_show()``) or a file (``stream.save(path)``). The recording carries a
blueprint: a 3D view of ``world``, the camera image with its detection boxes, the metric time
series and the estimator's status events. It takes arrays and core types only; what a run's
step logs is :class:`fusion.pipeline.observers.Recording`'s business.

Entity paths (all poses are ``T_world_camera``, world frame z up, camera optical frame):

- ``world``: the annotation context (class id, name and colour of every class seen)
- ``world/map/landmarks``, ``world/map/cloud``: the semantic map (static)
- ``world/groundtruth``: the ground-truth trajectory (static line strip)
- ``world/fused``: fused trajectory, one two-point segment per frame coloured by status
- ``world/camera``: current estimated camera pose (transform + axes);
  ``world/camera/uncertainty``: its 3-sigma position ellipsoid
- ``world/camera/image``: pinhole and JPEG image; ``world/camera/image/detections``: boxes
- ``world/fixes/accepted``, ``world/fixes/rejected``: semantic fix positions;
  ``world/fixes/trajectory``: the semantic-only trajectory (segments between fixes)
- ``metrics/<name>``: scalar time series; ``events``: status changes as text

Per-frame data is logged as small per-frame pieces (segments, points) and the blueprint shows
the trajectory and fix entities over all past time, so the file grows linearly with the run.
"""

from __future__ import annotations

import colorsys
import math
import zlib
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Self

import cv2
import numpy as np
import rerun as rr
import rerun.blueprint as rrb
from scipy.spatial.transform import Rotation

from fusion.estimator.base import Status
from semantic.mapping.semantic_map import SemanticMap
from semantic.types import CameraIntrinsics, Detection

TIMELINE = "time"
EPOCH_THRESHOLD_S = 1e8  # times above this are Unix epoch seconds (TUM), below: sim seconds
MAX_CLOUD_POINTS = 50_000
JPEG_QUALITY = 80
BLUEPRINT_METRICS = ("position_error_m", "inliers", "update_ms", "innovation")
"""Metrics with a plot of their own in the blueprint; any other metric goes to "other"."""

_HISTORY_ENTITIES = (
    "world/fused",
    "world/fixes/accepted",
    "world/fixes/rejected",
    "world/fixes/trajectory",
)
_STATUS_COLOURS = {
    Status.FUSED: (60, 140, 255),
    Status.DEAD_RECKONING: (255, 160, 30),
    Status.NOT_INITIALISED: (150, 150, 150),
}
_ACCEPTED_COLOUR = (40, 200, 60)
_REJECTED_COLOUR = (230, 40, 40)
_SEMANTIC_COLOUR = (190, 80, 220)
_GROUNDTRUTH_COLOUR = (230, 230, 230)
_CLOUD_COLOUR = (128, 128, 128)
_SIGMA = 3.0  # ellipsoid half-axes in standard deviations


def class_colour(name: str) -> tuple[int, int, int]:
    """A colour (RGB, 0..255) for a class name, the same in every process and run."""
    hue = (zlib.crc32(name.encode()) % 3600) / 3600.0
    r, g, b = colorsys.hsv_to_rgb(hue, 0.7, 0.95)
    return round(r * 255), round(g * 255), round(b * 255)


def _blueprint(camera_view: bool = True) -> rrb.Blueprint:
    history = rrb.VisibleTimeRanges(
        timeline=TIMELINE,
        start=rrb.TimeRangeBoundary.infinite(),
        end=rrb.TimeRangeBoundary.cursor_relative(),
    )
    metric_views = [
        rrb.TimeSeriesView(origin=f"metrics/{name}", name=name) for name in BLUEPRINT_METRICS
    ]
    others = ["+ metrics/**", *(f"- metrics/{name}" for name in BLUEPRINT_METRICS)]
    metric_views.append(rrb.TimeSeriesView(origin="metrics", contents=others, name="other"))
    metrics_grid = rrb.Grid(*metric_views, grid_columns=2)
    events = rrb.TextLogView(origin="events", name="events")
    if camera_view:
        side = rrb.Vertical(
            rrb.Spatial2DView(origin="world/camera/image", name="camera"),
            metrics_grid,
            events,
            row_shares=[3, 4, 1],
        )
    else:
        side = rrb.Vertical(metrics_grid, events, row_shares=[6, 1])
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(
                origin="world",
                name="world",
                overrides={path: history for path in _HISTORY_ENTITIES},
            ),
            side,
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )


class RunRecorder:
    """Writes one run to an ``.rrd`` file (or to memory); use as a context manager or call
    :meth:`close`.

    All ``t`` are seconds on the ``time`` timeline: epoch-like values (TUM, ~1.3e9 s) are logged
    as timestamps, smaller ones (simulation, from 1000 s) as durations. The choice is made at the
    first timed call and kept for the whole recording (rerun cannot change a timeline's type).
    """

    def __init__(
        self,
        path: Path | None,
        application_id: str = "semfuse",
        recording_name: str | None = None,
        image_every: int = 10,
        camera_view: bool = True,
    ) -> None:
        """Open ``path`` for writing and send the blueprint; images go in every ``image_every``-th
        :meth:`log_frame` call (the first one included).

        ``path`` None: no file; :attr:`stream` buffers everything in memory until a sink is
        attached (``notebook_show``, ``save``, ``memory_recording``). ``camera_view`` False
        leaves the camera image out of the blueprint (for runs recorded without images).
        """
        if image_every < 1:
            raise ValueError(f"image_every must be >= 1, got {image_every}")
        self.path = Path(path) if path is not None else None
        self.image_every = image_every
        self._stream = rr.RecordingStream(application_id)
        if self.path is not None:
            self._stream.save(self.path)  # before any logging, or the data stays in memory
        # only our "time" timeline: log_time/log_tick would bloat rows and become the default
        self._stream.set_log_time_enabled(False)
        self._stream.set_log_tick_enabled(False)
        if recording_name is not None:
            self._stream.send_recording_name(recording_name)
        self._stream.send_blueprint(_blueprint(camera_view))
        self._stream.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self._log_styles()
        self._class_ids: dict[str, int] = {}
        self._epoch_time: bool | None = None
        self._last_fused: np.ndarray | None = None  # (3,)
        self._last_fix: np.ndarray | None = None  # (3,)
        self._last_status: str | None = None
        self._has_ellipsoid = False
        self._camera: CameraIntrinsics | None = None
        self._frame_calls = 0
        self._metric_paths: dict[str, str] = {}
        self._closed = False

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    @property
    def stream(self) -> rr.RecordingStream:
        """The recording stream (to show inline: ``recorder.stream.notebook_show()``)."""
        return self._stream

    def close(self) -> None:
        """Flush everything and finalise the file (footer included); idempotent. Without a file
        the data stays in the stream's memory buffer."""
        if self._closed:
            return
        self._closed = True
        self._stream.flush()
        if self.path is not None:
            self._stream.disconnect()

    # --- static content -------------------------------------------------------------------

    def log_map(self, smap: SemanticMap) -> None:
        """Landmarks as points coloured and labelled by class, and the keyframe clouds (grey,
        at most ``MAX_CLOUD_POINTS`` by a regular stride), both static."""
        ids = self._ids([str(c) for c in smap.classes])
        self._stream.log(
            "world/map/landmarks",
            rr.Points3D(smap.positions, class_ids=ids, radii=0.05),
            static=True,
        )
        cloud = smap.cloud_points
        if len(cloud):
            stride = math.ceil(len(cloud) / MAX_CLOUD_POINTS)
            self._stream.log(
                "world/map/cloud",
                rr.Points3D(cloud[::stride], colors=_CLOUD_COLOUR, radii=rr.Radius.ui_points(1.0)),
                static=True,
            )

    def log_groundtruth(self, t: np.ndarray, poses: np.ndarray) -> None:
        """The ground-truth trajectory, times ``t`` (N,) and poses (N, 4, 4), as one static
        line strip under ``world/groundtruth`` (nothing is logged per frame)."""
        poses = np.asarray(poses, dtype=np.float64)
        if poses.ndim != 3 or poses.shape[1:] != (4, 4) or len(poses) != len(t):
            raise ValueError(f"need (N, 4, 4) poses for {len(t)} times, got {poses.shape}")
        self._stream.log(
            "world/groundtruth",
            rr.LineStrips3D(
                [poses[:, :3, 3]], colors=_GROUNDTRUTH_COLOUR, radii=rr.Radius.ui_points(1.5)
            ),
            static=True,
        )

    # --- per frame ------------------------------------------------------------------------

    def log_estimate(
        self,
        t: float,
        T_world_camera: np.ndarray,
        status: str,
        covariance: np.ndarray | None,
    ) -> None:
        """The estimate at ``t``: pose (4, 4), status (a :class:`Status` value) and marginal
        covariance (6, 6) in GTSAM's [rotation, translation] order for a right perturbation.

        Logs the camera transform, a trajectory segment from the previous estimate coloured by
        status, the 3-sigma position ellipsoid (in the camera frame, where the translation block
        of a right-perturbation covariance lives) and a text event when the status changes.
        """
        self._set_time(t)
        position = np.asarray(T_world_camera[:3, 3], dtype=np.float64)
        self._stream.log(
            "world/camera",
            rr.Transform3D(translation=position, mat3x3=T_world_camera[:3, :3]),
        )
        if self._last_fused is not None:
            colour = _STATUS_COLOURS.get(status, _STATUS_COLOURS[Status.NOT_INITIALISED])
            self._stream.log(
                "world/fused",
                rr.LineStrips3D(np.stack([self._last_fused, position])[None], colors=colour),
            )
        self._last_fused = position
        if covariance is not None and np.isfinite(covariance).all():
            half_sizes, quaternion = _ellipsoid(np.asarray(covariance)[3:, 3:])
            self._stream.log(
                "world/camera/uncertainty",
                rr.Ellipsoids3D(half_sizes=half_sizes[None], quaternions=quaternion[None]),
            )
            self._has_ellipsoid = True
        elif self._has_ellipsoid:
            self._stream.log("world/camera/uncertainty", rr.Ellipsoids3D.cleared())
            self._has_ellipsoid = False
        if status != self._last_status:
            level = rr.TextLogLevel.INFO if status == Status.FUSED else rr.TextLogLevel.WARN
            self._stream.log("events", rr.TextLog(f"status: {status}", level=level))
            self._last_status = status

    def log_semantic(self, t: float, T_world_camera: np.ndarray, accepted: bool) -> None:
        """A semantic fix (4, 4) at ``t``: its position as a point under ``world/fixes/accepted``
        (green) or ``world/fixes/rejected`` (red), and a segment of the semantic-only trajectory
        from the previous fix."""
        self._set_time(t)
        position = np.asarray(T_world_camera[:3, 3], dtype=np.float64)
        kind = "accepted" if accepted else "rejected"
        self._stream.log(f"world/fixes/{kind}", rr.Points3D(position[None]))
        if self._last_fix is not None:
            self._stream.log(
                "world/fixes/trajectory",
                rr.LineStrips3D(np.stack([self._last_fix, position])[None]),
            )
        self._last_fix = position

    def log_frame(
        self,
        t: float,
        color_bgr: np.ndarray,
        detections: Sequence[Detection],
        camera: CameraIntrinsics,
        T_world_camera: np.ndarray | None,
    ) -> None:
        """Every ``image_every``-th call: the colour image (H, W, 3) uint8 BGR as a JPEG under the
        pinhole ``world/camera/image``, and the detection boxes with class labels and scores.

        ``T_world_camera`` (4, 4) places the camera for this image; None keeps the latest pose
        from :meth:`log_estimate`. Other calls return at once.
        """
        call = self._frame_calls
        self._frame_calls += 1
        if call % self.image_every:
            return
        self._set_time(t)
        if camera != self._camera:
            self._stream.log(
                "world/camera/image",
                rr.Pinhole(
                    image_from_camera=camera.K,
                    resolution=[camera.width, camera.height],
                    camera_xyz=rr.ViewCoordinates.RDF,
                    image_plane_distance=0.3,
                ),
                static=True,
            )
            self._camera = camera
        if T_world_camera is not None:
            self._stream.log(
                "world/camera",
                rr.Transform3D(translation=T_world_camera[:3, 3], mat3x3=T_world_camera[:3, :3]),
            )
        ok, jpeg = cv2.imencode(".jpg", color_bgr, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
        if not ok:
            raise ValueError(f"cannot JPEG-encode an image of shape {color_bgr.shape}")
        self._stream.log(
            "world/camera/image",
            rr.EncodedImage(contents=jpeg.tobytes(), media_type="image/jpeg"),
        )
        names = [d.class_name for d in detections]
        boxes = np.array([d.box for d in detections], dtype=np.float64).reshape(-1, 4)
        self._stream.log(
            "world/camera/image/detections",
            rr.Boxes2D(
                array=boxes,
                array_format=rr.Box2DFormat.XYXY,
                class_ids=self._ids(names),
                labels=[f"{d.class_name} {d.score:.2f}" for d in detections],
            ),
        )

    def log_scalars(self, t: float, values: Mapping[str, float | None]) -> None:
        """One sample per metric at ``t`` under ``metrics/<name>`` (e.g. position_error_m,
        inliers, update_ms, innovation); None and non-finite values are skipped (a plot gap)."""
        self._set_time(t)
        for name, value in values.items():
            if value is None or not math.isfinite(value):
                continue
            path = self._metric_paths.get(name)
            if path is None:
                path = self._metric_paths[name] = f"metrics/{rr.escape_entity_path_part(name)}"
            self._stream.log(path, rr.Scalars(float(value)))

    # --- helpers --------------------------------------------------------------------------

    def _log_styles(self) -> None:
        """Static colours, sizes and axes of the per-frame entities, so that per-frame rows
        carry geometry only (static components apply at every time)."""
        log = self._stream.log
        log("world/camera", rr.TransformAxes3D(0.2), static=True)
        log("world/fused", rr.LineStrips3D.from_fields(radii=0.01), static=True)
        log(
            "world/camera/uncertainty",
            rr.Ellipsoids3D.from_fields(colors=_STATUS_COLOURS[Status.FUSED], line_radii=0.003),
            static=True,
        )
        log(
            "world/fixes/accepted",
            rr.Points3D.from_fields(colors=_ACCEPTED_COLOUR, radii=0.03),
            static=True,
        )
        log(
            "world/fixes/rejected",
            rr.Points3D.from_fields(colors=_REJECTED_COLOUR, radii=0.03),
            static=True,
        )
        log(
            "world/fixes/trajectory",
            rr.LineStrips3D.from_fields(colors=_SEMANTIC_COLOUR, radii=0.005),
            static=True,
        )

    def _set_time(self, t: float) -> None:
        """Set the ``time`` timeline (rerun keeps it per thread, so it is set on every call)."""
        if self._epoch_time is None:
            self._epoch_time = t >= EPOCH_THRESHOLD_S
        if self._epoch_time:
            self._stream.set_time(TIMELINE, timestamp=t)
        else:
            self._stream.set_time(TIMELINE, duration=t)

    def _ids(self, names: Sequence[str]) -> list[int]:
        """Class ids for ``names``; new classes are added to the (static) annotation context."""
        new = [n for n in dict.fromkeys(names) if n not in self._class_ids]
        if new:
            for name in new:
                self._class_ids[name] = len(self._class_ids)
            self._stream.log(
                "world",
                rr.AnnotationContext(
                    [
                        rr.AnnotationInfo(id=i, label=n, color=class_colour(n))
                        for n, i in self._class_ids.items()
                    ]
                ),
                static=True,
            )
        return [self._class_ids[n] for n in names]


def _ellipsoid(cov: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Half-axes (3,) at ``_SIGMA`` standard deviations and orientation quaternion (4,) xyzw of
    the ellipsoid of a 3x3 covariance."""
    w, v = np.linalg.eigh(0.5 * (cov + cov.T))
    if np.linalg.det(v) < 0:
        v[:, 0] = -v[:, 0]
    return _SIGMA * np.sqrt(np.clip(w, 0.0, None)), Rotation.from_matrix(v).as_quat()

"""Rerun recording of a run: what each frame saw, matched and concluded, in one ``.rrd``.

Each :class:`RunRecorder` owns an explicit ``rr.RecordingStream`` (no global recording) writing
to its own file, to a live viewer besides (spawned, or one at a URL: :class:`Viewer`), or, with
neither, into memory until a sink is attached, e.g. an inline notebook viewer
(``stream.notebook_show()``); so a notebook can hold several runs at once. The recording carries
a blueprint: a 3D view of ``world``, the camera's colour and depth images, the frame's status
text, the metric time series and the status events, with the entity tree, selection and time
panels open. It takes arrays and core types only; what a run's step logs is
:class:`fusion.pipeline.observers.Recording`'s business.

Timelines: ``time`` (seconds; TUM's epoch times as timestamps) and ``frame`` (the frame index).
Entity paths (all poses are ``T_world_camera``, world frame z up, camera optical frame):

- ``world``: the annotation context (class id, name and colour of every class seen)
- ``world/map/landmarks``, ``world/map/cloud``: the semantic map (static)
- ``world/groundtruth``: the ground-truth trajectory (static line strip)
- ``world/fused``: fused trajectory, one two-point segment per frame coloured by status
- ``world/camera``: the frame's camera pose (transform + axes);
  ``world/camera/uncertainty``: the estimate's 3-sigma position ellipsoid
- ``world/camera/objects``: the frame's lifted objects (camera frame) and
  ``world/camera/objects/uncertainty`` their 3-sigma ellipsoids
- ``world/matches/accepted``, ``world/matches/rejected``: a line from each matched object to
  its map landmark, in the set of the fix the estimator took or refused
- ``world/camera/image``: pinhole and JPEG colour image; ``.../detections``: boxes;
  ``.../landmarks``: the map's landmarks projected into the view; ``.../depth``: the depth
  image (16-bit PNG, millimetres)
- ``world/fixes/accepted``, ``world/fixes/rejected``: semantic fix positions;
  ``world/fixes/trajectory``: the semantic-only trajectory (segments between fixes)
- ``status``: the frame's status and, without a fix, why (a text document per frame)
- ``metrics/<name>``: scalar time series; ``events``: status changes as text

Per-frame data is logged as small per-frame pieces (segments, points) and the blueprint shows
the trajectory and fix entities over all past time, so the file grows linearly with the run.
Rows are batched into large chunks (up to 10 s or 64 MiB; half a second with a live viewer),
so the file needs no ``rerun rrd optimize``. The entities with a row on (nearly) every frame
(the camera pose, the fused segment, the status, the fixes, the metrics) are gathered and sent
as columns instead, ``COLUMN_ROWS`` frames at a time (every ``LIVE_COLUMN_S`` with a live
viewer): a row logged on its own costs rerun tens of microseconds to convert and batch.
"""

from __future__ import annotations

import colorsys
import math
import socket
import sys
import threading
import time
import warnings
import zlib
from collections.abc import Callable, Mapping, Sequence
from contextlib import AbstractContextManager
from dataclasses import dataclass
from datetime import timedelta
from pathlib import Path
from typing import Literal
from urllib.parse import urlsplit

import cv2
import numpy as np
import rerun as rr
import rerun.blueprint as rrb
from scipy.spatial.transform import Rotation

from fusion.estimator.base import Status
from semantic.errors import InputError
from semantic.mapping.semantic_map import SemanticMap
from semantic.types import CameraIntrinsics, Detection

TIMELINE = "time"
FRAME_TIMELINE = "frame"
EPOCH_THRESHOLD_S = 1e8  # times above this are Unix epoch seconds (TUM), below: sim seconds
MAX_CLOUD_POINTS = 50_000
JPEG_QUALITY = 80
IMAGE_BURST_S = 1.0  # the image budget a recording starts with (s of its rate)
BLUEPRINT_METRICS = ("position_error_m", "inliers", "update_ms", "innovation")
"""Metrics with a plot of their own in the blueprint; any other metric goes to "other"."""
# A live viewer that takes longer than this to accept a connection (when the run starts) or
# the data (when it closes) is not there: the run goes on, or ends, with its file alone.
LIVE_TIMEOUT_S = 3.0
# A file that grows by nothing for this long while data waits for it is not being written (a
# full disk, a quota: rerun's file writer stops at its first failed write and says nothing).
FILE_STALL_S = 2.0
RRD_FOOTER = b"RRF2FOOT"  # rerun 0.41's end of a finished .rrd
DEFAULT_GRPC_PORT = 9876
DEFAULT_URL = f"rerun+http://127.0.0.1:{DEFAULT_GRPC_PORT}/proxy"  # rerun's own default viewer
SERVE_MEMORY = "25%"  # of RAM, what a served run keeps for viewers that connect late
# Rows are batched into a chunk per entity at each flush: to a file, seldom (large chunks, so
# the file needs no `rerun rrd optimize`); to a live viewer, often enough to follow the run.
FILE_BATCHING = rr.ChunkBatcherConfig(
    flush_tick=timedelta(seconds=10.0), flush_num_bytes=64 << 20, flush_num_rows=100_000
)
LIVE_BATCHING = rr.ChunkBatcherConfig(
    flush_tick=timedelta(seconds=0.5), flush_num_bytes=8 << 20, flush_num_rows=10_000
)
MIN_LANDMARK_DEPTH = 0.1  # m: landmarks nearer the camera than this are not projected
# Frames of the per-frame columns gathered before they are sent (at 30 Hz, 2 s: one chunk
# each, as the batcher makes them); with a live viewer they go at least this often (s).
COLUMN_ROWS = 64
LIVE_COLUMN_S = 0.5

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


@dataclass(frozen=True)
class Viewer:
    """A live viewer the recording streams to besides its file: one started for the run
    (``spawn``), one already running at ``url`` (``connect``; None: rerun's default), or a
    server the run keeps (``serve``: gRPC at ``url``'s port, rerun's 9876 by default, and a
    web viewer on ``web_port``) for viewers on other machines, late ones given what was
    logged (up to ``SERVE_MEMORY``)."""

    mode: Literal["spawn", "connect", "serve"]
    url: str | None = None
    web_port: int = 9090


def class_colour(name: str) -> tuple[int, int, int]:
    """A colour (RGB, 0..255) for a class name, the same in every process and run."""
    hue = (zlib.crc32(name.encode()) % 3600) / 3600.0
    r, g, b = colorsys.hsv_to_rgb(hue, 0.7, 0.95)
    return round(r * 255), round(g * 255), round(b * 255)


def _blueprint(camera_view: bool = True) -> rrb.Blueprint:
    history = rrb.VisibleTimeRanges(
        [
            rrb.VisibleTimeRange(
                timeline,
                start=rrb.TimeRangeBoundary.infinite(),
                end=rrb.TimeRangeBoundary.cursor_relative(),
            )
            for timeline in (TIMELINE, FRAME_TIMELINE)
        ]
    )
    metric_views = [
        rrb.TimeSeriesView(origin=f"metrics/{name}", name=name) for name in BLUEPRINT_METRICS
    ]
    others = ["+ metrics/**", *(f"- metrics/{name}" for name in BLUEPRINT_METRICS)]
    metric_views.append(rrb.TimeSeriesView(origin="metrics", contents=others, name="other"))
    metrics_grid = rrb.Grid(*metric_views, grid_columns=2)
    status = rrb.TextDocumentView(origin="status", name="status")
    events = rrb.TextLogView(origin="events", name="events")
    if camera_view:
        images = rrb.Horizontal(
            rrb.Spatial2DView(
                origin="world/camera/image",
                contents=["+ $origin/**", "- $origin/depth"],
                name="camera",
            ),
            rrb.Spatial2DView(
                origin="world/camera/image", contents=["+ $origin/depth"], name="depth"
            ),
        )
        side = rrb.Vertical(images, status, metrics_grid, events, row_shares=[3, 1, 4, 1])
    else:
        side = rrb.Vertical(status, metrics_grid, events, row_shares=[1, 6, 1])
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
        rrb.BlueprintPanel(state="expanded"),
        rrb.SelectionPanel(state="expanded"),
        rrb.TimePanel(state="expanded", timeline=TIMELINE),
    )


class RunRecorder(AbstractContextManager["RunRecorder"]):
    """Writes one run to an ``.rrd`` file, a live viewer or memory; use as a context manager
    or call :meth:`close`.

    Each frame starts with :meth:`begin_frame`, which sets both timelines and the camera pose
    the frame's other calls draw with. ``time`` is in seconds: epoch-like values (TUM, ~1.3e9
    s) are logged as timestamps, smaller ones (simulation, from 1000 s) as durations. The
    choice is made at the first frame and kept for the whole recording (rerun cannot change a
    timeline's type).
    """

    def __init__(
        self,
        path: Path | None,
        application_id: str = "semfuse",
        recording_name: str | None = None,
        image_every: int = 1,
        camera_view: bool = True,
        viewer: Viewer | None = None,
        image_mb_per_min: float = 0.0,
    ) -> None:
        """Open ``path`` for writing (and ``viewer``, when given) and send the blueprint; the
        images go in every ``image_every``-th :meth:`log_frame` call (the first one included),
        thinned to ``image_mb_per_min`` MB per minute of sequence time when above 0.

        ``path`` and ``viewer`` None: :attr:`stream` buffers everything in memory until a sink
        is attached (``notebook_show``, ``save``, ``memory_recording``). ``camera_view`` False
        leaves the camera images out of the blueprint (for runs recorded without images).
        """
        if image_every < 1:
            raise ValueError(f"image_every must be >= 1, got {image_every}")
        self.path = Path(path) if path is not None else None
        self.image_every = image_every
        self._budget = _ImageBudget(image_mb_per_min)
        # The live viewer has a stream of its own: one stream's sinks are flushed together,
        # and a viewer that accepted and then stalled held the file's close for ever.
        self._stream = rr.RecordingStream(application_id, batcher_config=FILE_BATCHING)
        if self.path is not None:  # before any logging, or the data stays in memory
            self._stream.set_sinks(rr.FileSink(str(self.path)))
        self._live: str | None = None  # the live viewer's URL, while it takes the data
        self._live_stream: rr.RecordingStream | None = None
        if viewer is not None:
            self._live_stream = rr.RecordingStream(
                application_id,
                recording_id=self._stream.get_recording_id(),
                batcher_config=LIVE_BATCHING,
            )
            self._live = _live_viewer(viewer, self._live_stream)
            if self._live is None:
                self._live_stream = None
            elif viewer.mode != "serve":  # a served stream has its server as its sink
                self._live_stream.set_sinks(rr.GrpcSink(self._live))
        # Without a file, a live viewer alone: nothing kept in memory beside it.
        memory = self.path is None and self._live_stream is not None
        self._out = _Tee(None if memory else self._stream, self._live_stream)
        self._columns = _Columns(self._out, self._time_columns, self._live_stream is not None)
        # only our timelines: log_time/log_tick would bloat rows and become the default
        self._out.call("set_log_time_enabled", False)
        self._out.call("set_log_tick_enabled", False)
        if recording_name is not None:
            self._out.call("send_recording_name", recording_name)
        self._out.call("send_blueprint", _blueprint(camera_view))
        self._out.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self._log_styles()
        self._class_ids: dict[str, int] = {}
        self._landmarks: np.ndarray | None = None  # (M, 3) the map's
        self._landmark_ids: list[int] = []
        self._epoch_time: bool | None = None
        self._frame: tuple[int, float] | None = None
        self._timed_on: int | None = None  # the thread the frame's time was set on
        self._pose: np.ndarray | None = None  # (4, 4) the current frame's camera
        self._last_fused: np.ndarray | None = None  # (3,)
        self._last_fix: np.ndarray | None = None  # (3,)
        self._last_status: str | None = None
        # per-frame entities holding something to clear, with their fields, empty
        self._shown: dict[str, dict] = {}
        self._camera: CameraIntrinsics | None = None
        self._frame_calls = 0
        self._metric_paths: dict[str, str] = {}
        self._closed = False

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    @property
    def stream(self) -> rr.RecordingStream:
        """The recording stream (to show inline: ``recorder.stream.notebook_show()``); the
        per-frame columns reach it every ``COLUMN_ROWS`` frames and at :meth:`close`."""
        return self._stream

    def close(self) -> None:
        """Flush everything and finalise the file (footer included); idempotent. Without a
        sink the data stays in the stream's memory buffer."""
        if self._closed:
            return
        self._closed = True
        try:
            self._columns.flush()
        finally:
            self._finish()

    def _finish(self) -> None:
        if self._live_stream is not None:
            self._close_live(self._live_stream)
        if self.path is not None:
            self._flush_file(self.path)
            self._stream.disconnect()
            _check_complete(self.path)
        elif self._live_stream is None:  # into the stream's memory buffer: nothing can stall
            self._stream.flush(timeout_sec=FILE_STALL_S)

    def _close_live(self, stream: rr.RecordingStream) -> None:
        """Bounded: rerun waits for ever on a viewer that went away or stalled (its flush
        may even return, and the disconnect then waits). One that has not taken the data
        within ``LIVE_TIMEOUT_S`` each is left alone, with a warning."""
        try:
            stream.flush(timeout_sec=LIVE_TIMEOUT_S)
            done = threading.Event()

            def disconnect() -> None:
                stream.disconnect()
                done.set()

            threading.Thread(target=disconnect, name="rerun viewer close", daemon=True).start()
            if not done.wait(LIVE_TIMEOUT_S):
                raise RuntimeError(f"it had not finished after {LIVE_TIMEOUT_S:g} s")
        except RuntimeError as exc:
            _abandon(stream)
            warnings.warn(
                f"the rerun viewer at {self._live} did not take the recording "
                f"({' '.join(str(exc).split())}); {self.path or 'nothing else'} has it all",
                stacklevel=3,
            )

    def _flush_file(self, path: Path) -> None:
        """Flush to the file for as long as it keeps growing (a large recording on a slow disk
        takes what it takes); one that stops growing with data still waiting has failed."""
        written = -1
        while True:
            try:
                self._stream.flush(timeout_sec=FILE_STALL_S)
                return
            except RuntimeError:
                size = path.stat().st_size if path.exists() else 0
                if size == written:
                    _abandon(self._stream)
                    raise InputError(
                        path,
                        f"could not be written: it stopped growing at {size} bytes with data "
                        f"still to write (is the disk full?)",
                    ) from None
                written = size

    # --- static content -------------------------------------------------------------------

    def log_map(self, smap: SemanticMap) -> None:
        """Landmarks as points coloured and labelled by class, and the keyframe clouds (grey,
        at most ``MAX_CLOUD_POINTS`` by a regular stride), both static. The landmarks are
        what matches point to and what :meth:`log_frame` projects into the image."""
        ids = self._ids([str(c) for c in smap.classes])
        self._landmarks = np.asarray(smap.positions, dtype=np.float64).reshape(-1, 3)
        self._landmark_ids = ids
        self._out.log(
            "world/map/landmarks",
            rr.Points3D(smap.positions, class_ids=ids, radii=0.05),
            static=True,
        )
        cloud = smap.cloud_points
        if len(cloud):
            stride = math.ceil(len(cloud) / MAX_CLOUD_POINTS)
            self._out.log(
                "world/map/cloud",
                rr.Points3D(cloud[::stride], colors=_CLOUD_COLOUR, radii=rr.Radius.ui_points(1.0)),
                static=True,
            )

    def log_mapping(
        self,
        keyframes: np.ndarray,
        kept: np.ndarray,
        closures: list[tuple[int, int, bool]],
        landmarks: np.ndarray,
        covariances: np.ndarray,
        classes: list[str],
    ) -> None:
        """A mapping run's estimated graph, static: the keyframe positions (K, 4, 4) as a line
        strip (those left out, ``kept`` (K,) False, apart), the loop closures tried (earlier,
        later keyframe, accepted) as segments, accepted green and rejected red, and the
        landmarks (M, 3) with their ``_SIGMA`` ellipsoids from covariances (M, 3, 3)."""
        p = np.asarray(keyframes, dtype=np.float64).reshape(-1, 4, 4)[:, :3, 3]
        kept = np.asarray(kept, dtype=bool)
        self._out.log(
            "world/mapping/keyframes",
            rr.LineStrips3D([p[kept]], radii=rr.Radius.ui_points(1.5)),
            static=True,
        )
        if (~kept).any():
            self._out.log(
                "world/mapping/left_out",
                rr.Points3D(p[~kept], colors=_REJECTED_COLOUR, radii=rr.Radius.ui_points(3.0)),
                static=True,
            )
        for kind, colour, take in (
            ("accepted", _ACCEPTED_COLOUR, True),
            ("rejected", _REJECTED_COLOUR, False),
        ):
            pairs = [(a, b) for a, b, ok in closures if ok == take]
            if pairs:
                segments = np.stack([np.stack([p[a], p[b]]) for a, b in pairs])
                self._out.log(
                    f"world/mapping/closures/{kind}",
                    rr.LineStrips3D(segments, colors=colour),
                    static=True,
                )
        landmarks = np.asarray(landmarks, dtype=np.float64).reshape(-1, 3)
        if len(landmarks):
            ids = self._ids(list(classes))
            half_sizes, quaternions = _ellipsoids(covariances)
            self._out.log(
                "world/mapping/landmarks",
                rr.Ellipsoids3D(
                    centers=landmarks,
                    half_sizes=half_sizes,
                    quaternions=quaternions,
                    class_ids=ids,
                    labels=list(classes),
                ),
                static=True,
            )

    def log_groundtruth(self, t: np.ndarray, poses: np.ndarray) -> None:
        """The ground-truth trajectory, times ``t`` (N,) and poses (N, 4, 4), as one static
        line strip under ``world/groundtruth`` (nothing is logged per frame)."""
        poses = np.asarray(poses, dtype=np.float64)
        if poses.ndim != 3 or poses.shape[1:] != (4, 4) or len(poses) != len(t):
            raise ValueError(f"need (N, 4, 4) poses for {len(t)} times, got {poses.shape}")
        self._out.log(
            "world/groundtruth",
            rr.LineStrips3D(
                [poses[:, :3, 3]], colors=_GROUNDTRUTH_COLOUR, radii=rr.Radius.ui_points(1.5)
            ),
            static=True,
        )

    # --- per frame ------------------------------------------------------------------------

    def begin_frame(self, index: int, t: float, T_world_camera: np.ndarray | None) -> None:
        """Start frame ``index`` at ``t`` (s): the ``frame`` and ``time`` timelines of every
        call until the next frame, and the camera pose (4, 4) they draw with (None: the
        camera stays where it was; nothing is placed by it)."""
        if self._epoch_time is None:
            self._epoch_time = t >= EPOCH_THRESHOLD_S
        self._columns.frame_done()  # the frame before, if end_frame() did not say so
        self._frame = (index, t)
        self._timed_on = None
        self._pose = None if T_world_camera is None else np.asarray(T_world_camera, np.float64)
        if self._pose is not None:
            self._columns.add(
                "world/camera",
                rr.Transform3D,
                self._frame,
                translation=self._pose[None, :3, 3],
                mat3x3=self._pose[None, :3, :3],
            )

    def end_frame(self) -> None:
        """The frame is logged: a live viewer gets what waits if it is due (see
        ``LIVE_COLUMN_S``), so it need not wait for the next frame."""
        self._columns.frame_done()

    def log_estimate(
        self, T_world_camera: np.ndarray, status: str, covariance: np.ndarray | None
    ) -> None:
        """The frame's estimate: pose (4, 4), status (a :class:`Status` value) and marginal
        covariance (6, 6) in GTSAM's [rotation, translation] order for a right perturbation.

        Logs a trajectory segment from the previous estimate coloured by status, the 3-sigma
        position ellipsoid (in the camera frame, where the translation block of a
        right-perturbation covariance lives) and a text event when the status changes.
        """
        position = np.asarray(T_world_camera[:3, 3], dtype=np.float64)
        if self._last_fused is not None:
            colour = _STATUS_COLOURS.get(status, _STATUS_COLOURS[Status.NOT_INITIALISED])
            self._columns.add(
                "world/fused",
                rr.LineStrips3D,
                self._current(),
                strips=np.stack([self._last_fused, position])[None],
                colors=[colour],
            )
        self._last_fused = position
        ellipsoid = None
        if covariance is not None and np.isfinite(covariance).all():
            half_sizes, quaternions = _ellipsoids(np.asarray(covariance)[3:, 3:])
            ellipsoid = {"half_sizes": half_sizes, "quaternions": quaternions}
        self._show("world/camera/uncertainty", rr.Ellipsoids3D, ellipsoid)
        if status != self._last_status:
            level = rr.TextLogLevel.INFO if status == Status.FUSED else rr.TextLogLevel.WARN
            self._log("events", rr.TextLog(f"status: {status}", level=level))
            self._last_status = status

    def log_status(self, text: str) -> None:
        """The frame's status in words (and, without a fix, why), shown at the frame's time."""
        self._columns.add("status", rr.TextDocument, self._current(), text=[text])

    def log_semantic(self, T_world_camera: np.ndarray, accepted: bool) -> None:
        """The frame's semantic fix (4, 4): its position as a point under
        ``world/fixes/accepted`` (green) or ``world/fixes/rejected`` (red), and a segment of
        the semantic-only trajectory from the previous fix."""
        position = np.asarray(T_world_camera[:3, 3], dtype=np.float64)
        kind = "accepted" if accepted else "rejected"
        frame = self._current()
        self._columns.add(f"world/fixes/{kind}", rr.Points3D, frame, positions=position[None])
        if self._last_fix is not None:
            strip = np.stack([self._last_fix, position])[None]
            self._columns.add("world/fixes/trajectory", rr.LineStrips3D, frame, strips=strip)
        self._last_fix = position

    def log_objects(
        self,
        positions: np.ndarray,
        covariances: np.ndarray,
        classes: Sequence[str],
        matches: np.ndarray,
        accepted: bool,
    ) -> None:
        """The frame's lifted objects: positions (N, 3) and covariances (N, 3, 3) in the
        camera frame, with their classes, as points and 3-sigma ellipsoids under the camera;
        ``matches`` (K, 2) object index, map landmark index: a line from each matched object
        (placed by the frame's pose) to its landmark under ``world/matches/accepted`` or
        ``world/matches/rejected``, after whether the estimator took the fix."""
        positions = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
        ids = np.asarray(self._ids(list(classes)), dtype=np.uint16)
        points = None
        ellipsoids = None
        if len(positions):
            points = {"positions": positions, "class_ids": ids, "labels": list(classes)}
            half_sizes, quaternions = _ellipsoids(covariances)
            ellipsoids = {
                "centers": positions,
                "half_sizes": half_sizes,
                "quaternions": quaternions,
                "class_ids": ids,
            }
        self._show("world/camera/objects", rr.Points3D, points)
        self._show("world/camera/objects/uncertainty", rr.Ellipsoids3D, ellipsoids)
        lines = None
        matches = np.asarray(matches, dtype=np.int64).reshape(-1, 2)
        if len(matches) and self._pose is not None and self._landmarks is not None:
            starts = positions[matches[:, 0]] @ self._pose[:3, :3].T + self._pose[:3, 3]
            ends = self._landmarks[matches[:, 1]]
            lines = {"strips": np.stack([starts, ends], axis=1)}
        kind, other = ("accepted", "rejected") if accepted else ("rejected", "accepted")
        self._show(f"world/matches/{kind}", rr.LineStrips3D, lines)
        self._show(f"world/matches/{other}", rr.LineStrips3D, None)

    def log_frame(
        self,
        color_bgr: np.ndarray,
        depth: np.ndarray | None,
        detections: Sequence[Detection],
        camera: CameraIntrinsics,
    ) -> None:
        """Every ``image_every``-th call: the colour image (H, W, 3) uint8 BGR as a JPEG under
        the pinhole ``world/camera/image``, the depth image (H, W) float32 metres as a 16-bit
        PNG (when given), the detection boxes with class labels and scores, and the map's
        landmarks in front of the camera projected by the frame's pose. Other calls return
        at once."""
        call = self._frame_calls
        self._frame_calls += 1
        if call % self.image_every:
            return
        if camera != self._camera:
            self._out.log(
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
        assert self._frame is not None
        t = self._frame[1]
        if self._budget.allows(t, "color"):
            jpeg = self._budget.spent_on("color", _encoded(".jpg", color_bgr))
            self._log("world/camera/image", rr.EncodedImage(contents=jpeg, media_type="image/jpeg"))
        if depth is not None and self._budget.allows(t, "depth"):
            millimetres = np.clip(np.rint(np.nan_to_num(depth) * 1e3), 0, 65535).astype(np.uint16)
            png = self._budget.spent_on("depth", _encoded(".png", millimetres))
            self._log(
                "world/camera/image/depth",
                rr.EncodedDepthImage(png, media_type=rr.MediaType.PNG, meter=1000.0),
            )
        names = [d.class_name for d in detections]
        boxes = np.array([d.box for d in detections], dtype=np.float64).reshape(-1, 4)
        self._columns.add(
            "world/camera/image/detections",
            rr.Boxes2D,
            self._current(),
            centers=0.5 * (boxes[:, :2] + boxes[:, 2:]),
            half_sizes=0.5 * (boxes[:, 2:] - boxes[:, :2]),
            class_ids=np.asarray(self._ids(names), dtype=np.uint16),
            labels=[f"{d.class_name} {d.score:.2f}" for d in detections],
        )
        self._show("world/camera/image/landmarks", rr.Points2D, self._projected(camera))

    def log_scalars(self, values: Mapping[str, float | None]) -> None:
        """One sample per metric under ``metrics/<name>`` (e.g. position_error_m, inliers,
        update_ms, innovation); None and non-finite values are skipped (a plot gap)."""
        for name, value in values.items():
            if value is None or not math.isfinite(value):
                continue
            path = self._metric_paths.get(name)
            if path is None:
                path = self._metric_paths[name] = f"metrics/{rr.escape_entity_path_part(name)}"
            self._columns.add(path, rr.Scalars, self._current(), scalars=[float(value)])

    # --- helpers --------------------------------------------------------------------------

    def _projected(self, camera: CameraIntrinsics) -> dict[str, np.ndarray] | None:
        """The map's landmarks in front of the frame's camera and inside its image, as
        Points2D fields (pixels and class ids); None without a pose, a map or any landmark in
        view."""
        if self._pose is None or self._landmarks is None:
            return None
        R, p = self._pose[:3, :3], self._pose[:3, 3]
        in_camera = (self._landmarks - p) @ R  # R^T (x - p), row-wise
        z = in_camera[:, 2]
        front = z > MIN_LANDMARK_DEPTH
        uv = np.full((len(z), 2), -1.0)
        uv[front] = (in_camera[front, :2] / z[front, None]) * [camera.fx, camera.fy] + [
            camera.cx,
            camera.cy,
        ]
        inside = front & (uv[:, 0] >= 0) & (uv[:, 0] < camera.width)
        inside &= (uv[:, 1] >= 0) & (uv[:, 1] < camera.height)
        if not inside.any():
            return None
        ids = np.asarray(self._landmark_ids, dtype=np.uint16)[inside]
        return {"positions": uv[inside], "class_ids": ids}

    def _time_columns(self, frames: list[int], times: list[float]) -> list[rr.TimeColumn]:
        """The ``frame`` and ``time`` indexes of rows sent as columns."""
        when = {"timestamp" if self._epoch_time else "duration": times}
        return [rr.TimeColumn(FRAME_TIMELINE, sequence=frames), rr.TimeColumn(TIMELINE, **when)]

    def _current(self) -> tuple[int, float]:
        if self._frame is None:
            raise RuntimeError("begin_frame() first: per-frame data needs the frame's time")
        return self._frame

    def _log(self, path: str, archetype: rr.AsComponents) -> None:
        """Log at the current frame (rerun keeps time per thread: it is set once per frame
        and thread)."""
        if self._frame is None:
            raise RuntimeError("begin_frame() first: per-frame data needs the frame's time")
        if self._timed_on != threading.get_ident():
            index, t = self._frame
            self._out.set_time(FRAME_TIMELINE, sequence=index)
            if self._epoch_time:
                self._out.set_time(TIMELINE, timestamp=t)
            else:
                self._out.set_time(TIMELINE, duration=t)
            self._timed_on = threading.get_ident()
        self._out.log(path, archetype)

    def _show(self, path: str, archetype: type, fields: dict | None) -> None:
        """A row of ``archetype``'s ``fields`` (instance batches) at ``path``, or with None an
        empty row that clears what the path shows (once): a per-frame entity must not keep
        showing an earlier frame's content."""
        if fields is not None:
            self._columns.add(path, archetype, self._current(), **fields)
            self._shown[path] = {k: v[:0] for k, v in fields.items()}
        elif path in self._shown:
            self._columns.add(path, archetype, self._current(), **self._shown.pop(path))

    def _log_styles(self) -> None:
        """Static colours, sizes and axes of the per-frame entities, so that per-frame rows
        carry geometry only (static components apply at every time)."""
        log = self._out.log
        log("world/camera", rr.TransformAxes3D(0.2), static=True)
        log(
            "world/camera/image/landmarks",
            rr.Points2D.from_fields(radii=rr.Radius.ui_points(6.0)),
            static=True,
        )
        log("status", rr.TextDocument.from_fields(media_type=rr.MediaType.MARKDOWN), static=True)
        log("world/fused", rr.LineStrips3D.from_fields(radii=0.01), static=True)
        log(
            "world/camera/uncertainty",
            rr.Ellipsoids3D.from_fields(colors=_STATUS_COLOURS[Status.FUSED], line_radii=0.003),
            static=True,
        )
        log("world/camera/objects", rr.Points3D.from_fields(radii=0.04), static=True)
        log(
            "world/camera/objects/uncertainty",
            rr.Ellipsoids3D.from_fields(line_radii=0.002),
            static=True,
        )
        for kind, colour in (("accepted", _ACCEPTED_COLOUR), ("rejected", _REJECTED_COLOUR)):
            log(
                f"world/fixes/{kind}",
                rr.Points3D.from_fields(colors=colour, radii=0.03),
                static=True,
            )
            log(
                f"world/matches/{kind}",
                rr.LineStrips3D.from_fields(colors=colour, radii=0.005),
                static=True,
            )
        log(
            "world/fixes/trajectory",
            rr.LineStrips3D.from_fields(colors=_SEMANTIC_COLOUR, radii=0.005),
            static=True,
        )

    def _ids(self, names: Sequence[str]) -> list[int]:
        """Class ids for ``names``; new classes are added to the (static) annotation context."""
        new = [n for n in dict.fromkeys(names) if n not in self._class_ids]
        if new:
            for name in new:
                self._class_ids[name] = len(self._class_ids)
            self._out.log(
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


class _ImageBudget:
    """The images' share of a recording: by sequence time t, at most ``mb_per_min`` MB a
    minute since the first frame plus ``IMAGE_BURST_S`` of it (so the first frames have
    their images). An image is left out when one of its kind, as large as the last, would
    overdraw; colour is asked first, so depth thins first (a 640x480 depth PNG is five
    colour JPEGs). 0: no limit."""

    def __init__(self, mb_per_min: float) -> None:
        self.rate = mb_per_min * 1e6 / 60.0  # bytes per second of sequence time
        self.t0: float | None = None
        self.spent = 0
        self.last: dict[str, int] = {}

    def allows(self, t: float, kind: str) -> bool:
        if self.rate <= 0:
            return True
        if self.t0 is None:
            self.t0 = t
        allowance = self.rate * (t - self.t0 + IMAGE_BURST_S)
        return self.spent + self.last.get(kind, 0) <= allowance

    def spent_on(self, kind: str, data: bytes) -> bytes:
        self.last[kind] = len(data)
        self.spent += len(data)
        return data


class _Columns:
    """Rows of the per-frame entities, gathered per entity path and sent as columns (one
    ``send_columns`` per path) once ``COLUMN_ROWS`` frames have passed, or ``LIVE_COLUMN_S``
    with a live viewer, and at :meth:`flush`. A row gives each field a batch of instances
    (the same number for each; none: the row clears the path)."""

    def __init__(
        self,
        out: _Tee,
        indexes: Callable[[list[int], list[float]], list[rr.TimeColumn]],
        live: bool,
    ) -> None:
        self.out, self.indexes, self.live = out, indexes, live
        # per path: the archetype, the rows' frames and instance counts, each field's batches
        self.rows: dict[str, tuple[type, list[tuple[int, float]], list[int], dict[str, list]]] = {}
        self.frames = 0  # frames since the last send
        self.last_frame: int | None = None
        self.sent_at = time.monotonic()

    def add(self, path: str, archetype: type, frame: tuple[int, float], **fields: object) -> None:
        """A row of ``path`` at ``frame`` (index, time); the fields' batches are copied (they
        wait for up to ``COLUMN_ROWS`` frames). A row whose batches differ in length, or
        whose fields are not the path's earlier rows', is an error: rerun would drop the
        whole block with a warning."""
        if frame[0] != self.last_frame:
            self.last_frame = frame[0]
            self.frames += 1
            if self.frames > COLUMN_ROWS:
                self.flush()
                self.frames = 1
        batches = {k: list(v) if isinstance(v, list) else np.array(v) for k, v in fields.items()}
        counts = {len(b) for b in batches.values()}
        if len(counts) != 1:
            raise ValueError(f"{path}: fields of one row differ in length ({counts})")
        _, frames, lengths, values = self.rows.setdefault(path, (archetype, [], [], {}))
        if values and set(values) != set(batches):
            raise ValueError(f"{path}: fields {sorted(batches)} after {sorted(values)}")
        frames.append(frame)
        lengths.append(counts.pop())
        for name, batch in batches.items():
            values.setdefault(name, []).append(batch)

    def frame_done(self) -> None:
        """The current frame is complete: with a live viewer, send what waits once
        ``LIVE_COLUMN_S`` has passed since the last send (the newest frame included)."""
        if self.live and time.monotonic() - self.sent_at >= LIVE_COLUMN_S:
            self.flush()

    def flush(self) -> None:
        """Send every path's rows; what a failed send leaves is not sent again."""
        rows, self.rows = self.rows, {}
        self.frames = 0
        self.sent_at = time.monotonic()
        for path, (archetype, frames, lengths, values) in rows.items():
            indexes = self.indexes([f for f, _ in frames], [t for _, t in frames])
            columns = archetype.columns(**{k: _concatenated(v) for k, v in values.items()})
            self.out.send_columns(path, indexes, columns.partition(lengths))


def _concatenated(batches: list) -> list | np.ndarray:
    """One field's instance batches, row after row: lists (labels, texts) as a list, arrays
    as an array."""
    if all(isinstance(b, list) for b in batches):
        return [x for b in batches for x in b]
    return np.concatenate(batches)


class _Tee:
    """Logging calls made on the file's stream and, when there is one, the live viewer's."""

    def __init__(self, *streams: rr.RecordingStream | None) -> None:
        self.streams = [s for s in streams if s is not None]

    def log(self, path: str, entity: rr.AsComponents, static: bool = False) -> None:
        for stream in self.streams:
            stream.log(path, entity, static=static)

    def send_columns(self, path: str, indexes: list, columns: object) -> None:
        for stream in self.streams:
            rr.send_columns(path, indexes=indexes, columns=columns, recording=stream)

    def set_time(self, timeline: str, **time: float | int) -> None:
        for stream in self.streams:
            stream.set_time(timeline, **time)

    def call(self, method: str, *args: object) -> None:
        """A set-up call (``send_blueprint``, say) on every stream."""
        for stream in self.streams:
            getattr(stream, method)(*args)


class _AbandonedStream(rr.RecordingStream):
    """A stream whose file writer died: dropping it flushes into that writer, for ever."""

    def __del__(self) -> None:
        pass


_abandoned: list[rr.RecordingStream] = []  # kept, so that nothing drops them before the exit


def _abandon(stream: rr.RecordingStream) -> None:
    """Leave a stream with a dead sink alone: every way of letting go of it (disconnect, new
    sinks, garbage collection, rerun's exit hook) waits on the dead writer and keeps the
    process from ending."""
    stream.__class__ = _AbandonedStream
    _abandoned.append(stream)
    rr.unregister_shutdown()


def _check_complete(path: Path) -> None:
    """A finished .rrd ends with rerun's footer; rerun's writer says nothing when its last
    write fails (a full disk cut the mapping recording at the limit, exit 0)."""
    size = path.stat().st_size if path.exists() else 0
    with open(path, "rb") as f:
        f.seek(max(size - len(RRD_FOOTER) - 8, 0))
        tail = f.read()
    if RRD_FOOTER not in tail:
        raise InputError(
            path,
            f"could not be written: it ends at {size} bytes without rerun's footer (is the "
            f"disk full?)",
        )


def _live_viewer(viewer: Viewer, stream: rr.RecordingStream) -> str | None:
    """The URL of the live viewer the run can stream to (spawned first when asked), or None
    with one warning when none accepts a connection within ``LIVE_TIMEOUT_S`` (a closed port,
    a spawn without a display): the run records to its file alone."""
    url = viewer.url or DEFAULT_URL
    if viewer.mode == "serve":
        return _serve(viewer, url, stream)
    if viewer.mode == "spawn":
        try:
            rr.spawn(
                connect=False,
                hide_welcome_screen=True,
                executable_path=_viewer_executable(),
                recording=stream,
            )
        except Exception as exc:  # rerun raises whatever its subprocess launch did
            warnings.warn(
                f"no rerun viewer could be started ({exc}): recording to file only", stacklevel=3
            )
            return None
    if not _accepts(url, LIVE_TIMEOUT_S):
        warnings.warn(
            f"no rerun viewer answers at {url} within {LIVE_TIMEOUT_S:g} s: recording to file only",
            stacklevel=3,
        )
        return None
    return url


def _serve(viewer: Viewer, url: str, stream: rr.RecordingStream) -> str | None:
    """Serve ``stream`` over gRPC on ``url``'s port and a web viewer beside it; the addresses
    go to stderr. None, with one warning, when a port is taken."""
    port = urlsplit(url).port or DEFAULT_GRPC_PORT
    try:
        served = stream.serve_grpc(grpc_port=port, server_memory_limit=SERVE_MEMORY)
        rr.serve_web_viewer(web_port=viewer.web_port, open_browser=False, connect_to=served)
    except Exception as exc:  # rerun raises what binding the port raised
        warnings.warn(
            f"the recording cannot be served on ports {port} and {viewer.web_port} "
            f"({' '.join(str(exc).split())}): recording to file only",
            stacklevel=4,
        )
        return None
    print(
        f"rerun: serving the run at {served} (rerun {served}) and a web viewer at "
        f"http://{socket.gethostname()}:{viewer.web_port}/?url={served}",
        file=sys.stderr,
        flush=True,
    )
    return served


def _accepts(url: str, timeout: float) -> bool:
    """Whether something accepts a TCP connection at the URL's host and port within
    ``timeout`` seconds (tried again until then: a viewer just spawned needs a moment)."""
    parts = urlsplit(url.replace("rerun+", "", 1))
    host = parts.hostname or "127.0.0.1"
    try:
        port = parts.port or 9876
    except ValueError:  # a port out of range
        return False
    deadline = time.monotonic() + timeout
    while True:
        left = deadline - time.monotonic()
        try:
            with socket.create_connection((host, port), timeout=max(left, 0.05)):
                return True
        except OSError:
            if left <= 0.1:
                return False
            time.sleep(0.1)


def _viewer_executable() -> str | None:
    """The viewer of this Python environment (``.venv/bin/semfuse`` runs with its folder off
    PATH), else None: PATH's."""
    beside = Path(sys.executable).with_name("rerun")
    return str(beside) if beside.is_file() else None


def _encoded(extension: str, image: np.ndarray) -> bytes:
    """``image`` compressed by OpenCV: ".jpg" at ``JPEG_QUALITY``, or lossless ".png" at the
    fastest level (a 640x480 depth image in a few ms, a tenth larger than the default's)."""
    if extension == ".jpg":
        params = [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY]
    else:
        params = [cv2.IMWRITE_PNG_COMPRESSION, 1]
    ok, data = cv2.imencode(extension, image, params)
    if not ok:
        raise ValueError(f"cannot encode an image of shape {image.shape} as {extension}")
    return data.tobytes()


def _ellipsoids(cov: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Half-axes (N, 3) at ``_SIGMA`` standard deviations and orientation quaternions (N, 4)
    xyzw of the ellipsoids of (N, 3, 3) covariances, in one batch."""
    cov = np.asarray(cov, dtype=np.float64).reshape(-1, 3, 3)
    w, v = np.linalg.eigh(0.5 * (cov + np.swapaxes(cov, 1, 2)))
    v[np.linalg.det(v) < 0, :, 0] *= -1.0  # right-handed axes
    return _SIGMA * np.sqrt(np.clip(w, 0.0, None)), Rotation.from_matrix(v).as_quat()

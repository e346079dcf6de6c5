"""RunRecorder: record short synthetic runs, then read the .rrd files back with rerun's loader."""

from __future__ import annotations

import os
import socket
import time
from collections import defaultdict
from pathlib import Path

import cv2
import numpy as np
import pytest
from rerun.chunk import RrdReader

from fusion.pipeline.observers import Recording
from fusion.recording import (
    COLUMN_ROWS,
    LIVE_TIMEOUT_S,
    MAX_CLOUD_POINTS,
    RunRecorder,
    Viewer,
    class_colour,
)
from semantic.mapping.semantic_map import SemanticMap
from semantic.types import CameraIntrinsics, Detection

N_FRAMES = 50
CAMERA = CameraIntrinsics(width=64, height=48, fx=50.0, fy=50.0, cx=32.0, cy=24.0)
OBJECTS = np.array([[0.1, 0.0, 1.5], [-0.2, 0.1, 2.0]])  # camera frame
DETECTIONS = [
    Detection("chair", 0.9, np.array([2.0, 3.0, 20.0, 30.0])),
    Detection("monitor", 0.7, np.array([30.0, 5.0, 60.0, 25.0])),
]


def _tiny_map(n_cloud: int) -> SemanticMap:
    """Three landmarks (two classes; the table above the camera, which looks up) and two
    keyframes sharing ``n_cloud`` cloud points."""
    classes = np.array(["chair", "chair", "table"])
    half = n_cloud // 2
    return SemanticMap(
        classes=classes,
        positions=np.array([[1.0, 0.0, 0.5], [2.0, 1.0, 0.5], [1.2, 0.1, 3.0]]),
        covariances=np.tile(np.eye(3) * 1e-3, (3, 1, 1)),
        observations=np.array([5, 3, 4]),
        descriptors=np.zeros((3, 8), dtype=np.uint8),
        descriptor_offsets=np.arange(4),
        keyframe_poses=np.tile(np.eye(4), (2, 1, 1)),
        cloud_points=np.random.default_rng(0).random((n_cloud, 3), dtype=np.float32),
        cloud_offsets=np.array([0, half, n_cloud]),
    )


def _pose(i: int) -> np.ndarray:
    """(4, 4) a camera on a circle, yawing about the world z axis."""
    a = 0.05 * i
    T = np.eye(4)
    T[:3, :3] = [[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]]
    T[:3, 3] = [np.cos(a), np.sin(a), 1.0]
    return T


def _record(rec: RunRecorder, t0: float, n: int, extra_metric: str) -> None:
    """``n`` frames at 30 Hz from ``t0``: fixes every 5th frame, accepted every 15th, dead
    reckoning from frame 30, no covariance from frame 45; two lifted objects per frame, the
    first matched to landmark 0 on fix frames."""
    rng = np.random.default_rng(1)
    for i in range(n):
        t = t0 + i / 30.0
        T = _pose(i)
        has_fix = i % 5 == 0
        covariance = np.eye(6) * 1e-3 if i < 45 else None
        rec.begin_frame(i, t, T)
        rec.log_estimate(T, "fused" if i < 30 else "imu_range_only", covariance)
        rec.log_status(f"frame {i}" + ("" if has_fix else ": no fix, too few objects"))
        if has_fix:
            rec.log_semantic(T, accepted=i % 15 == 0)
        image = rng.integers(0, 256, (CAMERA.height, CAMERA.width, 3), dtype=np.uint8)
        depth = np.full((CAMERA.height, CAMERA.width), 1.5, np.float32)
        rec.log_frame(image, depth, DETECTIONS, CAMERA)
        matches = np.array([[0, 0]]) if has_fix else np.zeros((0, 2), int)
        rec.log_objects(
            OBJECTS,
            np.tile(np.eye(3) * 1e-2, (2, 1, 1)),
            ["chair", "monitor"],
            matches,
            i % 15 == 0,
        )
        rec.log_scalars(
            {
                "position_error_m": 0.01 * i,
                "update_ms": 2.0,
                "inliers": 6 if has_fix else None,
                "innovation": 1.5 if has_fix else float("nan"),
                extra_metric: float(i),
            },
        )


class _Contents:
    """An .rrd's recording store read back: chunks per entity path (leading '/' dropped)."""

    def __init__(self, path: Path) -> None:
        reader = RrdReader(path)
        (self.store,) = reader.recordings()
        self.blueprints = reader.blueprints()
        self.temporal: dict[str, list] = defaultdict(list)
        self.static: dict[str, list] = defaultdict(list)
        for chunk in reader.stream().collect().stream():
            batch = chunk.to_record_batch()
            target = self.static if chunk.is_static else self.temporal
            target[chunk.entity_path.lstrip("/")].append(batch)
        self.blueprint_batches = [
            chunk.to_record_batch()
            for store in self.blueprints
            for chunk in reader.stream(store=store)
        ]

    def rows(self, entity: str, column: str) -> list:
        """Per-frame rows of ``column`` (each a list of instances), in time order."""
        batches = [b for b in self.temporal.get(entity, []) if column in b.schema.names]
        rows = [
            (t, v) for b in batches for t, v in zip(b["time"], b[column].to_pylist(), strict=True)
        ]
        return [v for _, v in sorted(rows, key=lambda tv: tv[0].value)]

    def static_value(self, entity: str, column: str) -> list:
        """The instances of a static ``column``."""
        (value,) = [
            b[column].to_pylist()[-1] for b in self.static[entity] if column in b.schema.names
        ]
        return value

    def static_or_first(self, entity: str, column: str) -> list:
        """A column's instances, static or of the first row that has it."""
        for batches in (self.static.get(entity, []), self.temporal.get(entity, [])):
            for b in batches:
                if column in b.schema.names:
                    return b[column].to_pylist()[0]
        raise KeyError(f"{entity}: no {column}")

    def times(self, entity: str) -> list:
        return sorted(t for b in self.temporal[entity] for t in b["time"].to_pylist())


@pytest.fixture(scope="module")
def sim_run(tmp_path_factory: pytest.TempPathFactory) -> _Contents:
    path = tmp_path_factory.mktemp("rrd") / "sim.rrd"
    gt_poses = np.stack([_pose(i) for i in range(N_FRAMES)])
    with RunRecorder(path, recording_name="sim run", image_every=10) as rec:
        rec.log_map(_tiny_map(n_cloud=120_000))
        rec.log_groundtruth(1000.0 + np.arange(N_FRAMES) / 30.0, gt_poses)
        _record(rec, 1000.0, N_FRAMES, "only_sim")
    return _Contents(path)


def test_static_map_groundtruth_and_name(sim_run: _Contents) -> None:
    landmarks = sim_run.static_value("world/map/landmarks", "Points3D:positions")
    assert len(landmarks) == 3
    ids = sim_run.static_value("world/map/landmarks", "Points3D:class_ids")
    assert ids[0] == ids[1] != ids[2]
    (context,) = sim_run.static_value("world", "AnnotationContext:context")
    infos = {i["label"]: i for i in (c["class_description"]["info"] for c in context)}
    assert set(infos) == {"chair", "table", "monitor"}  # map classes and detected ones
    r, g, b = class_colour("chair")
    assert infos["chair"]["color"] == (r << 24) | (g << 16) | (b << 8) | 0xFF
    assert infos["chair"]["id"] == ids[0]
    cloud = sim_run.static_value("world/map/cloud", "Points3D:positions")
    assert MAX_CLOUD_POINTS // 2 < len(cloud) <= MAX_CLOUD_POINTS
    (strip,) = sim_run.static_value("world/groundtruth", "LineStrips3D:strips")
    assert len(strip) == N_FRAMES
    assert "world/groundtruth" not in sim_run.temporal
    name = sim_run.static_value("__properties", "RecordingInfo:name")
    assert name == ["sim run"]


def test_per_frame_counts(sim_run: _Contents) -> None:
    expected_rows = {
        "position_error_m": N_FRAMES,
        "update_ms": N_FRAMES,
        "inliers": 10,
        "innovation": 10,  # NaN samples are skipped
        "only_sim": N_FRAMES,
    }
    for name, n in expected_rows.items():
        rows = sim_run.rows(f"metrics/{name}", "Scalars:scalars")
        assert len(rows) == n, name
    errors = sim_run.rows("metrics/position_error_m", "Scalars:scalars")
    np.testing.assert_allclose([v for (v,) in errors], 0.01 * np.arange(N_FRAMES))

    images = sim_run.rows("world/camera/image", "EncodedImage:blob")
    assert len(images) == N_FRAMES // 10
    boxes = sim_run.rows("world/camera/image/detections", "Boxes2D:half_sizes")
    assert [len(b) for b in boxes] == [2] * (N_FRAMES // 10)
    labels = sim_run.rows("world/camera/image/detections", "Boxes2D:labels")
    assert labels[0] == ["chair 0.90", "monitor 0.70"]
    pinhole = sim_run.static_value("world/camera/image", "Pinhole:resolution")
    assert pinhole == [[64.0, 48.0]]

    accepted = sim_run.rows("world/fixes/accepted", "Points3D:positions")
    rejected = sim_run.rows("world/fixes/rejected", "Points3D:positions")
    assert sum(map(len, accepted)) == 4  # frames 0, 15, 30, 45
    assert sum(map(len, rejected)) == 6
    np.testing.assert_allclose(accepted[1][0], _pose(15)[:3, 3], atol=1e-6)
    assert len(sim_run.rows("world/fixes/trajectory", "LineStrips3D:strips")) == 9

    fused = sim_run.rows("world/fused", "LineStrips3D:strips")
    assert len(fused) == N_FRAMES - 1
    np.testing.assert_allclose(fused[-1][0][1], _pose(N_FRAMES - 1)[:3, 3], atol=1e-6)
    colours = {c for (c,) in sim_run.rows("world/fused", "LineStrips3D:colors")}
    assert len(colours) == 2  # fused and dead-reckoning segments
    assert len(sim_run.rows("world/camera", "Transform3D:translation")) == N_FRAMES
    ellipsoids = sim_run.rows("world/camera/uncertainty", "Ellipsoids3D:half_sizes")
    assert [len(e) for e in ellipsoids] == [1] * 45 + [0]  # cleared once the covariance is gone
    np.testing.assert_allclose(ellipsoids[0][0], [3.0 * np.sqrt(1e-3)] * 3, rtol=1e-5)
    events = sim_run.rows("events", "TextLog:text")
    assert events == [["status: fused"], ["status: imu_range_only"]]
    status = sim_run.rows("status", "TextDocument:text")
    assert len(status) == N_FRAMES
    assert status[1] == ["frame 1: no fix, too few objects"]


def test_what_explains_a_frame(sim_run: _Contents) -> None:
    depth = sim_run.rows("world/camera/image/depth", "EncodedDepthImage:blob")
    assert len(depth) == N_FRAMES // 10  # at the images' stride
    (meter,) = sim_run.static_or_first("world/camera/image/depth", "EncodedDepthImage:meter")
    assert meter == 1000.0
    png = np.frombuffer(bytes(depth[0][0]), np.uint8)
    assert (cv2.imdecode(png, cv2.IMREAD_UNCHANGED) == 1500).all()  # millimetres

    objects = sim_run.rows("world/camera/objects", "Points3D:positions")
    assert len(objects) == N_FRAMES
    np.testing.assert_allclose(objects[0], OBJECTS, atol=1e-6)  # camera frame, under the pose
    ellipsoids = sim_run.rows("world/camera/objects/uncertainty", "Ellipsoids3D:half_sizes")
    np.testing.assert_allclose(ellipsoids[0], np.full((2, 3), 0.3), rtol=1e-5)

    # a line from the matched object, placed by the frame's pose, to its landmark; the other
    # set is cleared when a fix of the other kind follows
    accepted = sim_run.rows("world/matches/accepted", "LineStrips3D:strips")
    rejected = sim_run.rows("world/matches/rejected", "LineStrips3D:strips")
    start = _pose(0)[:3, :3] @ OBJECTS[0] + _pose(0)[:3, 3]
    np.testing.assert_allclose(accepted[0][0], [start, [1.0, 0.0, 0.5]], atol=1e-6)
    assert sum(1 for a in accepted if a) == 4 and sum(1 for r in rejected if r) == 6
    assert sum(1 for r in rejected if not r) >= 1  # cleared

    # landmarks in front of the camera and inside the image, projected: at frame 0 the table
    # (0.2, 0.1, 2.0) m from the camera, which looks up; the chairs are behind it
    projected = sim_run.rows("world/camera/image/landmarks", "Points2D:positions")
    np.testing.assert_allclose(projected[0], [[32.0 + 50 * 0.1, 24.0 + 50 * 0.05]], atol=1e-4)
    ids = sim_run.rows("world/camera/image/landmarks", "Points2D:class_ids")
    map_ids = sim_run.static_value("world/map/landmarks", "Points3D:class_ids")
    assert ids[0] == [map_ids[2]]


def test_frame_and_time_timelines(sim_run: _Contents) -> None:
    for entity in ("world/camera", "status", "world/camera/objects", "metrics/update_ms"):
        frames = sorted(f for b in sim_run.temporal[entity] for f in b["frame"].to_pylist())
        assert frames == list(range(N_FRAMES)), entity
        assert len(sim_run.times(entity)) == N_FRAMES


def test_chunks_are_batched(tmp_path: Path) -> None:
    """Frames logged over 2 s (10 of rerun's default flush ticks) land in one chunk per
    entity: the file needs no ``rerun rrd optimize``."""
    path = tmp_path / "slow.rrd"
    with RunRecorder(path) as rec:
        for i in range(40):
            rec.begin_frame(i, 1000.0 + i, _pose(i))
            rec.log_estimate(_pose(i), "fused", np.eye(6) * 1e-3)
            rec.log_scalars({"x": float(i)})
            time.sleep(0.05)
    contents = _Contents(path)
    chunks = {entity: len(batches) for entity, batches in contents.temporal.items()}
    assert chunks == dict.fromkeys(
        ("world/camera", "world/fused", "world/camera/uncertainty", "events", "metrics/x"), 1
    )


def test_per_frame_columns_are_sent_in_blocks_of_frames(tmp_path: Path) -> None:
    """The entities logged every frame go as columns, COLUMN_ROWS frames a chunk: every row
    keeps its frame, time and instances across the blocks, and an object set that empties
    is cleared by an empty row."""
    path = tmp_path / "long.rrd"
    n = 2 * COLUMN_ROWS + 7
    with RunRecorder(path) as rec:
        for i in range(n):
            rec.begin_frame(i, 1000.0 + i / 30.0, _pose(i))
            rec.log_status(f"frame {i}")
            k = 0 if i == n - 1 else 1 + i % 2
            rec.log_objects(OBJECTS[:k], np.tile(np.eye(3), (k, 1, 1)), ["chair"] * k, [], True)
            rec.log_scalars({"x": float(i)})
    contents = _Contents(path)
    translations = contents.rows("world/camera", "Transform3D:translation")
    np.testing.assert_allclose([t for (t,) in translations], [_pose(i)[:3, 3] for i in range(n)])
    frames = sorted(f for b in contents.temporal["status"] for f in b["frame"].to_pylist())
    assert frames == list(range(n))
    assert contents.rows("status", "TextDocument:text")[-1] == [f"frame {n - 1}"]
    objects = contents.rows("world/camera/objects", "Points3D:positions")
    assert [len(o) for o in objects] == [1 + i % 2 for i in range(n - 1)] + [0]
    labels = contents.rows("world/camera/objects", "Points3D:labels")
    assert labels[1] == ["chair", "chair"]
    assert [v for (v,) in contents.rows("metrics/x", "Scalars:scalars")] == list(range(n))


def test_blueprint_is_in_the_file(sim_run: _Contents) -> None:
    assert len(sim_run.blueprints) == 1
    origins = {
        o
        for b in sim_run.blueprint_batches
        if "ViewBlueprint:space_origin" in b.schema.names
        for (o,) in b["ViewBlueprint:space_origin"].to_pylist()
    }
    assert {"world", "world/camera/image", "metrics/position_error_m", "metrics"} <= origins
    history = [
        b
        for b in sim_run.blueprint_batches
        if "VisibleTimeRanges:ranges" in b.schema.names
        and b.schema.metadata[b"rerun:entity_path"].decode().endswith("/world/fused/visualizers")
    ]
    assert len(history) == 1
    # the entity tree, selection and time panels stay open (3: PanelState.Expanded)
    states = {
        b.schema.metadata[b"rerun:entity_path"].decode(): b[column].to_pylist()
        for b in sim_run.blueprint_batches
        for column in ("PanelBlueprint:state", "TimePanelBlueprint:state")
        if column in b.schema.names
    }
    expanded = [[3]]
    assert states == dict.fromkeys(
        ("/blueprint_panel", "/selection_panel", "/time_panel"), expanded
    )


def test_two_recorders_at_once_keep_their_own_data(tmp_path: Path) -> None:
    path_a, path_b = tmp_path / "a.rrd", tmp_path / "b.rrd"
    tum_t0 = 1305031102.175304
    with RunRecorder(path_a, recording_name="a") as rec_a:
        rec_b = RunRecorder(path_b, recording_name="b", image_every=5)
        for i in range(20):  # interleaved, as two runs stepped side by side
            rec_a.begin_frame(i, 1000.0 + i, None)
            rec_a.log_scalars({"only_a": float(i)})
            rec_b.begin_frame(i, tum_t0 + i, None)
            rec_b.log_scalars({"only_b": -float(i)})
            rec_b.log_frame(np.zeros((48, 64, 3), np.uint8), None, [], CAMERA)
        rec_b.close()
        rec_b.close()  # idempotent
    a, b = _Contents(path_a), _Contents(path_b)
    assert a.store.recording_id != b.store.recording_id
    assert a.static_value("__properties", "RecordingInfo:name") == ["a"]
    assert b.static_value("__properties", "RecordingInfo:name") == ["b"]
    assert set(a.temporal) == {"metrics/only_a"}
    assert set(b.temporal) == {
        "metrics/only_b",
        "world/camera/image",
        "world/camera/image/detections",
    }
    assert [v for (v,) in a.rows("metrics/only_a", "Scalars:scalars")] == list(range(20))
    assert [v for (v,) in b.rows("metrics/only_b", "Scalars:scalars")] == [-i for i in range(20)]
    assert len(b.rows("world/camera/image", "EncodedImage:blob")) == 4
    assert b.rows("world/camera/image/detections", "Boxes2D:half_sizes") == [[]] * 4
    # epoch-like times become timestamps, simulated ones durations
    assert b.times("metrics/only_b")[0].timestamp() == pytest.approx(tum_t0, abs=1e-6)
    assert a.times("metrics/only_a")[0].total_seconds() == pytest.approx(1000.0)


def test_rejects_bad_arguments(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="image_every"):
        RunRecorder(tmp_path / "x.rrd", image_every=0)
    with RunRecorder(tmp_path / "y.rrd") as rec:
        with pytest.raises(ValueError, match="poses"):
            rec.log_groundtruth(np.arange(3.0), np.zeros((3, 3, 4)))
        with pytest.raises(RuntimeError, match="begin_frame"):
            rec.log_scalars({"x": 1.0})


def test_connect_streams_to_a_viewer_and_keeps_the_file(tmp_path: Path) -> None:
    """``Viewer("connect", url)``: the run goes to the viewer at ``url`` and to its file."""
    import rerun as rr

    server = rr.RecordingStream("viewer stand-in")
    url = server.serve_grpc()  # a gRPC server as a viewer would host, in this process
    path = tmp_path / "live.rrd"
    with RunRecorder(path, recording_name="live", viewer=Viewer("connect", url)) as rec:
        rec.begin_frame(0, 1000.0, np.eye(4))
        rec.log_scalars({"x": 1.0})
    contents = _Contents(path)
    assert contents.rows("metrics/x", "Scalars:scalars") == [[1.0]]
    server.disconnect()


def test_spawn_starts_this_environments_viewer_and_keeps_the_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``Viewer("spawn")``: rerun's spawn is asked for the viewer beside this Python, and the
    run streams to it and to its file. The test machine has no display: the spawned viewer is
    a gRPC server in this process, on the port a spawned one listens on."""
    import rerun as rr

    import fusion.recording

    calls: list[dict] = []
    servers: list[rr.RecordingStream] = []

    def spawn(**kwargs) -> None:
        calls.append(kwargs)
        servers.append(rr.RecordingStream("viewer stand-in"))
        servers[-1].serve_grpc(grpc_port=9876)

    monkeypatch.setattr(fusion.recording.rr, "spawn", spawn)
    path = tmp_path / "live.rrd"
    with RunRecorder(path, recording_name="live", viewer=Viewer("spawn")) as rec:
        rec.begin_frame(0, 1000.0, np.eye(4))
        rec.log_scalars({"x": 1.0})
    assert len(calls) == 1 and calls[0]["hide_welcome_screen"] and not calls[0]["connect"]
    assert calls[0]["executable_path"] == fusion.recording._viewer_executable()
    assert _Contents(path).rows("metrics/x", "Scalars:scalars") == [[1.0]]
    servers[0].disconnect()


@pytest.mark.slow
def test_a_run_records_what_explains_each_frame(office, tmp_path: Path) -> None:
    """A fused office run's run.rrd read back: images, depth, objects, matches, status."""
    from fusion.config import load_config
    from fusion.pipeline.localize import run_sequence

    cfg = load_config(None, ["output.image_every=2"])
    summary = run_sequence(office.flight, office.map, cfg, "fused", tmp_path, progress=False)
    run = _Contents(summary.folder / "run.rrd")
    n = summary.frames
    assert len(run.rows("world/camera/image", "EncodedImage:blob")) == (n + 1) // 2
    assert len(run.rows("world/camera/image/depth", "EncodedDepthImage:blob")) == (n + 1) // 2
    objects = run.rows("world/camera/objects", "Points3D:positions")
    assert sum(1 for o in objects if o) >= 0.5 * n
    lines = run.rows("world/matches/accepted", "LineStrips3D:strips")
    assert sum(1 for x in lines if x) >= 0.5 * summary.localized
    assert run.rows("world/camera/image/landmarks", "Points2D:positions")
    status = [text for (text,) in run.rows("status", "TextDocument:text")]
    assert len(status) == n and all(text.startswith("**frame ") for text in status)
    assert any("fix:" in text and "accepted" in text for text in status)
    frames = sorted(f for b in run.temporal["status"] for f in b["frame"].to_pylist())
    assert frames == list(range(n))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_serve_hosts_the_run_for_viewers_elsewhere_and_keeps_the_file(
    tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    """``Viewer("serve")``: while the run lasts, a gRPC server on the given port that viewers
    on other machines connect to, and a web viewer page; the addresses on stderr; a taken port
    is one warning and the file alone."""
    import urllib.request

    from fusion.recording import _accepts

    grpc, web = _free_port(), _free_port()
    url = f"rerun+http://127.0.0.1:{grpc}/proxy"
    path = tmp_path / "served.rrd"
    with RunRecorder(path, viewer=Viewer("serve", url, web_port=web)) as rec:
        rec.begin_frame(0, 1000.0, np.eye(4))
        rec.log_scalars({"x": 1.0})
        assert _accepts(url, 2.0)
        with urllib.request.urlopen(f"http://127.0.0.1:{web}/", timeout=5) as page:
            assert page.status == 200
    assert _Contents(path).rows("metrics/x", "Scalars:scalars") == [[1.0]]
    err = capfd.readouterr().err
    assert "serving the run at rerun+http://" in err and f":{web}/?url=" in err

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", grpc))
        taken.listen()
        with pytest.warns(UserWarning, match="cannot be served"):
            rec = RunRecorder(tmp_path / "b.rrd", viewer=Viewer("serve", url, web_port=web))
        with rec:
            rec.begin_frame(0, 1000.0, np.eye(4))
            rec.log_scalars({"x": 2.0})
    assert _Contents(tmp_path / "b.rrd").rows("metrics/x", "Scalars:scalars") == [[2.0]]


def test_run_names_the_viewer_modes(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from fusion.cli import app

    args = ["run", str(tmp_path), "--map", str(tmp_path / "map.npz"), "--rerun", "web"]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 1
    assert "--rerun" in result.output and "'save', 'spawn', 'connect' or 'serve'" in result.output


def test_a_viewer_that_is_not_there_leaves_the_run_its_file(tmp_path: Path) -> None:
    """``connect`` to a closed port: one warning at the start, the file has everything, and
    closing is bounded (rerun's own flush would wait for ever)."""
    path = tmp_path / "live.rrd"
    started = time.monotonic()
    with pytest.warns(UserWarning, match="no rerun viewer answers at rerun\\+http://127.0.0.1:9/"):
        rec = RunRecorder(path, viewer=Viewer("connect", "rerun+http://127.0.0.1:9/proxy"))
    with rec:
        rec.begin_frame(0, 1000.0, np.eye(4))
        rec.log_scalars({"x": 1.0})
    assert time.monotonic() - started < 3 * LIVE_TIMEOUT_S
    assert _Contents(path).rows("metrics/x", "Scalars:scalars") == [[1.0]]


@pytest.mark.parametrize("full_disk", [False, True])
def test_a_viewer_that_accepts_and_then_stalls_never_holds_the_run(
    tmp_path: Path, full_disk: bool
) -> None:
    """A viewer that takes the connection and then reads nothing: rerun's disconnect would
    wait on it for ever (its flush returns). Closing warns once, within seconds, and the file
    is whole; with a full disk as well, the file's failure is the error, naming it."""
    import subprocess
    import sys

    path = tmp_path / "live.rrd"
    limit = "resource.setrlimit(resource.RLIMIT_FSIZE, (100_000, 100_000))" if full_disk else ""
    script = f"""
import resource, socket, threading
import numpy as np, rerun as rr
from pathlib import Path
from fusion.recording import RunRecorder, Viewer
from semantic.errors import InputError
{limit}
server = socket.socket()
server.bind(("127.0.0.1", 0))
server.listen(8)
held = []
def accept():
    while True:
        held.append(server.accept()[0])  # taken, never answered
threading.Thread(target=accept, daemon=True).start()
url = f"rerun+http://127.0.0.1:{{server.getsockname()[1]}}/proxy"
rec = RunRecorder(Path({str(path)!r}), camera_view=False, viewer=Viewer("connect", url))
points = np.random.default_rng(0).normal(size=(60_000, 3)).astype(np.float32)
rec.stream.log("cloud", rr.Points3D(points), static=True)
try:
    rec.close()
    print("closed")
except InputError as exc:
    print(exc)
"""
    started = time.monotonic()
    proc = subprocess.run(
        [sys.executable, "-c", script],
        capture_output=True,
        text=True,
        timeout=60,
        env={**os.environ, "RUST_LOG": "off"},
    )
    assert time.monotonic() - started < 40, "closing waited on the stalled viewer"
    assert proc.returncode == 0, proc.stderr
    warned = [ln for ln in proc.stderr.splitlines() if "UserWarning" in ln]
    assert len(warned) == 1 and "did not take the recording" in warned[0], proc.stderr
    if full_disk:
        assert proc.stdout.startswith(f"{path}: could not be written: it stopped growing")
    else:
        assert proc.stdout.strip() == "closed"
        assert path.read_bytes()[-12:-4] == b"RRF2FOOT"  # finished by rerun


def test_images_are_thinned_to_the_budget_depth_first(tmp_path: Path) -> None:
    """10 s at 30 Hz of noisy images (~6 kB of colour, ~8 kB of depth a frame) under a budget
    of 12 kB a second: the images stay within it (plus the one-second start), every kind of
    image still appears, colour more often than depth; without a budget every frame has both."""
    n, rate = 300, 12_000.0  # bytes per second
    rng = np.random.default_rng(2)
    paths = {"budget": tmp_path / "budget.rrd", "all": tmp_path / "all.rrd"}
    for name, path in paths.items():
        mb_per_min = rate * 60 / 1e6 if name == "budget" else 0.0
        with RunRecorder(path, image_mb_per_min=mb_per_min) as rec:
            for i in range(n):
                rec.begin_frame(i, 1000.0 + i / 30.0, _pose(i))
                image = rng.integers(0, 256, (CAMERA.height, CAMERA.width, 3), dtype=np.uint8)
                depth = rng.uniform(0.5, 4.0, (CAMERA.height, CAMERA.width)).astype(np.float32)
                rec.log_frame(image, depth, DETECTIONS, CAMERA)
    full = _Contents(paths["all"])
    assert len(full.rows("world/camera/image", "EncodedImage:blob")) == n
    assert len(full.rows("world/camera/image/depth", "EncodedDepthImage:blob")) == n
    thin = _Contents(paths["budget"])
    colour = thin.rows("world/camera/image", "EncodedImage:blob")
    depth = thin.rows("world/camera/image/depth", "EncodedDepthImage:blob")
    size = sum(len(b[0]) for b in colour) + sum(len(b[0]) for b in depth)
    assert size <= rate * (n / 30.0 + 1.0)
    assert n > len(colour) > len(depth) > 0
    assert len(thin.rows("world/camera/image/detections", "Boxes2D:half_sizes")) == n


def test_the_writer_thread_keeps_order_and_hands_its_failure_to_the_run(tmp_path: Path) -> None:
    """Steps are recorded off the run's thread in the order given; one that cannot be
    recorded fails the run at its next step (or at close), the recording still closed."""
    recording = Recording(tmp_path / "a.rrd", "a", CAMERA, None, None, None)
    seen: list[int] = []

    def record(step: int) -> None:
        if step == 3:
            raise ValueError("cannot encode step 3")
        seen.append(step)

    recording._record = record  # type: ignore[method-assign]
    for step in range(3):
        recording.on_step(step)  # type: ignore[arg-type]
    recording.on_step(3)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="step 3"):
        for step in range(4, 100):
            recording.on_step(step)  # type: ignore[arg-type]
            time.sleep(0.001)
        recording.close()
    recording.close()
    assert seen == [0, 1, 2] and (tmp_path / "a.rrd").stat().st_size > 0


def test_columns_refuse_ragged_rows_and_a_live_viewer_gets_the_newest_frame():
    """A row whose fields differ in length (rerun would drop its whole block) is an error;
    with a live viewer, the frame just logged is sent once half a second has passed, not
    when the next frame comes."""
    import rerun as rr

    from fusion.recording import LIVE_COLUMN_S, _Columns

    class Out:
        def __init__(self) -> None:
            self.sent: list[str] = []

        def send_columns(self, path: str, indexes: list, columns: object) -> None:
            self.sent.append(path)

    def indexes(frames: list[int], times: list[float]) -> list:
        return [rr.TimeColumn("frame", sequence=frames)]

    columns = _Columns(Out(), indexes, live=True)
    with pytest.raises(ValueError, match="differ in length"):
        columns.add("a", rr.Points3D, (0, 0.0), positions=np.zeros((2, 3)), labels=["x"])
    with pytest.raises(ValueError, match="fields"):
        columns.add("b", rr.Points3D, (0, 0.0), positions=np.zeros((1, 3)))
        columns.add("b", rr.Points3D, (1, 0.1), positions=np.zeros((1, 3)), labels=["x"])
    out = Out()
    columns = _Columns(out, indexes, live=True)
    columns.add("c", rr.Scalars, (0, 0.0), scalars=[1.0])
    columns.frame_done()
    assert out.sent == []  # sent just now (at creation): not due yet
    columns.sent_at -= LIVE_COLUMN_S
    columns.frame_done()
    assert out.sent == ["c"] and not columns.rows

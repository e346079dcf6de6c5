"""Detectors: YOLO decoding on hand-built ONNX models, FastestDet on real TUM frames, errors,
NMS and replay."""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path

import cv2
import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper, numpy_helper

from semantic.detect import (
    Detector,
    FastestDetDetector,
    Letterbox,
    ModelFormatError,
    ReplayDetector,
    YoloDetector,
    create_detector,
    nms_classwise,
)
from semantic.errors import ConfigError, InputError
from semantic.types import Detection

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
FASTESTDET = SHARED / "models" / "fastestdet" / "FastestDet.onnx"
DESK = SHARED / "data" / "tum_fr1_desk_9"
CABINET = SHARED / "data" / "tum_fr3_cabinet_kf"
NAMES3 = "{0: 'person', 1: 'cup', 2: 'tv'}"


def constant_model(
    path: Path,
    output: np.ndarray,
    input_shape: list[int | str] | None = None,
    output_shape: list[int | str] | None = None,
    names: str | None = NAMES3,
) -> Path:
    """An ONNX model that ignores its image input and always outputs ``output``."""
    image = helper.make_tensor_value_info(
        "images", TensorProto.FLOAT, input_shape or [1, 3, 320, 320]
    )
    result = helper.make_tensor_value_info(
        "output0", TensorProto.FLOAT, output_shape or list(output.shape)
    )
    node = helper.make_node(
        "Constant", [], ["output0"], value=numpy_helper.from_array(output.astype(np.float32))
    )
    graph = helper.make_graph([node], "constant", [image], [result])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 9  # within what the installed onnxruntime reads
    if names is not None:
        helper.set_model_props(model, {"names": names})
    onnx.save(model, path)
    return path


def yolo_output(anchors: list[tuple[tuple[float, float, float, float], list[float]]]) -> np.ndarray:
    """(1, 4+C, N) from per-anchor ((cx, cy, w, h), class scores)."""
    return np.array([[*box, *scores] for box, scores in anchors], dtype=np.float32).T[None]


# Letterbox coordinates of a 480x640 image in a 320x320 input: scale 0.5, 40 px bands top and
# bottom, so image = (input - (0, 40)) / 0.5.
ANCHORS = [
    ((160, 160, 100, 60), [0.9, 0.1, 0.0]),  # person (110,130,210,190) -> (220,180,420,300)
    ((165, 160, 100, 60), [0.8, 0.0, 0.0]),  # person, IoU 0.905 with the first: suppressed
    ((160, 160, 100, 60), [0.3, 0.7, 0.1]),  # cup on the same box: other class, kept
    ((100, 100, 20, 20), [0.1, 0.1, 0.2]),  # below the 0.25 threshold
    ((10, 40, 40, 20), [0.0, 0.0, 0.6]),  # tv (-10,30,30,50) -> (-20,-20,60,20), clipped
    ((260, 160, 100, 60), [0.5, 0.0, 0.0]),  # person touching the first (IoU 0): kept
    ((135, 160, 50, 60), [0.4, 0.0, 0.0]),  # person inside the first, IoU exactly 0.5: kept
    ((300, 300, 60, 60), [0.0, 0.0, 0.25]),  # exactly at the threshold: dropped (score > conf)
    ((310, 270, 40, 40), [0.0, 0.55, 0.0]),  # cup (290,250,330,290) -> (580,420,660,500), clipped
]
EXPECTED = [
    ("person", 0.9, [220, 180, 420, 300]),
    ("cup", 0.7, [220, 180, 420, 300]),
    ("tv", 0.6, [0, 0, 60, 20]),
    ("cup", 0.55, [580, 420, 640, 480]),
    ("person", 0.5, [420, 180, 620, 300]),
    ("person", 0.4, [220, 180, 320, 300]),
]


def assert_detections(found: list[Detection], expected: list[tuple[str, float, list]]) -> None:
    assert [d.class_name for d in found] == [e[0] for e in expected]
    assert [d.score for d in found] == pytest.approx([e[1] for e in expected], abs=1e-6)
    for d, (_, _, box) in zip(found, expected, strict=True):
        assert d.box.dtype == np.float64 and d.box.shape == (4,)
        np.testing.assert_array_equal(d.box, box)


@pytest.fixture
def yolo_model(tmp_path: Path) -> Path:
    return constant_model(tmp_path / "yolo.onnx", yolo_output(ANCHORS))


def test_yolo_decodes_letterbox_and_nms_exactly(yolo_model: Path) -> None:
    detector = create_detector("yolo", yolo_model, None, 0.25, 0.5)
    assert isinstance(detector, YoloDetector) and isinstance(detector, Detector)
    assert detector.class_names == ["person", "cup", "tv"]
    assert detector.input_hw == (320, 320)
    image = np.zeros((480, 640, 3), np.uint8)
    assert_detections(detector.detect(image, 0.0), EXPECTED)
    # a second frame reuses the buffers and gives the same answer
    assert_detections(detector.detect(image, 1.0), EXPECTED)


def test_yolo_max_detections_and_auto_kind(yolo_model: Path) -> None:
    detector = create_detector("auto", yolo_model, None, 0.25, 0.5, max_detections=3)
    assert isinstance(detector, YoloDetector)
    assert_detections(detector.detect(np.zeros((480, 640, 3), np.uint8), 0.0), EXPECTED[:3])


def test_yolo_dynamic_input_defaults_to_640(tmp_path: Path) -> None:
    output = yolo_output([((320, 320, 100, 60), [0.0, 0.8, 0.0])])
    path = constant_model(
        tmp_path / "dynamic.onnx",
        output,
        input_shape=["batch", 3, "height", "width"],
        output_shape=["batch", "channels", "anchors"],
    )
    detector = create_detector("auto", path, None, 0.25, 0.5)
    assert isinstance(detector, YoloDetector)
    assert detector.input_hw == (640, 640)
    # 480x640 fits 640x640 at scale 1 with 80 px bands: (270,290,370,350) -> (270,210,370,270)
    found = detector.detect(np.zeros((480, 640, 3), np.uint8), 0.0)
    assert_detections(found, [("cup", 0.8, [270, 210, 370, 270])])


def test_letterbox_preprocessing_matches_ultralytics(yolo_model: Path) -> None:
    detector = create_detector("yolo", yolo_model, None, 0.25, 0.5)
    image = np.zeros((480, 640, 3), np.uint8)
    image[..., 0] = 255  # pure blue in BGR
    detector.detect(image, 0.0)
    blob = detector._blob[0]  # (3, 320, 320), RGB
    assert Letterbox.fit((480, 640), (320, 320)) == Letterbox(0.5, 0, 40, 320, 240)
    grey = np.float32(114) / np.float32(255)
    np.testing.assert_array_equal(blob[:, :40], grey)  # top band
    np.testing.assert_array_equal(blob[:, 280:], grey)  # bottom band
    np.testing.assert_array_equal(blob[2, 40:280], 1.0)  # blue is the last channel in RGB
    np.testing.assert_array_equal(blob[:2, 40:280], 0.0)


def test_yolo_names_file_overrides_metadata(yolo_model: Path, tmp_path: Path) -> None:
    names = tmp_path / "names.txt"
    names.write_text("a\nb\nc\n")
    detector = create_detector("yolo", yolo_model, names, 0.25, 0.5)
    assert detector.class_names == ["a", "b", "c"]


def test_missing_model_names_the_path(tmp_path: Path) -> None:
    missing = tmp_path / "nope.onnx"
    with pytest.raises(InputError) as err:
        create_detector("auto", missing, None, 0.5, 0.5)
    assert err.value.path == missing and str(missing) in str(err.value)


def test_unloadable_model_is_an_input_error(tmp_path: Path) -> None:
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"not a protobuf")
    with pytest.raises(InputError, match="bad.onnx"):
        create_detector("yolo", bad, None, 0.5, 0.5)


@pytest.mark.parametrize(
    ("kind", "shape"),
    [("auto", (1, 10)), ("auto", (1, 4, 7)), ("yolo", (1, 85, 22, 22)), ("fastestdet", (1, 6, 8))],
)
def test_wrong_output_shape(tmp_path: Path, kind: str, shape: tuple[int, ...]) -> None:
    path = constant_model(tmp_path / "odd.onnx", np.zeros(shape, np.float32))
    with pytest.raises(ModelFormatError) as err:
        create_detector(kind, path, None, 0.5, 0.5)
    assert err.value.path == path and err.value.shape == shape
    assert "odd.onnx" in str(err.value) and "x".join(map(str, shape)) in str(err.value)


def test_names_file_count_mismatch(yolo_model: Path, tmp_path: Path) -> None:
    names = tmp_path / "two.names"
    names.write_text("person\ncup\n")
    with pytest.raises(InputError, match=r"2 class names, but model .*yolo.onnx outputs 3") as err:
        create_detector("yolo", yolo_model, names, 0.5, 0.5)
    assert err.value.path == names


def test_metadata_count_mismatch_and_missing_names(tmp_path: Path) -> None:
    output = yolo_output(ANCHORS)
    two = constant_model(tmp_path / "two.onnx", output, names="{0: 'a', 1: 'b'}")
    with pytest.raises(ModelFormatError, match="lists 2 classes, but the output has 3"):
        create_detector("yolo", two, None, 0.5, 0.5)
    unnamed = constant_model(tmp_path / "unnamed.onnx", output, names=None)
    with pytest.raises(ModelFormatError, match="no 'names' metadata"):
        create_detector("yolo", unnamed, None, 0.5, 0.5)
    # a literal parser only: an expression is rejected, never evaluated
    evil = constant_model(tmp_path / "evil.onnx", output, names="__import__('os').getcwd()")
    with pytest.raises(ModelFormatError, match="not a literal"):
        create_detector("yolo", evil, None, 0.5, 0.5)


def test_blank_line_inside_names_file(yolo_model: Path, tmp_path: Path) -> None:
    names = tmp_path / "gap.names"
    names.write_text("a\n\nc\n")
    with pytest.raises(InputError) as err:
        create_detector("yolo", yolo_model, names, 0.5, 0.5)
    assert err.value.line == 2


def test_factory_config_errors(yolo_model: Path) -> None:
    with pytest.raises(ConfigError, match="kind"):
        create_detector("ssd", yolo_model, None, 0.5, 0.5)
    with pytest.raises(ConfigError, match="model_path"):
        create_detector("yolo", None, None, 0.5, 0.5)
    with pytest.raises(ConfigError, match="conf_threshold"):
        create_detector("yolo", yolo_model, None, 1.5, 0.5)


def reference_nms(
    boxes: np.ndarray, scores: np.ndarray, classes: np.ndarray, threshold: float
) -> list[int]:
    """Textbook per-class greedy NMS with scalar arithmetic."""
    kept: list[int] = []
    for c in np.unique(classes):
        members = sorted(np.flatnonzero(classes == c), key=lambda i: (-scores[i], i))
        survivors: list[int] = []
        for i in members:
            a = boxes[i]
            for j in survivors:
                b = boxes[j]
                w = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
                h = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
                inter = w * h
                union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
                if inter / union > threshold:
                    break
            else:
                survivors.append(int(i))
        kept += survivors
    return sorted(kept, key=lambda i: (-scores[i], i))


@pytest.mark.parametrize("threshold", [0.3, 0.5, 0.7])
def test_nms_matches_reference(threshold: float) -> None:
    rng = np.random.default_rng(7)
    corners = rng.uniform(0, 200, (300, 2))
    boxes = np.hstack([corners, corners + rng.uniform(5, 60, (300, 2))])
    scores = np.round(rng.uniform(0, 1, 300), 2)  # rounding makes ties
    classes = rng.integers(0, 3, 300)
    expected = reference_nms(boxes, scores, classes, threshold)
    assert nms_classwise(boxes, scores, classes, threshold, 1000).tolist() == expected
    assert nms_classwise(boxes, scores, classes, threshold, 5).tolist() == expected[:5]


def test_nms_max_detections_counts_survivors() -> None:
    # ten near-copies outscore two separate boxes: the cap applies after suppression
    boxes = np.array([[0.0, 0, 10, 10]] * 10 + [[50, 50, 60, 60], [80, 80, 90, 90]])
    scores = np.linspace(0.9, 0.5, 12)
    kept = nms_classwise(boxes, scores, np.zeros(12, int), 0.5, 2)
    assert kept.tolist() == [0, 10]


def test_nms_degenerate_and_empty() -> None:
    boxes = np.array([[5.0, 5, 5, 5], [5, 5, 5, 5]])
    kept = nms_classwise(boxes, np.array([0.9, 0.8]), np.array([0, 0]), 0.5, 10)
    assert kept.tolist() == [0, 1]  # zero-area boxes overlap nothing
    empty = nms_classwise(np.zeros((0, 4)), np.zeros(0), np.zeros(0, int), 0.5, 10)
    assert empty.dtype == np.int64 and empty.size == 0


def test_replay_detector() -> None:
    cup = Detection("cup", 0.8, np.array([1.0, 2, 3, 4]))
    chair = Detection("chair", 0.6, np.array([5.0, 6, 7, 8]))
    t0, t1 = 1341841278.8427, 1341841279.5107
    replay = ReplayDetector({t1: [chair], t0: [cup, chair]})
    assert isinstance(replay, Detector)
    assert replay.class_names == ["chair", "cup"]
    image = np.zeros((4, 4, 3), np.uint8)
    assert replay.detect(image, t0) == [cup, chair]
    assert replay.detect(image, t0 + 9e-7) == [cup, chair]
    assert replay.detect(image, t1 - 9e-7) == [chair]
    assert replay.detect(image, t0 + 5e-6) == []
    assert replay.detect(image, 0.0) == [] and replay.detect(image, 2e9) == []
    replay.detect(image, t0).clear()  # callers get their own list
    assert replay.detect(image, t0) == [cup, chair]
    assert ReplayDetector({}).detect(image, t0) == []
    assert ReplayDetector({}, class_names=["cup"]).class_names == ["cup"]


needs_shared = pytest.mark.skipif(
    not (FASTESTDET.is_file() and DESK.is_dir() and CABINET.is_dir()),
    reason=f"real model and TUM frames not found under {SHARED} (the repo's sibling ../shared)",
)


@pytest.fixture(scope="module")
def fastestdet() -> FastestDetDetector:
    detector = create_detector("auto", FASTESTDET, None, 0.5, 0.45)
    assert isinstance(detector, FastestDetDetector)
    return detector


def boxes_of(found: list[Detection], classes: set[str]) -> list[np.ndarray]:
    return [d.box for d in found if d.class_name in classes]


def inside(box: np.ndarray, low: tuple[float, float, float, float], high: tuple) -> bool:
    return bool(np.all(box >= low) and np.all(box <= high))


@needs_shared
def test_fastestdet_layout_and_names(fastestdet: FastestDetDetector) -> None:
    assert fastestdet.input_hw == (352, 352)
    assert len(fastestdet.class_names) == 80
    assert fastestdet.class_names[:2] == ["person", "bicycle"]
    assert {"tvmonitor", "keyboard", "mouse", "laptop"} <= set(fastestdet.class_names)


@needs_shared
def test_fastestdet_desk_frame(fastestdet: FastestDetDetector) -> None:
    # checked by eye: the monitor fills the top left (x 0-215, y 10-250), the keyboard the
    # bottom left corner (x 0-130, y 300-480), the mouse sits between them near (70, 300)
    image = cv2.imread(str(DESK / "rgb" / "1305031453.459685.png"))
    found = fastestdet.detect(image, 1305031453.459685)
    assert all(d.score > 0.5 for d in found)
    assert [d.score for d in found] == sorted((d.score for d in found), reverse=True)
    (monitor,) = boxes_of(found, {"tvmonitor"})
    assert inside(monitor, (0, 0, 180, 200), (30, 50, 260, 290))
    (keyboard,) = boxes_of(found, {"keyboard"})
    assert inside(keyboard, (0, 260, 90, 440), (30, 330, 170, 480))
    (mouse,) = boxes_of(found, {"mouse"})
    assert inside(mouse, (10, 260, 80, 300), (60, 300, 140, 350))


@needs_shared
def test_fastestdet_desk_sequence(fastestdet: FastestDetDetector) -> None:
    # the mouse (left, y 270-360, drifting down as the camera moves) is boxed in all nine
    # frames; the monitor, top left, as "tvmonitor" or "laptop" in most of them
    monitor_frames = 0
    for path in sorted((DESK / "rgb").glob("*.png")):
        found = fastestdet.detect(cv2.imread(str(path)), float(path.stem))
        mice = boxes_of(found, {"mouse"})
        assert len(mice) == 1, path.name
        assert inside(mice[0], (0, 250, 60, 280), (70, 340, 150, 380)), path.name
        monitors = boxes_of(found, {"tvmonitor", "laptop"})
        monitor_frames += any(inside(b, (0, 0, 180, 200), (30, 90, 260, 300)) for b in monitors)
    assert monitor_frames >= 7


def iou(a: np.ndarray, b: np.ndarray) -> float:
    w = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    h = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    return w * h / ((a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - w * h)


@needs_shared
def test_fastestdet_cabinet_frames(fastestdet: FastestDetDetector) -> None:
    # COCO has no cabinet class: the model names it mostly "cell phone", but its top box
    # encloses the cabinet (checked by eye), matching the recorded YOLOv2 cabinet boxes
    recorded: dict[str, np.ndarray] = {}
    for line in (CABINET / "detections.txt").read_text().splitlines():
        if not line.startswith("#"):
            stamp, _, _, *box = line.split()
            recorded[stamp] = np.array(box, dtype=float)
    matches = 0
    for stamp, box in recorded.items():
        image = cv2.imread(str(CABINET / "rgb" / f"{stamp}.jpg"))
        found = fastestdet.detect(image, float(stamp))
        matches += bool(found) and iou(found[0].box, box) > 0.5
        for d in found:
            assert inside(d.box, (0, 0, 0, 0), (640, 480, 640, 480))
    assert matches >= 0.85 * len(recorded)


def test_shipped_fastestdet_is_package_data() -> None:
    folder = files("semantic.detect") / "models" / "fastestdet"
    assert (folder / "LICENSE.md").read_text(encoding="utf-8").startswith("BSD 3-Clause License")
    names = (folder / "coco.names").read_text(encoding="utf-8").split()
    detector = create_detector("auto", None, None, 0.5, 0.45)  # no model: the shipped one
    assert isinstance(detector, FastestDetDetector)
    assert detector.input_hw == (352, 352) and len(detector.class_names) == 80
    assert detector.class_names[:3] == names[:3] == ["person", "bicycle", "car"]
    with pytest.raises(ConfigError, match="needs a model file"):
        create_detector("yolo", None, None, 0.5, 0.45)


def test_shipped_fastestdet_detects_on_a_desk_frame(tum_desk: Path) -> None:
    shipped = create_detector("fastestdet", None, None, 0.5, 0.45)
    image = cv2.imread(str(tum_desk / "rgb" / "1305031453.459685.png"))
    found = shipped.detect(image, 1305031453.459685)
    # the boxes checked by eye in test_fastestdet_desk_frame
    (monitor,) = boxes_of(found, {"tvmonitor"})
    assert inside(monitor, (0, 0, 180, 200), (30, 50, 260, 290))
    (mouse,) = boxes_of(found, {"mouse"})
    assert inside(mouse, (10, 260, 80, 300), (60, 300, 140, 350))
    if FASTESTDET.is_file():  # the same network as the one in ../shared: the same boxes
        by_path = create_detector("fastestdet", FASTESTDET, None, 0.5, 0.45).detect(image, 0.0)
        assert [d.class_name for d in by_path] == [d.class_name for d in found]
        np.testing.assert_array_equal([d.box for d in by_path], [d.box for d in found])

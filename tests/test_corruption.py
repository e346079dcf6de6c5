"""Bad input and faults, as a hostile but realistic user makes them: each case damages a copy
of a tiny simulated sequence (6 frames), its map, or the command line, runs the CLI and
asserts exit status 1, no traceback, one line on stderr naming the file (and line, key,
topic or member), no partial output passed off as complete, nothing outside the output
folder touched."""

from __future__ import annotations

import io
import json
import os
import shutil
import struct
import subprocess
import sys
import threading
import zipfile
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from conftest import simulated
from typer.testing import CliRunner

from fusion.cli import app
from fusion.pipeline.results import make_result_folder
from semantic.errors import ConfigError, InputError
from semantic.mapping.semantic_map import SemanticMap

RUN = ["--mode", "semantic", "--set", "output.record=false"]


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    """A 1 s flight at 5 Hz, half-size images (JPEG colour, PNG depth)."""
    return simulated(tmp_path_factory.mktemp("tiny"), "office", "flight", 1.0, 5.0, seed=2)


def tiny_map(kind: str = "sift") -> SemanticMap:
    """A small valid map: 3 landmarks with descriptors of ``kind``, 2 keyframes with clouds."""
    rng = np.random.default_rng(0)
    width = {"sift": 128, "orb": 32}[kind]
    poses = np.tile(np.eye(4), (2, 1, 1))
    poses[1, :3, 3] = [0.5, 0.0, 0.0]
    a, b = (g.ravel() for g in np.meshgrid(np.linspace(0, 3, 40), np.linspace(0, 3, 40)))
    floor = np.stack([a, b, np.zeros_like(a)], axis=1)  # planes: ICP needs their normals
    wall = np.stack([np.zeros_like(a), a, b], axis=1)
    return SemanticMap(
        classes=np.array(["chair", "chair", "plant"]),
        positions=rng.uniform(0, 3, (3, 3)),
        covariances=np.tile(np.eye(3) * 1e-3, (3, 1, 1)),
        observations=np.array([5, 6, 7]),
        descriptors=rng.integers(0, 255, (6, width)).astype(np.uint8),
        descriptor_offsets=np.array([0, 2, 4, 6]),
        keyframe_poses=poses,
        cloud_points=np.concatenate([floor, wall]).astype(np.float32),
        cloud_offsets=np.array([0, len(floor), len(floor) + len(wall)]),
        info={"descriptor_kind": kind, "source": "test"},
    )


@dataclass
class Work:
    """A case's copies: the sequence, the map, and the output folder commands write into."""

    root: Path
    seq: Path
    map: Path
    out: Path

    def line_of(self, name: str, row: int) -> tuple[int, list[str]]:
        """(1-based line number, fields) of data row ``row`` of the sequence file ``name``."""
        lines = (self.seq / name).read_text().split("\n")
        data = [i for i, ln in enumerate(lines) if ln.strip() and not ln.startswith("#")]
        return data[row] + 1, lines[data[row]].split()

    def edit_line(self, name: str, line: int, text: str) -> None:
        lines = (self.seq / name).read_text().split("\n")
        lines[line - 1] = text
        (self.seq / name).write_text("\n".join(lines))

    def map_arrays(self) -> dict[str, np.ndarray]:
        with np.load(self.map) as data:
            return {k: data[k] for k in data.files}

    def write_map(self, arrays: dict[str, np.ndarray]) -> None:
        with self.map.open("wb") as f:
            np.savez(f, **arrays)

    def map_header(self, header: object) -> None:
        arrays = self.map_arrays()
        arrays["header"] = np.frombuffer(json.dumps(header).encode(), np.uint8)
        self.write_map(arrays)


@pytest.fixture
def work(tiny: Path, tmp_path: Path) -> Work:
    seq = tmp_path / "seq"
    shutil.copytree(tiny, seq)
    smap = tmp_path / "office.npz"
    tiny_map().save(smap)
    return Work(tmp_path, seq, smap, tmp_path / "out")


def error_lines(stderr: str) -> list[str]:
    """stderr's lines but the progress bars' (tqdm draws "NN%|...|", redrawn after \\r)."""
    return [ln for ln in stderr.split("\n") if ln.strip() and "%|" not in ln]


def snapshot(root: Path, skip: Path) -> dict[str, tuple[int, int]]:
    """(size, mtime) of every file under ``root`` but those under ``skip``."""
    out = {}
    for path in root.rglob("*"):
        if path.is_file() and not path.is_relative_to(skip):
            st = path.stat()
            out[str(path)] = (st.st_size, st.st_mtime_ns)
    return out


# --- the damage -------------------------------------------------------------------------


def set_calibration(key: str, value: str) -> Callable[[Work], list[str]]:
    def damage(w: Work) -> list[str]:
        path = w.seq / "calibration.yaml"
        lines = path.read_text().split("\n")
        at = next(i for i, ln in enumerate(lines) if ln.strip().startswith(f"{key}:"))
        indent = lines[at][: len(lines[at]) - len(lines[at].lstrip())]
        lines[at] = f"{indent}{key}: {value}"
        path.write_text("\n".join(lines))
        return ["calibration.yaml", f"camera.{key}"]

    return damage


def replace_file(name: str, text: str, *expect: str) -> Callable[[Work], list[str]]:
    def damage(w: Work) -> list[str]:
        (w.seq / name).write_text(text)
        return [name, *expect]

    return damage


def edit_row(name: str, row: int, edit: Callable[[list[str]], str], *expect: str):
    """Data row ``row`` of ``name`` rewritten; the error must name the file and its line."""

    def damage(w: Work) -> list[str]:
        line, fields = w.line_of(name, row)
        w.edit_line(name, line, edit(fields))
        return [f"{name}:{line}", *expect]

    return damage


def damage_image(name: str, row: int, make: Callable[[bytes], bytes], *expect: str):
    """The image on data row ``row`` of ``name`` replaced by ``make(its bytes)``."""

    def damage(w: Work) -> list[str]:
        line, fields = w.line_of(name, row)
        path = w.seq / fields[1]
        path.write_bytes(make(path.read_bytes()))
        return [f"{name}:{line}", fields[1], *expect]

    return damage


def garble(data: bytes) -> bytes:
    middle = len(data) // 2
    return data[:middle] + bytes(b ^ 0x5A for b in data[middle : middle + 64]) + data[middle + 64 :]


def huge_png(data: bytes) -> bytes:
    """The PNG's header claiming 20000x20000 pixels (its checksum fixed): 1 byte of file
    per 3 GB of pixels if it were decoded."""
    ihdr = b"IHDR" + struct.pack(">II", 20000, 20000) + data[24:29]
    return data[:12] + ihdr + struct.pack(">I", zlib.crc32(ihdr)) + data[33:]


def flip_png_byte(data: bytes) -> bytes:
    out = bytearray(data)
    out[len(out) // 2] ^= 0xFF
    return bytes(out)


def map_member(name: str, value: Callable[[np.ndarray], np.ndarray], *expect: str):
    def damage(w: Work) -> list[str]:
        arrays = w.map_arrays()
        arrays[name] = value(arrays[name])
        w.write_map(arrays)
        return ["office.npz", *expect]

    return damage


def with_nan(a: np.ndarray) -> np.ndarray:
    a = a.copy()
    a.reshape(-1)[0] = np.nan
    return a


def flip_member_byte(w: Work) -> list[str]:
    """A byte flipped inside the compressed positions member: zlib or CRC says no."""
    with zipfile.ZipFile(w.map) as z:
        info = z.getinfo("positions.npy")
    data = bytearray(w.map.read_bytes())
    start = info.header_offset + 30 + len(info.filename.encode()) + len(info.extra)
    data[start + info.compress_size // 2] ^= 0xFF
    w.map.write_bytes(bytes(data))
    return ["office.npz", "positions"]


def huge_member_shape(w: Work) -> list[str]:
    """The positions member's .npy header rewritten to claim 10^13 x 3 floats (218 TiB)."""
    with zipfile.ZipFile(w.map) as z:
        members = {name: z.read(name) for name in z.namelist()}
    positions = w.map_arrays()["positions"]
    npy = io.BytesIO()
    header = {"descr": positions.dtype.str, "fortran_order": False, "shape": (10**13, 3)}
    np.lib.format.write_array_header_2_0(npy, header)
    members["positions.npy"] = npy.getvalue() + positions.tobytes()
    with zipfile.ZipFile(w.map, "w", zipfile.ZIP_DEFLATED) as z:
        for name, data in members.items():
            z.writestr(name, data)
    return ["office.npz", "positions", "claims"]


def small_cloud(w: Work) -> list[str]:
    """A well-formed map whose clouds are too few points for ICP."""
    arrays = w.map_arrays()
    arrays["cloud_points"] = arrays["cloud_points"][:20]
    arrays["cloud_offsets"] = np.array([0, 10, 20])
    w.write_map(arrays)
    return ["office.npz", "clouds"]


def drop_member(name: str) -> Callable[[Work], list[str]]:
    def damage(w: Work) -> list[str]:
        arrays = w.map_arrays()
        del arrays[name]
        w.write_map(arrays)
        return ["office.npz", f"member {name} missing"]

    return damage


def map_header(header: object, *expect: str) -> Callable[[Work], list[str]]:
    def damage(w: Work) -> list[str]:
        w.map_header(header)
        return ["office.npz", *expect]

    return damage


def deep_header(w: Work) -> list[str]:
    arrays = w.map_arrays()
    arrays["header"] = np.frombuffer(b"[" * 100_000 + b"]" * 100_000, np.uint8)
    w.write_map(arrays)
    return ["office.npz", "header"]


def random_bytes_map(w: Work) -> list[str]:
    w.map.write_bytes(np.random.default_rng(0).bytes(4096))
    return ["office.npz", "not an .npz archive"]


def orb_map(w: Work) -> list[str]:
    tiny_map("orb").save(w.map)
    return ["office.npz", "orb descriptors", "sift", "frontend.descriptors.kind"]


def deep_yaml(w: Work) -> list[str]:
    (w.root / "deep.yaml").write_text("fusion: " + "[" * 1000 + "]" * 1000 + "\n")
    return ["deep.yaml"]


def big_yaml(w: Work) -> list[str]:
    (w.root / "big.yaml").write_text("x:\n" + "  - 1\n" * 300_000)
    return ["big.yaml", "bytes"]


def python_tag_yaml(w: Work) -> list[str]:
    (w.root / "tag.yaml").write_text("fusion: !!python/object/apply:os.system ['touch pwned']\n")
    return ["tag.yaml", "line 1"]


def out_is_file(w: Work) -> list[str]:
    """The output path (or a folder above it) is a file."""
    w.out.write_text("a file")
    return ["out"]


def out_is_folder(w: Work) -> list[str]:
    w.out.mkdir()
    return ["out"]


def nothing(w: Work) -> list[str]:
    return []


@dataclass(frozen=True)
class Case:
    damage: Callable[[Work], list[str]]
    args: Callable[[Work], list[str]]
    expect: tuple[str, ...] = ()


def run_args(w: Work) -> list[str]:
    return ["run", str(w.seq), "--map", str(w.map), "-o", str(w.out), *RUN]


def info_map(w: Work) -> list[str]:
    return ["info", str(w.map)]


def eval_args(w: Work, *options: str) -> list[str]:
    """The ground truth evaluated against itself."""
    return ["eval", str(w.seq / "groundtruth.txt"), str(w.seq / "groundtruth.txt"), *options]


def config_args(name: str) -> Callable[[Work], list[str]]:
    return lambda w: [*run_args(w), "--config", str(w.root / name)]


CASES: dict[str, Case] = {
    # calibration and config numbers: finite and in range
    "calibration cx nan": Case(set_calibration("cx", ".nan"), run_args, ("finite",)),
    "calibration fx inf": Case(set_calibration("fx", ".inf"), run_args, ("finite",)),
    "calibration cx outside": Case(set_calibration("cx", "5000"), run_args, ("image",)),
    "calibration fx text": Case(set_calibration("fx", "wide"), run_args),
    "--set inf": Case(
        nothing,
        lambda w: [*run_args(w), "--set", "fusion.keyframe_interval=.inf"],
        ("fusion.keyframe_interval", "finite"),
    ),
    "--set nested": Case(
        nothing,
        lambda w: [*run_args(w), "--set", "fusion.estimator=" + "[" * 100 + "]" * 100],
        ("fusion.estimator", "nested"),
    ),
    "config 1000 deep": Case(deep_yaml, config_args("deep.yaml")),
    "config 2 MB": Case(big_yaml, config_args("big.yaml")),
    "config python tag": Case(python_tag_yaml, config_args("tag.yaml")),
    # text files
    "rgb.txt empty": Case(replace_file("rgb.txt", "# nothing\n", "lists no image"), run_args),
    "rgb.txt absolute path": Case(
        edit_row("rgb.txt", 1, lambda f: f"{f[0]} /etc/passwd", "outside"), run_args
    ),
    "rgb.txt ../ path": Case(
        edit_row("rgb.txt", 1, lambda f: f"{f[0]} ../../../../etc/passwd", "outside"), run_args
    ),
    "info ../ path": Case(
        edit_row("rgb.txt", 1, lambda f: f"{f[0]} rgb/../../x.jpg", "outside"),
        lambda w: ["info", str(w.seq)],
    ),
    "rgb.txt missing image": Case(
        edit_row("rgb.txt", 2, lambda f: f"{f[0]} rgb/none.jpg", "not found"), run_args
    ),
    "rgb.txt nan stamp": Case(edit_row("rgb.txt", 3, lambda f: f"nan {f[1]}"), run_args),
    "rgb.txt three fields": Case(edit_row("rgb.txt", 3, lambda f: " ".join([*f, "x"])), run_args),
    "depth.txt duplicate stamp": Case(
        edit_row("depth.txt", 1, lambda f: f"1000.000000 {f[1]}", "timestamp"), run_args
    ),
    "imu.txt inf": Case(
        edit_row("imu.txt", 5, lambda f: " ".join([f[0], "inf", *f[2:]])), run_args
    ),
    "imu.txt text": Case(edit_row("imu.txt", 5, lambda f: " ".join([*f[:6], "x"])), run_args),
    # finite but no measurement: a time or a sensor value past any device's range
    "rgb.txt stamp 1e300": Case(
        edit_row("rgb.txt", 5, lambda f: f"1e300 {f[1]}", "timestamp", "implausible"), run_args
    ),
    "depth.txt stamp 1e300": Case(
        edit_row("depth.txt", 5, lambda f: f"1e300 {f[1]}", "implausible"), run_args
    ),
    "imu.txt acceleration 1e300": Case(
        edit_row("imu.txt", 5, lambda f: " ".join([*f[:4], "1e300", *f[5:]]), "acceleration"),
        run_args,
    ),
    "imu.txt rate 1e300": Case(
        edit_row("imu.txt", 5, lambda f: " ".join([f[0], "1e300", *f[2:]]), "angular rate"),
        run_args,
    ),
    "range.txt 1e300": Case(edit_row("range.txt", 2, lambda f: f"{f[0]} 1e300", "range"), run_args),
    "range.txt negative": Case(edit_row("range.txt", 2, lambda f: f"{f[0]} -1"), run_args),
    "groundtruth backwards": Case(
        edit_row("groundtruth.txt", 3, lambda f: " ".join(["999", *f[1:]])), run_args
    ),
    "detections score 2": Case(
        edit_row("detections.txt", 0, lambda f: " ".join([f[0], f[1], "2", *f[3:]]), "score"),
        run_args,
    ),
    "calibration.yaml missing key": Case(
        replace_file("calibration.yaml", "camera: {width: 320}\n", "camera.height"), run_args
    ),
    "calibration not rigid": Case(
        replace_file(
            "calibration.yaml",
            "camera: {width: 320, height: 240, fx: 262.5, fy: 262.5, cx: 160, cy: 120}\n"
            "T_body_camera: [[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]\n",
            "T_body_camera",
        ),
        run_args,
    ),
    "calibration depth_scale 0": Case(set_calibration("depth_scale", "0"), run_args),
    "groundtruth zero quaternion": Case(
        edit_row("groundtruth.txt", 2, lambda f: " ".join([*f[:4], "0", "0", "0", "0"])),
        run_args,
    ),
    "detections box reversed": Case(
        edit_row("detections.txt", 0, lambda f: " ".join([*f[:3], f[5], f[4], f[3], f[6]]), "box"),
        run_args,
    ),
    "rgb.txt not text": Case(
        lambda w: [(w.seq / "rgb.txt").write_bytes(b"\xff\xfe\x00\x81" * 64), "rgb.txt"][1:],
        run_args,
    ),
    "world nan position": Case(
        lambda w: [
            (w.root / "w.yaml").write_text(
                "name: w\nseed: 1\nroom: {size: [8, 6, 3]}\n"
                "free_area: {center: [4, 3], radii: [1, 1], height: [1, 2]}\n"
                "objects: [{class: chair, position: [.nan, 1, 0]}]\n"
            ),
            "w.yaml",
        ][1:],
        lambda w: ["simulate", str(w.root / "w.yaml"), "-o", str(w.out)],
        ("objects.0.position",),
    ),
    "eval estimate nan": Case(
        lambda w: [
            (w.root / "est.txt").write_text("1000 0 0 0 0 0 0 1\n1001 nan 0 0 0 0 0 1\n"),
            "est.txt:2",
        ][1:],
        lambda w: ["eval", str(w.root / "est.txt"), str(w.seq / "groundtruth.txt")],
    ),
    "plot metrics not json": Case(
        lambda w: [
            (w.root / "res").mkdir(),
            (w.root / "res" / "metrics.json").write_text("{oops"),
            (w.root / "res" / "trajectory.txt").write_text(""),
            "metrics.json",
        ][3:],
        lambda w: ["plot", str(w.root / "res"), "-o", str(w.out)],
    ),
    # images: decoded cleanly or an error naming the file and its list's line
    # half a JPEG: libjpeg decodes the lower rows flat grey and only warns
    "jpeg truncated": Case(damage_image("rgb.txt", 2, lambda d: d[: len(d) // 2]), run_args),
    "jpeg garbled": Case(damage_image("rgb.txt", 3, garble, "decode"), run_args),
    "jpeg empty": Case(damage_image("rgb.txt", 3, lambda d: b""), run_args),
    "text as image": Case(damage_image("rgb.txt", 3, lambda d: b"hello" * 100), run_args),
    "png flipped byte": Case(damage_image("depth.txt", 2, flip_png_byte, "decode"), run_args),
    "png truncated": Case(damage_image("depth.txt", 2, lambda d: d[: len(d) // 3]), run_args),
    "png 20000x20000": Case(damage_image("depth.txt", 1, huge_png, "20000x20000"), run_args),
    "jpeg as depth": Case(
        edit_row("depth.txt", 1, lambda f: f"{f[0]} rgb/1000.000000.jpg", "16-bit"), run_args
    ),
    # maps: checked fully on load
    "map random bytes": Case(random_bytes_map, info_map),
    "map flipped member byte": Case(flip_member_byte, info_map),
    "map member claiming 218 TiB": Case(huge_member_shape, info_map),
    "map header list": Case(map_header(["semfuse-map", 2], "JSON list"), info_map),
    "map header deep": Case(deep_header, info_map),
    "map version string": Case(
        map_header({"format": "semfuse-map", "version": "2"}, "version '2' is not a whole"),
        info_map,
    ),
    "map classes integers": Case(
        map_member("classes", lambda a: np.arange(len(a)), "classes", "int"), info_map
    ),
    "map covariance nan": Case(map_member("covariances", with_nan, "covariances"), info_map),
    "map covariance asymmetric": Case(
        map_member("covariances", lambda a: a + np.triu(np.ones((3, 3)), 1), "covariances"),
        info_map,
    ),
    "map keyframe rotation nan": Case(
        map_member("keyframe_poses", with_nan, "keyframe_poses"), info_map
    ),
    "map float descriptors": Case(
        map_member("descriptors", lambda a: a.astype(np.float32), "descriptors"), info_map
    ),
    "map cloud nan": Case(map_member("cloud_points", with_nan, "cloud_points"), info_map),
    "map offsets decreasing": Case(
        map_member("cloud_offsets", lambda a: a[::-1].copy(), "cloud_offsets"), info_map
    ),
    "map member missing": Case(drop_member("positions"), info_map),
    "map as run input": Case(map_member("cloud_points", with_nan, "cloud_points"), run_args),
    "map orb, config sift": Case(orb_map, run_args),
    "map cloud too small": Case(small_cloud, run_args),
    # output paths
    "run -o file": Case(out_is_file, run_args, ("is a file, not a folder",)),
    "run -o under file": Case(
        out_is_file,
        lambda w: ["run", str(w.seq), "--map", str(w.map), "-o", str(w.out / "r"), *RUN],
    ),
    "run -o /proc": Case(
        nothing,
        lambda w: ["run", str(w.seq), "--map", str(w.map), "-o", "/proc/semfuse", *RUN],
        ("/proc/semfuse",),
    ),
    "map -o folder": Case(
        out_is_folder, lambda w: ["map", str(w.seq), "-o", str(w.out)], ("folder",)
    ),
    "map -o under file": Case(
        out_is_file, lambda w: ["map", str(w.seq), "-o", str(w.out / "m.npz")]
    ),
    "map -o /proc": Case(
        nothing, lambda w: ["map", str(w.seq), "-o", "/proc/m.npz"], ("/proc/m.npz",)
    ),
    "simulate -o file": Case(
        out_is_file, lambda w: ["simulate", "office", "-o", str(w.out), "--duration", "1"]
    ),
    "export of a result folder without metrics.json": Case(
        lambda w: [
            (w.root / "res").mkdir(),
            (w.root / "res" / "trajectory.txt").write_text(""),
            "res",
        ][2:],
        lambda w: ["export", str(w.root / "res"), "-o", str(w.out / "bag")],
        ("result folder without its metrics.json",),
    ),
    "export -o under file": Case(
        out_is_file, lambda w: ["export", str(w.seq), "-o", str(w.out / "bag")]
    ),
    "eval --json under file": Case(
        out_is_file, lambda w: eval_args(w, "--json", str(w.out / "e.json"))
    ),
    # command-line numbers
    "simulate duration nan": Case(
        nothing,
        lambda w: ["simulate", "office", "-o", str(w.out), "--duration", "nan"],
        ("--duration",),
    ),
    "simulate duration inf": Case(
        nothing,
        lambda w: ["simulate", "office", "-o", str(w.out), "--duration", "inf"],
        ("--duration",),
    ),
    "simulate duration 1e-6": Case(
        nothing,
        lambda w: ["simulate", "office", "-o", str(w.out), "--duration", "1e-6"],
        ("--duration", "must lie in"),
    ),
    "simulate start 1e17": Case(
        nothing,
        lambda w: ["simulate", "office", "-o", str(w.out), "--set", "simulation.start_time=1e17"],
        ("simulation.start_time",),
    ),
    "simulate 1e12 false positives": Case(
        nothing,
        lambda w: [
            "simulate",
            "office",
            "-o",
            str(w.out),
            "--set",
            "simulation.detector.false_positive_rate=1e12",
        ],
        ("simulation.detector.false_positive_rate",),
    ),
    "simulate seed -1": Case(
        nothing,
        lambda w: ["simulate", "office", "-o", str(w.out), "--seed", "-1"],
        ("--seed",),
    ),
    "eval delta nan": Case(
        nothing,
        lambda w: eval_args(w, "--delta", "nan"),
        ("groundtruth.txt", "delta"),
    ),
    "map --poses of a sliver of the run": Case(
        lambda w: [
            (w.root / "short.txt").write_text(
                "\n".join((w.seq / "groundtruth.txt").read_text().splitlines()[:4]) + "\n"
            ),
            "seq",
        ][1:],
        lambda w: [
            "map",
            str(w.seq),
            "-o",
            str(w.out / "m.npz"),
            "--poses",
            str(w.root / "short.txt"),
        ],
        ("poses cover", "% of the frames"),
    ),
    "eval json onto a full disk": Case(
        nothing, lambda w: eval_args(w, "--json", "/dev/full", "--force"), ("/dev/full", "space")
    ),
    "a newline in a folder name": Case(
        nothing, lambda w: ["info", str(w.root / "two\nlines")], ("two\\nlines", "not found")
    ),
    # outputs that exist: refused without --force, never replaced in silence
    "eval json onto its own input": Case(
        nothing,
        lambda w: eval_args(w, "--json", str(w.seq / "groundtruth.txt")),
        ("groundtruth.txt: exists: not overwritten", "--force"),
    ),
    "map onto an existing map": Case(
        nothing,
        lambda w: ["map", str(w.seq), "-o", str(w.map)],
        ("office.npz: exists: not overwritten", "--force"),
    ),
}


@pytest.mark.parametrize("name", list(CASES))
def test_bad_input_is_one_line_error(work: Work, name: str) -> None:
    case = CASES[name]
    expect = [*case.damage(work), *case.expect]
    before = snapshot(work.root, work.out)
    result = CliRunner().invoke(app, case.args(work))
    stderr = result.stderr
    assert result.exit_code == 1, (result.exit_code, result.output, result.exception)
    assert isinstance(result.exception, SystemExit), result.exception
    assert "Traceback" not in result.output
    lines = error_lines(stderr)
    assert len(lines) == 1 and lines[0].startswith("error: "), stderr
    for text in expect:
        assert text in lines[0], (text, lines[0])
    assert snapshot(work.root, work.out) == before  # inputs and all else as they were
    assert not (work.root / "pwned").exists() and not Path("pwned").exists()
    assert_nothing_passed_as_complete(work.out)


def assert_nothing_passed_as_complete(out: Path) -> None:
    """No map or temporary map left, no ``latest``, no result folder marked complete."""
    if not out.is_dir():
        return
    assert not (out / "latest").exists()
    assert not list(out.rglob("*.part*"))
    for metrics in out.rglob("metrics.json"):
        assert json.loads(metrics.read_text())["status"] != "complete"


def test_a_run_that_fails_late_keeps_its_frames_and_says_so(work: Work) -> None:
    """A bad image at frame 4: the three frames before it stay written, the status says why,
    latest is not moved to it, and plot warns that the run is partial."""
    line, fields = work.line_of("rgb.txt", 4)
    (work.seq / fields[1]).write_bytes(b"garbage")
    result = CliRunner().invoke(app, run_args(work))
    (folder,) = work.out.iterdir()
    assert result.exit_code == 1
    assert error_lines(result.stderr)[0].endswith(
        f"; the 4 frames before are in {folder} (status: failed)"
    )
    assert f"rgb.txt:{line}" in result.stderr
    status = json.loads((folder / "metrics.json").read_text())["status"]
    assert status.startswith("failed: ") and f"rgb.txt:{line}" in status
    rows = [ln for ln in (folder / "measurements.txt").read_text().splitlines() if ln[0] != "#"]
    assert len(rows) == 4
    assert not (work.out / "latest").exists()
    plot = CliRunner().invoke(app, ["plot", str(folder)])
    assert plot.exit_code == 0, plot.output
    assert plot.stderr.startswith(f"warning: {folder}: partial results") and "failed" in plot.stderr


def test_interrupted_run_says_so_and_keeps_what_it_did(work: Work, monkeypatch) -> None:
    """Ctrl-C at frame 3: one line naming the folder, exit 130, status interrupted."""
    from semantic.io.tum import TumSequence

    read = TumSequence._read_color

    def interrupt_at_3(self, source, i):
        if i == 3:
            raise KeyboardInterrupt
        return read(self, source, i)

    monkeypatch.setattr(TumSequence, "_read_color", interrupt_at_3)
    result = CliRunner().invoke(app, run_args(work))
    assert result.exit_code == 130
    (folder,) = work.out.iterdir()
    assert error_lines(result.stderr) == [
        f"error: interrupted after 3 of 6 frames; what was done is in {folder} "
        "(status: interrupted)"
    ]
    assert json.loads((folder / "metrics.json").read_text())["status"] == "interrupted"
    assert not (work.out / "latest").exists()


def test_a_complete_run_moves_latest(work: Work) -> None:
    result = CliRunner().invoke(app, run_args(work))
    assert result.exit_code == 0, result.output
    (folder,) = (p for p in work.out.iterdir() if p.name != "latest")
    assert (work.out / "latest").resolve() == folder.resolve()
    assert json.loads((folder / "metrics.json").read_text())["status"] == "complete"
    assert CliRunner().invoke(app, ["plot", str(folder)]).stderr == ""
    again = CliRunner().invoke(app, ["plot", str(folder)])  # the figures are there now
    assert again.exit_code == 1 and "exists: not overwritten" in again.stderr
    assert CliRunner().invoke(app, ["plot", str(folder), "--force"]).exit_code == 0


def test_interrupted_map_save_leaves_no_temporary_file(work: Work, monkeypatch) -> None:
    def interrupted(*args, **kwargs):
        Path(args[0]).write_bytes(b"half a map")
        raise KeyboardInterrupt

    monkeypatch.setattr(np, "savez_compressed", interrupted)
    target = work.root / "new.npz"
    with pytest.raises(KeyboardInterrupt):
        tiny_map().save(target)
    assert sorted(p.name for p in work.root.iterdir()) == ["office.npz", "seq"]


def test_a_map_without_npz_suffix_is_still_a_map(work: Work) -> None:
    plain = work.root / "office_map"
    work.map.rename(plain)
    result = CliRunner().invoke(app, ["info", str(plain)])
    assert result.exit_code == 0 and "landmarks   3" in result.output


def test_a_long_sequence_name_still_makes_a_result_folder(tmp_path: Path) -> None:
    from fusion.pipeline.results import make_result_folder

    folder = make_result_folder(tmp_path, "s" * 245)
    assert folder.is_dir() and folder.name.startswith("s" * 200) and len(folder.name) <= 255


def test_result_folders_made_at_once_never_collide(tmp_path: Path) -> None:
    """Four threads making 100 folders each of the same sequence in the same second."""
    made: list[Path] = []
    errors: list[BaseException] = []

    def make() -> None:
        try:
            made.extend(make_result_folder(tmp_path, "seq") for _ in range(100))
        except BaseException as exc:  # noqa: BLE001 - the test reports it
            errors.append(exc)

    threads = [threading.Thread(target=make) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors and len(set(made)) == 400


@pytest.mark.parametrize(
    "damage",
    [damage_image("rgb.txt", 2, garble), damage_image("depth.txt", 2, flip_png_byte)],
    ids=["jpeg garbled", "png flipped byte"],
)
def test_decoder_noise_stays_off_stderr(work: Work, damage) -> None:
    """libjpeg and libpng write to file descriptor 2 themselves: a real process shows the
    one line only."""
    expect = damage(work)
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    cli = [sys.executable, "-m", "fusion.cli"]
    proc = subprocess.run(
        [*cli, *run_args(work)], capture_output=True, text=True, env=env, timeout=300
    )
    assert proc.returncode == 1
    lines = error_lines(proc.stderr)
    assert len(lines) == 1 and lines[0].startswith("error: ") and expect[0] in lines[0], proc.stderr


@pytest.fixture
def bag(work: Work, monkeypatch) -> Path:
    """The sequence as an .mcap without chunk checksums (as rosbags alone writes it), colour
    as JPEG: the bytes stored as they are."""
    from semantic.io import TumSequence, rosbag_writer

    monkeypatch.setattr(rosbag_writer, "stamp_chunk_crcs", lambda path: None)
    return rosbag_writer.write_sequence_bag(
        TumSequence(work.seq), work.root / "bag", "mcap", "jpeg"
    )


def test_a_garbled_image_in_a_bag_names_bag_topic_and_image(work: Work, bag: Path) -> None:
    """Bytes garbled inside the third JPEG message: the decoder's complaint is the error."""
    mcap = next(bag.glob("*.mcap"))
    data = bytearray(mcap.read_bytes())
    start = -1
    for _ in range(3):
        start = data.find(b"\xff\xd8\xff", start + 1)
    end = data.find(b"\xff\xd9", start)
    at = (start + end) // 2  # inside the entropy-coded scan
    data[at : at + 64] = bytes(b ^ 0x5A for b in data[at : at + 64])
    mcap.write_bytes(bytes(data))
    for command in ("run", "convert"):
        args = [command, str(bag), "-o", str(work.out / command)]
        if command == "run":
            args += ["--map", str(work.map), *RUN]
        result = CliRunner().invoke(app, args)
        assert result.exit_code == 1, result.output
        (line,) = error_lines(result.stderr)
        assert line.startswith("error: "), line
        assert str(bag) in line and "topic" in line and "decode" in line, line


def test_a_corrupt_db3_is_one_line(work: Work) -> None:
    from semantic.io import TumSequence
    from semantic.io.rosbag_writer import write_sequence_bag

    bag = write_sequence_bag(TumSequence(work.seq), work.root / "bag", "sqlite3")
    db3 = next(bag.glob("*.db3"))
    data = bytearray(db3.read_bytes())
    data[100:8192] = np.random.default_rng(1).bytes(8092)  # the header page and its schema
    db3.write_bytes(bytes(data))
    for args in (["info", str(bag)], ["run", str(bag), "--map", str(work.map), *RUN]):
        result = CliRunner().invoke(app, args)
        assert result.exit_code == 1, result.output
        (line,) = error_lines(result.stderr)
        assert line.startswith(f"error: {bag}"), line


@pytest.mark.parametrize(
    ("name", "status", "line"),
    [
        ("SIGINT", 130, "error: interrupted"),
        ("SIGTERM", 143, "error: interrupted (SIGTERM)"),
        ("SIGHUP", 129, "error: interrupted (SIGHUP)"),
    ],
)
def test_a_stop_signal_is_one_line_in_a_real_process(
    tmp_path: Path, name: str, status: int, line: str
) -> None:
    """A signal while simulate writes frames: the shell's exit status, one line, the frames
    so far kept (SIGTERM from a service manager, SIGHUP from a closed terminal, as Ctrl-C)."""
    import signal
    import time

    out = tmp_path / "sim"
    cli = [sys.executable, "-m", "fusion.cli", "simulate", "office", "-o", str(out)]
    # A test run started in the background inherits SIGINT ignored, and Python then leaves it
    # so: the child gets the default disposition back, as in a terminal.
    proc = subprocess.Popen(
        [*cli, "--duration", "60"],
        stderr=subprocess.PIPE,
        stdout=subprocess.DEVNULL,
        text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    deadline = time.monotonic() + 120
    while not (out / "rgb").is_dir() or len(list((out / "rgb").iterdir())) < 3:
        assert proc.poll() is None and time.monotonic() < deadline
        time.sleep(0.1)
    proc.send_signal(getattr(signal, name))
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == status
    assert error_lines(stderr) == [line]
    assert len(list((out / "rgb").iterdir())) >= 3
    info = CliRunner().invoke(app, ["info", str(out)])  # what is there reads, as partial
    assert info.exit_code == 0 and f"{out}: partial sequence" in info.stderr


def test_a_recording_onto_a_full_disk_fails_the_run_in_one_line_and_ends(work: Work) -> None:
    """A file-size limit stands in for a full disk (writes past it fail, as with no space):
    the text outputs fit, run.rrd does not. Rerun's writer stops at its first failed write
    and says nothing: the run must not wait for it for ever (nor at exit), must say so in one
    line naming the file, and must not call itself complete."""
    import resource
    import time

    def small_files() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (200_000, 200_000))

    cli = [sys.executable, "-m", "fusion.cli", *run_args(work)[:-2]]  # recording on
    started = time.monotonic()
    proc = subprocess.run(
        [*cli, "--set", "output.image_every=1"],
        capture_output=True,
        text=True,
        timeout=120,
        preexec_fn=small_files,
    )
    assert time.monotonic() - started < 90
    assert proc.returncode == 1
    (folder,) = work.out.iterdir()
    assert error_lines(proc.stderr) == [
        f"error: {folder / 'run.rrd'}: could not be written: it stopped growing at 200000 "
        f"bytes with data still to write (is the disk full?); the 6 frames before are in "
        f"{folder} (status: failed)"
    ]
    status = json.loads((folder / "metrics.json").read_text())["status"]
    assert status.startswith("failed: ") and "run.rrd: could not be written" in status


def test_a_result_file_onto_a_full_disk_is_named(work: Work) -> None:
    """A full disk fails at a write, whose error keeps no file name ("-: File too large"
    before): the line names the file."""
    import resource

    def small_files() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (4000, 4000))  # config.yaml is larger

    proc = subprocess.run(
        [sys.executable, "-m", "fusion.cli", *run_args(work)],
        capture_output=True,
        text=True,
        timeout=120,
        preexec_fn=small_files,
    )
    assert proc.returncode == 1
    (folder,) = work.out.iterdir()
    assert error_lines(proc.stderr) == [
        f"error: {folder / 'config.yaml'}: could not be written (File too large)"
    ]
    assert not (work.out / "latest").exists()


def _small_files(limit: int) -> Callable[[], None]:
    """A child's file-size limit (bytes), standing in for a full disk: writes past it fail
    with "File too large", as with no space, and keep no file name."""
    import resource

    return lambda: resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))


def _cli(args: list[str], limit: int) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "fusion.cli", *args],
        capture_output=True,
        text=True,
        timeout=120,
        preexec_fn=_small_files(limit),
    )


@pytest.mark.parametrize("storage", ["mcap", "sqlite3", "ros1"])
def test_an_export_onto_a_full_disk_names_the_bag_and_leaves_nothing(
    work: Work, storage: str
) -> None:
    """mcap and ROS 1 said "-: File too large", sqlite a 20-line traceback."""
    out = work.root / "bag"
    proc = _cli(["export", str(work.seq), "-o", str(out), "--storage", storage], 20_000)
    assert proc.returncode == 1
    (line,) = error_lines(proc.stderr)
    why = "disk I/O error" if storage == "sqlite3" else "File too large"  # at open or later
    assert line.startswith(f"error: {out}: ") and line.endswith(f"written ({why})"), line
    assert sorted(p.name for p in work.root.iterdir()) == ["office.npz", "seq"]


def test_a_convert_onto_a_full_disk_names_the_file_and_marks_the_folder(
    work: Work, bag: Path
) -> None:
    out = work.root / "converted"
    proc = _cli(["convert", str(bag), "-o", str(out)], 4_000)
    assert proc.returncode == 1
    (line,) = error_lines(proc.stderr)
    assert line.startswith(f"error: {out}/") and "File too large" in line, line
    assert (out / ".incomplete").is_file()  # never read back as whole


def test_a_map_onto_a_full_disk_names_the_file_and_keeps_the_old_one(
    work: Work, monkeypatch
) -> None:
    """numpy's savez fails at a write, where no file name is kept ("error: -: File too
    large" before)."""
    import errno

    before = work.map.read_bytes()

    def no_space(*args, **kwargs) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(np, "savez_compressed", no_space)
    with pytest.raises(InputError) as raised:
        tiny_map().save(work.map)
    assert str(raised.value) == f"{work.map}: could not be written (No space left on device)"
    assert work.map.read_bytes() == before
    assert sorted(p.name for p in work.root.iterdir()) == ["office.npz", "seq"]


def test_a_recording_cut_by_a_full_disk_is_an_error_not_a_file_without_its_end(
    tmp_path: Path,
) -> None:
    """Rerun's file writer stops at its first failed write and says nothing; closing then
    either waits on data that never leaves or returns on a file without rerun's footer (the
    estimated mapping's recording: cut at the limit, exit 0). Either is an error naming it."""
    path = tmp_path / "cut.rrd"
    script = (
        "import numpy as np, rerun as rr\n"
        "from pathlib import Path\n"
        "from fusion.recording import RunRecorder\n"
        "from semantic.errors import InputError\n"
        f"rec = RunRecorder(Path({str(path)!r}), camera_view=False)\n"
        "pts = np.random.default_rng(0).normal(size=(60_000, 3)).astype(np.float32)\n"
        "rec.stream.log('cloud', rr.Points3D(pts), static=True)\n"
        "try:\n"
        "    rec.close()\n"
        "except InputError as exc:\n"
        "    print(exc)\n"
    )
    proc = subprocess.run(
        [sys.executable, "-c", script],
        capture_output=True,
        text=True,
        timeout=60,
        preexec_fn=_small_files(100_000),
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith(f"{path}: could not be written: it "), proc.stdout
    assert "(is the disk full?)" in proc.stdout


def _signalled_midway(
    target: str, slowed: str, argv: list[str], started: Path, name: str
) -> tuple[int, str]:
    """The exit status and stderr of ``semfuse ARGV`` in a real process, sent signal ``name``
    half a second after its first call of ``target.slowed`` (each call made 0.4 s slower, so
    that the signal comes mid-work; the call touches ``started``)."""
    import signal
    import time

    module, cls = target.rsplit(".", 1)
    script = (
        "import sys, time\n"
        f"from {module} import {cls}\n"
        f"original = {cls}.{slowed}\n"
        "def slow(*args, **kwargs):\n"
        f"    open({str(started)!r}, 'w').close()\n"
        "    time.sleep(0.4)\n"
        "    return original(*args, **kwargs)\n"
        f"{cls}.{slowed} = slow\n"
        f"sys.argv = ['semfuse', *{argv!r}]\n"
        "from fusion.entry import main\n"
        "main()\n"
    )
    # A test run started in the background inherits SIGINT ignored: the child gets the
    # default disposition back, as in a terminal.
    proc = subprocess.Popen(
        [sys.executable, "-c", script],
        stderr=subprocess.PIPE,
        stdout=subprocess.DEVNULL,
        text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    deadline = time.monotonic() + 120
    while not started.exists():
        assert proc.poll() is None and time.monotonic() < deadline
        time.sleep(0.05)
    time.sleep(0.5)  # a frame or so in
    proc.send_signal(getattr(signal, name))
    _, stderr = proc.communicate(timeout=60)
    return proc.returncode, stderr


STOP_SIGNALS = pytest.mark.parametrize(
    ("name", "status", "suffix"),
    [("SIGINT", 130, ""), ("SIGTERM", 143, " (SIGTERM)"), ("SIGHUP", 129, " (SIGHUP)")],
)


@STOP_SIGNALS
def test_a_stop_signal_mid_run_is_one_line_and_keeps_the_frames(
    work: Work, name: str, status: int, suffix: str
) -> None:
    """A signal while `run` localizes (frames read slowly here, so it comes mid-run): the
    shell's status, one line naming the folder, metrics.json status interrupted, the frames
    done kept, latest not moved."""
    returncode, stderr = _signalled_midway(
        "semantic.io.tum.TumSequence", "_read_color", run_args(work), work.root / "started", name
    )
    assert returncode == status
    (folder,) = work.out.iterdir()
    (line,) = error_lines(stderr)
    assert line.startswith("error: interrupted after ") and line.endswith(
        f"what was done is in {folder} (status: interrupted){suffix}"
    ), line
    assert json.loads((folder / "metrics.json").read_text())["status"] == "interrupted"
    assert not (work.out / "latest").exists()


@pytest.mark.parametrize("command", ["map", "convert"])
@STOP_SIGNALS
def test_a_stop_signal_mid_map_or_convert_is_one_line_and_leaves_nothing_passed_off(
    work: Work, bag: Path, command: str, name: str, status: int, suffix: str
) -> None:
    """A signal while `map` reads frames (no map written, no old one touched) or `convert`
    writes them (the folder marked partial): the shell's status and one line."""
    if command == "map":
        out = work.root / "new.npz"
        target, slowed, argv = "semantic.io.tum.TumSequence", "_read_color", ["map", str(work.seq)]
    else:
        out = work.root / "converted"
        target, slowed, argv = (
            "semantic.io.writer.SequenceWriter",
            "add_encoded",
            ["convert", str(bag)],
        )
    returncode, stderr = _signalled_midway(
        target, slowed, [*argv, "-o", str(out)], work.root / "started", name
    )
    assert returncode == status
    (line,) = error_lines(stderr)
    assert line.startswith("error: interrupted") and line.endswith(suffix), line
    if command == "map":
        assert not out.exists() and not list(work.root.glob("*.part*"))
    else:
        assert (out / ".incomplete").is_file()


def test_two_simulations_into_one_folder_at_once_do_not_mix(tmp_path: Path) -> None:
    """Both start on the empty folder: one writes it whole, the other is refused."""
    from semantic.sim.simulate import simulate

    out = tmp_path / "sim"
    out.mkdir()
    outcomes: list[object] = []

    def one() -> None:
        try:
            outcomes.append(simulate("office", out, "flight", 0.5, progress=False))
        except (ConfigError, InputError) as exc:
            outcomes.append(exc)

    threads = [threading.Thread(target=one) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=300)
    errors = [o for o in outcomes if isinstance(o, ConfigError | InputError)]
    assert len(outcomes) == 2 and len(errors) == 1
    assert "another writer" in str(errors[0]) or "not empty" in str(errors[0])
    assert not (out / ".incomplete").exists()
    rows = [ln for ln in (out / "rgb.txt").read_text().splitlines() if not ln.startswith("#")]
    assert len(rows) == 16  # 0.5 s at 30 Hz, once


@pytest.mark.parametrize(
    ("index", "value", "key"), [(2, np.nan, "cx"), (0, np.inf, "fx"), (5, 1e6, "cy")]
)
def test_camera_info_numbers_are_checked_as_calibration_yaml_is(
    work: Work, index: int, value: float, key: str
) -> None:
    import dataclasses

    from test_rosbag import _rewrite

    from semantic.io import TumSequence
    from semantic.io.rosbag_writer import write_sequence_bag

    plain = write_sequence_bag(TumSequence(work.seq), work.root / "plain", "sqlite3")

    def bad_k(topic: str, msg):
        if topic.endswith("camera_info"):
            k = msg.k.copy()
            k[index] = value
            msg = dataclasses.replace(msg, k=k)
        return [(topic, msg)]

    bag = _rewrite(plain, work.root / "bad", bad_k)
    result = CliRunner().invoke(app, ["info", str(bag)])
    assert result.exit_code == 1, result.output
    (line,) = error_lines(result.stderr)
    assert line.startswith(f"error: {bag}: topic ") and f": {key}: " in line, line


def test_a_flipped_byte_in_an_mcap_of_raw_images_is_found(work: Work) -> None:
    """Raw bgr8 pixels have no format to break: the chunk checksum the bag writer stamps
    catches the flip for info, run and convert alike."""
    from semantic.io import TumSequence
    from semantic.io.rosbag_writer import write_sequence_bag

    bag = write_sequence_bag(TumSequence(work.seq), work.root / "bag", "mcap")
    mcap = next(bag.glob("*.mcap"))
    data = bytearray(mcap.read_bytes())
    data[len(data) // 2] ^= 0xFF
    mcap.write_bytes(bytes(data))
    for args in (
        ["info", str(bag)],
        ["run", str(bag), "--map", str(work.map), "-o", str(work.out / "r"), *RUN],
        ["convert", str(bag), "-o", str(work.out / "c")],
    ):
        result = CliRunner().invoke(app, args)
        assert result.exit_code == 1, (args, result.output)
        (line,) = error_lines(result.stderr)
        assert line.startswith(f"error: {bag}") and "checksum" in line, line


def test_library_warnings_do_not_break_the_one_line(work: Work, monkeypatch) -> None:
    """A warning (numpy's RuntimeWarning, say) is held back: after an error only the error
    shows, after success the warning on one line."""
    import warnings

    from semantic.errors import InputError

    load = SemanticMap.load

    def warn_then(path, *args):
        warnings.warn("invalid value encountered\nin divide", RuntimeWarning, stacklevel=1)
        if "bad" in str(path):
            raise InputError(path, "broken")
        return load(path, *args)

    monkeypatch.setattr(SemanticMap, "load", warn_then)
    ok = CliRunner().invoke(app, ["info", str(work.map)])
    assert ok.exit_code == 0 and "landmarks" in ok.stdout
    assert ok.stderr == "warning: RuntimeWarning: invalid value encountered in divide\n"
    bad = work.root / "bad.npz"
    shutil.copy(work.map, bad)
    failed = CliRunner().invoke(app, ["info", str(bad)])
    assert failed.exit_code == 1 and failed.stderr == f"error: {bad}: broken\n"


def test_a_frame_of_twenty_thousand_boxes_keeps_the_best_and_says_so(work: Work) -> None:
    """20,000 boxes in one frame (1 MB of detections.txt) took 6 GB in the matcher: the
    best-scored ``max_detections`` are kept, with one warning naming the file and the setting."""
    import resource

    path = work.seq / "detections.txt"
    line, fields = work.line_of("detections.txt", 0)
    rng = np.random.default_rng(0)
    rows = []
    for _ in range(20_000):
        x, y = rng.uniform(0, 600), rng.uniform(0, 440)
        rows.append(
            f"{fields[0]} {fields[1]} {rng.uniform(0.3, 0.9):.3f} {x:.1f} {y:.1f} "
            f"{x + 30:.1f} {y + 30:.1f}"
        )
    lines = path.read_text().splitlines()
    path.write_text("\n".join([*lines[:line], *rows, *lines[line:]]) + "\n")  # after its frame's
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    result = CliRunner().invoke(app, run_args(work))
    assert result.exit_code == 0, result.output
    assert "detections.txt: 1 frame(s) hold more than 100 boxes (at most 200" in result.stderr
    assert "frontend.detector.max_detections" in result.stderr
    grown_mb = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before) / 1024
    assert grown_mb < 1000

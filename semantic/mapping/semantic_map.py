"""The semantic map: landmarks (class, position, covariance, descriptors) and keyframe clouds.

Stored as one ``.npz`` of plain arrays plus a JSON header (no pickle), versioned.
"""

from __future__ import annotations

import json
import math
import zipfile
import zlib
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial import cKDTree

from semantic.errors import InputError
from semantic.frontend.residual import ResidualModel, SourceSampling
from semantic.io.output import os_error_text
from semantic.mapping.map_checks import check_descriptor_kind, check_map
from semantic.types import DepthNoise

FORMAT = "semfuse-map"
VERSION = 2  # 2: residual_model


@dataclass
class SemanticMap:
    """Landmarks in the world frame and the keyframe depth clouds used for ICP.

    Descriptors of landmark i are ``descriptors[offsets[i]:offsets[i + 1]]``; cloud points of
    keyframe k are ``cloud_points[cloud_offsets[k]:cloud_offsets[k + 1]]`` (world frame).
    """

    classes: np.ndarray  # (L,) str
    positions: np.ndarray  # (L, 3) m
    covariances: np.ndarray  # (L, 3, 3) m^2
    observations: np.ndarray  # (L,) frames each landmark was seen in
    descriptors: np.ndarray  # (D, dim) uint8
    descriptor_offsets: np.ndarray  # (L + 1,)
    keyframe_poses: np.ndarray  # (K, 4, 4) T_world_camera
    cloud_points: np.ndarray  # (P, 3) float32, world frame
    cloud_offsets: np.ndarray  # (K + 1,)
    # the point-to-plane residuals a correct pose leaves against the clouds, measured on
    # mapping frames at their known poses (icp.fit_residual_model): the sensor's depth noise
    # scaled by residual_scale (-), residual_floor (m) independent of range, and the error
    # shared within a cube, residual_shared times the sensor's noise (-)
    residual_scale: float = 1.0
    residual_floor: float = 0.0
    residual_shared: float = 0.0
    # where ICP lands from those frames' known poses: per-axis std of the rotation (deg) and
    # position (m) offsets (residual_fit.fix_spread), the error fixes share however many
    fix_spread_deg: float = 0.0
    fix_spread_m: float = 0.0
    info: dict = field(default_factory=dict)  # descriptor kind, source, settings
    _indexes: dict = field(default_factory=dict, repr=False, compare=False)

    def __len__(self) -> int:
        return len(self.classes)

    def landmark_descriptors(self, i: int) -> np.ndarray:
        return self.descriptors[self.descriptor_offsets[i] : self.descriptor_offsets[i + 1]]

    @cached_property
    def class_index(self) -> dict[str, tuple[np.ndarray, cKDTree]]:
        """Per class: landmark indices and a KD-tree over their positions."""
        out = {}
        for name in np.unique(self.classes):
            idx = np.flatnonzero(self.classes == name)
            out[str(name)] = (idx, cKDTree(self.positions[idx]))
        return out

    def descriptor_votes(
        self, class_name: str, desc: np.ndarray, ratio: float, kind: str = "sift"
    ) -> tuple[np.ndarray, np.ndarray]:
        """Landmarks of ``class_name`` voted for by the frame's descriptors (M, D), and the
        vote fractions, through an approximate nearest-neighbour index (randomised k-d trees
        over all the class's descriptors): cost grows with log of the map size, not with it.

        A descriptor votes for its nearest neighbour's landmark when that is closer than
        ``ratio`` times the nearest neighbour of any other landmark among its 4 nearest.
        """
        index, owner = self._descriptor_index(class_name, kind)
        if index is None or len(desc) == 0:
            return np.zeros(0, dtype=np.int64), np.zeros(0)
        query = np.sqrt(desc.astype(np.float32)) if kind == "sift" else desc
        k = min(4, len(owner))
        nearest, dist2 = index.knnSearch(np.ascontiguousarray(query), k, params={"checks": 32})
        nearest = nearest.reshape(len(desc), k)
        dist = np.sqrt(np.maximum(dist2.reshape(len(desc), k), 0.0))
        marks = owner[nearest]
        other = marks != marks[:, :1]
        has_other = other.any(axis=1)
        second = np.where(has_other, dist[np.arange(len(desc)), np.argmax(other, axis=1)], np.inf)
        votes = marks[dist[:, 0] < ratio * second, 0]
        ids, counts = np.unique(votes, return_counts=True)
        return ids, counts / len(desc)

    def _descriptor_index(self, class_name: str, kind: str):
        """(cv2.flann_Index or None, (D,) landmark of each indexed descriptor), built once."""
        key = (class_name, kind)
        if key not in self._indexes:
            self._indexes[key] = self._build_descriptor_index(class_name, kind)
        return self._indexes[key]

    def _build_descriptor_index(self, class_name: str, kind: str):
        idx = self.of_class(class_name)
        parts = [(i, self.landmark_descriptors(i)) for i in idx]
        parts = [(i, d) for i, d in parts if len(d)]
        if not parts:
            return None, np.zeros(0, dtype=np.int64)
        data = np.concatenate([d for _, d in parts])
        owner = np.concatenate([np.full(len(d), i) for i, d in parts])
        if kind == "sift":  # RootSIFT-like: square roots make L2 closer to Hellinger
            index = cv2.flann_Index(np.sqrt(data.astype(np.float32)), {"algorithm": 1, "trees": 4})
        else:  # LSH for binary descriptors
            index = cv2.flann_Index(
                data, {"algorithm": 6, "table_number": 6, "key_size": 12, "multi_probe_level": 1}
            )
        return index, owner

    def near(self, class_name: str, centre: np.ndarray, radius: float) -> np.ndarray:
        """Indices of landmarks of ``class_name`` within ``radius`` (m) of ``centre`` (3,)."""
        entry = self.class_index.get(class_name)
        if entry is None:
            return np.zeros(0, dtype=np.int64)
        idx, tree = entry
        return idx[np.asarray(tree.query_ball_point(centre, radius), dtype=np.int64)]

    def of_class(self, class_name: str) -> np.ndarray:
        entry = self.class_index.get(class_name)
        return entry[0] if entry is not None else np.zeros(0, dtype=np.int64)

    def summary(self) -> str:
        names, counts = np.unique(self.classes, return_counts=True)
        lo, hi = (self.positions.min(0), self.positions.max(0)) if len(self) else (np.zeros(3),) * 2
        per_class = ", ".join(f"{n} {c}" for n, c in zip(names, counts, strict=True))
        lines = [
            f"landmarks   {len(self)} ({per_class})",
            f"extent      x {lo[0]:.2f}..{hi[0]:.2f}  y {lo[1]:.2f}..{hi[1]:.2f}  "
            f"z {lo[2]:.2f}..{hi[2]:.2f} m",
            f"descriptors {len(self.descriptors)} {self.info.get('descriptor_kind', '?')}",
            f"keyframes   {len(self.keyframe_poses)} with {len(self.cloud_points)} cloud points",
            *self._residual_lines(),
            *self._pose_lines(),
        ]
        if "source" in self.info:
            lines.append(f"source      {self.info['source']}")
        return "\n".join(lines)

    def _pose_lines(self) -> list[str]:
        """How the mapping run's poses were had: given, or estimated (the graph's closures,
        error, landmark sigmas and, with ground truth, the trajectory's error)."""
        poses = self.info.get("poses")
        if not isinstance(poses, dict):
            return []
        if poses.get("source") != "estimated":
            return [f"poses       given ({poses.get('source', '?')})"]
        closures = poses["closures"]
        tried = ", ".join(
            f"{kind} {c['accepted']} accepted / {c['rejected']} rejected"
            for kind, c in closures.items()
        )
        lines = [
            f"poses       estimated: {poses['keyframes_kept']} of {poses['keyframes']} keyframes "
            f"kept ({poses['segments_kept']} of {poses['segments']} odometry segments); loop "
            f"closures {tried}; graph error {poses['graph_error']:.1f} over {poses['factors']} "
            "factors",
        ]
        sigma = poses.get("landmark_sigma_m")
        if sigma:
            lines.append(
                "            landmark std (largest axis) 10 / 50 / 90 %: "
                + " / ".join(f"{100 * s:.1f}" for s in sigma)
                + " cm"
            )
        if poses.get("ate_m") is not None:
            lines.append(
                f"            against ground truth, one rigid alignment: {100 * poses['ate_m']:.2f}"
                f" cm, {poses['ate_deg']:.2f} deg (RMSE)"
            )
        if poses.get("lag_s") is not None:
            lines.append(
                f"            turns as the ground truth did {1000 * poses['lag_s']:+.0f} ms "
                "before (a latency in calibration.yaml that much larger would remove it)"
            )
        return lines

    def _residual_lines(self) -> list[str]:
        """The ICP residual model as fitted and, when the header says how it was measured,
        its std beside the floor and the sensor's pixel noise of the mapping run."""
        head = (
            f"residuals   {self.residual_scale:.2g} x sensor noise + "
            f"{1000 * self.residual_floor:.1f} mm, {self.residual_shared:.2g} x sensor noise "
            "shared"
        )
        fit = self.info.get("residual_fit")
        if not isinstance(fit, dict):
            return [head]
        where = "held-out views" if fit["held_out"] else "views near the keyframes"
        head += f", fitted on {fit['views']} {where} ({fit['pairs']} pairs)"
        if not fit["pairs"]:
            head += ": too few, the sensor model as calibrated"
        sampling = SourceSampling(fit["focal_px"], fit["pixel_stride"], fit["voxel_size"])
        model = ResidualModel(
            DepthNoise(*fit["depth_noise"]),
            self.residual_scale,
            self.residual_floor,
            sampling=sampling,
        )
        z = np.array([1.0, 2.0, 3.0])

        def mm(values: np.ndarray) -> str:
            return " / ".join(f"{1000 * v:.1f}" for v in values)

        lines = [
            head,
            f"            std at 1 / 2 / 3 m: fitted {mm(model.fitted_sigma(z))} mm, floor "
            f"{mm(model.floor_sigma(z))} mm (a source point's pixels averaged), sensor "
            f"{mm(model.depth.sigma(z))} mm a pixel",
        ]
        spread_views = fit.get("fix_spread_views")
        if spread_views is not None:
            lines.append(
                f"fix spread  {self.fix_spread_deg:.2f} deg, {100 * self.fix_spread_m:.2f} cm per "
                f"axis: ICP from the known poses of {spread_views} of those views"
                + ("" if self.fix_floor.any() else " (too few aligned: not measured)")
            )
        return lines

    def save(self, path: Path) -> None:
        """Write the map through a temporary file beside it, removed on every failure (an
        interrupt included): ``path`` is the whole new map, the old one, or absent."""
        path = Path(path)
        if path.is_dir():
            raise InputError(path, "is a folder, not a map file to write")
        header = {"format": FORMAT, "version": VERSION, **self.info}
        tmp = path.with_suffix(".part.npz")
        try:
            np.savez_compressed(
                tmp,
                header=np.frombuffer(json.dumps(header).encode(), dtype=np.uint8),
                classes=self.classes.astype(str),
                positions=self.positions,
                covariances=self.covariances,
                observations=self.observations,
                descriptors=self.descriptors,
                descriptor_offsets=self.descriptor_offsets,
                keyframe_poses=self.keyframe_poses,
                cloud_points=self.cloud_points.astype(np.float32),
                cloud_offsets=self.cloud_offsets,
                residual_model=np.array(
                    [
                        self.residual_scale,
                        self.residual_floor,
                        self.residual_shared,
                        self.fix_spread_deg,
                        self.fix_spread_m,
                    ]
                ),
            )
            tmp.replace(path)
        except BaseException as exc:
            tmp.unlink(missing_ok=True)
            if isinstance(exc, OSError):  # a full disk says "-: File too large", no name
                raise InputError(path, f"could not be written ({os_error_text(exc)})") from None
            raise

    @classmethod
    def load(cls, path: Path, descriptor_kind: str | None = None) -> SemanticMap:
        """Read and fully check a map file (see ``map_checks``), and that its descriptors are
        of ``descriptor_kind`` when given (the front-end's); any fault is an InputError."""
        path = Path(path)
        if not path.is_file():
            raise InputError(path, "map file not found")
        arrays = _read_members(path)
        info = _read_header(path, arrays.pop("header", None))
        check_map(path, arrays, info)
        if descriptor_kind is not None:
            check_descriptor_kind(path, info, arrays["descriptors"], descriptor_kind)
        model = np.zeros(5)
        stored = arrays.pop("residual_model")
        model[: len(stored)] = stored  # older maps: no shared error, no spread measured
        scale, floor, shared, spread_deg, spread_m = (float(x) for x in model)
        return cls(
            **arrays,
            residual_scale=scale,
            residual_floor=floor,
            residual_shared=shared,
            fix_spread_deg=spread_deg,
            fix_spread_m=spread_m,
            info=info,
        )

    @property
    def fix_floor(self) -> np.ndarray:
        """(6,) std [rotation (rad) x 3, position (m) x 3] of the error a fix against this map
        makes from a correct start, as its mapping run measured it (zero: not measured)."""
        return np.array([np.deg2rad(self.fix_spread_deg)] * 3 + [self.fix_spread_m] * 3)


def _read_members(path: Path) -> dict[str, np.ndarray]:
    """Every member of the .npz as an array; a damaged one is named."""
    # np.load would take a non-zip file for a pickle and suggest allow_pickle
    if not zipfile.is_zipfile(path):
        raise InputError(path, "not a semfuse map (not an .npz archive)")
    _check_declared_sizes(path)
    arrays = {}
    try:
        with np.load(path, allow_pickle=False) as data:
            for name in data.files:
                try:
                    arrays[name] = data[name]
                except (OSError, ValueError, zipfile.BadZipFile, zlib.error, EOFError) as exc:
                    raise InputError(path, f"corrupt map: member {name} ({exc})") from None
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise InputError(path, f"not a semfuse map (cannot read: {exc})") from None
    return arrays


def _check_declared_sizes(path: Path) -> None:
    """Each member's .npy header against the member's size in the archive, before anything is
    allocated: a header claiming more bytes than the member holds is corrupt (np.load would
    first try to allocate them, terabytes for a damaged shape)."""
    try:
        with zipfile.ZipFile(path) as archive:
            for info in archive.infolist():
                with archive.open(info) as member:
                    fmt = np.lib.format
                    if fmt.read_magic(member) == (1, 0):
                        shape, _, dtype = fmt.read_array_header_1_0(member)
                    else:
                        shape, _, dtype = fmt.read_array_header_2_0(member)
                    claimed = math.prod(shape) * dtype.itemsize
                    if claimed > info.file_size:
                        raise InputError(
                            path,
                            f"corrupt map: member {info.filename} claims {shape} "
                            f"({claimed:.3g} bytes) in {info.file_size} bytes",
                        )
    except (OSError, ValueError, zipfile.BadZipFile, zlib.error, EOFError) as exc:
        raise InputError(path, f"not a semfuse map (cannot read: {exc})") from None


def _read_header(path: Path, raw: np.ndarray | None) -> dict:
    """The JSON header's fields other than format and version, both checked."""
    if raw is None:
        raise InputError(path, "not a semfuse map (no header)")
    try:
        header = json.loads(raw.tobytes().decode())
    except (ValueError, RecursionError):
        raise InputError(path, "corrupt map: header is not JSON") from None
    if not isinstance(header, dict):
        raise InputError(
            path, f"corrupt map: header is a JSON {type(header).__name__}, not an object"
        )
    if header.get("format") != FORMAT:
        raise InputError(path, f"not a semfuse map (format {header.get('format')!r})")
    version = header.get("version")
    if type(version) is not int:
        raise InputError(path, f"corrupt map: version {version!r} is not a whole number")
    if version != VERSION:
        raise InputError(path, f"map version {version} is not supported (need {VERSION})")
    return {k: v for k, v in header.items() if k not in ("format", "version")}

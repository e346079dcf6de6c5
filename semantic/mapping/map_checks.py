"""What a map file must hold to be used: each member's type, shape and values, checked when
the map is loaded so that a damaged map is an error naming the member, not a run that
quietly localizes nothing or fails deep inside matching or ICP."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from semantic.errors import InputError
from semantic.frontend.describe import DESCRIPTOR_BYTES
from semantic.geometry import is_rigid

# member: (numpy dtype kinds it may have, what that is in words)
MEMBER_KINDS: dict[str, tuple[str, str]] = {
    "classes": ("U", "class names (strings)"),
    "positions": ("f", "floats"),
    "covariances": ("f", "floats"),
    "observations": ("iu", "integers"),
    "descriptors": ("u", "uint8 descriptor bytes"),
    "descriptor_offsets": ("iu", "integers"),
    "keyframe_poses": ("f", "floats"),
    "cloud_points": ("f", "floats"),
    "cloud_offsets": ("iu", "integers"),
    "residual_model": ("f", "floats"),
}


def check_map(path: Path, arrays: dict[str, np.ndarray], info: dict) -> None:
    """A map file's members (by name) and its header's ``info``, all checked."""
    _check_members(path, arrays)
    _check_shapes(path, arrays)
    _check_values(path, arrays, info)


def _check_members(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Every member present, none unknown, each of its dtype (descriptors exactly uint8)."""
    for name, (kinds, what) in MEMBER_KINDS.items():
        if name not in arrays:
            raise InputError(path, f"corrupt map: member {name} missing")
        array = arrays[name]
        if array.dtype.kind not in kinds or (name == "descriptors" and array.dtype != np.uint8):
            raise InputError(
                path, f"corrupt map: member {name} holds {array.dtype} values, need {what}"
            )
    unknown = sorted(set(arrays) - set(MEMBER_KINDS))
    if unknown:
        raise InputError(path, f"corrupt map: unknown member {unknown[0]}")
    # Maps made before the shared error was measured hold 2 numbers, before the fixes'
    # spread was 3: those are 0 there.
    if arrays["residual_model"].shape not in ((2,), (3,), (5,)):
        raise InputError(path, "corrupt map: member residual_model must hold 2, 3 or 5 numbers")


def _check_shapes(path: Path, a: dict[str, np.ndarray]) -> None:
    """Each array's shape against the landmark and keyframe counts and its offsets."""
    n = len(a["classes"])
    k = len(a["keyframe_poses"])
    problems = [
        (a["classes"].ndim != 1, "classes"),
        (a["positions"].shape != (n, 3), "positions"),
        (a["covariances"].shape != (n, 3, 3), "covariances"),
        (a["observations"].shape != (n,), "observations"),
        (a["descriptors"].ndim != 2, "descriptors"),
        (a["keyframe_poses"].shape != (k, 4, 4), "keyframe_poses"),
        (a["cloud_points"].ndim != 2 or a["cloud_points"].shape[1:] != (3,), "cloud_points"),
    ]
    for bad, name in problems:
        if bad:
            raise InputError(path, f"corrupt map: inconsistent {name}")
    _check_offsets(path, "descriptor_offsets", a["descriptor_offsets"], n, len(a["descriptors"]))
    _check_offsets(path, "cloud_offsets", a["cloud_offsets"], k, len(a["cloud_points"]))


def _check_offsets(path: Path, name: str, offsets: np.ndarray, parts: int, total: int) -> None:
    """(parts + 1,) offsets from 0 to ``total``, never decreasing."""
    ok = (
        offsets.shape == (parts + 1,)
        and offsets[0] == 0
        and offsets[-1] == total
        and bool(np.all(np.diff(offsets) >= 0))
    )
    if not ok:
        raise InputError(path, f"corrupt map: inconsistent {name}")


def _check_values(path: Path, a: dict[str, np.ndarray], info: dict) -> None:
    """Finite numbers, covariances symmetric positive semi-definite, rigid keyframe poses,
    residual model >= 0, descriptors as wide as the kind the header names."""
    for name in ("positions", "covariances", "cloud_points", "residual_model"):
        if not np.all(np.isfinite(a[name])):
            raise InputError(path, f"corrupt map: {name} not finite")
    cov = a["covariances"]
    if len(cov) and (
        not np.allclose(cov, cov.transpose(0, 2, 1), rtol=1e-6, atol=1e-12)
        or np.linalg.eigvalsh(cov).min() < -1e-12
    ):
        raise InputError(path, "corrupt map: covariances not symmetric positive semi-definite")
    if np.any(a["observations"] < 0):
        raise InputError(path, "corrupt map: negative observations")
    bad = [i for i, T in enumerate(a["keyframe_poses"]) if not is_rigid(T, tol=1e-5)]
    if bad:
        raise InputError(path, f"corrupt map: keyframe_poses[{bad[0]}] is no rigid transform")
    if np.any(a["residual_model"] < 0):
        raise InputError(path, "corrupt map: negative residual_model")
    _check_residual_fit(path, info.get("residual_fit"))
    _check_poses(path, info.get("poses"))
    kind = info.get("descriptor_kind")
    width = a["descriptors"].shape[1]
    if kind is not None:
        if kind not in DESCRIPTOR_BYTES:
            raise InputError(path, f"corrupt map: unknown descriptor_kind {kind!r} in its header")
        if width != DESCRIPTOR_BYTES[kind]:
            raise InputError(
                path,
                f"corrupt map: {width}-byte descriptors, {kind} ones have {DESCRIPTOR_BYTES[kind]}",
            )


# The header's record of how the residual model was measured: field, (types, test, words).
_POSITIVE = (lambda v: v > 0, "a positive number")
_COUNT = (lambda v: v >= 0, "a count")
RESIDUAL_FIT_FIELDS = {
    "views": ((int,), *_COUNT),
    "pairs": ((int,), *_COUNT),
    "held_out": ((bool,), lambda v: True, "true or false"),
    "focal_px": ((int, float), *_POSITIVE),
    "pixel_stride": ((int,), *_POSITIVE),
    "voxel_size": ((int, float), *_POSITIVE),
}


def _check_residual_fit(path: Path, fit: object) -> None:
    """The header's ``residual_fit`` (absent in maps made before it was recorded)."""
    if fit is None:
        return
    if not isinstance(fit, dict):
        raise InputError(path, "corrupt map: residual_fit in its header is not an object")
    for name, (types, ok, words) in RESIDUAL_FIT_FIELDS.items():
        value = fit.get(name)
        if type(value) not in types or not np.isfinite(value) or not ok(value):
            raise InputError(path, f"corrupt map: residual_fit.{name} in its header is not {words}")
    noise = fit.get("depth_noise")
    if (
        not isinstance(noise, list)
        or len(noise) != 2
        or not all(type(v) in (int, float) and np.isfinite(v) and v >= 0 for v in noise)
    ):
        raise InputError(
            path, "corrupt map: residual_fit.depth_noise in its header is not 2 numbers >= 0"
        )
    spread_views = fit.get("fix_spread_views")  # absent in maps made before it
    if spread_views is not None and (type(spread_views) is not int or spread_views < 0):
        raise InputError(
            path, "corrupt map: residual_fit.fix_spread_views in its header is not a count"
        )


# The header's record of the mapping run's poses when they were estimated: field, types.
POSE_FIELDS = {
    "keyframes": (int,),
    "keyframes_kept": (int,),
    "segments": (int,),
    "segments_kept": (int,),
    "graph_error": (int, float),
    "factors": (int,),
}


def _check_poses(path: Path, poses: object) -> None:
    """The header's ``poses``: where the mapping poses came from, and when estimated, how."""
    if poses is None:
        return
    if not isinstance(poses, dict) or not isinstance(poses.get("source"), str):
        raise InputError(path, "corrupt map: poses in its header is not an object with a source")
    if poses["source"] != "estimated":
        return
    for name, types in POSE_FIELDS.items():
        value = poses.get(name)
        if type(value) not in types or not np.isfinite(value) or value < 0:
            raise InputError(path, f"corrupt map: poses.{name} in its header is not a count")
    closures = poses.get("closures")
    counts = (
        [c.get(k) for c in closures.values() for k in ("accepted", "rejected")]
        if (isinstance(closures, dict) and all(isinstance(c, dict) for c in closures.values()))
        else None
    )
    if counts is None or not all(type(v) is int and v >= 0 for v in counts):
        raise InputError(path, "corrupt map: poses.closures in its header are not counts")
    sigma = poses.get("landmark_sigma_m", [])
    if not isinstance(sigma, list):
        raise InputError(path, "corrupt map: poses.landmark_sigma_m in its header is no list")
    numbers = sigma + [poses[k] for k in ("ate_m", "ate_deg", "lag_s") if poses.get(k) is not None]
    if not all(type(v) in (int, float) and np.isfinite(v) for v in numbers):
        raise InputError(path, "corrupt map: poses in its header holds a value that is no number")


def check_descriptor_kind(path: Path, info: dict, descriptors: np.ndarray, kind: str) -> None:
    """A map's descriptors (its header ``info`` and (D, width) array) are the kind the
    front-end is configured to compute."""
    held = info.get("descriptor_kind")
    width = descriptors.shape[1]
    if (held is not None and held != kind) or (held is None and width != DESCRIPTOR_BYTES[kind]):
        what = held if held is not None else f"{width}-byte"
        raise InputError(
            path,
            f"the map holds {what} descriptors, the config asks for {kind} "
            "(frontend.descriptors.kind; or rebuild the map with it)",
        )

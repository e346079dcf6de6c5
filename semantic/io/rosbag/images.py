"""Image messages: which encodings are colour or depth, and decoding them to arrays."""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from semantic.io.images import decode_image, image_size
from semantic.io.rosbag.typestore import COMPRESSED

DEPTH_MM = 1000.0  # depth_scale of 16-bit depth: millimetres (REP 118)

# encoding -> (channels, conversion to BGR or None)
COLOR_ENCODINGS: dict[str, tuple[int, int | None]] = {
    "bgr8": (3, None),
    "rgb8": (3, cv2.COLOR_RGB2BGR),
    "bgra8": (4, cv2.COLOR_BGRA2BGR),
    "rgba8": (4, cv2.COLOR_RGBA2BGR),
    "mono8": (1, cv2.COLOR_GRAY2BGR),
}
DEPTH_ENCODINGS: dict[str, type[np.generic]] = {
    "16UC1": np.uint16,
    "mono16": np.uint16,
    "32FC1": np.float32,
}


def image_kind(msgtype: str, msg: Any) -> str:
    """'depth' or 'color', by encoding (Image) or format (CompressedImage)."""
    if msgtype == COMPRESSED:
        return "depth" if "compresseddepth" in msg.format.lower() else "color"
    return "depth" if msg.encoding in DEPTH_ENCODINGS else "color"


def check_encoding(role: str, msgtype: str, msg: Any) -> str | None:
    """Why the image message cannot be the role's (None when it can)."""
    if msgtype == COMPRESSED:
        fmt = msg.format
        depth = "compresseddepth" in fmt.lower()
        if role == "color" and depth:
            return f"format {fmt!r} is compressed depth, not colour"
        if role == "depth" and not depth:
            return f"format {fmt!r} is not compressedDepth"
        if depth and (not fmt.startswith(("16UC1", "mono16")) or "png" not in fmt):
            return f"format {fmt!r} is not supported (compressedDepth: 16UC1 or mono16 as png)"
        return None
    table = COLOR_ENCODINGS if role == "color" else DEPTH_ENCODINGS
    if msg.encoding not in table:
        return f"encoding {msg.encoding!r} is not supported ({role}: {', '.join(table)})"
    return None


def _pixels(msg: Any, dtype: type[np.generic], channels: int) -> np.ndarray:
    """(H, W, C) array of a raw Image, honouring its row step and byte order."""
    item = np.dtype(dtype).itemsize
    row = msg.width * channels * item
    if msg.step < row or len(msg.data) < msg.step * msg.height:
        raise ValueError(
            f"{len(msg.data)} bytes with step {msg.step} do not hold a {msg.width}x{msg.height} "
            f"{msg.encoding} image"
        )
    rows = np.asarray(msg.data, np.uint8)[: msg.step * msg.height].reshape(msg.height, msg.step)
    order = ">" if msg.is_bigendian else "<"
    wire = np.dtype(dtype).newbyteorder(order)
    values = np.ascontiguousarray(rows[:, :row]).view(wire)
    return values.reshape(msg.height, msg.width, channels).astype(dtype)


def _decompress(data: bytes, flags: int, size: tuple[int, int] | None) -> np.ndarray:
    """A compressed image, its header's (width, height) checked against ``size`` first."""
    found = image_size(data)
    if size is not None and found != size:
        raise ValueError(f"is {found[0]}x{found[1]}, the calibration says {size[0]}x{size[1]}")
    return decode_image(data, flags)


def decode_color(msgtype: str, msg: Any, size: tuple[int, int] | None = None) -> np.ndarray:
    """(H, W, 3) uint8 BGR image of an Image (``COLOR_ENCODINGS``) or CompressedImage (its
    header checked to be (width, height) ``size`` before it is decoded)."""
    if msgtype == COMPRESSED:
        return _decompress(bytes(msg.data), cv2.IMREAD_COLOR, size)
    if msg.encoding not in COLOR_ENCODINGS:
        raise ValueError(f"encoding {msg.encoding!r} is not a colour one")
    channels, conversion = COLOR_ENCODINGS[msg.encoding]
    image = _pixels(msg, np.uint8, channels)
    if conversion is None:
        return image
    return cv2.cvtColor(image if channels > 1 else image[:, :, 0], conversion)


def decode_depth(
    msgtype: str, msg: Any, depth_scale: float = DEPTH_MM, size: tuple[int, int] | None = None
) -> np.ndarray:
    """(H, W) float32 metres of an Image (``DEPTH_ENCODINGS``) or 16-bit compressedDepth PNG
    (``size`` as for ``decode_color``); 16-bit values are ``depth_scale`` units per metre,
    non-finite float depth becomes 0."""
    if msgtype == COMPRESSED:
        # compressed_depth_image_transport: a 12-byte header (format, two floats), then the PNG
        raw = _decompress(bytes(msg.data[12:]), cv2.IMREAD_UNCHANGED, size)
        if raw.dtype != np.uint16 or raw.ndim != 2:
            raise ValueError(f"{msg.format!r} data is no 16-bit single-channel PNG")
        return raw.astype(np.float32) / np.float32(depth_scale)
    if msg.encoding not in DEPTH_ENCODINGS:
        raise ValueError(f"encoding {msg.encoding!r} is not a depth one")
    dtype = DEPTH_ENCODINGS[msg.encoding]
    values = _pixels(msg, dtype, 1)[:, :, 0]
    if dtype is np.uint16:
        return values.astype(np.float32) / np.float32(depth_scale)
    return np.where(np.isfinite(values) & (values > 0), values, 0.0).astype(np.float32)

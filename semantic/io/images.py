"""Strict PNG and JPEG decoding: the size is read from the header before any pixel is
decoded, and what the decoder says on stderr (libjpeg patches a truncated or garbled JPEG
with grey and only warns) becomes an error instead of a stray line.

Errors are ValueErrors; the readers turn them into InputErrors naming the file and line, or
the bag, topic and message.
"""

from __future__ import annotations

import os
import struct
import sys
import tempfile
import threading
from collections.abc import Iterator
from contextlib import contextmanager

import cv2
import numpy as np

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_JPEG_SOI = b"\xff\xd8"
# start-of-frame markers, which hold the size: C0..CF but DHT (C4), JPG (C8), DAC (CC)
_JPEG_SOF = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}
# markers without a length field: TEM, RST0..7, SOI
_JPEG_BARE = frozenset([0x01, *range(0xD0, 0xD9)])

_capture_lock = threading.Lock()  # fd 2 is the process's: one capture at a time


def image_size(data: bytes) -> tuple[int, int]:
    """(width, height) from a PNG's IHDR chunk or a JPEG's start-of-frame marker."""
    if data.startswith(PNG_SIGNATURE):
        if len(data) < 24 or data[12:16] != b"IHDR":
            raise ValueError("PNG without its IHDR header")
        width, height = struct.unpack(">II", data[16:24])
        return int(width), int(height)
    if data.startswith(_JPEG_SOI):
        i = 2
        while i + 4 <= len(data):
            if data[i] != 0xFF:
                raise ValueError(f"corrupt JPEG header (no marker at byte {i})")
            marker = data[i + 1]
            if marker == 0xFF:  # fill byte
                i += 1
                continue
            if marker in _JPEG_BARE:
                i += 2
                continue
            if marker in _JPEG_SOF and i + 9 <= len(data):
                height, width = struct.unpack(">HH", data[i + 5 : i + 9])
                return int(width), int(height)
            i += 2 + struct.unpack(">H", data[i + 2 : i + 4])[0]
        raise ValueError("JPEG without a frame header (truncated?)")
    raise ValueError("neither a PNG nor a JPEG file")


def decode_image(data: bytes, flags: int) -> np.ndarray:
    """The image ``cv2.imdecode`` makes of ``data``; a decoder warning or failure is a
    ValueError with the decoder's words (libpng's benign warnings aside)."""
    with _decoder_messages() as messages:
        image = cv2.imdecode(np.frombuffer(data, np.uint8), flags)
    complaints = [m for m in messages if not m.startswith("libpng warning")]
    if image is None or complaints:
        said = "; ".join(complaints) or "the decoder gave up"
        raise ValueError(f"does not decode cleanly ({said})")
    return image


@contextmanager
def _decoder_messages() -> Iterator[list[str]]:
    """Lines C libraries write to file descriptor 2 meanwhile, kept from the terminal. Text
    with a carriage return is another thread's progress bar: passed on as it was."""
    messages: list[str] = []
    with _capture_lock, tempfile.TemporaryFile() as sink:
        sys.stderr.flush()
        saved = os.dup(2)
        os.dup2(sink.fileno(), 2)
        try:
            yield messages
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            sink.seek(0)
            text = sink.read().decode("utf-8", "replace")
    lines = text.split("\n")
    progress = [line for line in lines if "\r" in line]
    if progress:
        os.write(2, "\n".join(progress).encode())
    messages.extend(line.strip() for line in lines if line.strip() and "\r" not in line)

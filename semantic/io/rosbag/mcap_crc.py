"""Chunk checksums for the .mcap files rosbags writes: it leaves each chunk's CRC at 0 ("not
computed"), so a flipped byte in a raw image would read back as a changed pixel. With the
CRC in place rosbags' reader (like every MCAP reader) refuses the damaged chunk.

Kept over the ``mcap`` package: rosbags (0.11.9) writes CRC 0 with no option, and rewriting a bag
through mcap's writer copies every byte (1.4 s vs 0.1 s in place for 277 MB, measured)."""

from __future__ import annotations

import struct
import zlib
from pathlib import Path
from typing import BinaryIO

MAGIC = b"\x89MCAP0\r\n"
_CHUNK = 0x06
_DATA_END = 0x0F  # the data section ends: chunks come before it
_CHUNK_TIMES_SIZE = 24  # message_start_time, message_end_time, uncompressed_size (u64 each)


def stamp_chunk_crcs(path: Path) -> None:
    """Write the CRC32 of every uncompressed chunk of the .mcap file ``path`` in place."""
    with open(path, "r+b") as f:
        if f.read(len(MAGIC)) != MAGIC:
            raise ValueError(f"{path} is not an MCAP file")
        while header := f.read(9):
            if len(header) < 9:
                return
            opcode, length = struct.unpack("<BQ", header)
            start = f.tell()
            if opcode == _DATA_END:
                return
            if opcode == _CHUNK:
                _stamp(f, start)
            f.seek(start + length)


def _stamp(f: BinaryIO, start: int) -> None:
    """The CRC of the chunk record whose content starts at ``start`` (compressed ones are
    left as they are: rosbags writes them only when asked to compress)."""
    f.seek(start + _CHUNK_TIMES_SIZE)
    crc_at = f.tell()
    crc, name_length = struct.unpack("<II", f.read(8))
    compression = f.read(name_length)
    (records_length,) = struct.unpack("<Q", f.read(8))
    if crc or compression:
        return
    records = f.read(records_length)
    f.seek(crc_at)
    f.write(struct.pack("<I", zlib.crc32(records)))

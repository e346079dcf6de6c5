"""Space-separated, one-record-a-line text files of the TUM layout, with errors naming file:line."""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from semantic.errors import InputError
from semantic.io.output import os_error_text


@dataclass(frozen=True)
class Table:
    """The data lines of one text file: fields split on white space, with their line numbers;
    a table of numbers read by ``read_numbers`` holds them parsed instead (``values``)."""

    path: Path
    line_numbers: np.ndarray  # (N,) int, 1-based
    fields: list[list[str]]
    n_fields: int = 0  # fields per line (lets an empty table give (0, k) columns)
    values: np.ndarray | None = None  # (N, n_fields) float64, read_numbers' tables

    def __len__(self) -> int:
        return len(self.line_numbers)

    def floats(self, columns: slice) -> np.ndarray:
        """(N, k) float64 of the given columns; a non-number, NaN or inf is an error at its line."""
        if self.values is not None:
            return self._finite(self.values[:, columns])
        text = [f[columns] for f in self.fields]
        if not text:
            width = len(range(*columns.indices(self.n_fields)))
            return np.zeros((0, width), dtype=np.float64)
        try:
            values = np.array(text, dtype=np.float64)
        except ValueError:
            rows = []
            for line, row in zip(self.line_numbers, text, strict=True):
                try:
                    rows.append([float(x) for x in row])
                except ValueError as exc:
                    raise InputError(self.path, f"not a number ({exc})", int(line)) from None
            values = np.array(rows, dtype=np.float64)
        return self._finite(values.reshape(len(text), -1))

    def _finite(self, values: np.ndarray) -> np.ndarray:
        bad = ~np.isfinite(values).all(axis=1)
        if bad.any():
            line = int(self.line_numbers[np.argmax(bad)])
            raise InputError(self.path, "NaN or infinite value", line)
        return values

    def column(self, index: int) -> list[str]:
        return [f[index] for f in self.fields]

    def line_of(self, row: int) -> int:
        return int(self.line_numbers[row])


def read_table(path: Path, n_fields: int) -> Table:
    """Read a text file whose data lines have exactly ``n_fields`` fields ('#' starts a comment)."""
    if not path.is_file():
        raise InputError(path, "file not found")
    try:
        text = path.read_text(encoding="utf-8-sig")  # tolerate a BOM
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(path, f"cannot read ({exc})") from None
    numbers: list[int] = []
    fields: list[list[str]] = []
    # split on "\n" only: str.splitlines() also breaks at \f, \v, \x1c.., which would shift
    # the line numbers that errors report away from what an editor shows
    for number, raw in enumerate(text.split("\n"), start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split()
        if len(parts) != n_fields:
            raise InputError(path, f"expected {n_fields} fields, found {len(parts)}", number)
        numbers.append(number)
        fields.append(parts)
    return Table(path, np.array(numbers, dtype=np.int64), fields, n_fields)


_BOM = b"\xef\xbb\xbf"
_NO_DATA = np.frombuffer(b"#\n\r", np.uint8)  # what a comment or blank line starts with
_INDENT = np.frombuffer(b" \t", np.uint8)


def read_numbers(path: Path, n_fields: int) -> Table:
    """``read_table`` for files of numbers only (imu.txt, groundtruth.txt), parsed by numpy's
    C reader: a 40 MB file in about a second, without a Python object per field. Anything
    unusual (a line that is not numbers, indented lines, a wrong field count) is read again
    by ``read_table``, whose error names the line."""
    if not path.is_file():
        raise InputError(path, "file not found")
    try:
        raw = path.read_bytes().removeprefix(_BOM)
    except OSError as exc:
        raise InputError(path, f"cannot read ({exc})") from None
    lines = _data_line_numbers(raw)
    if lines is not None and len(lines) == 0:
        return Table(path, lines, [], n_fields, np.zeros((0, n_fields)))
    if lines is not None:
        try:
            values = np.loadtxt(io.BytesIO(raw), comments="#", ndmin=2, encoding="utf-8")
        except ValueError:
            values = None
        if values is not None and values.shape == (len(lines), n_fields):
            return Table(path, lines, [], n_fields, values)
    table = read_table(path, n_fields)
    table.floats(slice(0, n_fields))  # raises at the first line that is no number
    return table


def _data_line_numbers(raw: bytes) -> np.ndarray | None:
    """1-based numbers of the lines that hold data (not blank, not '#'), found without
    splitting the text; None when a line starts with white space (left to read_table)."""
    data = np.frombuffer(raw, np.uint8)
    starts = np.r_[0, np.flatnonzero(data == ord("\n")) + 1]
    starts = starts[starts < len(data)]
    first = data[starts]
    if np.isin(first, _INDENT).any():
        return None
    return (np.flatnonzero(~np.isin(first, _NO_DATA)) + 1).astype(np.int64)


# Finite is not enough: a time or a sensor value past these is no measurement (and overflows
# what the estimators compute from it).
MAX_TIMESTAMP_S = 1e10  # Unix seconds of the year 2286
MAX_ACCEL = 2000.0  # m/s^2: 200 g, beyond any MEMS accelerometer's range
MAX_GYRO = 200.0  # rad/s: 11,000 deg/s, beyond any MEMS gyro's
MAX_RANGE = 1000.0  # m, a rangefinder's


def bounded(table: Table, values: np.ndarray, limit: float, what: str) -> np.ndarray:
    """``values`` (N, k) of the table's rows, checked to lie within +-``limit``: the first
    that does not is an error at its line, naming ``what`` it is."""
    bad = ~(np.abs(values) <= limit).all(axis=1)
    if bad.any():
        row = int(np.argmax(bad))
        worst = values[row][np.argmax(np.abs(values[row]))]
        message = f"{what} {worst:.6g} is implausible (beyond +-{limit:g})"
        raise InputError(table.path, message, table.line_of(row))
    return values


def timestamps(table: Table, strictly_increasing: bool = True) -> np.ndarray:
    """(N,) timestamps of column 0, checked for range (at most ``MAX_TIMESTAMP_S``) and order
    (duplicates allowed only if not strict)."""
    t = bounded(table, table.floats(slice(0, 1)), MAX_TIMESTAMP_S, "timestamp (s)")[:, 0]
    step = np.diff(t)
    bad = step <= 0 if strictly_increasing else step < 0
    if bad.any():
        row = int(np.argmax(bad)) + 1
        kind = "duplicate" if step[row - 1] == 0 else "non-monotonic"
        raise InputError(
            table.path, f"{kind} timestamp {t[row]:.6f} after {t[row - 1]:.6f}", table.line_of(row)
        )
    return t


def write_table(path: Path, header: str, rows: list[str]) -> None:
    """Write rows under a '#'-commented header, atomically (see ``write_text_atomic``)."""
    lines = [f"# {h}" for h in header.splitlines()] + rows
    write_text_atomic(path, "\n".join(lines) + "\n")


def write_text_atomic(path: Path, text: str) -> None:
    """Write ``path`` through a temporary file beside it, removed on any failure: a crash or
    an interrupt leaves the old file or none, never half of one."""
    tmp = path.with_suffix(path.suffix + ".part")
    try:
        tmp.write_text(text, encoding="utf-8")
        tmp.replace(path)
    except BaseException as exc:
        tmp.unlink(missing_ok=True)
        if isinstance(exc, OSError) and exc.filename is None:  # a full disk: write keeps no name
            raise InputError(path, f"could not be written ({os_error_text(exc)})") from None
        raise


class LineFile:
    """A text file written a line at a time, each flushed at once (what a run did is there if
    it fails later); a failed write names the file (a full disk's error keeps no name)."""

    def __init__(self, path: Path, header: str = "") -> None:
        self.path = path
        self._file = open(path, "w", encoding="utf-8")  # noqa: SIM115 (kept open)
        if header:
            self.write("".join(f"# {h}\n" for h in header.splitlines()))

    def write(self, text: str) -> None:
        try:
            self._file.write(text)
            self._file.flush()
        except OSError as exc:
            raise InputError(self.path, f"could not be written ({os_error_text(exc)})") from None

    def close(self) -> None:
        try:
            self._file.close()
        except OSError:  # only after a failed write, which was raised: the rest cannot follow
            pass

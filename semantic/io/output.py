"""Output paths checked before the work that fills them: a map written after minutes of
mapping should not fail only then, because its path is a folder or cannot be written."""

from __future__ import annotations

import tempfile
from pathlib import Path

from semantic.errors import InputError


def check_output_file(path: Path) -> None:
    """``path`` can be written as a file: not a folder, its folder made (if absent) and
    writable, tried with a temporary file (permission bits say nothing to root, nor of /proc)."""
    path = Path(path)
    if path.is_dir():
        raise InputError(path, "is a folder, not a file to write")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=path.parent, prefix=f".{path.name}."):
            pass
    except OSError as exc:
        raise InputError(path, f"cannot be written ({os_error_text(exc)})") from None


def os_error_text(exc: OSError) -> str:
    """What an OSError means for a path, in words (mkdir's and open's are cryptic)."""
    # mkdir on a file is FileExistsError, anything below a file NotADirectoryError
    if isinstance(exc, FileExistsError | NotADirectoryError):
        return "it, or a folder above it, is a file, not a folder"
    return exc.strerror or str(exc)

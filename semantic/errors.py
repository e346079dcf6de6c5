"""Exception hierarchy shared by both packages; the CLI turns each into one line."""

from __future__ import annotations

from pathlib import Path


class SemfuseError(Exception):
    """Base of every error semfuse raises on purpose (bad input, bad config, failed stage)."""


class InputError(SemfuseError):
    """A file that is missing, unreadable or malformed; names the file and, if known, the line."""

    def __init__(self, path: str | Path, message: str, line: int | None = None) -> None:
        self.path = Path(path)
        self.line = line
        self.reason = message
        where = f"{self.path}:{line}" if line is not None else str(self.path)
        super().__init__(f"{where}: {message}")


class ConfigError(SemfuseError):
    """A config value that is unknown, out of range or of the wrong type; names file and key."""

    def __init__(self, source: str | Path, key: str, message: str) -> None:
        self.source = str(source)
        self.key = key
        self.reason = message
        super().__init__(f"{source}: {key}: {message}")


class CalibrationError(InputError):
    """Calibration that is missing or inconsistent with the sequence."""


class Interrupted(SemfuseError):
    """The user stopped a command (Ctrl-C); says what was kept. Exit status 130, as a shell's."""

    exit_code = 130

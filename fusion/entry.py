"""The ``semfuse`` console script: the CLI imported inside the Ctrl-C guard, so an interrupt
while its libraries load (a second or so) is one line and status 130, as any other; and one
after the command finished, while the interpreter shuts its libraries down, is one line too."""

from __future__ import annotations

import os
import signal
import sys

_STOPS = ("SIGINT", "SIGTERM", "SIGHUP")


def main() -> None:
    try:
        from fusion.cli import app
    except KeyboardInterrupt:
        sys.stderr.write("error: interrupted\n")
        raise SystemExit(130) from None
    try:
        app()
    finally:
        for name in _STOPS:
            if hasattr(signal, name):
                signal.signal(getattr(signal, name), _stopped_while_exiting)


def _stopped_while_exiting(signum: int, _frame: object) -> None:
    """The command is done and its files closed: say so and leave at once (raising would
    surface in whatever exit hook is running, as a traceback or as nothing at all)."""
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed or broken pipe: nothing left to save
            pass
    name = "" if signum == signal.SIGINT else f" ({signal.Signals(signum).name})"
    os.write(2, f"error: interrupted{name} while exiting; the command had finished\n".encode())
    os._exit(128 + signum)

"""The ``semfuse`` console script: the CLI imported inside the Ctrl-C guard, so an interrupt
while its libraries load (a second or so) is one line and status 130, as any other."""

from __future__ import annotations

import sys


def main() -> None:
    try:
        from fusion.cli import app
    except KeyboardInterrupt:
        sys.stderr.write("error: interrupted\n")
        raise SystemExit(130) from None
    app()

"""When a progress bar is drawn: asked for, and on a terminal."""

from __future__ import annotations


def bar_disabled(progress: bool) -> bool | None:
    """tqdm's ``disable`` for a bar asked for by ``progress``: None lets tqdm turn it off when
    stderr is no terminal (a notebook, a log file, CI), where each redraw would pile up as a
    line of output."""
    return None if progress else True

"""Progress through one bench section: a bar over its parts, the part running named beside it.

Drawn as every semfuse bar is (:func:`semantic.progress.bar_disabled`): only when asked for and
on a terminal, so a log of the suite holds the suite's own lines and no redraws.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import AbstractContextManager, contextmanager
from types import TracebackType

from tqdm import tqdm

from semantic.progress import bar_disabled


class Parts(AbstractContextManager):
    """A tqdm bar over a section's ``total`` parts; each runs inside :meth:`part`."""

    def __init__(self, section: str, total: int, progress: bool = False) -> None:
        self._bar = tqdm(
            total=total, desc=section, unit="part", leave=False, disable=bar_disabled(progress)
        )

    @contextmanager
    def part(self, name: str) -> Iterator[None]:
        """One part: named beside the bar while it runs, counted when it ends."""
        self._bar.set_postfix_str(name)
        yield
        self._bar.update()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self._bar.close()

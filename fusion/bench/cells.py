"""Table cells of the bench's reports: one way to write a figure, a share, a pair and a
target met, "-" where a figure was not measured."""

from __future__ import annotations


def num(x: float | None, scale: float = 1.0, digits: int = 2) -> str:
    """``x`` scaled (e.g. 100: m to cm) to ``digits`` decimals."""
    return "-" if x is None else f"{scale * x:.{digits}f}"


def pct(x: float | None) -> str:
    """A share as a percentage, one decimal."""
    return "-" if x is None else f"{100 * x:.1f} %"


def pair(a: float | None, b: float | None, scale: float = 100.0) -> str:
    """'a / b', ``a`` scaled (position m to cm) and ``b`` as it is (rotation deg)."""
    return "-" if a is None or b is None else f"{scale * a:.2f} / {b:.2f}"


def yes(ok: bool) -> str:
    return "yes" if ok else "**no**"


def met_rows(targets: dict[str, bool]) -> list[str]:
    """A '| target | met |' row per target."""
    return [f"| {name} | {yes(ok)} |" for name, ok in targets.items()]

"""The base of every bench result: a pydantic model that results.json is a dump of.

Absent figures are None in the model and left out of results.json (``dump``), so a figure a
run could not measure is never written as a zero, and an older results.json still reads.
"""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict


class Record(BaseModel):
    """A bench result. Field aliases keep results.json's keys where they are not names
    (``recall_0.1``, ``wrong fixes``)."""

    model_config = ConfigDict(extra="forbid", populate_by_name=True)

    def dump(self) -> dict[str, Any]:
        """The JSON form written to results.json."""
        return self.model_dump(mode="json", by_alias=True, exclude_none=True)


class Skipped(Record):
    """A part of a section not measured, and why (e.g. its data or model absent)."""

    skipped: str

    @property
    def why(self) -> str:
        return f"skipped: {self.skipped}"


class Unmapped(Record):
    """A world that could not be mapped (too few objects): why."""

    map_error: str

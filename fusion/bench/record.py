"""The base of every bench result: a pydantic model that results.json is a dump of.

Absent figures are None in the model and left out of results.json (``dump``), and an older
results.json that wrote them as null still reads.
"""

from __future__ import annotations

from typing import Any, Self

from pydantic import BaseModel, ConfigDict


class Record(BaseModel):
    """A bench result. Field aliases keep results.json's keys where they are not names
    (``recall_0.1``, ``wrong fixes``)."""

    model_config = ConfigDict(extra="forbid", populate_by_name=True)

    def updated(self, **changes: Any) -> Self:
        """A copy with the fields named in ``changes`` replaced. A name that is no field is an
        error (pydantic's ``model_copy`` would keep it as a stray attribute, never dumped)."""
        unknown = set(changes) - set(type(self).model_fields)
        if unknown:
            raise TypeError(f"{type(self).__name__} has no field {', '.join(sorted(unknown))}")
        return self.model_copy(update=changes)

    def dump(self) -> dict[str, Any]:
        """The JSON form written to results.json."""
        return self.model_dump(mode="json", by_alias=True, exclude_none=True)


class Skipped(Record):
    """A part of a section not measured, and why (e.g. its data or model absent)."""

    skipped: str

    @property
    def why(self) -> str:
        return f"skipped: {self.skipped}"


class Failed(Record):
    """A run that failed: its error (a result of the section, not the end of it)."""

    error: str

    @property
    def why(self) -> str:
        return f"failed: {self.error}"


class Unmapped(Record):
    """A world that could not be mapped (too few objects): why."""

    map_error: str

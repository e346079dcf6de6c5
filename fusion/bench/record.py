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

"""The base of every answer model (src/exoserve_client/_generated.py)."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict


class Answer(BaseModel):
    """An answer of the service: read-only, and open to the fields a newer service adds (they
    are kept as attributes too)."""

    model_config = ConfigDict(extra="allow", frozen=True)

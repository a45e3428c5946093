"""Fast JSON answers: the routes build plain dictionaries of finite floats."""

from __future__ import annotations

import json
from typing import Any

from starlette.responses import Response

from exoserve.api.schemas import Error

_dumps = json.JSONEncoder(ensure_ascii=False, allow_nan=False, separators=(",", ":")).encode


class FastJSON(Response):
    """JSON without FastAPI's re-validation of the response (tests check it against the
    schema); NaN or Infinity raise instead of producing invalid JSON."""

    media_type = "application/json"

    def render(self, content: Any) -> bytes:
        return _dumps(content).encode("utf-8")


ERRORS: dict[int | str, dict[str, Any]] = {
    401: {
        "model": Error,
        "description": "X-API-Key missing or wrong (only when a key is configured)",
    },
    413: {"model": Error, "description": "request body too large"},
    422: {"model": Error, "description": "invalid input: the detail says what to fix"},
}

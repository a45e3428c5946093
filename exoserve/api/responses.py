"""Fast JSON answers: the routes build plain dictionaries of finite floats."""

from __future__ import annotations

from typing import Any

from starlette.responses import Response

from exoserve.api.encoding import dumps
from exoserve.api.schemas import Error


class FastJSON(Response):
    """JSON without FastAPI's re-validation of the response (the contract tests check every
    answer against its schema); NumPy arrays are written directly."""

    media_type = "application/json"

    def render(self, content: Any) -> bytes:
        return dumps(content)


ERRORS: dict[int | str, dict[str, Any]] = {
    401: {
        "model": Error,
        "description": "X-API-Key missing or wrong (only when a key is configured)",
    },
    413: {"model": Error, "description": "request body too large"},
    422: {"model": Error, "description": "invalid input: the detail says what to fix"},
}

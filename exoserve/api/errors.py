"""Error answers: every 4xx is JSON ``{"detail": str, ...}`` that never echoes the input.

FastAPI's default 422 handler returns the offending input, and a NaN or Infinity there makes
the JSON encoder fail (a 500). These handlers build the message from the error locations and
messages only.
"""

from __future__ import annotations

import json
import logging

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import ValidationError
from starlette.exceptions import HTTPException as StarletteHTTPException

from exoserve.api.validation import validation_errors  # noqa: F401  (re-exported)
from exoserve.errors import InputError


def error_body(
    status: int, detail: str, errors: list[dict] | None = None, headers: dict[str, str] | None = None
) -> JSONResponse:
    body: dict = {"detail": detail}
    if errors is not None:
        body["errors"] = errors
    return JSONResponse(status_code=status, content=body, headers=headers)


async def _request_validation(_: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, RequestValidationError)
    detail, items = validation_errors(list(exc.errors()))
    return error_body(422, detail, items)


async def _pydantic_validation(_: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, ValidationError)
    detail, items = validation_errors(exc.errors(include_url=False, include_input=False))
    return error_body(422, detail, items)


async def _input_error(_: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, InputError)
    return error_body(422, str(exc))


async def _http_error(_: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, StarletteHTTPException)
    detail = exc.detail if isinstance(exc.detail, str) else json.dumps(exc.detail)
    if exc.status_code == 400 and detail == "There was an error parsing the body":
        # FastAPI's answer to a body it cannot decode (e.g. not UTF-8): one status, 422, for
        # every malformed body, with a message that says what to fix.
        return error_body(
            422,
            "the body is not valid JSON (send UTF-8 encoded JSON)",
            [{"loc": "body", "msg": "not valid JSON", "type": "json_invalid"}],
        )
    return JSONResponse(
        status_code=exc.status_code,
        content={"detail": detail},
        headers=getattr(exc, "headers", None),
    )


async def _unexpected(_: Request, exc: Exception) -> JSONResponse:
    """A bug, not bad input: logged with its traceback, answered as JSON without the input."""
    logging.getLogger("exoserve.errors").error("unhandled error", exc_info=exc)
    return error_body(500, "internal error (logged); the request was valid or this is a bug to report")


def install(app: FastAPI) -> None:
    app.add_exception_handler(RequestValidationError, _request_validation)
    app.add_exception_handler(ValidationError, _pydantic_validation)
    app.add_exception_handler(InputError, _input_error)
    app.add_exception_handler(StarletteHTTPException, _http_error)
    app.add_exception_handler(Exception, _unexpected)

"""Error answers: every 4xx is JSON ``{"detail": str, ...}`` that never echoes the input.

FastAPI's default 422 handler returns the offending input, and a NaN or Infinity there makes
the JSON encoder fail (a 500). These handlers build the message from the error locations and
messages only.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Mapping, Sequence
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import ValidationError
from starlette.exceptions import HTTPException as StarletteHTTPException

from exoserve.errors import InputError

MAX_LISTED = 8  # errors spelled out in detail
MAX_ITEMS = 32  # errors listed in errors
MAX_NAME = 40  # characters of a field name in a location


def _loc(loc: tuple) -> str:
    # Field names come from the request: each is cut to MAX_NAME characters (an unknown field
    # is named so that it can be fixed, but a body of huge names is not echoed back).
    parts = [str(p) if len(str(p)) <= MAX_NAME else str(p)[:MAX_NAME] + "..." for p in loc]
    if parts and parts[0] == "body":
        parts = parts[1:]
    return ".".join(parts) or "body"


def validation_errors(errors: Sequence[Mapping[str, Any]]) -> tuple[str, list[dict]]:
    """(detail, errors) from pydantic error dicts, without their inputs."""
    items = []
    for e in errors:
        if e.get("type") == "json_invalid":
            ctx = e.get("ctx") or {}
            msg = f"the body is not valid JSON ({ctx.get('error', 'malformed')})"
            items.append({"loc": "body", "msg": msg, "type": "json_invalid"})
            continue
        msg = str(e.get("msg", "invalid"))
        if e.get("type") == "missing":
            msg = "field required"
        elif e.get("type") == "extra_forbidden":
            msg = "unknown field (check the spelling; see /docs)"
        elif e.get("type") == "finite_number":
            msg = "must be a finite number (NaN and Infinity are not accepted)"
        elif e.get("type") == "union_tag_invalid":
            msg = "kind must be one of 'direction', 'band', 'matrix', 'min_stiffness'"
        items.append({"loc": _loc(tuple(e.get("loc", ()))), "msg": msg, "type": str(e.get("type"))})
        if len(items) >= MAX_ITEMS:  # a bounded answer, whatever the body
            break
    shown = "; ".join(f"{i['loc']}: {i['msg']}" for i in items[:MAX_LISTED])
    more = len(errors) - MAX_LISTED
    if more > 0:
        shown += f"; and {more} more"
    return shown or "invalid request", items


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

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


_UNREADABLE = (
    "the body is not valid JSON here (malformed, not UTF-8, nested too deep, or a number of more "
    "than 4,300 digits): send UTF-8 encoded JSON"
)


def _key_refused(request: Request) -> JSONResponse | None:
    """The 401 of a route that needs the API key, where the request lacks it: a body the route
    cannot read is answered after the key, as every other body is (its 422 came first)."""
    from exoserve.api.deps import KEY_REFUSED, key_matches  # (deps imports the service)

    if request.url.path not in getattr(request.app.state, "keyed_paths", ()):
        return None
    if key_matches(request.app.state.service, request.headers.get("x-api-key")):
        return None
    return error_body(401, KEY_REFUSED, headers={"WWW-Authenticate": "APIKey"})


async def _request_validation(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, RequestValidationError)
    if (refused := _key_refused(request)) is not None:
        return refused
    errors = list(exc.errors())
    kind = request.headers.get("content-type", "")
    if any(tuple(e.get("loc", ())) == ("body",) for e in errors) and "json" not in kind.lower():
        # a form, text/plain or no content type: the body was not read as JSON at all
        return error_body(
            422,
            f"body: send the request as JSON with header content-type: application/json (got {kind!r})"
            if kind
            else "body: send the request as JSON with header content-type: "
            "application/json (it had no content-type)",
            [{"loc": "body", "msg": "not sent as JSON", "type": "content_type"}],
        )
    detail, items = validation_errors(errors)
    return error_body(422, detail, items)


async def _pydantic_validation(_: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, ValidationError)
    detail, items = validation_errors(exc.errors(include_url=False, include_input=False))
    return error_body(422, detail, items)


async def _input_error(_: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, InputError)
    return error_body(422, str(exc))


async def _http_error(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, StarletteHTTPException)
    detail = exc.detail if isinstance(exc.detail, str) else json.dumps(exc.detail)
    if exc.status_code == 400 and detail == "There was an error parsing the body":
        # FastAPI's answer to a body it cannot decode (e.g. not UTF-8): one status, 422, for
        # every malformed body, with a message that says what to fix (after the key's 401).
        if (refused := _key_refused(request)) is not None:
            return refused
        return error_body(
            422, _UNREADABLE, [{"loc": "body", "msg": "not valid JSON", "type": "json_invalid"}]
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

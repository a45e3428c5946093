"""ASGI middleware: the request-body limit (413) and structured access logs."""

from __future__ import annotations

import json
import logging
import re
import time
import uuid

from starlette.types import ASGIApp, Message, Receive, Scope, Send

from exoserve.api.metrics import Metrics

access_logger = logging.getLogger("exoserve.access")
_KEY_IN_QUERY = re.compile(r"(api_key=)[^&\s\"']*", re.IGNORECASE)


class RedactKeys(logging.Filter):
    """Replace the value of any ``api_key=`` in a log line by ``***`` (uvicorn logs the
    stream's URL with its query string)."""

    def filter(self, record: logging.LogRecord) -> bool:
        message = record.getMessage()
        if "api_key=" in message.lower():
            record.msg, record.args = _KEY_IN_QUERY.sub(r"\1***", message), ()
        return True


async def _send_json(send: Send, status: int, body: dict) -> None:
    data = json.dumps(body).encode()
    await send(
        {
            "type": "http.response.start",
            "status": status,
            "headers": [
                (b"content-type", b"application/json"),
                (b"content-length", str(len(data)).encode()),
            ],
        }
    )
    await send({"type": "http.response.body", "body": data})


class BodyLimit:
    """Answer 413 when a request body is larger than ``max_bytes`` (declared or streamed)."""

    def __init__(self, app: ASGIApp, max_bytes: int) -> None:
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        limit = self.max_bytes
        detail = {
            "detail": f"request body larger than {limit} bytes (EXOSERVE_MAX_BODY_BYTES); "
            "send fewer points per request"
        }
        for name, value in scope.get("headers", ()):
            if name == b"content-length":
                try:
                    declared = int(value)
                except ValueError:
                    declared = 0
                if declared > limit:
                    await _send_json(send, 413, detail)
                    return
        received = 0
        too_big = False

        async def limited_receive() -> Message:
            nonlocal received, too_big
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > limit:
                    too_big = True
                    raise _TooLarge
            return message

        async def guarded_send(message: Message) -> None:
            if not too_big:  # once the limit is passed, the app's own answer is replaced
                await send(message)

        try:
            await self.app(scope, limited_receive, guarded_send)
        except _TooLarge:
            pass
        if too_big:
            await _send_json(send, 413, detail)


class _TooLarge(Exception):
    pass


class AccessLog:
    """Per HTTP request or WebSocket session: a request id (the client's ``X-Request-Id`` of up
    to 64 letters, digits and ``-_.:``, or a new one, sent back in the answer's
    ``X-Request-Id``), the request's latency in ``metrics`` (HTTP, by route template; see
    :mod:`exoserve.api.metrics`), and, with ``log``, one structured line on the
    ``exoserve.access`` logger: one timing and one wrapped ``send`` serve all three."""

    def __init__(self, app: ASGIApp, log: bool = True, metrics: Metrics | None = None) -> None:
        self.app = app
        self.log = log  # False: no lines (EXOSERVE_ACCESS_LOG=false); ids and metrics still
        self.metrics = metrics

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        t0 = time.perf_counter()
        status = 0
        request_id = _request_id(scope)

        async def send_status(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = message["status"]
                message = {
                    **message,
                    "headers": [*message.get("headers", []), (b"x-request-id", request_id.encode())],
                }
            elif message["type"] == "websocket.accept":
                status = 101
            await send(message)

        try:
            await self.app(scope, receive, send_status)
        finally:
            if self.metrics is not None and scope["type"] == "http":
                route = getattr(scope.get("route"), "path", None) or "unmatched"
                # no answer started: an exception escaped, which the client sees as a 500
                self.metrics.http.labels(route, scope.get("method", ""), str(status or 500)).observe(
                    time.perf_counter() - t0
                )
            if self.log:
                self._write(scope, request_id, status, t0)

    @staticmethod
    def _write(scope: Scope, request_id: str, status: int, t0: float) -> None:
        client = scope.get("client")
        access_logger.info(
            "request",
            extra={
                "request_id": request_id,
                "method": scope.get("method", "WS"),
                "path": scope.get("path"),
                "status": status,
                "duration_ms": round((time.perf_counter() - t0) * 1e3, 3),
                "client": f"{client[0]}:{client[1]}" if client else None,
            },
        )


_REQUEST_ID = re.compile(r"^[A-Za-z0-9._:-]{1,64}$")


def _request_id(scope: Scope) -> str:
    for name, value in scope.get("headers", ()):
        if name == b"x-request-id":
            text = value.decode("latin-1")
            if _REQUEST_ID.match(text):
                return text
            break
    return uuid.uuid4().hex[:16]

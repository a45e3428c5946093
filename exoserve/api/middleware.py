"""ASGI middleware: separate limits for HTTP requests and streams, the Origin check, per-route
body limits (413) and structured access logs.

From the outside in (exoserve/api/app.py): :class:`AccessLog` (request ids, metrics, access
lines: every answer below is logged and counted), :class:`QuietEnds` (a client gone mid-body,
a request cut by the shutdown: 499 / 503, no traceback), CORS (when origins are configured, so
that the answers below carry its headers), :class:`Limits` (503 / close 1013),
:class:`OriginGuard` (403) and :class:`BodyLimit` (413 / close 1009).
"""

from __future__ import annotations

import asyncio
import json
import logging
import re
import time
import uuid

from starlette.requests import ClientDisconnect
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from exoserve.api.deps import origin_allowed
from exoserve.api.logs import RedactKeys  # noqa: F401  - its former home; log_config names logs
from exoserve.api.metrics import Metrics

access_logger = logging.getLogger("exoserve.access")
limits_logger = logging.getLogger("exoserve.limits")

# Always answered, whatever else is open: probes and scrapes must not see a full server.
EXEMPT_PATHS = frozenset({"/v1/health", "/metrics"})
# Methods that only read: a foreign page may send them (CORS keeps their answers from it).
SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
TRAJECTORY_PATH = "/v1/plan/trajectory"
SINGLE_POINT_PATHS = ("/v1/plan", "/v1/kinematics", "/v1/stiffness")
RETRY_AFTER_S = 1
# WebSocket close codes of these limits (docs/api.md)
CLOSE_TRY_AGAIN_LATER = 1013
CLOSE_MESSAGE_TOO_BIG = 1009


async def _send_json(send: Send, status: int, body: dict, headers: list | None = None) -> None:
    data = json.dumps(body).encode()
    await send(
        {
            "type": "http.response.start",
            "status": status,
            "headers": [
                (b"content-type", b"application/json"),
                (b"content-length", str(len(data)).encode()),
                *(headers or []),
            ],
        }
    )
    await send({"type": "http.response.body", "body": data})


async def _accept_and_close(receive: Receive, send: Send, code: int, reason: str) -> None:
    """Complete a WebSocket handshake and close at once with ``code``: the client sees the
    documented code (a refusal before accepting is an HTTP 403 it cannot tell apart)."""
    message = await receive()
    if message["type"] != "websocket.connect":
        return
    await send({"type": "websocket.accept"})
    await send({"type": "websocket.close", "code": code, "reason": reason})


class _Throttled:
    """Log a refusal at most once per ``every`` seconds (a flood must not flood the log)."""

    def __init__(self, every: float = 1.0) -> None:
        self.every = every
        self._last = float("-inf")
        self._missed = 0

    def warning(self, text: str) -> None:
        now = time.monotonic()
        if now - self._last < self.every:
            self._missed += 1
            return
        more = f" ({self._missed} more since the last line)" if self._missed else ""
        self._last, self._missed = now, 0
        limits_logger.warning(text + more)


class Limits:
    """Separate limits per worker process for HTTP requests in flight (``max_connections``)
    and open WebSocket sessions (``max_streams``); ``/v1/health`` and ``/metrics`` count for
    neither and are always answered.

    Over the HTTP limit: 503 with ``Retry-After`` and a ``detail`` naming the setting. Over the
    stream limit: the handshake completes and the stream closes with code 1013 (try again
    later), its reason naming the setting. (uvicorn's own ``limit_concurrency`` counted every
    connection, half-open ones and idle streams included, and answered the health probe 503.)
    """

    def __init__(self, app: ASGIApp, max_requests: int, max_streams: int) -> None:
        self.app = app
        self.max_requests = max_requests
        self.max_streams = max_streams
        self.requests = 0  # in flight now (read by tests and benches)
        self.streams = 0
        self._log_http = _Throttled()
        self._log_ws = _Throttled()

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        kind = scope["type"]
        if kind == "http":
            if scope.get("path") in EXEMPT_PATHS:
                await self.app(scope, receive, send)
                return
            if self.requests >= self.max_requests:
                self._log_http.warning(
                    f"503: {self.requests} HTTP requests in flight (EXOSERVE_MAX_CONNECTIONS)"
                )
                await _send_json(
                    send,
                    503,
                    {
                        "detail": f"the service has {self.max_requests} HTTP requests in flight, its "
                        "limit (EXOSERVE_MAX_CONNECTIONS, per worker): retry after "
                        f"{RETRY_AFTER_S} s, or raise the limit or add workers or replicas"
                    },
                    [(b"retry-after", str(RETRY_AFTER_S).encode())],
                )
                return
            self.requests += 1
            try:
                await self.app(scope, receive, send)
            finally:
                self.requests -= 1
        elif kind == "websocket":
            if self.streams >= self.max_streams:
                self._log_ws.warning(f"close 1013: {self.streams} streams open (EXOSERVE_MAX_STREAMS)")
                await _accept_and_close(
                    receive,
                    send,
                    CLOSE_TRY_AGAIN_LATER,
                    f"{self.max_streams} streams open, the limit (EXOSERVE_MAX_STREAMS): try again later",
                )
                return
            self.streams += 1
            try:
                await self.app(scope, receive, send)
            finally:
                self.streams -= 1
        else:
            await self.app(scope, receive, send)


def _header(scope: Scope, name: bytes) -> str | None:
    for key, value in scope.get("headers", ()):
        if key == name:
            return value.decode("latin-1")
    return None


class OriginGuard:
    """Refuse (403) an HTTP request that acts (any method but GET, HEAD and OPTIONS) and
    carries an ``Origin`` that is not allowed: not among ``allowed`` (``EXOSERVE_CORS_ORIGINS``;
    ``*`` allows any) and not the service's own (the ``Host`` the request was sent to: Swagger UI
    at /docs). A request without an ``Origin`` (a game engine, a script, curl) passes: only
    browsers send one, and only a browser can be made to send a request by another site's page.
    The stream does the same check at its handshake (close 4403; exoserve/api/routes/stream.py).
    """

    DETAIL = (
        "this request's Origin is not allowed: a web page may use this service only from an "
        "origin listed in EXOSERVE_CORS_ORIGINS (--cors-origins, comma-separated) or from the "
        "service's own address; clients that send no Origin header need nothing"
    )

    def __init__(self, app: ASGIApp, allowed: list[str]) -> None:
        self.app = app
        self.allowed = list(allowed)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "http" and scope.get("method") not in SAFE_METHODS:
            origin = _header(scope, b"origin")
            if origin is not None and not origin_allowed(origin, _header(scope, b"host"), self.allowed):
                await _send_json(send, 403, {"detail": self.DETAIL})
                return
        await self.app(scope, receive, send)


class BodyLimit:
    """Refuse a request body larger than its route's limit before anything parses it: 413 when
    the declared ``Content-Length`` is over it, or as soon as the bytes received pass it (a
    chunked upload); the app's own answer is then replaced.

    ``/v1/plan/trajectory`` takes up to ``max_body_bytes`` (validated in the bulk process);
    every other route (``/v1/plan``, ``/v1/kinematics``, ``/v1/stiffness``: a request is well
    under 2 KiB) up to ``max_message_bytes``, the limit of one stream message too: a larger
    message closes the stream with code 1009 (uvicorn's ``ws_max_size`` refuses it first, on a
    server started by ``exoserve serve``).
    """

    def __init__(self, app: ASGIApp, max_body_bytes: int, max_message_bytes: int) -> None:
        self.app = app
        self.max_body_bytes = max_body_bytes
        self.max_message_bytes = max_message_bytes

    def _limit(self, path: str) -> tuple[int, str]:
        """(limit [bytes], the 413's detail) of the route at ``path``."""
        if path == TRAJECTORY_PATH:
            limit = self.max_body_bytes
            return limit, (
                f"request body larger than {limit} bytes, the limit of {TRAJECTORY_PATH} "
                "(EXOSERVE_MAX_BODY_BYTES): send fewer points per request"
            )
        limit = self.max_message_bytes
        route = path if path in SINGLE_POINT_PATHS else "this route"
        return limit, (
            f"request body larger than {limit} bytes, the limit of {route} "
            "(EXOSERVE_MAX_MESSAGE_BYTES; one plan, kinematics or stiffness request is well under "
            f"2 KiB): send one point per request, or many points to {TRAJECTORY_PATH} (up to "
            f"{self.max_body_bytes} bytes)"
        )

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "websocket":
            await self._websocket(scope, receive, send)
            return
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        limit, text = self._limit(scope.get("path", ""))
        detail = {"detail": text}
        declared = _header(scope, b"content-length")
        if declared is not None:
            try:
                too_long = int(declared) > limit
            except ValueError:
                too_long = False
            if too_long:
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

    async def _websocket(self, scope: Scope, receive: Receive, send: Send) -> None:
        """Messages larger than ``max_message_bytes`` close the stream with 1009; the app sees
        a disconnect. (A server without a frame size limit of its own, as the test client.)"""
        limit = self.max_message_bytes
        closed = False

        async def limited_receive() -> Message:
            nonlocal closed
            message = await receive()
            if message["type"] == "websocket.receive" and not closed:
                text, data = message.get("text"), message.get("bytes")
                size = len(data) if data is not None else len(text or "")
                if text is not None and size * 4 > limit:  # characters: count the bytes
                    size = len(text.encode("utf-8", "surrogatepass"))
                if size > limit:
                    closed = True
                    await send(
                        {
                            "type": "websocket.close",
                            "code": CLOSE_MESSAGE_TOO_BIG,
                            "reason": f"message larger than {limit} bytes (EXOSERVE_MAX_MESSAGE_BYTES)",
                        }
                    )
                    return {"type": "websocket.disconnect", "code": CLOSE_MESSAGE_TOO_BIG}
            return message

        async def guarded_send(message: Message) -> None:
            if not closed:
                await send(message)

        await self.app(scope, limited_receive, guarded_send)


class _TooLarge(Exception):
    pass


class QuietEnds:
    """How a request ends when nobody can be answered normally, without a traceback in the log:

    * the client hung up before its body arrived (Starlette's ``ClientDisconnect``): answered
      499, which the access line and the metrics show and nobody receives;
    * uvicorn's graceful shutdown ran out (SIGTERM; ``timeout_graceful_shutdown`` in
      exoserve/cli.py) and cancelled the task: an HTTP request that has no answer yet gets 503
      with ``Retry-After`` (retry, on another replica if there is one); a stream has already
      been closed with 1012. The cancellation ends the task here: nothing runs after it.
    """

    STOPPING = {
        "detail": "the service is stopping (SIGTERM) and could not finish this request: retry "
        f"after {RETRY_AFTER_S} s, on another replica if there is one"
    }

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        started = False

        async def noting_send(message: Message) -> None:
            nonlocal started
            if message["type"] in ("http.response.start", "websocket.accept", "websocket.close"):
                started = True
            await send(message)

        try:
            await self.app(scope, receive, noting_send)
        except ClientDisconnect:
            if scope["type"] == "http" and not started:
                await _send_json(send, 499, {"detail": "the client closed the connection"})
        except asyncio.CancelledError:
            if scope["type"] == "http" and not started:
                await _send_json(send, 503, self.STOPPING, [(b"retry-after", str(RETRY_AFTER_S).encode())])


class AccessLog:
    """Per HTTP request or WebSocket session: a request id (the client's ``X-Request-Id`` of up
    to 64 letters, digits and ``-_.:``, or a new one, sent back in the answer's
    ``X-Request-Id``), the request's latency in ``metrics`` (HTTP, by route template; see
    :mod:`exoserve.api.metrics`), and, with ``log``, one structured line on the
    ``exoserve.access`` logger: one timing and one wrapped ``send`` serve all three."""

    def __init__(
        self,
        app: ASGIApp,
        log: bool = True,
        metrics: Metrics | None = None,
        paths: frozenset[str] = frozenset(),
    ) -> None:
        self.app = app
        self.log = log  # False: no lines (EXOSERVE_ACCESS_LOG=false); ids and metrics still
        self.metrics = metrics
        # the app's route paths (none has a parameter): the label of a request answered before
        # routing (a 413 by Content-Length, a 403 Origin refusal) or by a route that does not
        # record itself in the scope (/openapi.json, /docs) is its path, not "unmatched"
        self.paths = paths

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
                route = getattr(scope.get("route"), "path", None) or (
                    scope.get("path") if scope.get("path") in self.paths else "unmatched"
                )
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

"""uvicorn's HTTP protocol (httptools) with the limits a service on a lab network needs.

uvicorn bounds idle keep-alive connections, but not a client that sends its request slowly: a
connection that trickles its headers, or never sends the body it announced, stays open forever,
and a request head of any size is accepted. This protocol adds:

* a **head timeout** [s]: the request line and headers must arrive within it, counted from the
  connection opening or the previous answer (``EXOSERVE_HEAD_TIMEOUT``); else 408;
* a **body timeout** [s]: the announced body must arrive within it after the head
  (``EXOSERVE_BODY_TIMEOUT``); else 408;
* a **head size limit** [bytes] (``EXOSERVE_MAX_HEAD_BYTES``); over it, 431;
* JSON error bodies with a ``detail`` for these and for uvicorn's own 400 (a malformed request),
  which uvicorn answers in plain text.

Each answer closes the connection. These timeouts are what bounds slow connections: the
server sets no limit on open connections (uvicorn's ``limit_concurrency`` counted half-open
ones and made the health probe answer 503); HTTP requests in flight and streams have limits of
their own (:class:`exoserve.api.middleware.Limits`). Select it with ``uvicorn.run(...,
http="exoserve.api.protocol:GuardedHttpToolsProtocol")`` (``exoserve serve`` does); its
limits are read once per process from the ``EXOSERVE_*`` environment (the service settings).
"""

from __future__ import annotations

import asyncio
import functools
import json
from typing import Any

from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol

from exoserve.api.settings import ServiceSettings

_REASONS = {
    400: b"Bad Request",
    408: b"Request Timeout",
    431: b"Request Header Fields Too Large",
    503: b"Service Unavailable",
}


# How long an idle keep-alive connection stays open after SIGTERM [s]: a request already on its
# way (sent as the signal came) is answered 503 rather than cut off by the connection's reset.
STOP_GRACE_S = 0.05
STOPPING = "the service is stopping (SIGTERM): send the request again (on another replica if there is one)"


@functools.lru_cache(maxsize=1)
def _limits() -> tuple[float, float, int]:
    """(head timeout [s], body timeout [s], head size limit [bytes]) of this process."""
    s = ServiceSettings()
    return s.head_timeout, s.body_timeout, s.max_head_bytes


class GuardedHttpToolsProtocol(HttpToolsProtocol):
    """:class:`uvicorn.protocols.http.httptools_impl.HttpToolsProtocol` with head and body
    timeouts, a head size limit and JSON error bodies (see the module's docstring)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._head_timeout, self._body_timeout, self._max_head = _limits()
        self._timer: asyncio.TimerHandle | None = None
        self._in_head = True
        self._head_bytes = 0
        self._stopping = False  # SIGTERM came while the connection was idle

    # -- timers -----------------------------------------------------------------------------
    def _arm(self, seconds: float, detail: str) -> None:
        self._disarm()
        self._timer = self.loop.call_later(seconds, self._expire, detail)

    def _disarm(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None

    def _expire(self, detail: str) -> None:
        self._timer = None
        if self.transport.is_closing():
            return
        if self.cycle is None or not self.cycle.response_started:
            self._send_error(408, detail)
        else:  # an answer is under way: just end the connection
            self.transport.close()

    def _start_head(self) -> None:
        self._in_head = True
        self._head_bytes = 0
        self._arm(
            self._head_timeout,
            f"the request line and headers did not arrive within {self._head_timeout:g} s",
        )

    # -- uvicorn's protocol hooks -------------------------------------------------------------
    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        super().connection_made(transport)
        self._start_head()

    def connection_lost(self, exc: Exception | None) -> None:
        self._disarm()
        super().connection_lost(exc)

    def data_received(self, data: bytes) -> None:
        if self._stopping:  # a request that was on its way as SIGTERM came
            self._send_error(503, STOPPING)
            return
        if self._in_head:
            end = data.find(b"\r\n\r\n")
            self._head_bytes += len(data) if end < 0 else end + 4
            if self._head_bytes > self._max_head:
                self._send_error(
                    431, f"the request line and headers exceed {self._max_head} bytes; send less"
                )
                return
        super().data_received(data)

    def on_headers_complete(self) -> None:
        self._in_head = False
        self._disarm()
        super().on_headers_complete()
        if self.cycle is not None and self.cycle.more_body:
            self._arm(
                self._body_timeout,
                f"the request body did not arrive within {self._body_timeout:g} s of its headers",
            )

    def on_message_complete(self) -> None:
        self._disarm()
        super().on_message_complete()

    def on_response_complete(self) -> None:
        super().on_response_complete()
        if not self.transport.is_closing():
            self._start_head()

    def handle_websocket_upgrade(self) -> None:
        self._disarm()  # the WebSocket protocol takes over the connection
        super().handle_websocket_upgrade()

    def shutdown(self) -> None:
        """The server is stopping (SIGTERM): a request whose body is still arriving (a slow
        client) is answered 503 and closed now, rather than holding the shutdown for its whole
        grace period; an idle or half-open connection closes after :data:`STOP_GRACE_S`, and
        a request that arrives meanwhile (it was on its way) is answered 503; an answer under
        way may finish (as uvicorn does)."""
        cycle = self.cycle
        if cycle is not None and cycle.more_body and not cycle.response_started:
            self._send_error(503, STOPPING)
            return
        if (cycle is None or cycle.response_complete) and not self.transport.is_closing():
            # idle (or a head still arriving): open a moment longer, so that a request sent as
            # the signal came is answered 503, not reset with the connection
            self._stopping = True
            self._disarm()
            self._timer = self.loop.call_later(STOP_GRACE_S, self.transport.close)
            return
        super().shutdown()

    def send_400_response(self, msg: str) -> None:
        self._send_error(400, f"malformed HTTP request ({msg.rstrip('.')}); send a valid HTTP/1.1 request")

    # -- answers ------------------------------------------------------------------------------
    def _send_error(self, status: int, detail: str) -> None:
        """A JSON answer {"detail": ...} with ``status``, then close the connection."""
        self._disarm()
        body = json.dumps({"detail": detail}).encode()
        head = [b"HTTP/1.1 %d %s\r\n" % (status, _REASONS[status])]
        for name, value in self.server_state.default_headers:
            head.append(name + b": " + value + b"\r\n")
        head.append(b"content-type: application/json\r\n")
        head.append(b"content-length: %d\r\n" % len(body))
        head.append(b"connection: close\r\n\r\n")
        self.transport.write(b"".join(head) + body)
        self.transport.close()

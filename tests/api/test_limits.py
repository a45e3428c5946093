"""Connection limits on a real `exoserve serve` (exoserve/api/middleware.py: Limits): health and
metrics are always answered — with hundreds of half-open connections, with more streams open
than the HTTP limit — HTTP requests and streams have separate limits (503 with Retry-After;
close 1013), bodies and stream messages over their route's limit are refused before parsing,
and no API key reaches the server's log, however it is percent-encoded.

Small limits keep it cheap; no test measures a duration (each wait only bounds a hang)."""

from __future__ import annotations

import json
import re
import resource
import select
import socket
import time
from urllib.parse import unquote

import httpx
import pytest
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from tests.conftest import start_server, stop_server

PLAN = {"q": [0.3, 0.9, 0.5, 0.4], "target": {"kind": "direction", "direction": [1, 0, 0], "stiffness": 80}}
MAX_CONNECTIONS = 2
MAX_STREAMS = 3
SLOW = 600  # half-open connections (issue 21: 600 made /v1/health answer 503)
HANG = 60.0  # seconds that only bound a hang


@pytest.fixture(scope="module")
def small():
    """A server with small limits and long head/body timeouts (slow connections stay open
    for the whole test): (host, port, url)."""
    proc, url = start_server(
        env={
            "EXOSERVE_MAX_CONNECTIONS": str(MAX_CONNECTIONS),
            "EXOSERVE_MAX_STREAMS": str(MAX_STREAMS),
            "EXOSERVE_HEAD_TIMEOUT": "300",
            "EXOSERVE_BODY_TIMEOUT": "300",
        }
    )
    host, port = url.removeprefix("http://").split(":")
    yield host, int(port), url
    stop_server(proc)


def _enough_files(n: int) -> None:
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if soft != resource.RLIM_INFINITY and soft < n:
        if hard != resource.RLIM_INFINITY and hard < n:
            pytest.skip(f"needs {n} open files; the hard limit is {hard}")
        resource.setrlimit(resource.RLIMIT_NOFILE, (n, hard))


def _until(check, what: str):
    """Retry ``check()`` until it returns something true (the server's counters change when its
    tasks end, a moment after the client has seen its side end); HANG bounds a hang."""
    end = time.monotonic() + HANG
    while True:
        value = check()
        if value:
            return value
        assert time.monotonic() < end, what
        time.sleep(0.05)


def _open_streams(url: str, n: int) -> list:
    """n streams, each answered once (so each is open on the server's side too)."""
    streams = []
    for i in range(n):
        ws = connect(url.replace("http://", "ws://") + "/v1/plan/stream", open_timeout=HANG)
        ws.send(json.dumps({**PLAN, "id": i}))
        assert json.loads(ws.recv(timeout=HANG))["status"] == "ok"
        streams.append(ws)
    return streams


def test_health_and_metrics_answer_with_600_half_open_connections(small):
    host, port, url = small
    _enough_files(SLOW + 256)
    socks = []
    try:
        for _ in range(SLOW):
            s = socket.create_connection((host, port), timeout=HANG)
            s.sendall(b"GET /v1/hea")  # half a request line, never finished
            socks.append(s)
        with httpx.Client(base_url=url, timeout=HANG) as c:
            r = c.get("/v1/health")
            assert r.status_code == 200 and r.json()["status"] == "ok"
            assert c.get("/metrics").status_code == 200
            # half-open connections are not requests: the HTTP limit (2) is untouched
            assert c.post("/v1/plan", json=PLAN).status_code == 200
        # ... and they were all still open: the server has neither answered nor closed them
        readable, _, _ = select.select(socks, [], [], 0)
        assert readable == []
    finally:
        for s in socks:
            s.close()


def test_health_answers_with_more_streams_open_than_either_limit(small):
    """MAX_STREAMS streams open, more than MAX_CONNECTIONS: HTTP still answers; one stream
    more is closed with 1013 naming EXOSERVE_MAX_STREAMS; once one closes, a new one opens."""
    _, _, url = small
    streams = _open_streams(url, MAX_STREAMS)
    assert MAX_STREAMS > MAX_CONNECTIONS
    try:
        with httpx.Client(base_url=url, timeout=HANG) as c:
            assert c.get("/v1/health").status_code == 200
            assert c.get("/metrics").status_code == 200
            assert c.post("/v1/plan", json=PLAN).status_code == 200  # a separate limit
        extra = connect(url.replace("http://", "ws://") + "/v1/plan/stream", open_timeout=HANG)
        with pytest.raises(ConnectionClosed) as info:
            extra.recv(timeout=HANG)
        assert info.value.rcvd is not None and info.value.rcvd.code == 1013
        assert "EXOSERVE_MAX_STREAMS" in info.value.rcvd.reason
        extra.close()
        for ws in streams:  # the open streams are untouched
            ws.send(json.dumps(PLAN))
            assert json.loads(ws.recv(timeout=HANG))["status"] == "ok"
        streams.pop().close()

        def reopened():
            ws = connect(url.replace("http://", "ws://") + "/v1/plan/stream", open_timeout=HANG)
            try:
                ws.send(json.dumps(PLAN))
                answer = json.loads(ws.recv(timeout=HANG))
            except ConnectionClosed:  # the closed one not yet counted out
                ws.close()
                return None
            streams.append(ws)
            return answer

        assert _until(reopened, "no stream opened after one closed")["status"] == "ok"
    finally:
        for ws in streams:
            ws.close()


def _slow_post(host: str, port: int) -> socket.socket:
    """A POST whose headers are complete and whose body never comes: a request in flight."""
    s = socket.create_connection((host, port), timeout=HANG)
    s.sendall(
        b"POST /v1/plan HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
        b'Content-Length: 500\r\n\r\n{"q": ['
    )
    return s


def test_http_requests_over_their_limit_get_503_and_health_still_answers(small):
    host, port, url = small
    slow = [_slow_post(host, port) for _ in range(MAX_CONNECTIONS)]
    try:
        with httpx.Client(base_url=url, timeout=HANG) as c:

            def refused():
                r = c.post("/v1/plan", json=PLAN)
                return r if r.status_code == 503 else None

            r = _until(refused, "no 503 with the HTTP limit's requests in flight")
            assert r.headers["retry-after"] == "1"
            assert "EXOSERVE_MAX_CONNECTIONS" in r.json()["detail"]
            assert c.get("/v1/health").status_code == 200
            assert c.get("/metrics").status_code == 200
            streams = _open_streams(url, 1)  # streams have their own limit
            streams[0].close()
            for s in slow:
                s.close()
            slow = []
            assert _until(lambda: c.post("/v1/plan", json=PLAN).status_code == 200, "no 200 after")
    finally:
        for s in slow:
            s.close()


def _response(sock: socket.socket) -> bytes:
    """One whole HTTP response read from sock: its head, then as many body bytes as its
    Content-Length says (a recv may return the head alone: the body can come in a later
    segment, as it did on a loaded CI machine)."""
    data = b""
    while b"\r\n\r\n" not in data:
        chunk = sock.recv(65536)
        if not chunk:
            return data
        data += chunk
    head, _, body = data.partition(b"\r\n\r\n")
    length = re.search(rb"(?im)^content-length:\s*(\d+)", head)
    want = int(length.group(1)) if length else 0
    while len(body) < want:
        chunk = sock.recv(65536)
        if not chunk:
            break
        body += chunk
    return head + b"\r\n\r\n" + body


def test_bodies_and_messages_over_their_route_limit_are_refused(small):
    """A 3.5 MB body to /v1/plan (issue 21: validated on the event loop for about 1 s) is a 413
    on its Content-Length, unread; a stream message over 64 KiB closes the stream with 1009
    (uvicorn's ws_max_size); the server goes on answering."""
    host, port, url = small
    with socket.create_connection((host, port), timeout=HANG) as s:
        s.sendall(
            b"POST /v1/plan HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
            b"Content-Length: 3500000\r\n\r\n" + b"[" * 1000
        )
        answer = _response(s)
    assert answer.startswith(b"HTTP/1.1 413") and b"EXOSERVE_MAX_MESSAGE_BYTES" in answer
    with connect(url.replace("http://", "ws://") + "/v1/plan/stream", open_timeout=HANG) as ws:
        ws.send(" " * (64 * 1024 + 1))
        with pytest.raises(ConnectionClosed) as info:
            ws.recv(timeout=HANG)
    assert info.value.rcvd is not None and info.value.rcvd.code == 1009
    assert httpx.get(url + "/v1/health", timeout=HANG).status_code == 200


KEY = "K3y-of-the-lab-9f2c"
# How a client may spell the key's parameter: the stream accepts those that percent-decode to
# api_key (the first three), the others are wrong keys; none may reach the log in clear.
SPELLINGS = (
    f"api_key={KEY}",
    f"api%5Fkey={KEY}",
    f"%61pi_key={KEY}",
    f"API%5FKEY={KEY}",
    f"api%255Fkey={KEY}",
    f"api_key%3D{KEY}",
    f"frame=unity&Api-Key={KEY}",
)


def test_no_key_reaches_the_servers_log_however_it_is_encoded():
    proc, url = start_server("--access-log", "--log-level", "info", env={"EXOSERVE_API_KEY": KEY})
    try:
        ws_url = url.replace("http://", "ws://") + "/v1/plan/stream"
        for query in SPELLINGS:
            with connect(f"{ws_url}?{query}", open_timeout=HANG) as ws:
                try:
                    ws.send(json.dumps(PLAN))
                    answer = json.loads(ws.recv(timeout=HANG))
                except ConnectionClosed as exc:
                    assert exc.rcvd is not None and exc.rcvd.code == 4401, query
                else:
                    assert answer["status"] == "ok" and unquote(query.split("=")[0]) == "api_key"
        # HTTP routes take the key from the X-API-Key header only
        assert httpx.post(f"{url}/v1/plan?api_key={KEY}", json=PLAN, timeout=HANG).status_code == 401
        assert httpx.post(url + "/v1/plan", json=PLAN, headers={"X-API-Key": KEY}).status_code == 200
    finally:
        stop_server(proc)
    log = proc.stdout.read()
    assert KEY not in log
    accepted = [json.loads(line) for line in log.splitlines() if "[accepted]" in line]
    assert len(accepted) == len(SPELLINGS) and all("=***" in a["message"] for a in accepted), accepted

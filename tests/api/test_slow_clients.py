"""Slow and careless clients against a real `exoserve serve` (exoserve/api/protocol.py): a
head that trickles in, a body that never comes, a huge head and a malformed request get a JSON
answer with a `detail` and lose their connection; ordinary requests keep working."""

from __future__ import annotations

import json
import select
import socket
import time

import httpx
import pytest
from websockets.sync.client import connect

from tests.conftest import start_server, stop_server

# Short timeouts, yet long against the 0.3 s between the keep-alive requests below (a busy
# machine must not turn their spacing into a timeout).
LIMITS = {"EXOSERVE_HEAD_TIMEOUT": "2", "EXOSERVE_BODY_TIMEOUT": "2", "EXOSERVE_MAX_HEAD_BYTES": "4096"}


@pytest.fixture(scope="module")
def strict():
    """A server with short timeouts and a small head limit: (host, port, url)."""
    proc, url = start_server(env=LIMITS)
    host, port = url.removeprefix("http://").split(":")
    yield host, int(port), url
    stop_server(proc)


def _answer(sock: socket.socket, wait: float = 30.0) -> tuple[int, dict]:
    """Read until the server closes: (status, JSON body). ``wait`` only bounds a hang."""
    sock.settimeout(wait)
    data = b""
    while True:
        chunk = sock.recv(65536)
        if not chunk:
            break
        data += chunk
    head, _, body = data.partition(b"\r\n\r\n")
    status = int(head.split(b" ")[1])
    assert b"content-type: application/json" in head.lower()
    return status, json.loads(body)


def test_a_head_that_trickles_in_gets_408_and_is_closed(strict):
    host, port, _ = strict
    with socket.create_connection((host, port)) as sock:
        sock.sendall(b"GET /v1/health HTTP/1.1\r\nHost: x\r\n")  # never finished
        status, body = _answer(sock)
    assert status == 408
    assert "headers did not arrive within 2 s" in body["detail"]


def test_a_head_trickled_byte_by_byte_is_cut_at_the_timeout(strict):
    """Each byte resets no timer: the head's deadline counts from the connection. A header
    that never ends, one byte every 50 ms (each well within the timeout), is answered 408
    while the bytes still come (a timer reset by each byte would never fire)."""
    host, port, _ = strict
    with socket.create_connection((host, port)) as sock:
        sock.sendall(b"GET /v1/health HTTP/1.1\r\nHost: x\r\nX-Pad: ")
        answered = False
        for _ in range(1200):  # 60 s of bytes at most, still under the 4096-byte head limit
            readable, _, _ = select.select([sock], [], [], 0.05)
            if readable:
                answered = True
                break
            try:
                sock.sendall(b"a")
            except OSError:  # closed by the server: its answer is waiting
                answered = True
                break
        assert answered, "no answer while the head kept trickling in"
        status, body = _answer(sock)
    assert status == 408 and "headers did not arrive" in body["detail"]


def test_a_body_that_never_comes_gets_408(strict):
    host, port, _ = strict
    with socket.create_connection((host, port)) as sock:
        sock.sendall(
            b"POST /v1/plan HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
            b'Content-Length: 500\r\n\r\n{"q": ['
        )
        status, body = _answer(sock)
    assert status == 408
    assert "body did not arrive within 2 s" in body["detail"]


def test_an_oversized_head_gets_431(strict):
    host, port, _ = strict
    with socket.create_connection((host, port)) as sock:
        sock.sendall(b"GET /v1/health HTTP/1.1\r\nHost: x\r\nX-Pad: " + b"a" * 8000 + b"\r\n\r\n")
        status, body = _answer(sock)
    assert status == 431
    assert "exceed 4096 bytes" in body["detail"]


def test_a_malformed_request_gets_json_400(strict):
    host, port, _ = strict
    with socket.create_connection((host, port)) as sock:
        sock.sendall(b"THIS IS NOT HTTP\r\n\r\n")
        status, body = _answer(sock)
    assert status == 400
    assert body["detail"].startswith("malformed HTTP request")


def test_ordinary_requests_keep_working_under_the_limits(strict):
    """Keep-alive requests spaced by less than the head timeout, a large body sent in one go
    (its bytes do not count as head), and the stream, which the WebSocket protocol takes over."""
    _, _, url = strict
    with httpx.Client(base_url=url) as http:
        for _ in range(3):
            assert http.get("/v1/health").status_code == 200
            time.sleep(0.3)
        body = {
            "points": [
                {
                    "q": [0.1, 0.9, 0.6, 0.9],
                    "target": {"kind": "direction", "direction": [1, 0, 0], "stiffness": 80},
                }
            ]
            * 400
        }
        r = http.post("/v1/plan/trajectory", json=body)
        assert r.status_code == 200, r.text
        assert len(r.json()["points"]) == 400
    ws_url = url.replace("http://", "ws://") + "/v1/plan/stream"
    with connect(ws_url) as ws:
        time.sleep(2.5)  # longer than the head timeout: the stream is not cut
        ws.send(
            json.dumps(
                {
                    "id": 1,
                    "q": [0.1, 0.9, 0.6, 0.9],
                    "target": {"kind": "direction", "direction": [1, 0, 0], "stiffness": 80},
                }
            )
        )
        answer = json.loads(ws.recv(timeout=10))
        assert answer["id"] == 1 and answer["status"] == "ok"

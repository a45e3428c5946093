"""SIGTERM stops a loaded server (issue 21, item 5): streams open and planning, slow
connections, a request whose body never comes and a trajectory in flight. The process exits,
the open streams are told the service restarts (close 1012), the request still sending its body
gets 503. How fast it exits is a figure of
bench/bench_shutdown.py, not of a test: the wait below only bounds a hang."""

from __future__ import annotations

import json
import signal
import socket
import threading

import httpx
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from tests.conftest import start_server, stop_server

PLAN = {"q": [0.3, 0.9, 0.5, 0.4], "target": {"kind": "direction", "direction": [1, 0, 0], "stiffness": 80}}
BAND = {
    "q": [0.7, 0.26, 0.78, 0.17],
    "target": {"kind": "band", "anchor": [0.35, -0.25, -0.75], "stiffness": 60.0},
}
HANG = 30.0  # seconds that only bound a hang


def test_sigterm_under_load_exits_and_closes_the_streams_with_1012():
    proc, url = start_server(env={"EXOSERVE_HEAD_TIMEOUT": "300", "EXOSERVE_BODY_TIMEOUT": "300"})
    host, port = url.removeprefix("http://").split(":")
    socks: list[socket.socket] = []
    streams = []
    codes: list[int | None] = []
    busy = threading.Event()

    def chatty(ws) -> None:
        """Plan back to back until the server closes the stream; note its close code."""
        try:
            while True:
                ws.send(json.dumps(PLAN))
                ws.recv(timeout=HANG)
                busy.set()
        except ConnectionClosed as exc:
            codes.append(exc.rcvd.code if exc.rcvd is not None else None)
        except TimeoutError:
            codes.append(None)

    def trajectory() -> None:
        try:  # answered or cut off by the shutdown: either is fine, it must not hold it up
            body = {"objective": "smooth", "points": [BAND] * 2000, "fields": ["status"]}
            httpx.post(url + "/v1/plan/trajectory", json=body, timeout=HANG)
        except httpx.HTTPError:
            pass

    try:
        for _ in range(8):
            streams.append(connect(url.replace("http://", "ws://") + "/v1/plan/stream", open_timeout=HANG))
        idle = connect(url.replace("http://", "ws://") + "/v1/plan/stream", open_timeout=HANG)
        workers = [threading.Thread(target=chatty, args=(ws,), daemon=True) for ws in streams]
        workers.append(threading.Thread(target=trajectory, daemon=True))
        for w in workers:
            w.start()
        for _ in range(100):
            s = socket.create_connection((host, int(port)), timeout=HANG)
            s.sendall(b"GET /v1/hea")  # half a request line
            socks.append(s)
        slow_body = socket.create_connection((host, int(port)), timeout=HANG)
        slow_body.sendall(b"POST /v1/plan HTTP/1.1\r\nHost: x\r\nContent-Length: 500\r\n\r\n{")
        socks.append(slow_body)  # its body never comes
        assert busy.wait(HANG), "no stream answered"
        # a connection opened after them is answered only once the server has accepted and
        # read the ones before (else a SIGTERM would find them still in the listen queue)
        assert httpx.get(url + "/v1/health", timeout=HANG).status_code == 200
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=HANG)  # it exits (the figure: bench/bench_shutdown.py)
        with_signal = proc.returncode in (0, -signal.SIGTERM)
        assert with_signal, proc.returncode
        for w in workers:
            w.join(timeout=HANG)
        assert len(codes) == len(streams)
        assert set(codes) <= {1012, 1001, 1006}, codes  # told, or cut when the process ended
        assert 1012 in codes or 1001 in codes, codes
        try:
            idle.recv(timeout=HANG)
        except ConnectionClosed as exc:
            assert exc.rcvd is None or exc.rcvd.code in (1012, 1001), exc
        # the request whose body was still coming is told to send it again; the half-open
        # connections are just closed
        answer = b""  # head and body may come in separate segments: read until the close
        while chunk := slow_body.recv(65536):
            answer += chunk
        assert answer.startswith(b"HTTP/1.1 503") and b"stopping" in answer, answer
        assert socks[0].recv(65536) == b""
        # nothing was logged as a failure: no traceback of a cancelled task or a gone client
        log = proc.stdout.read()
        assert "Traceback" not in log, log[-3000:]
    finally:
        for s in socks:
            s.close()
        for ws in streams:
            ws.close()
        if proc.poll() is None:
            stop_server(proc)


def _answer(sock: socket.socket) -> tuple[int, bytes, bytes] | None:
    """One HTTP/1.1 answer read from ``sock``: (status, body, head), or None if the connection
    ended without one."""
    data = b""
    try:
        while b"\r\n\r\n" not in data:
            chunk = sock.recv(65536)
            if not chunk:
                return None
            data += chunk
        head, _, body = data.partition(b"\r\n\r\n")
        length = 0
        for line in head.split(b"\r\n")[1:]:
            name, _, value = line.partition(b":")
            if name.strip().lower() == b"content-length":
                length = int(value)
        while len(body) < length:
            chunk = sock.recv(65536)
            if not chunk:
                return None
            body += chunk
        return int(head.split()[1]), body[:length], head
    except OSError:
        return None


def test_sigterm_answers_every_request_in_flight():
    """Streams open and planning, single plans posted back to back on keep-alive connections,
    a trajectory in flight: every HTTP request written before SIGTERM is answered, with its
    plan or a 503 JSON saying the service is stopping (never a reset connection)."""
    proc, url = start_server()
    host, port = url.removeprefix("http://").split(":")
    signalled = threading.Event()
    outcomes: list[tuple[bool, str, tuple | None]] = []  # (written before SIGTERM, path, answer)
    # each HTTP client has had an answer (they go on back to back: an idle keep-alive connection
    # would be closed by the server's keep-alive timeout, and a request sent on it then is none
    # the server had)
    answered = [threading.Event() for _ in range(4)]

    def plans(body: dict, path: str, started: threading.Event) -> None:
        data = json.dumps(body).encode()
        request = (
            f"POST {path} HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
            f"Content-Length: {len(data)}\r\n\r\n"
        ).encode() + data
        try:
            sock = socket.create_connection((host, int(port)), timeout=HANG)
        except OSError:
            return
        with sock:
            while True:
                try:
                    sock.sendall(request)
                except OSError:
                    return  # the server had closed it: nothing was in flight
                before = not signalled.is_set()
                answer = _answer(sock)
                outcomes.append((before, path, answer))
                started.set()
                if answer is None or not before:
                    return

    def chatty(ws) -> None:
        try:
            while True:
                ws.send(json.dumps(PLAN))
                ws.recv(timeout=HANG)
        except (ConnectionClosed, TimeoutError):
            pass

    streams = [
        connect(url.replace("http://", "ws://") + "/v1/plan/stream", open_timeout=HANG) for _ in range(4)
    ]
    trajectory = {"objective": "smooth", "points": [BAND] * 2000, "fields": ["status"]}
    workers = [threading.Thread(target=chatty, args=(ws,), daemon=True) for ws in streams]
    workers += [
        threading.Thread(target=plans, args=(BAND, "/v1/plan", answered[i]), daemon=True) for i in range(3)
    ]
    workers.append(
        threading.Thread(target=plans, args=(trajectory, "/v1/plan/trajectory", answered[3]), daemon=True)
    )
    try:
        for w in workers:
            w.start()
        for event in answered:  # every HTTP client has had an answer: they plan back to back
            assert event.wait(HANG)
        signalled.set()
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=HANG)
        for w in workers:
            w.join(timeout=HANG)
        in_flight = [(path, answer) for before, path, answer in outcomes if before]
        assert in_flight, outcomes
        for path, answer in in_flight:
            assert answer is not None, f"a request to {path} written before SIGTERM got no answer"
            status, body, _ = answer
            assert status in (200, 503), (status, body)
            detail = json.loads(body)  # JSON, whichever
            if status == 503:
                assert "stopping" in detail["detail"], detail
    finally:
        for ws in streams:
            ws.close()
        if proc.poll() is None:
            stop_server(proc)

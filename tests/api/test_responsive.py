"""The service stays responsive: heavy work off the event loop, a budget, cancellation on
disconnect, a stream that survives bad messages, a quick shutdown. A real server each time."""

from __future__ import annotations

import json
import signal
import socket
import threading
import time

import httpx
import numpy as np
from websockets.sync.client import connect

from tests.conftest import GENEROUS_SECONDS, start_server, stop_server

Q = [0.7, 0.26, 0.78, 0.17]
ANCHOR = [0.35, -0.25, -0.75]
# The reproducer of proxsuite's PRIMAL_INFEASIBLE (a 500 before): 16 lower bounds.
REPRODUCER = {
    "q": [0.132, 0.955, 0.878, -0.035],
    "target": {
        "kind": "min_stiffness",
        "directions": [
            [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0], [1, 0, 1], [0, 1, 1], [1, 1, 1], [1, -1, 0],
            [1, 0, -1], [0, 1, -1], [1, -1, 1], [-1, 1, 1], [1, 1, -1], [2, 1, 0], [0, 2, 1], [1, 0, 2],
        ],
        "stiffness": [100] * 16,
    },
}  # fmt: skip


def heavy_body(n: int = 2000) -> dict:
    """A smooth band trajectory at the default budget (2000 points x 10 units)."""
    return {
        "objective": "smooth",
        "points": [
            {"q": Q, "target": {"kind": "band", "anchor": ANCHOR, "stiffness": 60.0 + i % 50}}
            for i in range(n)
        ],
    }


def test_health_answers_while_the_heaviest_allowed_request_runs(server):
    result: dict = {}

    def heavy():
        result["status"] = httpx.post(
            server + "/v1/plan/trajectory", json=heavy_body(), timeout=300
        ).status_code

    worker = threading.Thread(target=heavy)
    worker.start()
    polls = 0
    with httpx.Client(base_url=server, timeout=30) as c:
        while worker.is_alive() and polls < 400:  # every poll answered while it plans
            assert c.get("/v1/health").status_code == 200
            polls += 1
            time.sleep(0.01)
    worker.join()
    assert result["status"] == 200 and polls > 0


def test_a_request_over_the_budget_says_how_to_split(server):
    r = httpx.post(server + "/v1/plan/trajectory", json=heavy_body(2500), timeout=60)
    assert r.status_code == 422
    detail = r.json()["detail"]
    assert "work units" in detail and "split" in detail and "2000 points" in detail
    limits = httpx.get(server + "/v1/model").json()["limits"]
    assert limits["max_request_cost"] == 20000 and limits["point_costs"]["smooth_factor"] == 10
    assert limits["point_costs"]["per_direction"] > 0 and limits["max_request_seconds"] == GENEROUS_SECONDS
    # a min_stiffness point costs by its directions: 16 of them, 550 units, 36 points at most
    many = {"points": [REPRODUCER] * 40}
    r = httpx.post(server + "/v1/plan/trajectory", json=many, timeout=60)
    assert r.status_code == 422 and "at most 36 points" in r.json()["detail"]


def jumping_smooth_body(n: int) -> dict:
    """A smooth band trajectory whose points jump across the actuation range: each plan is far
    from the one before (the non-convex case, ~15 ms a point against its 10 work units)."""
    rng = np.random.default_rng(7)
    lo, hi = np.radians([0.0, 0.0, 8.0, 0.0]), np.radians([90.0, 25.0, 80.0, 30.0])
    return {
        "objective": "smooth",
        "points": [
            {
                "q": rng.uniform(lo, hi).tolist(),
                "target": {"kind": "band", "anchor": ANCHOR, "stiffness": 60.0},
            }
            for _ in range(n)
        ],
    }


def test_a_trajectory_over_its_time_limit_is_stopped_and_says_how_to_split():
    proc, url = start_server(env={"EXOSERVE_MAX_REQUEST_SECONDS": "0.3"})
    try:
        with httpx.Client(base_url=url, timeout=60) as c:
            assert c.get("/v1/model").json()["limits"]["max_request_seconds"] == 0.3
            r = c.post("/v1/plan/trajectory", json=jumping_smooth_body(400))  # 4000 units: in budget
            assert r.status_code == 200, r.text
            body = r.json()  # the points planned before the limit, and where to resume
            assert body["truncated"] is True
            done = body["resume_from"]
            assert 0 <= done < 400 and len(body["points"]) == done  # (0: no slice within 0.3 s)
            message = body["message"]
            assert f"after {done} of 400 points" in message and "EXOSERVE_MAX_REQUEST_SECONDS" in message
            assert ("send requests of at most" in message) == (done > 0)
            small = {
                "points": [{"q": Q, "target": {"kind": "band", "anchor": ANCHOR, "stiffness": 60.0}}] * 3
            }
            r = c.post("/v1/plan/trajectory", json=small)  # the stopped job is gone
            assert r.status_code == 200 and len(r.json()["points"]) == 3
    finally:
        stop_server(proc)


def test_the_reproducers_of_500s_get_honest_answers(server):
    for model in ("full", "joints"):
        r = httpx.post(server + "/v1/plan", json={**REPRODUCER, "stiffness_model": model}, timeout=30)
        assert r.status_code == 200, r.text
        assert r.json()["status"] in ("ok", "saturated_high", "approximate")


def dropped_trajectories(url: str) -> float:
    """How many trajectory requests the server stopped because their client had gone (the
    499s of its request metrics)."""
    text = httpx.get(url + "/metrics", timeout=30).text
    total = 0.0
    for line in text.splitlines():
        if line.startswith("exoserve_http_request_seconds_count") and (
            'route="/v1/plan/trajectory"' in line and 'status="499"' in line
        ):
            total += float(line.rsplit(" ", 1)[1])
    return total


def test_work_stops_when_the_client_goes_away():
    """A heavy trajectory whose client disconnects is dropped at the next slice (the event: a
    499 in the metrics) and its one bulk process plans the next request."""
    proc, url = start_server(env={"EXOSERVE_BULK_PROCESSES": "1"})
    try:
        before = dropped_trajectories(url)
        payload = json.dumps(heavy_body()).encode()
        host, port = url.removeprefix("http://").split(":")
        with socket.create_connection((host, int(port))) as sock:
            sock.sendall(
                b"POST /v1/plan/trajectory HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
                + f"Content-Length: {len(payload)}\r\n\r\n".encode()
                + payload
            )
        for _ in range(3000):  # wait for the event, up to a generous 300 s
            if dropped_trajectories(url) > before:
                break
            time.sleep(0.1)
        assert dropped_trajectories(url) == before + 1
        small = {"points": [{"q": Q, "target": {"kind": "band", "anchor": ANCHOR, "stiffness": 60.0}}]}
        assert httpx.post(url + "/v1/plan/trajectory", json=small, timeout=300).status_code == 200
    finally:
        stop_server(proc)


def test_the_stream_survives_bad_messages(server):
    url = server.replace("http://", "ws://") + "/v1/plan/stream"
    good = json.dumps(
        {"id": "frame-1", "q": Q, "target": {"kind": "band", "anchor": ANCHOR, "stiffness": 60.0}}
    )
    with connect(url, open_timeout=60) as ws:
        for bad in (
            b"\x00\x01binary",
            "[" * 1000 + "]" * 1000,
            "not json",
            json.dumps({"q": Q}),
            json.dumps(REPRODUCER),
        ):
            ws.send(bad)
            answer = json.loads(ws.recv(timeout=30))
            assert "error" in answer or answer.get("status"), answer
            if "error" in answer:
                assert answer["status_code"] == 422 and answer["error"]["detail"]
        ws.send(good)
        answer = json.loads(ws.recv(timeout=30))
        assert answer["id"] == "frame-1" and answer["status"] == "ok"


def test_sigterm_shuts_down_quickly_during_a_heavy_request():
    proc, url = start_server()

    def heavy() -> None:
        try:  # answered or cut off by the shutdown: either is fine, it must not hold it up
            httpx.post(url + "/v1/plan/trajectory", json=heavy_body(), timeout=60)
        except httpx.HTTPError:
            pass

    try:
        threading.Thread(target=heavy, daemon=True).start()
        time.sleep(0.5)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=60) is not None  # it exits (bench/bench_shutdown.py: how soon)
    finally:
        stop_server(proc)

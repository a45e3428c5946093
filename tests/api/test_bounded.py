"""The command path is bounded: every plan has a deadline (status timed_out, never ok), the
stream and health answer while the worst valid plan runs, trajectories stop within their time
limit and do not queue without bound. Real servers; no test asserts a duration (what is waited
for is an event, with a generous timeout)."""

from __future__ import annotations

import asyncio
import json
import threading

import httpx
import pytest
from websockets.sync.client import connect

from exoserve.api.bulk import BulkPool, PoolBusy
from exoserve.api.settings import ServiceSettings
from tests.conftest import WORST, start_server, stop_server

BAND = {
    "q": [0.7, 0.26, 0.78, 0.17],
    "target": {"kind": "band", "anchor": [0.35, -0.25, -0.75], "stiffness": 100},
}


@pytest.fixture(scope="module")
def default_server():
    """A server with the default plan deadline (50 ms) and time limit (the tests' servers
    otherwise get generous ones)."""
    fields = ServiceSettings.model_fields
    defaults = {
        "EXOSERVE_PLAN_DEADLINE_MS": str(fields["plan_deadline_ms"].default),
        "EXOSERVE_MAX_REQUEST_SECONDS": str(fields["max_request_seconds"].default),
    }
    proc, url = start_server(env=defaults)
    yield url
    stop_server(proc)


def test_the_deadline_is_a_limit_of_the_model(default_server):
    limits = httpx.get(default_server + "/v1/model", timeout=30).json()["limits"]
    assert limits["plan_deadline_ms"] == 50
    # the default time limit fits a haptic client (at most 5 s): a setting, not a timing
    assert limits["max_request_seconds"] == ServiceSettings.model_fields["max_request_seconds"].default == 5


def test_a_plan_stopped_at_its_deadline_says_so(default_server):
    r = httpx.post(default_server + "/v1/plan", json={**WORST, "deadline_ms": 0.001}, timeout=30)
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["status"] == "timed_out"
    assert "deadline" in body["message"]
    assert body["min_eigenvalue"] > 0  # a stable plan
    for got, want in zip(body["joint_torque"], body["torque_command"], strict=True):
        assert got == pytest.approx(want, abs=1e-6)  # holding the torque command


def test_a_longer_deadline_than_the_service_s_is_refused(default_server):
    r = httpx.post(default_server + "/v1/plan", json={**BAND, "deadline_ms": 51}, timeout=30)
    assert r.status_code == 422
    assert "deadline_ms must be at most 50 ms" in r.json()["detail"]
    for bad in (0, -1, "NaN", "Infinity"):
        text = json.dumps({**BAND, "deadline_ms": 1}).replace('"deadline_ms": 1', f'"deadline_ms": {bad}')
        headers = {"content-type": "application/json"}
        r = httpx.post(default_server + "/v1/plan", content=text, headers=headers, timeout=30)
        assert r.status_code == 422, (bad, r.text)
        assert "deadline_ms" in r.text


def test_the_worst_plan_answers_and_never_says_ok(default_server):
    """At the default deadline the reproducer answers (it ran a minute) with an honest status."""
    r = httpx.post(default_server + "/v1/plan", json=WORST, timeout=30)
    assert r.status_code == 200
    assert r.json()["status"] in ("approximate", "timed_out")


def test_stream_and_health_answer_while_the_worst_plan_runs_back_to_back(default_server):
    stop = threading.Event()
    heavy_answers: list[int] = []

    def hammer():
        with httpx.Client(base_url=default_server, timeout=60) as c:
            while not stop.is_set():
                heavy_answers.append(c.post("/v1/plan", json=WORST).status_code)

    workers = [threading.Thread(target=hammer) for _ in range(2)]
    for w in workers:
        w.start()
    try:
        with connect(default_server.replace("http", "ws") + "/v1/plan/stream", open_timeout=30) as ws:
            for i in range(50):
                ws.send(json.dumps({**BAND, "id": i}))
                answer = json.loads(ws.recv(timeout=30))
                # ok, or (on a machine too busy for the 50 ms deadline) timed_out, never late
                assert answer["id"] == i and answer["status"] in ("ok", "timed_out"), answer
                assert httpx.get(default_server + "/v1/health", timeout=30).status_code == 200
                assert httpx.get(default_server + "/metrics", timeout=30).status_code == 200
    finally:
        stop.set()
        for w in workers:
            w.join(timeout=120)
    assert heavy_answers and set(heavy_answers) == {200}


def test_a_trajectory_stops_at_its_time_limit():
    proc, url = start_server(env={"EXOSERVE_MAX_REQUEST_SECONDS": "0.000001"})
    try:
        pts = [{"q": WORST["q"], "target": WORST["target"], "hand_force": WORST["hand_force"]}] * 20
        r = httpx.post(url + "/v1/plan/trajectory", json={"arm": "left", "points": pts}, timeout=60)
        assert r.status_code == 422, r.text
        assert "planning stopped after" in r.json()["detail"]
        assert "EXOSERVE_MAX_REQUEST_SECONDS" in r.json()["detail"]
    finally:
        stop_server(proc)


def test_every_trajectory_point_has_a_deadline(default_server):
    pts = [{"q": WORST["q"], "target": WORST["target"], "hand_force": WORST["hand_force"]}] * 3
    body = {"arm": "left", "points": pts, "deadline_ms": 0.001}
    r = httpx.post(default_server + "/v1/plan/trajectory", json=body, timeout=60)
    assert r.status_code == 200, r.text
    assert [p["status"] for p in r.json()["points"]] == ["timed_out"] * 3
    r = httpx.post(default_server + "/v1/plan/trajectory", json={**body, "deadline_ms": 60}, timeout=60)
    assert r.status_code == 422 and "deadline_ms must be at most" in r.json()["detail"]


def test_trajectories_do_not_queue_without_bound():
    """With every bulk process busy and as many requests waiting, one more is refused at once
    (PoolBusy: 503 with Retry-After); a waiting one gets the process that is released."""

    async def scenario():
        pool = BulkPool(ServiceSettings(bulk_processes=1))
        try:
            first = await pool.acquire(30)
            waiting = asyncio.ensure_future(pool.acquire(30))
            while pool._waiting == 0:  # the event: the second request waits
                await asyncio.sleep(0)
            with pytest.raises(PoolBusy):
                await pool.acquire(30)
            pool.release(first)
            assert await asyncio.wait_for(waiting, 30) is first
            pool.release(first)
        finally:
            pool.close()

    asyncio.run(scenario())


def test_a_busy_pool_answers_503_with_retry_after():
    # the tests' generous time limit: the first request always plans to the end, however busy
    # the machine (a waiting request would then wait for it, not run out of time)
    proc, url = start_server(env={"EXOSERVE_BULK_PROCESSES": "1"})
    try:
        # long smooth trajectories: while one plans and one waits, a third is refused
        body = {
            "objective": "smooth",
            "points": [
                {"q": BAND["q"], "target": {**BAND["target"], "stiffness": 60.0 + i % 50}} for i in range(300)
            ],
        }
        statuses: list[int] = []
        answers: list[httpx.Response] = []

        def post():
            r = httpx.post(url + "/v1/plan/trajectory", json=body, timeout=3600)
            statuses.append(r.status_code)
            answers.append(r)

        threads = [threading.Thread(target=post) for _ in range(6)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=3600)
        # 422: a request that waited ran out of its time limit (counted from its arrival)
        assert set(statuses) <= {200, 422, 503}, statuses
        assert 200 in statuses
        for r in answers:
            if r.status_code == 422:
                assert "planning stopped after" in r.json()["detail"]
            if r.status_code == 503:
                assert int(r.headers["retry-after"]) >= 1
                assert "EXOSERVE_BULK_PROCESSES" in r.json()["detail"]
    finally:
        stop_server(proc)


def test_a_direction_the_hand_cannot_move_along_is_a_clear_422(default_server):
    """A direction whose joint weights underflow (a component of -6.6e-175 at the stretched arm
    was a ZeroDivisionError, a 500) says what to change."""
    for direction in ([1e-170, 1e-170, 1.0], [1.0, -6.6e-175, 0.0]):
        for model in ("full", "joints"):
            for objective in ("min_pressure", "smooth"):
                body = {
                    "q": [0.0, 0.0, 0.0, 0.0],
                    "target": {"kind": "direction", "direction": direction, "stiffness": 100},
                    "stiffness_model": model,
                    "objective": objective,
                }
                r = httpx.post(default_server + "/v1/plan", json=body, timeout=30)
                assert r.status_code in (200, 422), r.text
                if r.status_code == 422:
                    assert "move" in r.json()["detail"]

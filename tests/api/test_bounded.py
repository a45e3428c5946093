"""The command path is bounded: every plan has a deadline (status timed_out, never ok), the
stream and health answer while the worst valid plan runs, trajectories stop within their time
limit and do not queue without bound. Real servers; no test asserts a duration (what is waited
for is an event, with a generous timeout)."""

from __future__ import annotations

import asyncio
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time

import httpx
import pytest
from prometheus_client.parser import text_string_to_metric_families
from websockets.sync.client import connect

from exoserve.api.bulk import BulkPool, PoolBusy
from exoserve.api.settings import ServiceSettings
from tests.conftest import ROOT, WORST, start_server, stop_server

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


def test_a_deadline_above_max_deadline_ms_is_refused(default_server):
    limits = httpx.get(default_server + "/v1/model", timeout=30).json()["limits"]
    assert limits["max_deadline_ms"] == ServiceSettings.model_fields["max_deadline_ms"].default == 10_000
    r = httpx.post(default_server + "/v1/plan", json={**BAND, "deadline_ms": 10_001}, timeout=30)
    assert r.status_code == 422
    assert "deadline_ms must be at most 10000 ms" in r.json()["detail"]
    assert "EXOSERVE_MAX_DEADLINE_MS" in r.json()["detail"]
    # longer than plan_deadline_ms (50 ms) and up to max_deadline_ms: planned as asked
    r = httpx.post(default_server + "/v1/plan", json={**BAND, "deadline_ms": 10_000}, timeout=30)
    assert r.status_code == 200 and r.json()["status"] == "ok", r.text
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
        assert r.status_code == 200, r.text
        body = r.json()
        # the limit counts from the arrival: it has passed before the first slice
        assert body["truncated"] is True and body["resume_from"] == 0 and body["points"] == []
        assert "planning stopped at the time limit" in body["message"]
        assert "EXOSERVE_MAX_REQUEST_SECONDS" in body["message"]
    finally:
        stop_server(proc)


def test_every_trajectory_point_has_a_deadline(default_server):
    pts = [{"q": WORST["q"], "target": WORST["target"], "hand_force": WORST["hand_force"]}] * 3
    body = {"arm": "left", "points": pts, "deadline_ms": 0.001}
    r = httpx.post(default_server + "/v1/plan/trajectory", json=body, timeout=60)
    assert r.status_code == 200, r.text
    assert [p["status"] for p in r.json()["points"]] == ["timed_out"] * 3
    r = httpx.post(default_server + "/v1/plan/trajectory", json={**body, "deadline_ms": 10_001}, timeout=60)
    assert r.status_code == 422 and "deadline_ms must be at most" in r.json()["detail"]


def test_a_trajectory_that_cannot_start_at_once_is_refused_at_once():
    """With no trajectory process free and started, a request is refused at once (PoolBusy:
    503 with Retry-After): it never waits for a process, nor for one to start."""

    async def scenario():
        pool = BulkPool(ServiceSettings(bulk_processes=1))
        try:
            await pool.start()  # the first process has built its service
            first = pool.take()
            with pytest.raises(PoolBusy) as busy:
                pool.take()  # no waiting: refused now
            assert busy.value.retry_after >= 1
            pool.release(first)
            assert pool.take() is first
            pool.release(first)
        finally:
            pool.close()

    asyncio.run(scenario())


def test_a_busy_pool_answers_503_with_retry_after():
    proc, url = start_server(env={"EXOSERVE_BULK_PROCESSES": "1", "EXOSERVE_MAX_REQUEST_COST": "1000000"})
    try:
        # a long smooth trajectory holds the one process while others are sent: each is planned
        # (after it) or refused at once
        s = [i / 2999 for i in range(3000)]
        long = {
            "objective": "smooth",
            "deadline_ms": 10_000,
            "fields": ["status"],
            "points": [
                {"q": [0.3 + 0.6 * x, 0.26, 0.78, 0.17], "target": {**BAND["target"], "stiffness": 60.0}}
                for x in s
            ],
        }
        short = {"points": [{"q": BAND["q"], "target": BAND["target"]}], "fields": ["status"]}
        answers: list[httpx.Response] = []
        refused: list[httpx.Response] = []
        planning = threading.Event()

        def hold() -> None:  # until the long one is planned (a short one may hold the process)
            while not answers or answers[-1].status_code == 503:
                planning.set()
                answers.append(httpx.post(url + "/v1/plan/trajectory", json=long, timeout=3600))

        holder = threading.Thread(target=hold)
        holder.start()
        assert planning.wait(60)
        with httpx.Client(base_url=url, timeout=3600) as c:
            while holder.is_alive() and not refused:  # the event: one is refused while it plans
                r = c.post("/v1/plan/trajectory", json=short)
                assert r.status_code in (200, 503), r.text
                if r.status_code == 503 and r.headers.get("retry-after"):
                    refused.append(r)
        holder.join(timeout=3600)
        assert answers[-1].status_code == 200, answers[-1].text
        assert refused, "no request was refused while the one process planned"
        r = refused[0]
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


# -- lanes in processes of their own (issue 21: planning off the event loop's interpreter) ------
HANG = 120.0  # seconds that only bound a hang


def _descendants(pid: int) -> list[int]:
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        try:
            for task in os.listdir(f"/proc/{p}/task"):
                with open(f"/proc/{p}/task/{task}/children") as f:
                    kids = [int(x) for x in f.read().split()]
                out += kids
                todo += kids
        except OSError:
            pass
    return out


def lane_pids(server_pid: int) -> dict[str, int]:
    """The server's lane and bulk processes by name (each names itself ``exo-<name>``)."""
    out = {}
    for pid in _descendants(server_pid):
        try:
            with open(f"/proc/{pid}/comm") as f:
                comm = f.read().strip()
        except OSError:
            continue
        if comm.startswith("exo-"):
            out[comm.removeprefix("exo-")] = pid
    return out


def metric(url: str, name: str, **labels: str) -> float:
    """One sample of the server's /metrics (0 when it has none yet)."""
    for family in text_string_to_metric_families(httpx.get(url + "/metrics", timeout=HANG).text):
        for s in family.samples:
            if s.name == name and all(s.labels.get(k) == v for k, v in labels.items()):
                return s.value
    return 0.0


def wait_for(event, what: str) -> None:
    """Poll ``event()`` until it holds; the limit only bounds a hang."""
    end = time.monotonic() + HANG
    while not event():
        assert time.monotonic() < end, f"waited {HANG:g} s for {what}"
        time.sleep(0.05)


@pytest.fixture(scope="module")
def lane_server():
    """A server whose lane processes the tests stop and kill (the tests' generous deadline)."""
    if not sys.platform.startswith("linux"):
        pytest.skip("finds the lane processes in /proc")
    proc, url = start_server()
    yield proc, url
    stop_server(proc)


def test_the_lanes_are_processes_of_their_own(lane_server):
    proc, _ = lane_server
    # and the trajectory process, exo-bulk, which names itself once it has imported the service
    wait_for(lambda: "bulk" in lane_pids(proc.pid), "the trajectory process")
    pids = lane_pids(proc.pid)
    assert set(pids) == {"interactive", "stream-0", "stream-1", "bulk"}, pids
    assert proc.pid not in pids.values()
    # single HTTP plans yield a shared core to the loop and the stream's frames (nice 5 lower)
    from exoserve.api.lanes import INTERACTIVE_NICENESS, STREAM_NICENESS

    base = os.getpriority(os.PRIO_PROCESS, proc.pid)
    lower = {name: os.getpriority(os.PRIO_PROCESS, pid) - base for name, pid in pids.items()}
    assert lower["interactive"] == INTERACTIVE_NICENESS == 5, lower
    assert lower["stream-0"] == lower["stream-1"] == STREAM_NICENESS == 0, lower


def _hang_up_after_sending(url: str, body: dict) -> None:
    host, port = url.removeprefix("http://").split(":")
    payload = json.dumps(body).encode()
    with socket.create_connection((host, int(port))) as sock:
        sock.sendall(
            b"POST /v1/plan HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
            + f"Content-Length: {len(payload)}\r\n\r\n".encode()
            + payload
        )


def test_a_client_that_hangs_up_cancels_its_plan_in_the_lane_process(lane_server):
    """The interactive lane's process is stopped (SIGSTOP), three clients send the worst plan
    and hang up (the event: three 499s), then it goes on: each request is skipped in its queue
    or stopped at its next deadline check, and counted in /metrics, none planned to the end."""
    proc, url = lane_server
    pid = lane_pids(proc.pid)["interactive"]
    cancelled = lambda: sum(  # noqa: E731
        metric(url, "exoserve_plans_cancelled_total", where=w) for w in ("queued", "running")
    )
    hung_up = lambda: metric(  # noqa: E731
        url, "exoserve_http_request_seconds_count", route="/v1/plan", method="POST", status="499"
    )
    before, before_499 = cancelled(), hung_up()
    os.kill(pid, signal.SIGSTOP)
    try:
        for _ in range(3):
            _hang_up_after_sending(url, WORST)
        wait_for(lambda: hung_up() >= before_499 + 3, "the three 499s")
    finally:
        os.kill(pid, signal.SIGCONT)
    wait_for(lambda: cancelled() >= before + 3, "three cancellations in the lane process")
    assert cancelled() == before + 3
    r = httpx.post(url + "/v1/plan", json=BAND, timeout=HANG)  # the lane serves on
    assert r.status_code == 200 and r.json()["status"] == "ok"


def test_a_killed_lane_process_is_replaced_and_its_request_gets_503(lane_server):
    """The interactive lane's process is killed while it holds a request (stopped first, so
    that the request is surely in it): that request is answered 503 with Retry-After, never a
    500 or a hang; a new process takes its place and plans."""
    proc, url = lane_server
    pid = lane_pids(proc.pid)["interactive"]
    restarts = metric(url, "exoserve_lane_restarts_total", lane="interactive")
    answers: list[httpx.Response] = []
    os.kill(pid, signal.SIGSTOP)
    try:
        post = threading.Thread(
            target=lambda: answers.append(httpx.post(url + "/v1/plan", json=WORST, timeout=HANG))
        )
        post.start()
        wait_for(
            lambda: metric(url, "exoserve_lane_pending", lane="interactive") >= 1, "the request in the lane"
        )
    finally:
        os.kill(pid, signal.SIGKILL)
    post.join(HANG)
    (r,) = answers
    assert r.status_code == 503, r.text
    assert int(r.headers["retry-after"]) >= 1 and "replaced" in r.json()["detail"]
    statuses = []

    def planned() -> bool:
        statuses.append(httpx.post(url + "/v1/plan", json=BAND, timeout=HANG).status_code)
        return statuses[-1] == 200

    wait_for(planned, "a plan on the new process")
    assert set(statuses) <= {200, 503}, statuses  # 503 while the new one starts, never 500
    assert lane_pids(proc.pid)["interactive"] != pid
    assert metric(url, "exoserve_lane_restarts_total", lane="interactive") == restarts + 1
    assert httpx.post(url + "/v1/kinematics", json={"q": BAND["q"]}, timeout=HANG).status_code == 200


def test_a_stream_whose_lane_processes_die_answers_503_and_goes_on(lane_server):
    proc, url = lane_server
    pids = lane_pids(proc.pid)
    streams = [pids["stream-0"], pids["stream-1"]]
    with connect(url.replace("http", "ws") + "/v1/plan/stream", open_timeout=HANG) as ws:
        ws.send(json.dumps({**BAND, "id": 0}))
        assert json.loads(ws.recv(timeout=HANG))["status"] == "ok"
        for pid in streams:
            os.kill(pid, signal.SIGSTOP)
        try:
            ws.send(json.dumps({**BAND, "id": 1}))
            wait_for(
                lambda: sum(metric(url, "exoserve_lane_pending", lane=f"stream-{i}") for i in (0, 1)) >= 1,
                "the frame in a stream lane",
            )
        finally:
            for pid in streams:
                os.kill(pid, signal.SIGKILL)
        answer = json.loads(ws.recv(timeout=HANG))
        assert answer["id"] == 1 and answer["status_code"] == 503, answer
        codes = []
        end = time.monotonic() + HANG
        while time.monotonic() < end:  # the stream stays open: 503s until a new process serves
            ws.send(json.dumps({**BAND, "id": 2}))
            answer = json.loads(ws.recv(timeout=HANG))
            codes.append(answer.get("status_code", 200))
            if codes[-1] == 200:
                break
            time.sleep(0.05)
        assert codes[-1] == 200 and set(codes) <= {200, 503}, codes
    # one new lane serves; the other may still be starting (on a busy machine): wait for both
    wait_for(lambda: {"stream-0", "stream-1"} <= set(lane_pids(proc.pid)), "both stream lanes replaced")
    assert not set(lane_pids(proc.pid).values()) & set(streams)


def test_lanes_as_threads_still_serve():
    """EXOSERVE_LANES=threads: the lanes of before (less memory), the same answers."""
    from fastapi.testclient import TestClient

    from exoserve.api import create_app

    app = create_app(ServiceSettings(access_log=False, lanes="threads", plan_deadline_ms=60_000))
    with TestClient(app) as c:
        assert all(lane.kind == "thread" for lane in app.state.lanes.all)
        r = c.post("/v1/plan", json=BAND)
        assert r.status_code == 200 and r.json()["status"] == "ok"
        assert c.post("/v1/kinematics", json={"q": BAND["q"]}).status_code == 200
        with c.websocket_connect("/v1/plan/stream") as ws:
            ws.send_text(json.dumps({**BAND, "id": "a", "objective": "smooth"}))
            assert ws.receive_json()["id"] == "a"
            ws.send_text(json.dumps({**BAND, "id": "b", "objective": "smooth"}))
            assert ws.receive_json()["status"] == "ok"


def test_a_stream_that_closes_cancels_the_frame_it_is_planning(lane_server):
    """Both stream lanes stopped, a frame sent, the stream closed (the event: the frame in a
    lane, then the close): when the lanes go on, the frame is skipped or stopped, and counted."""
    proc, url = lane_server
    pids = lane_pids(proc.pid)
    streams = [pids["stream-0"], pids["stream-1"]]
    cancelled = lambda: sum(  # noqa: E731
        metric(url, "exoserve_plans_cancelled_total", where=w) for w in ("queued", "running")
    )
    in_stream_lanes = lambda: sum(  # noqa: E731
        metric(url, "exoserve_lane_pending", lane=f"stream-{i}") for i in (0, 1)
    )
    before = cancelled()
    for pid in streams:
        os.kill(pid, signal.SIGSTOP)
    try:
        with connect(url.replace("http", "ws") + "/v1/plan/stream", open_timeout=HANG) as ws:
            ws.send(json.dumps({**WORST, "id": 1}))
            wait_for(lambda: in_stream_lanes() >= 1, "the frame in a stream lane")
        wait_for(lambda: in_stream_lanes() == 0, "the frame given up when the stream closed")
    finally:
        for pid in streams:
            os.kill(pid, signal.SIGCONT)
    wait_for(lambda: cancelled() >= before + 1, "the cancellation in the lane process")
    assert cancelled() == before + 1


FORK_SERVER_SCRIPT = """
import json
from fastapi.testclient import TestClient
from exoserve.api import create_app, fork_server
from exoserve.api.settings import ServiceSettings

def lanes(app):
    return [(lane.preloaded, lane.ready) for lane in app.state.lanes.all]

band = {"kind": "band", "anchor": [0.35, -0.25, -0.75], "stiffness": 60.0}
body = {"q": [0.7, 0.26, 0.78, 0.17], "target": band}
out = {}
a = create_app(ServiceSettings(access_log=False, plan_deadline_ms=1000))
with TestClient(a) as ca:
    out["a"] = lanes(a)
    b = create_app(ServiceSettings(access_log=False, plan_deadline_ms=900))
    with TestClient(b) as cb:
        out["b"] = lanes(b)
        out["b_plan"] = cb.post("/v1/plan", json=body).json()["status"]
    out["a_after_b"] = lanes(a)
    out["a_plan"] = ca.post("/v1/plan", json=body).json()["status"]
out["server_left"] = fork_server.running()
c = create_app(ServiceSettings(access_log=False, plan_deadline_ms=800))
with TestClient(c) as cc:
    out["c"] = lanes(c)
    out["c_plan"] = cc.post("/v1/plan", json=body).json()["status"]
print(json.dumps(out))
"""


def test_lanes_fork_from_the_fork_server_s_warm_service_and_outlive_other_apps():
    """In a fresh interpreter: the first app's lanes fork from the fork server's preloaded
    service; a second app with other settings builds its own in its lanes; closing it leaves
    the first app's lanes serving (the fork server stops with its last user only); after the
    last app a new one gets a new fork server (not the dying one: its lanes would die with it)."""
    if not sys.platform.startswith("linux"):
        pytest.skip("the fork server is Linux's (and macOS's) multiprocessing start method")
    done = subprocess.run(
        [sys.executable, "-c", FORK_SERVER_SCRIPT],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=HANG * 4,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    assert done.returncode == 0, done.stderr[-3000:]
    out = json.loads(done.stdout.strip().splitlines()[-1])
    assert out["a"] == [[True, True]] * 3, out
    assert out["b"] == [[False, True]] * 3 and out["b_plan"] == "ok", out
    assert out["a_after_b"] == [[True, True]] * 3 and out["a_plan"] == "ok", out
    assert out["server_left"] is False, out
    assert out["c"] == [[True, True]] * 3 and out["c_plan"] == "ok", out

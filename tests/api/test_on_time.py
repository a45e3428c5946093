"""The deadline is the client's wall clock (issue 28, item 4): a lane that has not answered by
the deadline plus ``deadline_margin_ms`` is cancelled and the worker answers at once itself,
``timed_out``, within the valves' one-frame reach of the known command (the request's
``previous``; on the stream its last answer on the arm, which the worker's answer then
becomes). Driven deterministically on a real server: its lane processes are stopped (SIGSTOP),
so they cannot answer; no test asserts a duration."""

from __future__ import annotations

import json
import os
import signal
from contextlib import contextmanager

import httpx
import numpy as np
import pytest
from prometheus_client.parser import text_string_to_metric_families
from websockets.sync.client import connect

from exoserve.api.settings import ServiceSettings
from exoserve.model.config import load_config
from tests.api.lane_procs import fork_server, lanes
from tests.conftest import REPRO, start_server, stop_server

BAND = {
    "q": [0.7, 0.26, 0.78, 0.17],
    "target": {"kind": "band", "anchor": [0.35, -0.25, -0.75], "stiffness": 100.0},
}
CFG = load_config()
FRAME = 1.0 / CFG.controller.frame_rate  # one frame [s]
TOL = 1e-6  # [kPa]


@pytest.fixture(scope="module")
def served():
    """A server with the default deadline (50 ms) and margin, and its lane processes."""
    fields = ServiceSettings.model_fields
    proc, url = start_server(env={"EXOSERVE_PLAN_DEADLINE_MS": str(fields["plan_deadline_ms"].default)})
    fs = fork_server(proc.pid)
    assert fs is not None
    yield proc, url, lanes(fs)
    stop_server(proc)


@contextmanager
def stopped(*pids: int):
    """The processes stopped (SIGSTOP) inside the block: they cannot answer."""
    for pid in pids:
        os.kill(pid, signal.SIGSTOP)
    try:
        yield
    finally:
        for pid in pids:
            os.kill(pid, signal.SIGCONT)


def step(answer: dict, previous: dict) -> float:
    """The largest change of a bundle's pressure from ``previous`` [kPa]."""
    return max(
        float(np.max(np.abs(np.subtract(answer["pressure_a"], previous["pressure_a"])))),
        float(np.max(np.abs(np.subtract(answer["pressure_b"], previous["pressure_b"])))),
    )


def fallbacks(url: str, route: str) -> float:
    text = httpx.get(url + "/metrics", timeout=30).text
    for family in text_string_to_metric_families(text):
        if family.name == "exoserve_plan_fallbacks":
            for sample in family.samples:
                if sample.name.endswith("_total") and sample.labels.get("route") == route:
                    return sample.value
    return 0.0


@pytest.fixture(scope="module")
def unhurried():
    """A server whose deadline (3 s) a running lane's plan does not reach on a busy machine, and
    its lane processes: its lanes' answers are the uncut plans that an in-process planner without
    a deadline computes, and only a stopped lane is late. (With the default 50 ms, a lane starved
    of CPU beside other work can cut its own plan: the suite beside a CPU-bound process once got
    a lane's timed_out answer, with other pressures, where the test compares bit for bit.)"""
    proc, url = start_server(env={"EXOSERVE_PLAN_DEADLINE_MS": "3000"})
    fs = fork_server(proc.pid)
    assert fs is not None
    yield proc, url, lanes(fs)
    stop_server(proc)


def test_a_single_plan_whose_lane_is_late_is_answered_by_the_worker(unhurried):
    _, url, names = unhurried
    before = fallbacks(url, "plan")
    with stopped(names["exo-interactive"]):
        r = httpx.post(url + "/v1/plan", json=REPRO, timeout=30)
        free = httpx.post(url + "/v1/plan", json={**BAND, "previous": None}, timeout=30)
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["status"] == "timed_out"
    assert "did not answer by its deadline" in body["message"]
    # within one frame of the valves from the request's previous
    assert step(body, REPRO["previous"]) <= CFG.valves.max_rate * FRAME + TOL
    # without a previous: the least-pressure plan that holds the torque command, never supply
    assert free.status_code == 200 and free.json()["status"] == "timed_out", free.text
    assert max(free.json()["pressure_a"] + free.json()["pressure_b"]) < CFG.pressure.max_kpa
    assert fallbacks(url, "plan") == before + 2
    # the lane's cancelled work is skipped: it plans the next request itself
    r = httpx.post(url + "/v1/plan", json=BAND, timeout=30)
    assert r.status_code == 200 and r.json()["status"] == "ok", r.text


def test_stream_frames_whose_lanes_are_late_stay_within_the_valves_reach(served):
    _, url, names = served
    streams = [pid for name, pid in names.items() if name.startswith("exo-stream-")]
    assert streams
    before = fallbacks(url, "stream")
    dt = FRAME
    reach = CFG.valves.max_rate * dt + TOL
    with connect(url.replace("http", "ws") + "/v1/plan/stream", open_timeout=30) as ws:

        def frame(i: int, stiffness: float) -> dict:
            ws.send(
                json.dumps(
                    {**BAND, "target": {**BAND["target"], "stiffness": stiffness}, "id": i, "t": i * dt}
                )
            )
            answer = json.loads(ws.recv(timeout=30))
            assert answer["id"] == i and "error" not in answer, answer
            return answer

        last = frame(0, 100.0)
        with stopped(*streams):
            for i, k in ((1, 400.0), (2, 60.0), (3, 400.0)):  # far from the last: the reach binds
                answer = frame(i, k)
                assert answer["status"] == "timed_out", answer
                assert "did not answer by its deadline" in answer["message"]
                assert step(answer, last) <= reach  # from the stream's last answer ...
                last = answer  # ... which the worker's answer becomes
        answer = frame(4, 400.0)  # the lanes serve again, from the worker's last answer
        assert answer["status"] in ("ok", "rate_limited", "timed_out"), answer
        assert step(answer, last) <= reach
    assert fallbacks(url, "stream") == before + 3


def test_a_rendering_session_keeps_its_valves_model_through_late_frames(unhurried):
    """Frames of a rendering session whose lanes are stopped get the worker's own timed_out
    answers; the session survives them with those answers recorded as the valves' command:
    once the lanes serve again its answer is the one an in-process session given the same
    frames and the same late commands computes (exoserve.api.service.Service.render and
    Renderer.commanded), bit for bit."""
    from exoserve.api.schemas import StreamRequest
    from exoserve.api.service import Service

    _, url, names = unhurried
    streams = [pid for name, pid in names.items() if name.startswith("exo-stream-")]
    oracle = Service(ServiceSettings(plan_deadline_ms=60_000.0))
    renderer = oracle.renderer("right")
    state = None
    render = {"hand_velocity": [0.0, 0.0, 0.2], "hand_acceleration": [0.0, 0.0, 1.0]}
    late = on_time = 0
    with connect(url.replace("http", "ws") + "/v1/plan/stream", open_timeout=30) as ws:

        def frame(i: int) -> tuple[dict, dict]:
            msg = {**BAND, "id": i, "t": i * FRAME, "render": render}
            ws.send(json.dumps(msg))
            answer = json.loads(ws.recv(timeout=30))
            assert answer["id"] == i and "error" not in answer, answer
            return msg, answer

        def follow(msg: dict, answer: dict) -> dict | None:
            """The oracle's session after ``answer`` (None: the lane's answer, compared)."""
            nonlocal state, late, on_time
            if answer.get("render") is None:  # the worker's own answer
                assert answer["status"] == "timed_out", answer
                late += 1
                if state is not None:
                    command = np.array(answer["pressure_a"] + answer["pressure_b"])
                    renderer.commanded(state, command, msg["t"], np.array(msg["q"]))
                return None
            on_time += 1
            assert answer["status"] != "timed_out", answer  # a lane's own answer, not cut
            want, _, state = oracle.render(StreamRequest.model_validate(msg), state)
            assert answer["render"]["opened"] == (on_time == 1)
            return want

        i = 0
        while on_time == 0 and i < 20:  # the session opens at the first answer of a lane
            follow(*frame(i))
            i += 1
        assert on_time == 1
        with stopped(*streams):
            for _ in range(3):
                follow(*frame(i))
                i += 1
        assert late >= 3
        want = answer = None
        while want is None and i < 60:  # the first answer of a lane again
            msg, answer = frame(i)
            want = follow(msg, answer)
            i += 1
        assert want is not None and answer is not None
        assert answer["pressure_a"] == want["pressure_a"] and answer["pressure_b"] == want["pressure_b"]
        assert answer["render"] == want["render"]

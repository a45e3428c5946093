"""Lane lifetime (issue 28, item 8): a fork server that dies (SIGKILL) is replaced and the lanes
plan on; a lane that dies after it is forked from the new one and plans again. A real server;
what is waited for is an event, with a generous timeout (the gap is a figure of
bench/bench_lane_lifetime.py)."""

from __future__ import annotations

import json
import os
import signal
import time

import httpx
from prometheus_client.parser import text_string_to_metric_families
from websockets.sync.client import connect

from tests.api.lane_procs import fork_server, lanes
from tests.conftest import start_server, stop_server

BAND = {
    "q": [0.7, 0.26, 0.78, 0.17],
    "target": {"kind": "band", "anchor": [0.35, -0.25, -0.75], "stiffness": 100.0},
}
HANG = 120.0  # seconds that only bound a hang


def wait_for(what: str, check, timeout: float = HANG):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        value = check()
        if value:
            return value
        time.sleep(0.02)
    raise AssertionError(f"not within {timeout:g} s: {what}")


def restarts(url: str, lane: str) -> float:
    text = httpx.get(url + "/metrics", timeout=30).text
    for family in text_string_to_metric_families(text):
        if family.name == "exoserve_lane_restarts":
            for sample in family.samples:
                if sample.name.endswith("_total") and sample.labels.get("lane") == lane:
                    return sample.value
    return 0.0


def test_a_dead_fork_server_is_replaced_and_its_worker_plans_on():
    proc, url = start_server()
    try:
        old = fork_server(proc.pid)
        assert old is not None
        old_lanes = lanes(old)
        assert {"exo-interactive", "exo-stream-0"} <= set(old_lanes), old_lanes
        with connect(url.replace("http", "ws") + "/v1/plan/stream", open_timeout=HANG) as ws:

            def frame() -> dict:
                ws.send(json.dumps(BAND))
                return json.loads(ws.recv(timeout=HANG))

            assert frame()["status"] == "ok"
            os.kill(old, signal.SIGKILL)
            new = wait_for(
                "a new fork server", lambda: (fs := fork_server(proc.pid)) not in (None, old) and fs
            )
            # the lanes did not die with it: they plan on
            assert frame()["status"] == "ok"
            r = httpx.post(url + "/v1/plan", json=BAND, timeout=HANG)
            assert r.status_code == 200 and r.json()["status"] == "ok", r.text
            assert restarts(url, "fork-server") == 1
            # lanes that die now are forked from the new fork server, and plan again
            for name in ("exo-interactive", *(n for n in old_lanes if n.startswith("exo-stream-"))):
                os.kill(old_lanes[name], signal.SIGKILL)
            wait_for("a stream frame planned again", lambda: frame().get("status") == "ok")
            wait_for(
                "a single plan planned again",
                lambda: httpx.post(url + "/v1/plan", json=BAND, timeout=HANG).status_code == 200,
            )
            assert set(lanes(new)) >= {"exo-interactive", "exo-stream-0"}, lanes(new)
    finally:
        stop_server(proc)

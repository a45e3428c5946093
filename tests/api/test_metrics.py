"""GET /metrics (Prometheus): latency histograms per route and per stream message, plan
statuses by source; parsed with prometheus-client's own text parser."""

from __future__ import annotations

import httpx
from prometheus_client.parser import text_string_to_metric_families
from websockets.sync.client import connect

PLAN = {"q": [0.3, 0.9, 0.5, 0.4], "target": {"kind": "direction", "direction": [1, 0, 0], "stiffness": 80}}


def _samples(text: str) -> dict:
    out = {}
    for family in text_string_to_metric_families(text):
        for s in family.samples:
            out[(s.name, tuple(sorted(s.labels.items())))] = s.value
    return out


def test_metrics_count_what_the_service_did(server):
    before = _samples(httpx.get(server + "/metrics").text)
    with httpx.Client(base_url=server) as c:
        for _ in range(3):
            assert c.post("/v1/plan", json=PLAN).status_code == 200
        assert c.post("/v1/plan", json={"q": [9, 9, 9, 9], "target": PLAN["target"]}).status_code == 422
        traj = {"points": [PLAN] * 5, "fields": ["pressure_a"]}
        assert c.post("/v1/plan/trajectory", json=traj).status_code == 200
    with connect(server.replace("http://", "ws://") + "/v1/plan/stream", open_timeout=60) as ws:
        import json

        ws.send(json.dumps({"id": 1, **PLAN}))
        ws.recv()
        ws.send("not json")
        ws.recv()
    r = httpx.get(server + "/metrics")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/plain")
    after = _samples(r.text)

    def grew(name, **labels):
        key = (name, tuple(sorted(labels.items())))
        return after.get(key, 0.0) - before.get(key, 0.0)

    ok = {"status": "ok", "stiffness_model": "full"}
    assert grew("exoserve_plans_total", source="plan", **ok) == 3
    assert grew("exoserve_plans_total", source="trajectory", **ok) == 5
    assert grew("exoserve_plans_total", source="stream", **ok) == 1
    route = {"route": "/v1/plan", "method": "POST"}
    assert grew("exoserve_http_request_seconds_count", status="200", **route) == 3
    assert grew("exoserve_http_request_seconds_count", status="422", **route) == 1
    assert grew("exoserve_stream_message_seconds_count", outcome="plan") == 1
    assert grew("exoserve_stream_message_seconds_count", outcome="error") == 1
    # an unknown path is one label, not one per path
    httpx.get(server + "/no/such/path/123")
    again = _samples(httpx.get(server + "/metrics").text)
    routes = {dict(k[1]).get("route") for k in again if k[0] == "exoserve_http_request_seconds_count"}
    assert "/no/such/path/123" not in routes and "unmatched" in routes


def test_metrics_follow_the_prometheus_conventions(server):
    """No *_created series; the process collector's series; exoserve_build_info{version, commit}
    = 1 with this checkout's commit (git's HEAD: the server runs from this source tree)."""
    import subprocess
    from pathlib import Path

    from exoserve import __version__

    text = httpx.get(server + "/metrics").text
    names = {s.name for f in text_string_to_metric_families(text) for s in f.samples}
    assert not [n for n in names if n.endswith("_created")]
    assert {
        "process_cpu_seconds_total",
        "process_resident_memory_bytes",
        "process_start_time_seconds",
    } <= names
    root = Path(__file__).resolve().parents[2]
    head = subprocess.run(
        ["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True
    ).stdout.strip()
    info = _samples(text)[("exoserve_build_info", (("commit", head or "unknown"), ("version", __version__)))]
    assert info == 1.0


def test_answers_before_routing_are_labelled_by_their_route(server):
    """A hostile client's finding: a 413 found from Content-Length, a 403 Origin refusal and
    GET /openapi.json were counted as route "unmatched". They carry their path's label; an
    unknown path still does not."""
    from exoserve.api.settings import ServiceSettings

    before = _samples(httpx.get(server + "/metrics").text)
    big = b"x" * (ServiceSettings().max_body_bytes + 1)
    with httpx.Client(base_url=server, timeout=60) as c:
        too_big = c.post("/v1/plan", content=big, headers={"content-type": "application/json"})
        assert too_big.status_code == 413, too_big.text
        refused = c.post("/v1/plan", json=PLAN, headers={"Origin": "http://elsewhere.example"})
        assert refused.status_code == 403, refused.text
        assert c.get("/openapi.json").status_code == 200
    after = _samples(httpx.get(server + "/metrics").text)

    def grew(route, method, status):
        key = (
            "exoserve_http_request_seconds_count",
            tuple(sorted({"route": route, "method": method, "status": status}.items())),
        )
        return after.get(key, 0.0) - before.get(key, 0.0)

    assert grew("/v1/plan", "POST", "413") == 1
    assert grew("/v1/plan", "POST", "403") == 1
    assert grew("/openapi.json", "GET", "200") == 1
    assert grew("unmatched", "POST", "413") == 0 and grew("unmatched", "POST", "403") == 0

"""Optional API key, CORS origins, and the WebSocket stream on the in-process app."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient
from starlette.websockets import WebSocketDisconnect

from exoserve.api import create_app
from exoserve.api.settings import ServiceSettings

Q = [0.7, 0.26, 0.78, 0.17]
PLAN = {"q": Q, "target": {"kind": "band", "anchor": [0.35, -0.25, -0.75], "stiffness": 60.0}}


@pytest.fixture(scope="module")
def keyed():
    app = create_app(ServiceSettings(api_key="s3cret", cors_origins=["https://lab.example"], access_log=True))
    with TestClient(app) as c:
        yield c


def test_api_key_required_except_health(keyed):
    assert keyed.get("/v1/health").status_code == 200
    r = keyed.post("/v1/plan", json=PLAN)
    assert r.status_code == 401 and "X-API-Key" in r.json()["detail"]
    assert keyed.post("/v1/plan", json=PLAN, headers={"X-API-Key": "wrong"}).status_code == 401
    assert keyed.get("/v1/model").status_code == 401
    r = keyed.post("/v1/plan", json=PLAN, headers={"X-API-Key": "s3cret"})
    assert r.status_code == 200 and r.json()["status"] == "ok"
    schema = keyed.get("/openapi.json").json()
    assert "APIKeyHeader" in schema["components"]["securitySchemes"]


def test_api_key_on_the_stream(keyed):
    with pytest.raises(WebSocketDisconnect) as info:
        with keyed.websocket_connect("/v1/plan/stream") as ws:
            ws.receive_text()
    assert info.value.code == 4401
    with keyed.websocket_connect("/v1/plan/stream?api_key=s3cret") as ws:
        ws.send_json(PLAN)
        assert ws.receive_json()["status"] == "ok"


def test_cors_preflight(keyed):
    r = keyed.options(
        "/v1/plan",
        headers={"Origin": "https://lab.example", "Access-Control-Request-Method": "POST"},
    )
    assert r.status_code == 200
    assert r.headers["access-control-allow-origin"] == "https://lab.example"
    r = keyed.options(
        "/v1/plan",
        headers={"Origin": "https://evil.example", "Access-Control-Request-Method": "POST"},
    )
    assert "access-control-allow-origin" not in r.headers


def test_access_log_lines_are_json(keyed, caplog):
    import json

    with caplog.at_level("INFO", logger="exoserve.access"):
        keyed.get("/v1/health")
    line = json.loads(caplog.records[-1].getMessage())
    assert line["path"] == "/v1/health" and line["status"] == 200 and line["duration_ms"] >= 0


def test_stream_answers_errors_and_stays_open(http):
    with http.websocket_connect("/v1/plan/stream") as ws:
        ws.send_json({**PLAN, "id": "a"})
        first = ws.receive_json()
        assert first["id"] == "a" and first["status"] == "ok"
        ws.send_text('{"q": [NaN, 0, 0, 0], "id": 7}')
        err = ws.receive_json()
        assert err["status_code"] == 422 and err["id"] == 7 and "finite" in err["error"]["detail"]
        ws.send_text("not json")
        assert "not valid JSON" in ws.receive_json()["error"]["detail"]
        ws.send_json({**PLAN, "q": [0.7, 0.26, 1.7, 0.17], "id": 8})
        err = ws.receive_json()
        assert err["id"] == 8 and "actuation range" in err["error"]["detail"]
        # smooth without previous: chained to this connection's last answer
        ws.send_json({**PLAN, "id": 9, "objective": "smooth"})
        again = ws.receive_json()
        assert again["id"] == 9 and again["pressure_a"] == pytest.approx(first["pressure_a"], abs=1e-6)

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


def test_access_log_lines_are_json_with_time_and_request_id(keyed, caplog):
    import json

    from exoserve.api.logs import JsonFormatter

    with caplog.at_level("INFO", logger="exoserve.access"):
        r = keyed.get("/v1/health", headers={"X-Request-Id": "unity-frame-42"})
        other = keyed.get("/v1/health", headers={"X-Request-Id": "bad id with spaces"})
    assert r.headers["x-request-id"] == "unity-frame-42"
    assert other.headers["x-request-id"] != "bad id with spaces"  # replaced, not echoed
    line = json.loads(JsonFormatter().format(caplog.records[-2]))
    assert line["path"] == "/v1/health" and line["status"] == 200 and line["duration_ms"] >= 0
    assert line["request_id"] == "unity-frame-42" and line["logger"] == "exoserve.access"
    assert line["time"].endswith("Z") and line["level"] == "info"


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


def test_odd_keys_are_wrong_keys_not_errors(keyed):
    """A key that is not ASCII (or is empty) is a 401 on HTTP and close 4401 on the stream."""
    for key in ("s\xe9cret", "\xff" * 300, ""):
        r = keyed.post("/v1/plan", json=PLAN, headers={"X-API-Key": key.encode("latin-1")})
        assert r.status_code == 401, (key, r.text)
        with pytest.raises(WebSocketDisconnect) as info:
            with keyed.websocket_connect(
                "/v1/plan/stream", headers={"X-API-Key": key.encode("latin-1")}
            ) as ws:
                ws.receive_text()
        assert info.value.code == 4401


def test_stream_checks_the_origin_against_the_cors_origins(keyed):
    headers = {"X-API-Key": "s3cret", "Origin": "https://evil.example"}
    with pytest.raises(WebSocketDisconnect) as info:
        with keyed.websocket_connect("/v1/plan/stream", headers=headers) as ws:
            ws.receive_text()
    assert info.value.code == 4403
    with keyed.websocket_connect(
        "/v1/plan/stream", headers={**headers, "Origin": "https://lab.example"}
    ) as ws:
        ws.send_json(PLAN)
        assert ws.receive_json()["status"] == "ok"


def test_the_413_carries_cors_headers(keyed):
    r = keyed.post(
        "/v1/plan",
        content=b"{}",
        headers={"Origin": "https://lab.example", "content-length": str(10**9), "X-API-Key": "s3cret"},
    )
    assert r.status_code == 413 and r.headers["access-control-allow-origin"] == "https://lab.example"
    assert "EXOSERVE_MAX_BODY_BYTES" in r.json()["detail"]


def test_error_answers_are_bounded_and_do_not_echo_long_names(keyed):
    body = {**PLAN, **{f"x{'y' * 300}{i}": 1 for i in range(3000)}}
    r = keyed.post("/v1/plan", json=body, headers={"X-API-Key": "s3cret"})
    assert r.status_code == 422
    assert len(r.content) < 20_000 and "y" * 100 not in r.text
    assert "and 2992 more" in r.json()["detail"] and len(r.json()["errors"]) == 32


def test_compact_trajectory_answers(http):
    points = [PLAN] * 3
    r = http.post(
        "/v1/plan/trajectory", json={"fields": ["status", "pressure_a", "pressure_b"], "points": points}
    )
    assert r.status_code == 200
    assert [set(p) for p in r.json()["points"]] == [{"status", "pressure_a", "pressure_b"}] * 3
    full = http.post("/v1/plan/trajectory", json={"points": points}).json()["points"]
    assert r.json()["points"][0]["pressure_a"] == full[0]["pressure_a"]
    bad = http.post("/v1/plan/trajectory", json={"fields": ["status", "pressures"], "points": points})
    assert bad.status_code == 422 and "unknown field name" in bad.json()["detail"]


def test_every_compact_field_equals_the_full_answers(http):
    """Each field alone, and all of them at once, in both frames, for band, matrix and
    min_stiffness points: a compact answer is the full answer with fewer keys."""
    from exoserve.api.service import PLAN_FIELDS

    points = [
        PLAN,
        {"q": PLAN["q"], "target": {"kind": "matrix", "stiffness": [[80, 0, 0], [0, 90, 0], [0, 0, 100]]}},
        {
            "q": PLAN["q"],
            "target": {"kind": "min_stiffness", "directions": [[1, 0, 0], [0, 0, 1]], "stiffness": [30, 30]},
        },
    ]
    for frame in ("robot", "unity"):
        full = http.post("/v1/plan/trajectory", json={"points": points, "frame": frame}).json()["points"]
        every = sorted(PLAN_FIELDS)
        for fields in [[f] for f in every] + [every]:
            r = http.post("/v1/plan/trajectory", json={"points": points, "frame": frame, "fields": fields})
            assert r.status_code == 200, r.text
            assert r.json()["points"] == [{k: p[k] for k in fields} for p in full], (frame, fields)


def test_settings_errors_are_one_line_and_the_key_can_come_from_a_file(tmp_path):
    import subprocess
    import sys

    run = [sys.executable, "-m", "exoserve.cli", "serve", "--port", "0"]
    out = subprocess.run(
        run, env={"EXOSERVE_API_KEY": "", "PATH": ""}, capture_output=True, text=True, timeout=60
    )
    assert out.returncode == 2 and out.stderr.strip().startswith("exoserve: error:")
    assert "API key is empty" in out.stderr and len(out.stderr.strip().splitlines()) == 1
    key_file = tmp_path / "key"
    key_file.write_text("from-a-file\n")
    settings = ServiceSettings(api_key_file=key_file)
    assert settings.api_key is not None and settings.api_key.get_secret_value() == "from-a-file"


def test_keys_never_reach_a_log():
    import logging

    from exoserve.api.middleware import RedactKeys

    record = logging.LogRecord(
        "uvicorn.error",
        logging.INFO,
        "",
        0,
        '%s - "WebSocket %s" [accepted]',
        ("1.2.3.4:5", "/x?api_key=s3cret&y=1"),
        None,
    )
    assert (
        RedactKeys().filter(record)
        and "s3cret" not in record.getMessage()
        and "api_key=***" in record.getMessage()
    )

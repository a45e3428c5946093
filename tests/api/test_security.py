"""Optional API key, browser Origins, log redaction, per-route body limits and the WebSocket
stream on the in-process app (the real server's own log: tests/api/test_limits.py)."""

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
    assert "EXOSERVE_MAX_MESSAGE_BYTES" in r.json()["detail"]


def test_error_answers_are_bounded_and_do_not_echo_long_names(keyed):
    body = {**PLAN, **{f"x{'y' * 300}{i}": 1 for i in range(180)}}  # under the 64 KiB limit
    r = keyed.post("/v1/plan", json=body, headers={"X-API-Key": "s3cret"})
    assert r.status_code == 422
    assert len(r.content) < 20_000 and "y" * 100 not in r.text
    assert "and 172 more" in r.json()["detail"] and len(r.json()["errors"]) == 32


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


KEY_QUERIES = [
    "api_key=s3cret",
    "api%5Fkey=s3cret",
    "api%5fkey=s3cret",
    "API_KEY=s3cret",
    "%61%70%69%5F%6B%65%79=s3cret",
    "api%255Fkey=s3cret",  # encoded twice
    "api_key%3Ds3cret",  # the "=" encoded too
    "x=1&Api-Key=s3cret&y=2",
    "api+key=s3cret",
    "api_key=s3cret,more'quotes;and?marks",
]


@pytest.mark.parametrize("query", KEY_QUERIES)
def test_keys_never_reach_a_log(query):
    """uvicorn's WebSocket line carries the raw query string: the key's value is redacted
    after percent-decoding the parameter's name, and the rest of the line is kept."""
    import logging

    from exoserve.api.logs import JsonFormatter
    from exoserve.api.middleware import RedactKeys

    record = logging.LogRecord(
        "uvicorn.error",
        logging.INFO,
        "",
        0,
        '%s - "WebSocket %s" [accepted]',
        ("1.2.3.4:5", f"/v1/plan/stream?{query}&frame=unity"),
        None,
    )
    assert RedactKeys().filter(record)
    for text in (record.getMessage(), JsonFormatter().format(record)):
        assert "s3cret" not in text and "***" in text, text
        assert "frame=unity" in text and "[accepted]" in text


def test_redaction_keeps_other_lines_as_they_are():
    from exoserve.api.logs import redact

    for line in (
        "missing or wrong X-API-Key header",
        '1.2.3.4:5 - "WebSocket /v1/plan/stream?monkey=1&keys=2&a=%20" [accepted]',
        "did you mean EXOSERVE_API_KEY? yes",
    ):
        assert redact(line) == line


def test_exception_text_is_redacted_too():
    import logging

    from exoserve.api.logs import JsonFormatter

    try:
        raise ValueError("bad url ws://h/v1/plan/stream?api%5Fkey=s3cret")
    except ValueError:
        import sys

        record = logging.LogRecord("exoserve", logging.ERROR, "", 0, "failed", (), sys.exc_info())
    assert "s3cret" not in JsonFormatter().format(record)


def test_http_routes_take_the_key_from_the_header_only(keyed):
    """A query-string key is for the stream only (browsers cannot set WebSocket headers)."""
    for query in ("api_key=s3cret", "api%5Fkey=s3cret"):
        assert keyed.post(f"/v1/plan?{query}", json=PLAN).status_code == 401
        assert keyed.get(f"/v1/model?{query}").status_code == 401
    with keyed.websocket_connect("/v1/plan/stream?api%5Fkey=s3cret") as ws:  # decoded: api_key
        ws.send_json(PLAN)
        assert ws.receive_json()["status"] == "ok"


# -- browser Origins ------------------------------------------------------------------------


def test_a_foreign_origin_cannot_act_with_the_default_settings(http):
    """No CORS origins configured: a web page of another origin is refused (403 on a POST,
    4403 on the stream); requests without an Origin (game engines, scripts) and reads work."""
    foreign = {"Origin": "https://evil.example"}
    for path, body in (
        ("/v1/plan", PLAN),
        ("/v1/kinematics", {"q": Q}),
        ("/v1/plan/trajectory", {"points": [PLAN]}),
    ):
        r = http.post(path, json=body, headers=foreign)
        assert r.status_code == 403, (path, r.text)
        assert "EXOSERVE_CORS_ORIGINS" in r.json()["detail"]
        assert http.post(path, json=body).status_code == 200, path  # no Origin: as before
    for origin in ("null", "file://", "http://testserver.evil.example", "http://testserver:8001"):
        assert http.post("/v1/plan", json=PLAN, headers={"Origin": origin}).status_code == 403, origin
    assert http.get("/v1/model", headers=foreign).status_code == 200  # reading: CORS guards it
    assert http.get("/v1/health", headers=foreign).status_code == 200
    with pytest.raises(WebSocketDisconnect) as info:
        with http.websocket_connect("/v1/plan/stream", headers=foreign) as ws:
            ws.receive_text()
    assert info.value.code == 4403


def test_the_services_own_origin_is_allowed(http):
    """Swagger UI at /docs posts with the Origin of the page, the service's own address: the
    Host the request went to (the test client's is ``testserver``)."""
    for origin in ("http://testserver", "http://TESTSERVER:80", "https://testserver"):
        headers = {"Origin": origin, **({"Host": "testserver:443"} if origin.startswith("https") else {})}
        r = http.post("/v1/plan", json=PLAN, headers=headers)
        assert r.status_code == 200, (origin, r.text)
    with http.websocket_connect("/v1/plan/stream", headers={"Origin": "http://testserver"}) as ws:
        ws.send_json(PLAN)
        assert ws.receive_json()["status"] == "ok"


def test_configured_origins_are_allowed_and_others_refused(keyed):
    key = {"X-API-Key": "s3cret"}
    r = keyed.post("/v1/plan", json=PLAN, headers={**key, "Origin": "https://lab.example"})
    assert r.status_code == 200 and r.headers["access-control-allow-origin"] == "https://lab.example"
    r = keyed.post("/v1/plan", json=PLAN, headers={**key, "Origin": "https://evil.example"})
    assert r.status_code == 403 and "access-control-allow-origin" not in r.headers
    # a page of another origin is refused before the key is looked at: no key oracle
    with pytest.raises(WebSocketDisconnect) as info:
        with keyed.websocket_connect(
            "/v1/plan/stream", headers={"Origin": "https://evil.example", "X-API-Key": "wrong"}
        ) as ws:
            ws.receive_text()
    assert info.value.code == 4403


def test_any_origin_with_a_star():
    app = create_app(ServiceSettings(cors_origins=["*"], access_log=False))
    with TestClient(app) as c:
        r = c.post("/v1/plan", json=PLAN, headers={"Origin": "https://anywhere.example"})
        assert r.status_code == 200


# -- per-route body limits ------------------------------------------------------------------


@pytest.mark.parametrize("path", ["/v1/plan", "/v1/kinematics", "/v1/stiffness"])
def test_single_point_bodies_over_64_kib_are_refused_before_parsing(http, path):
    """Not JSON at all, so a 422 would mean it was parsed: the 413 comes first, on the
    declared length and on a chunked upload, and says the limit and what to do."""
    junk = b"[" * (64 * 1024 + 1)
    for content in (junk, iter([junk[:40_000], junk[40_000:]])):
        r = http.post(path, content=content, headers={"content-type": "application/json"})
        assert r.status_code == 413, r.text
        detail = r.json()["detail"]
        assert "65536 bytes" in detail and "EXOSERVE_MAX_MESSAGE_BYTES" in detail
        assert path in detail and "/v1/plan/trajectory" in detail
    # just under the limit: parsed, and refused for what it is
    r = http.post(path, content=b" " * 60_000 + b"[", headers={"content-type": "application/json"})
    assert r.status_code == 422


def test_the_trajectory_keeps_its_own_larger_limit(http):
    """The test app's max_body_bytes is 256 KiB (tests/api/conftest.py): a 160 KiB trajectory
    is planned, a larger one is refused with the trajectory's own setting."""
    import json

    body = json.dumps({"points": [PLAN] * 450, "fields": ["status"]}, indent=4)
    assert 64 * 1024 < len(body) < 256 * 1024
    r = http.post("/v1/plan/trajectory", content=body, headers={"content-type": "application/json"})
    assert r.status_code == 200 and len(r.json()["points"]) == 450
    r = http.post("/v1/plan/trajectory", content=b"[" * (256 * 1024 + 1))
    assert r.status_code == 413 and "EXOSERVE_MAX_BODY_BYTES" in r.json()["detail"]


def test_a_stream_message_over_the_limit_closes_with_1009(http):
    with http.websocket_connect("/v1/plan/stream") as ws:
        ws.send_json(PLAN)
        assert ws.receive_json()["status"] == "ok"
        ws.send_text(" " * (64 * 1024 + 1))
        with pytest.raises(WebSocketDisconnect) as info:
            ws.receive_text()
    assert info.value.code == 1009


def test_with_a_key_metrics_and_docs_are_open_by_default():
    """The default open_endpoints: a scraper inside the network and the schema need no key."""
    app = create_app(ServiceSettings(api_key="s3cret"))
    with TestClient(app) as c:
        assert c.get("/metrics").status_code == 200
        assert c.get("/openapi.json").status_code == 200
        assert c.get("/docs").status_code == 200
        assert c.get("/v1/model").status_code == 401


def test_open_endpoints_empty_closes_metrics_and_docs_but_not_health():
    app = create_app(ServiceSettings(api_key="s3cret", open_endpoints=[]))
    with TestClient(app) as c:
        assert c.get("/v1/health").status_code == 200
        for path in ("/metrics", "/openapi.json", "/docs"):
            r = c.get(path)
            assert r.status_code == 401 and "open_endpoints" in r.json()["detail"], path
            assert c.get(path, headers={"X-API-Key": "wrong"}).status_code == 401
            assert c.get(path, headers={"X-API-Key": "s3cret"}).status_code == 200, path
            assert c.get(path, params={"api_key": "s3cret"}).status_code == 200, path
        assert "exoserve_plans_total" in c.get("/metrics?api_key=s3cret").text
        page = c.get("/docs?api_key=s3cret").text  # the page fetches the schema with the key
        assert "/openapi.json?api_key=s3cret" in page
        assert c.get("/openapi.json", headers={"X-API-Key": "s3cret"}).json()["info"]["title"] == "exoserve"


def test_open_endpoints_from_the_environment(monkeypatch):
    from pydantic import ValidationError

    monkeypatch.setenv("EXOSERVE_OPEN_ENDPOINTS", "metrics")
    assert ServiceSettings().open_endpoints == ["metrics"]
    monkeypatch.setenv("EXOSERVE_OPEN_ENDPOINTS", "")
    assert ServiceSettings().open_endpoints == []
    monkeypatch.setenv("EXOSERVE_OPEN_ENDPOINTS", "metrics,plans")
    with pytest.raises(ValidationError, match="metrics"):
        ServiceSettings()


def test_an_unreadable_body_without_the_key_is_a_401_not_a_422(keyed):
    """A hostile client's finding: with a key set, malformed JSON got its 422 (the body's
    parse) before the key's 401, while every readable body got the 401. The key comes first."""
    for body, kind in ((b"xx", "application/json"), (b"\xff\xfe", "application/json"), (b"{}", "text/plain")):
        r = keyed.post("/v1/plan", content=body, headers={"content-type": kind})
        assert r.status_code == 401 and "X-API-Key" in r.json()["detail"], (body, r.text)
        keyed_r = keyed.post("/v1/plan", content=body, headers={"content-type": kind, "X-API-Key": "s3cret"})
        assert keyed_r.status_code == 422, keyed_r.text
    assert keyed.get("/v1/health").status_code == 200  # (open, key or not)

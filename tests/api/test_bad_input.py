"""Bad input gets a clear 4xx with a useful detail, never a 5xx; the service keeps answering."""

from __future__ import annotations

import json

import pytest

Q = [0.7, 0.26, 0.78, 0.17]
BAND = {"kind": "band", "anchor": [0.35, -0.25, -0.75], "stiffness": 60.0}


def plan_body(**over):
    body = {"q": Q, "target": BAND}
    body.update(over)
    return body


CASES = [
    # (path, raw body or dict, expected status, words the detail must contain)
    (
        "/v1/plan",
        '{"q": [NaN, 0.26, 0.78, 0.17], "target": {"kind": "band", "anchor": [0, 0, 0], "stiffness": 1}}',
        422,
        ["q.0", "finite"],
    ),
    (
        "/v1/plan",
        '{"q": [0.7, 0.26, 0.78, 0.17], '
        '"target": {"kind": "band", "anchor": [0, Infinity, 0], "stiffness": 1}}',
        422,
        ["target.band.anchor.1", "finite"],
    ),
    ("/v1/kinematics", '{"q": [0, 0, 0, -Infinity]}', 422, ["q.3", "finite"]),
    ("/v1/kinematics", {"q": [0.1, 0.2, 0.3]}, 422, ["q", "at least 4"]),
    ("/v1/kinematics", {"q": [0.1, 0.2, 0.3, 0.4, 0.5]}, 422, ["q", "at most 4"]),
    ("/v1/kinematics", {"q": [False, 0.2, 0.3, 0.4]}, 422, ["q.0", "valid number"]),
    ("/v1/kinematics", {"q": ["0.1", 0.2, 0.3, 0.4]}, 422, ["q.0", "valid number"]),
    ("/v1/kinematics", {"q": [0.1, 0.2, 0.3, 0.4], "arm": "middle"}, 422, ["arm", "right", "left"]),
    (
        "/v1/kinematics",
        {"q": [0.1, 0.2, 0.3, 0.4], "frame": "ros"},
        422,
        ["frame", "robot", "unity"],
    ),
    ("/v1/kinematics", {"q": [0.1, 0.2, 3.0, 0.4]}, 422, ["q[2]", "elbow_flexion", "joint limits"]),
    ("/v1/kinematics", {"q": [0.1, 0.2, 0.3, 0.4], "qq": 1}, 422, ["qq", "unknown field"]),
    ("/v1/kinematics", {}, 422, ["q", "required"]),
    (
        "/v1/stiffness",
        {"q": Q, "pressure_a": [0, 0, 0, 0], "pressure_b": [0, 0, 700, 0]},
        422,
        ["pressure_b[2]", "supply range"],
    ),
    (
        "/v1/stiffness",
        {"q": [0.7, 0.26, 1.7, 0.17], "pressure_a": [0] * 4, "pressure_b": [0] * 4},
        422,
        ["q[2]", "actuation range"],
    ),
    (
        "/v1/plan",
        plan_body(target={"kind": "direction", "direction": [0, 0, 0], "stiffness": 10}),
        422,
        ["target.direction", "non-zero"],
    ),
    (
        "/v1/plan",
        plan_body(target={"kind": "direction", "direction": [1, 0, 0], "stiffness": -10}),
        422,
        ["stiffness", "greater than 0"],
    ),
    (
        "/v1/plan",
        plan_body(target={"kind": "matrix", "stiffness": [[1, 0, 0], [0, -1, 0], [0, 0, 1]]}),
        422,
        ["positive definite"],
    ),
    (
        "/v1/plan",
        plan_body(target={"kind": "matrix", "stiffness": [[1, 2, 0], [0, 1, 0], [0, 0, 1]]}),
        422,
        ["symmetric"],
    ),
    (
        "/v1/plan",
        plan_body(target={"kind": "spring", "stiffness": 3}),
        422,
        ["kind must be one of"],
    ),
    (
        "/v1/plan",
        plan_body(target={"kind": "min_stiffness", "directions": [[1, 0, 0]], "stiffness": [1, 2]}),
        422,
        ["one stiffness per direction"],
    ),
    ("/v1/plan", plan_body(objective="fastest"), 422, ["objective"]),
    (
        "/v1/plan",
        plan_body(q=[0.7, 0.26, 0.78, 1.5]),
        422,
        ["q[3]", "humeral_rotation", "actuation range"],
    ),
    ("/v1/plan", plan_body(hand_force=[0, 0]), 422, ["hand_force"]),
    (
        "/v1/plan",
        plan_body(previous={"pressure_a": [0, 0, 0, 601]}),
        422,
        ["previous.pressure_a[3]"],
    ),
    ("/v1/plan", '{"q": [0.7, 0.26', 422, ["not valid JSON"]),
    ("/v1/plan", b"\xff\xfe\x00", 422, ["not valid JSON"]),
    ("/v1/plan", "[1, 2, 3]", 422, ["body"]),
    ("/v1/plan/trajectory", {"points": []}, 422, ["points", "at least 1"]),
    (
        "/v1/plan/trajectory",
        {"points": [{"q": Q, "target": BAND}] * 501},
        422,
        ["501 points", "at most 500"],
    ),
    (
        "/v1/plan/trajectory",
        {"points": [{"q": Q, "target": BAND}, {"q": [9, 0, 0, 0], "target": BAND}]},
        422,
        ["point 1", "q[0]"],
    ),
    # The full-model fields (stiffness_model, hand_force on /v1/stiffness, rest_length, along).
    ("/v1/plan", plan_body(stiffness_model="exact"), 422, ["stiffness_model", "full", "joints"]),
    (
        "/v1/stiffness",
        {"q": Q, "pressure_a": [0] * 4, "pressure_b": [0] * 4, "stiffness_model": "both"},
        422,
        ["stiffness_model"],
    ),
    (
        "/v1/stiffness",
        '{"q": [0.7, 0.26, 0.78, 0.17], "pressure_a": [0, 0, 0, 0], "pressure_b": [0, 0, 0, 0], '
        '"hand_force": [0, NaN, 0]}',
        422,
        ["hand_force.1", "finite"],
    ),
    (
        "/v1/stiffness",
        {"q": Q, "pressure_a": [0] * 4, "pressure_b": [0] * 4, "hand_force": [0, 0, 5000]},
        422,
        ["hand_force", "1000 N"],
    ),
    (
        "/v1/plan",
        plan_body(target={**BAND, "rest_length": -0.1}),
        422,
        ["rest_length", "greater than or equal"],
    ),
    (
        "/v1/plan",
        '{"q": [0.7, 0.26, 0.78, 0.17], "target": {"kind": "band", "anchor": [0.35, -0.25, -0.75], '
        '"stiffness": 60, "rest_length": Infinity}}',
        422,
        ["rest_length", "finite"],
    ),
    (
        "/v1/plan",
        plan_body(target={"kind": "band", "anchor": [50.0, 0, 0], "stiffness": 1e5, "rest_length": 0.0}),
        422,
        ["band's pull", "rest_length"],
    ),
    ("/v1/plan", plan_body(target={**BAND, "along": "sideways"}), 422, ["along", "force", "motion"]),
    (
        "/v1/plan",
        plan_body(target={**BAND, "along": "motion"}, objective="smooth", previous={"pressure_a": [0] * 4}),
        422,
        ["motion", "min_pressure"],
    ),
    ("/v1/plan", plan_body(pressure_weight=-1.0), 422, ["pressure_weight", "greater than or equal"]),
    # a weight so large that smooth's objective overflowed (a 500 before the limit)
    (
        "/v1/plan",
        plan_body(objective="smooth", pressure_weight=1e308, previous={"pressure_a": [0, 0, 0, 0]}),
        422,
        ["pressure_weight must lie in [0, 10000] kPa"],
    ),
]


@pytest.mark.parametrize(("path", "body", "status", "words"), CASES, ids=[f"{i}" for i in range(len(CASES))])
def test_bad_input_is_a_clear_4xx(http, path, body, status, words):
    if isinstance(body, dict):
        r = http.post(path, json=body)
    else:
        r = http.post(path, content=body, headers={"content-type": "application/json"})
    assert r.status_code == status, r.text
    data = r.json()
    assert isinstance(data["detail"], str) and data["detail"]
    for w in words:
        assert w in data["detail"], (w, data["detail"])
    assert "NaN" not in r.text.replace("NaN and Infinity", "")  # no input echoed back
    # And the service still answers.
    assert http.get("/v1/health").json()["status"] == "ok"


def test_oversized_body_is_413(http):
    big = json.dumps({"points": [{"q": Q, "target": BAND}] * 3000})
    assert len(big) > 256 * 1024
    r = http.post("/v1/plan/trajectory", content=big, headers={"content-type": "application/json"})
    assert r.status_code == 413
    assert "larger than" in r.json()["detail"]
    # Without a Content-Length (chunked upload), the limit holds too.
    r = http.post(
        "/v1/plan/trajectory",
        content=iter([big[:200_000].encode(), big[200_000:].encode()]),
        headers={"content-type": "application/json"},
    )
    assert r.status_code == 413
    assert http.get("/v1/health").status_code == 200


def test_unknown_paths_and_methods_are_json_4xx(http):
    r = http.get("/v1/nothing")
    assert r.status_code == 404 and r.json()["detail"]
    r = http.get("/v1/plan")
    assert r.status_code == 405 and r.json()["detail"]


def test_a_body_not_sent_as_json_or_unreadable_says_what_to_send(server):
    """A hostile client's finding, on a real server: a valid plan body sent as a form, as
    text/plain or with no content type got "Input should be a valid dictionary or object to
    extract fields from"; valid JSON nested 1,000 deep, or with a 5,000-digit integer, got
    "send UTF-8 encoded JSON". The messages now name the content type, and what can make JSON
    unreadable here."""
    import httpx

    body = json.dumps(
        {
            "q": [0.7, 0.26, 0.78, 0.17],
            "target": {"kind": "direction", "direction": [1, 0, 0], "stiffness": 80},
        }
    )
    with httpx.Client(base_url=server, timeout=60) as c:
        for headers, said in (
            ({"content-type": "application/x-www-form-urlencoded"}, "application/x-www-form-urlencoded"),
            ({"content-type": "text/plain"}, "text/plain"),
            ({}, "content-type: application/json"),
        ):
            r = c.post("/v1/plan", content=body.encode(), headers=headers)
            detail = r.json()["detail"]
            assert r.status_code == 422 and "content-type: application/json" in detail and said in detail, (
                r.text
            )
        deep = '{"q": ' + "[" * 1000 + "]" * 1000 + ', "target": 1}'
        long_int = '{"q": [' + "1" * 5000 + '], "target": 1}'
        for text in (deep, long_int):
            r = c.post("/v1/plan", content=text.encode(), headers={"content-type": "application/json"})
            detail = r.json()["detail"]
            assert r.status_code == 422 and ("nested too deep" in detail or "digits" in detail), r.text

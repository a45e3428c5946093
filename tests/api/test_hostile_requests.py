"""A hostile client's wearers and guided paths against a real server: each bad one is a 422 that
says what to fix in a few words, whatever it sends."""

from __future__ import annotations

import httpx
import pytest

Q = [0.1, 0.5, 1.0, 0.2]
TARGET = {"kind": "direction", "direction": [1.0, 0.0, 0.0], "stiffness": 200.0}


@pytest.mark.parametrize(
    ("wearer", "detail"),
    [
        (
            {"profile": "male_75kg", "body_mass": 301},
            "wearer.body_mass: Input should be less than or equal to 300",
        ),
        ({"profile": "male_75kg", "height": -1}, "wearer.height: Input should be greater than 0"),
        ({"profile": "male_75kg", "sex": "x"}, "wearer.sex: Input should be 'male' or 'female'"),
        ({"profile": "male_75kg", "hat": 1}, "wearer.hat: unknown field (check the spelling; see /docs)"),
        (5, "wearer: give a profile's name (see /v1/model wearer) or a wearer object"),
        ([1, 2], "wearer: give a profile's name (see /v1/model wearer) or a wearer object"),
    ],
)
@pytest.mark.parametrize("path", ["/v1/plan", "/v1/kinematics", "/v1/stiffness"])
def test_a_bad_wearer_object_is_told_what_is_wrong_with_it_alone(server, path, wearer, detail):
    """Before the fix every such detail began "wearer.str: Input should be a valid string; "
    (the profile-name branch of the union), and the field's location carried "Wearer."."""
    body = {"q": Q, "wearer": wearer}
    if path == "/v1/plan":
        body["target"] = TARGET
    if path == "/v1/stiffness":
        body |= {"pressure_a": [100.0] * 4, "pressure_b": [100.0] * 4}
    r = httpx.post(server + path, json=body, timeout=60)
    assert r.status_code == 422, r.text
    assert r.json()["detail"] == detail


def test_a_huge_unknown_profile_name_is_not_echoed_back(server):
    """Before the fix a 3 MB profile name in a trajectory (whose body may hold 4 MiB) came back
    whole in the 422: 3 MB of answer to say "no profile"."""
    points = [{"q": Q, "t": i / 90, "target": TARGET} for i in range(3)]
    for wearer in ("x" * 3_000_000, {"profile": "y" * 3_000_000}):
        body = {"mode": "guide", "points": points, "wearer": wearer}
        r = httpx.post(server + "/v1/plan/trajectory", json=body, timeout=120)
        assert r.status_code == 422, r.text[:300]
        detail = r.json()["detail"]
        assert "no profile" in detail and "(3000000 characters)" in detail and len(r.content) < 1000, detail
    assert httpx.get(server + "/v1/health", timeout=60).json()["status"] == "ok"


def test_a_guided_path_too_dense_in_t_names_the_point_and_asks_only_what_the_api_takes(server):
    """Before the fix the 422 said "spread t, or give qd and qdd": the HTTP body has neither
    field, and no point was named."""
    points = [{"q": [0.1 + 0.002 * i, 0.5, 1.0, 0.2], "t": i * 1e-300, "target": TARGET} for i in range(4)]
    r = httpx.post(server + "/v1/plan/trajectory", json={"mode": "guide", "points": points}, timeout=120)
    assert r.status_code == 422, r.text
    detail = r.json()["detail"]
    # (the first point too close after the one before; points closer than guide_min_interval)
    assert detail.startswith("points[1].t:") and "spread t" in detail and "qdd" not in detail, detail


@pytest.mark.parametrize(
    ("extra", "names"),
    [
        ({"mode": "guide", "previous": {"pressure_a": [600.0] * 4, "pressure_b": [600.0] * 4}}, "previous"),
        ({"mode": "guide", "objective": "smooth", "pressure_weight": 10000.0}, "pressure_weight"),
        ({"valve_lead": False}, "valve_lead"),
    ],
)
def test_a_field_the_trajectorys_mode_does_not_use_is_a_422(server, extra, names):
    """Before the fix these were a 200 with the field silently dropped: a guided path's answer
    was the same with or without previous or pressure_weight, and valve_lead without mode guide
    gave plans and no commands."""
    points = [{"q": [0.1 + 0.002 * i, 0.5, 1.0, 0.2], "t": i / 90, "target": TARGET} for i in range(4)]
    r = httpx.post(server + "/v1/plan/trajectory", json={"points": points, **extra}, timeout=120)
    assert r.status_code == 422, r.text[:300]
    assert r.json()["detail"].startswith(f"{names}:") and "leave" in r.json()["detail"], r.text
    fine = {k: v for k, v in extra.items() if k != names}
    assert (
        httpx.post(server + "/v1/plan/trajectory", json={"points": points, **fine}, timeout=120).status_code
        == 200
    )

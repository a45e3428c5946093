"""Plans that keep up with the valves over HTTP: stream messages and trajectory points with ``t``
ask for no more pressure change than the valves make in between (status ``rate_limited`` where
that binds), and say what they achieve and what torque they leave unbalanced."""

from __future__ import annotations

import json

import numpy as np
import pytest
from websockets.sync.client import connect

from exoserve.model.config import load_config

Q = [0.7, 0.26, 0.78, 0.17]
ANCHOR = [0.35, -0.25, -0.75]
SOFT = {"kind": "band", "anchor": ANCHOR, "stiffness": 40.0}
STIFF = {"kind": "band", "anchor": ANCHOR, "stiffness": 300.0}
DT = 1 / 90  # s, one frame at 90 Hz
MAX_RATE = load_config(None).valves.max_rate  # kPa/s, the packaged parameter file's
TOL = 1e-6  # kPa


def change(a: dict, b: dict) -> float:
    """The largest change of a bundle's pressure from answer ``a`` to answer ``b`` [kPa]."""
    return float(
        max(
            np.max(np.abs(np.subtract(b["pressure_a"], a["pressure_a"]))),
            np.max(np.abs(np.subtract(b["pressure_b"], a["pressure_b"]))),
        )
    )


def test_the_model_reports_the_valves_and_the_status(http):
    model = http.get("/v1/model").json()
    assert model["actuator"]["valve_max_rate"] == MAX_RATE
    assert model["actuator"]["valve_time_constant"] > 0
    assert "rate_limited" in model["statuses"] and "valves" in model["statuses"]["rate_limited"]


def test_a_stream_with_t_keeps_within_the_valves_reach(server):
    """Over a real server: the unlimited plan of the stiff band is farther from the soft one's
    than the valves go in a frame, so with t one frame later the answer is rate_limited, within
    the reach, with the stiffness it achieves and the torque it leaves unbalanced; without t it
    is the unlimited plan; a t that does not increase is a 422 and the stream goes on."""
    ws_url = server.replace("http://", "ws://") + "/v1/plan/stream"
    with connect(ws_url, open_timeout=60) as ws:

        def ask(**msg) -> dict:
            ws.send(json.dumps({"q": Q, **msg}))
            return json.loads(ws.recv(timeout=60))

        soft = ask(id=1, target=SOFT, t=10.0)
        assert soft["status"] == "ok", soft
        free = ask(id=2, target=STIFF)  # no t: not limited
        assert free["status"] in ("ok", "saturated_high"), free
        assert change(soft, free) > MAX_RATE * DT * 1.5  # the test means something
        soft_again = ask(id=3, target=SOFT, t=20.0)  # the last answer had no t: not limited
        assert soft_again["status"] == "ok"
        capped = ask(id=4, target=STIFF, t=20.0 + DT)
        assert capped["status"] == "rate_limited", capped
        assert change(soft_again, capped) <= MAX_RATE * DT + TOL
        assert "valves" in capped["message"] and "unbalanced" in capped["message"]
        # the status the target's plan had before the cap: the unlimited answer's, for the client
        assert capped["uncapped_status"] == free["status"] and soft_again["uncapped_status"] is None
        # what it achieves is what its pressures give: between the soft and the stiff targets
        assert 40.0 < capped["achieved_stiffness"] < 300.0
        unbalanced = np.subtract(capped["torque_command"], capped["joint_torque"])
        assert np.all(np.isfinite(unbalanced))
        later = ask(id=5, target=STIFF, t=20.0 + 2 * DT)  # the next frame goes on from there
        assert later["status"] in ("rate_limited", "ok", "saturated_high")
        assert change(capped, later) <= MAX_RATE * DT + TOL
        bad = ask(id=6, target=STIFF, t=20.0)
        assert bad["status_code"] == 422 and "t must increase" in bad["error"]["detail"], bad
        assert ask(id=7, target=SOFT)["status"] == "ok"  # the stream goes on


def test_a_trajectory_with_t_never_asks_more_than_the_valves_make(http):
    points = [{"q": Q, "target": SOFT if i % 4 < 2 else STIFF, "t": i * DT} for i in range(12)]
    r = http.post("/v1/plan/trajectory", json={"points": points})
    assert r.status_code == 200, r.text
    answers = r.json()["points"]
    assert "rate_limited" in {a["status"] for a in answers}
    for before, after in zip(answers, answers[1:], strict=False):
        assert change(before, after) <= MAX_RATE * DT + TOL
    # the same points without t: some consecutive changes are beyond the valves' reach
    free = http.post(
        "/v1/plan/trajectory", json={"points": [{k: v for k, v in p.items() if k != "t"} for p in points]}
    )
    answers = free.json()["points"]
    assert max(change(a, b) for a, b in zip(answers, answers[1:], strict=False)) > MAX_RATE * DT * 1.5
    assert "rate_limited" not in {a["status"] for a in answers}


@pytest.mark.parametrize("times", [[0.0, 0.0], [1.0, 0.5]])
def test_a_trajectory_whose_t_does_not_increase_is_a_clear_422(http, times):
    points = [{"q": Q, "target": SOFT, "t": t} for t in times]
    r = http.post("/v1/plan/trajectory", json={"points": points})
    assert r.status_code == 422
    assert "points[1].t" in r.json()["detail"] and "must increase" in r.json()["detail"]


@pytest.mark.parametrize("t", ["NaN", "Infinity", "-Infinity"])
def test_a_t_that_is_not_finite_is_a_clear_422(http, t):
    body = '{"points": [{"q": [0.7, 0.26, 0.78, 0.17], "target": ' + json.dumps(SOFT) + ', "t": ' + t + "}]}"
    r = http.post("/v1/plan/trajectory", content=body, headers={"content-type": "application/json"})
    assert r.status_code == 422 and "finite" in r.json()["detail"]


def test_the_contract_s_statuses_are_the_planner_s():
    import typing

    from exoserve.api import schemas
    from exoserve.planning import plans

    assert typing.get_args(schemas.Status) == plans.STATUSES
    assert set(plans.STATUS_MEANINGS) == set(plans.STATUSES)

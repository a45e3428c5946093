"""A hostile client against a real server's rendering session: every refused message is a 422
that says what to fix, the session is as it was, and the stream goes on."""

from __future__ import annotations

import json

import numpy as np
import pytest
from websockets.sync.client import connect

Q = [0.7, 0.26, 0.78, 0.17]
BAND = {"kind": "band", "anchor": [0.35, -0.25, -0.75], "stiffness": 100.0}


def _ws(server: str):
    return connect(server.replace("http://", "ws://") + "/v1/plan/stream", open_timeout=60)


def _ask(ws, **msg) -> dict:
    ws.send(json.dumps({"q": Q, "target": BAND, **msg}))
    return json.loads(ws.recv(timeout=120))


@pytest.mark.parametrize(
    ("render", "names"),
    [
        # finite inputs whose extrapolation overflows: the hand would leave the workspace
        ({"hand_velocity": [1e308, 0.0, 0.0]}, "hand_velocity"),
        (
            {"hand_velocity": [0.1, 0.0, 0.0], "hand_acceleration": [1.0, 0.0, 0.0], "intent_t": -1e308},
            "intent_t",
        ),
        ({"qd": [1e308, 1e308, 1e308, 1e308]}, "qd"),
        # finite and no overflow, but metres in a few milliseconds
        ({"qd": [1000.0, 0.0, 0.0, 0.0]}, "qd"),
        ({"hand_velocity": [0.0, 0.0, 0.0], "hand_acceleration": [1e300, 0.0, 0.0]}, "hand_acceleration"),
    ],
)
def test_a_hand_motion_beyond_the_workspace_is_a_422_and_the_session_is_unchanged(server, render, names):
    """Before the fix these were a 422 "the message is not a plan request (ValueError)" (the
    inverse dynamics refusing an overflowed velocity) or a 200 planned at a hand predicted
    metres (up to 1e306 m) away, the posture reference at its range ends."""
    with _ws(server) as bad_ws, _ws(server) as ref_ws:
        for ws in (bad_ws, ref_ws):
            assert _ask(ws, t=0.0, render={})["render"]["opened"]
        bad = _ask(bad_ws, id=3, t=1 / 90, render=render)
        assert bad["status_code"] == 422 and bad["id"] == 3, bad
        detail = bad["error"]["detail"]
        assert detail.startswith("render:") and names in detail and "workspace" in detail, detail
        # the refused message changed nothing: the next frame is answered as without it
        after = _ask(bad_ws, t=2 / 90, render={"hand_velocity": [0.05, 0.0, 0.0]})
        same = _ask(ref_ws, t=2 / 90, render={"hand_velocity": [0.05, 0.0, 0.0]})
        assert "error" not in after and not after["render"]["opened"], after
        assert after["pressure_a"] == same["pressure_a"] and after["pressure_b"] == same["pressure_b"]
        assert after["render"] == same["render"]


def test_a_posture_on_a_message_that_does_not_open_the_session_is_a_422(server):
    """Before the fix a posture on an open session's message was ignored with a 200, even one
    outside the actuation ranges. It is the opening message's (or a restart's) only."""
    with _ws(server) as ws:
        assert _ask(ws, t=0.0, render={"posture": Q})["render"]["opened"]
        for posture in ([9.0, 9.0, 9.0, 9.0], Q):
            bad = _ask(ws, id=1, t=1 / 90, render={"posture": posture})
            assert bad["status_code"] == 422, bad
            assert "render.posture" in bad["error"]["detail"] and "restart" in bad["error"]["detail"]
        assert not _ask(ws, t=1 / 90, render={})["render"]["opened"]  # the refusals kept no t
        out = _ask(ws, t=2 / 90, render={"posture": [9.0, 9.0, 9.0, 9.0], "restart": True})
        assert out["status_code"] == 422 and "render.posture" in out["error"]["detail"], out
        again = _ask(ws, t=3 / 90, render={"posture": Q, "restart": True})
        assert again["render"]["opened"], again


def test_a_velocity_estimate_beyond_the_workspace_is_a_422_that_says_where_it_came_from(server):
    """Poses a radian apart 1 us apart, no qd: the session's own estimate (q over t) would
    predict the hand metres away. Before the fix: a 200 planned there, the posture reference at
    its range ends."""
    with _ws(server) as ws:
        assert _ask(ws, t=0.0, render={})["render"]["opened"]
        bad = _ask(ws, t=1e-6, q=[1.7, 0.26, 0.78, 0.17], render={})
        assert bad["status_code"] == 422, bad
        assert "estimated" in bad["error"]["detail"] and "send qd" in bad["error"]["detail"], bad
        ok = _ask(ws, t=1e-6, q=[0.7, 0.26, 0.78, 0.17], render={})
        assert "error" not in ok and not ok["render"]["opened"], ok


@pytest.mark.parametrize(
    "times",
    [
        (0.0, 1 / 90, 2 / 90, 2 / 90 + 1e-6),
        (0.0, 1 / 90, 2 / 90, 2 / 90 + 1e-9),
        (0.0, 1 / 90, 2 / 90, 2 / 90 + 1e-15),
        (0.0, 1e-20, 2e-20, 3e-20),  # a burst from the session's first message on
    ],
)
def test_a_burst_of_messages_feeds_forward_no_more_than_a_frame_does(server, times):
    """A message a microsecond (or 1e-20 s) after the last: the session's estimates by
    differences are held (the reference's acceleration over 1 us fed forward 1.4e3 N m, over
    1e-20 s 1e30 N m, answered 200). Its feedforward and torque command are near the first
    message's (the same intended motion)."""
    motion = {"hand_velocity": [1.0, 0.0, 0.0]}
    with _ws(server) as ws:
        answers = [_ask(ws, t=t, render=motion) for t in times]
    for a in answers:
        assert "error" not in a, a
    first = np.abs(answers[0]["render"]["feedforward_torque"]).max()
    first_command = np.abs(answers[0]["torque_command"]).max()
    for a in answers[1:]:
        burst = np.abs(a["render"]["feedforward_torque"])
        assert np.all(np.isfinite(burst)) and burst.max() <= 2.0 * first + 1.0, (first, burst)
        assert np.abs(a["torque_command"]).max() <= 2.0 * first_command + 1.0, a["torque_command"]


@pytest.mark.parametrize(
    ("raw_id", "said"),
    [
        ("18446744073709551616", "2^64 - 1"),  # one past what JSON's encoders carry
        ("-9223372036854775809", "-2^63"),
        ('"\\ud800"', "not valid JSON"),  # a lone surrogate escape
    ],
)
def test_a_message_id_its_answer_cannot_carry_is_a_422_and_the_stream_goes_on(server, raw_id, said):
    """Such an id made the answer unencodable and the connection closed without a frame (1006),
    valid message or not."""
    body = json.dumps({"q": Q, "target": BAND})
    with _ws(server) as ws:
        for text in (body[:-1] + f', "id": {raw_id}}}', f'{{"id": {raw_id}, "q": 5}}'):
            ws.send(text)
            bad = json.loads(ws.recv(timeout=120))
            assert bad["status_code"] == 422 and bad["id"] is None and said in bad["error"]["detail"], bad
        for good_id in ("ok", 2**64 - 1, -(2**63)):
            ok = _ask(ws, id=good_id)
            assert ok["id"] == good_id and "error" not in ok, ok

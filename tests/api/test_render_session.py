"""The stream's rendering session (``render`` in a stream message) is the simulation's ``render``
controller: replayed on a run's recorded frames through a real server it gives that run's
commands exactly; bad session messages get a clear error frame and the stream goes on."""

from __future__ import annotations

import json

import numpy as np
import pytest
from websockets.sync.client import connect

from exoserve.model.config import load_config
from exoserve.simulation.run import Simulator
from exoserve.simulation.scenario import load_scene_file, scenarios, with_changes
from tests.conftest import free_port

Q = [0.7, 0.26, 0.78, 0.17]
BAND = {"kind": "band", "anchor": [0.35, -0.25, -0.75], "stiffness": 100.0}


@pytest.fixture(scope="module")
def recorded():
    """A render run of the default scene (5 cm at 0.3 m/s): its frames, and the command the
    simulation gave at each frame [kPa] (pa then pb)."""
    sim = Simulator()
    scene = with_changes(load_scene_file(None), stretch=0.05)
    sc = scenarios(scene, sim.arm, sim.config, sim.user.stiffness, [0.3])[0]
    ctl = sim.controller("render", sc)
    trace = sim.run(sc, ctl)
    frames = list(ctl.frames)
    steps = [int(round(f.t / trace.dt)) for f in frames]
    assert len(frames) > 20 and len(set(steps)) == len(steps)
    commands = trace.p_cmd[steps]
    band = sc.band.target()
    target = {
        "kind": "band",
        "anchor": band.anchor.tolist(),
        "stiffness": band.stiffness,
        "rest_length": band.rest_length,
    }
    return sc, frames, commands, target, trace


def _message(i: int, frame, target: dict, start: list | None) -> dict:
    render = {
        "hand_velocity": frame.intent.velocity.tolist(),
        "hand_acceleration": frame.intent.acceleration.tolist(),
        "intent_t": frame.intent.t,
        "injected_energy": frame.injected,
    }
    if start is not None:
        render["posture"] = start
    return {"id": i, "q": frame.q.tolist(), "t": frame.t, "target": target, "render": render}


def test_the_session_replays_the_simulations_commands_exactly(server, recorded):
    """Over a real server, each recorded frame as a message: every answer's pressures are the
    command the simulation gave at that frame, bit for bit, and its status the plan's. The
    run's feedforward and lead are in play (the commands are not the plans), and so is the
    passivity observer's damping (at the velocity the session estimates from the messages)."""
    sc, frames, commands, target, trace = recorded
    ws_url = server.replace("http://", "ws://") + "/v1/plan/stream"
    statuses: dict[str, int] = {}
    led = damped = 0
    with connect(ws_url, open_timeout=60) as ws:
        for i, frame in enumerate(frames):
            start = sc.start.tolist() if i == 0 else None
            ws.send(json.dumps(_message(i, frame, target, start)))
            answer = json.loads(ws.recv(timeout=60))
            assert "error" not in answer, answer
            assert answer["id"] == i
            assert answer["render"]["opened"] == (i == 0)
            got = np.array(answer["pressure_a"] + answer["pressure_b"])
            np.testing.assert_array_equal(got, commands[i], err_msg=f"frame {i} at t={frame.t}")
            plan = np.array(answer["render"]["plan_pressure_a"] + answer["render"]["plan_pressure_b"])
            led += int(np.max(np.abs(plan - got)) > 1.0)
            damped += int(answer["render"]["damping"] > 0.0)
            statuses[answer["status"]] = statuses.get(answer["status"], 0) + 1
    assert led > len(frames) // 4  # the lead is at work: the commands are not the plans
    assert damped > 0  # the observer's damping too
    first = sum(trace.statuses.values()) - len(frames)  # the start posture's plan
    assert first == 1
    expected = dict(trace.statuses)
    start_status = next(iter(expected))  # counted first by the controller
    expected[start_status] -= 1
    assert statuses == {k: v for k, v in expected.items() if v}


def test_a_session_starts_again_on_restart_and_keeps_arms_apart(http):
    """Two messages of a session; the same message again with restart gives the opening
    answer again; the other arm's session is its own."""
    with http.websocket_connect("/v1/plan/stream") as ws:

        def ask(**msg) -> dict:
            ws.send_text(json.dumps({"q": Q, "target": BAND, **msg}))
            return json.loads(ws.receive_text())

        one = ask(t=0.0, render={"hand_acceleration": [0.5, 0.0, 0.0]})
        assert one["render"]["opened"] and "error" not in one
        two = ask(t=1 / 90, render={"hand_acceleration": [0.5, 0.0, 0.0]})
        assert not two["render"]["opened"]
        other = ask(arm="left", t=0.0, render={})
        assert other["render"]["opened"], other
        again = ask(t=1.0, render={"hand_acceleration": [0.5, 0.0, 0.0], "restart": True})
        assert again["render"]["opened"]
        plain = ask()  # no render: planned as before, the plan itself
        assert "render" not in plain or plain["render"] is None


@pytest.mark.parametrize(
    ("change", "says"),
    [
        ({"render": {"qd": [0.1, 0.2, 0.3]}}, "qd"),
        ({"render": {"hand_acceleration": [0.1, 0.2]}}, "hand_acceleration"),
        ({"render": {"hand_velocity": [0.1, 0.2, 0.3, 0.4]}}, "hand_velocity"),
        ({"render": {"posture": [9.0, 0.26, 0.78, 0.17]}}, "render.posture"),
        ({"render": {"injected_energy": "lots"}}, "injected_energy"),
        ({"render": {"warp": 1}}, "warp"),
        ({"t": None}, "needs t"),
    ],
)
def test_bad_session_messages_get_a_clear_error_frame(http, change, says):
    base = {"id": 7, "q": Q, "target": BAND, "t": 0.0, "render": {}}
    msg = {**base, **change}
    if msg.get("t") is None:
        msg.pop("t")
    with http.websocket_connect("/v1/plan/stream") as ws:
        ws.send_text(json.dumps(msg))
        bad = json.loads(ws.receive_text())
        assert bad["status_code"] == 422 and bad["id"] in (7, None), bad
        assert says in json.dumps(bad["error"]), bad
        ws.send_text(json.dumps(base))  # the stream goes on, and this opens the session
        good = json.loads(ws.receive_text())
        assert good["render"]["opened"], good


@pytest.mark.parametrize("where", ["hand_acceleration", "qd", "t", "injected_energy"])
def test_nan_and_inf_in_a_session_message_are_a_clear_422(http, where):
    with http.websocket_connect("/v1/plan/stream") as ws:
        ws.send_text(json.dumps({"q": Q, "target": BAND, "t": 0.0, "render": {}}))
        assert json.loads(ws.receive_text())["render"]["opened"]
        for bad_value in ("NaN", "Infinity"):
            render = {"hand_acceleration": [0.0, 0.0, 0.0], "qd": [0.0] * 4, "injected_energy": 0.0}
            msg = {"q": Q, "target": BAND, "t": 1.0, "render": render}
            text = json.dumps(msg)
            if where == "t":
                text = text.replace('"t": 1.0', f'"t": {bad_value}')
            elif where == "injected_energy":
                text = text.replace('"injected_energy": 0.0', f'"injected_energy": {bad_value}')
            elif where == "qd":
                text = text.replace('"qd": [0.0', f'"qd": [{bad_value}')
            else:
                text = text.replace('"hand_acceleration": [0.0', f'"hand_acceleration": [{bad_value}')
            assert bad_value in text
            ws.send_text(text)
            bad = json.loads(ws.receive_text())
            assert bad["status_code"] == 422, bad
            assert where in json.dumps(bad["error"]), bad


def test_t_going_back_in_a_session_is_a_422_and_the_session_goes_on(http):
    with http.websocket_connect("/v1/plan/stream") as ws:

        def ask(t: float) -> dict:
            ws.send_text(json.dumps({"q": Q, "target": BAND, "t": t, "render": {}}))
            return json.loads(ws.receive_text())

        assert ask(5.0)["render"]["opened"]
        assert not ask(5.1)["render"]["opened"]
        for t in (5.1, 5.0):
            bad = ask(t)
            assert bad["status_code"] == 422 and "t must increase" in bad["error"]["detail"], bad
        later = ask(5.2)
        assert not later["render"]["opened"] and "error" not in later


def test_without_an_intent_the_velocity_estimate_predicts_but_feeds_nothing_forward(http):
    """No intended motion: the feedforward is zero; the joint velocities (given, or estimated
    from two messages' q and t) move the planned hand ahead of the sensed one by J q' times
    the lead (half a frame, with no sensor delay), and an intended acceleration feeds forward."""
    lead = 0.5 / load_config(None).controller.frame_rate  # s, with sensor_delay 0 (asserted)
    assert load_config(None).controller.sensor_delay == 0.0
    with http.websocket_connect("/v1/plan/stream") as ws:

        def ask(**msg) -> dict:
            ws.send_text(json.dumps({"q": Q, "target": BAND, **msg}))
            return json.loads(ws.receive_text())

        def hand(q) -> tuple[np.ndarray, np.ndarray]:
            kin = http.post("/v1/kinematics", json={"q": q}).json()
            return np.array(kin["position"]), np.array(kin["jacobian"])

        x0, jac = hand(Q)
        still = ask(t=0.0, render={})
        assert still["render"]["feedforward_torque"] == [0.0] * 4
        np.testing.assert_allclose(still["position"], x0, atol=1e-6)
        qd = np.array([0.5, 0.0, 0.0, 0.0])
        moving = ask(t=0.1, render={"qd": qd.tolist()})
        assert moving["render"]["feedforward_torque"] == [0.0] * 4
        ahead = np.array(moving["position"]) - x0
        np.testing.assert_allclose(ahead, jac @ qd * lead, atol=2e-5)
        assert np.linalg.norm(ahead) > 1e-3
        q2 = [Q[0] + 0.01, *Q[1:]]  # 0.01 rad in 0.1 s: 0.1 rad/s estimated
        x2, jac2 = hand(q2)
        estimated = ask(q=q2, t=0.2, render={})
        want = jac2 @ np.array([0.1, 0.0, 0.0, 0.0]) * lead
        np.testing.assert_allclose(np.array(estimated["position"]) - x2, want, atol=2e-5)
        fed = ask(q=q2, t=0.3, render={"hand_acceleration": [0.0, 0.0, 2.0]})
        assert max(abs(x) for x in fed["render"]["feedforward_torque"]) > 1e-3


def test_simulate_with_service_drives_the_live_stream_and_gives_the_in_process_figures(server, capsys):
    """`exoserve simulate --service URL`: the render controller's frames go to a real server's
    rendering session; its summaries are the in-process run's (same parameter file); a
    service that does not answer, or options the session cannot honour, are a clean exit 2."""
    from exoserve.cli import main

    args = ["simulate", "--controller", "render", "--speed", "0.3", "--stretch", "0.05", "--json"]
    assert main(args) == 0
    here = json.loads(capsys.readouterr().out)
    assert main([*args, "--service", server]) == 0
    there = json.loads(capsys.readouterr().out)
    assert there == here
    assert sum(here[0]["plan_statuses"].values()) > 20
    assert main([*args, "--service", server, "--valve-ms", "10"]) == 2
    assert "valves" in capsys.readouterr().err
    assert main([*args, "--service", server, "--no-feedforward"]) == 2
    assert "--no-feedforward" in capsys.readouterr().err
    assert main([*args[:-1], "--random", "2", "--service", server]) == 2
    assert "--random" in capsys.readouterr().err
    assert main([*args, "--realtime"]) == 2
    assert "--service" in capsys.readouterr().err
    dead = f"http://127.0.0.1:{free_port()}"
    assert main([*args, "--service", dead]) == 2
    assert "no answer" in capsys.readouterr().err


def test_simulate_with_service_counts_the_capped_saturated_plans_as_in_process(server, capsys):
    """At gymnastics point 1 the band is out of the supply's reach and most plans leave the
    lead's reach too: the session answers them ``rate_limited``, and its message names the
    status before the cap. The summary counts those as saturated; from a live service's
    answers (status and message) as in process, so the two saturated shares agree."""
    from exoserve.cli import main

    args = ["simulate", "--scene", "band_stretch_point1", "--controller", "render"]
    args += ["--speed", "0.3", "--stretch", "0.03", "--json"]
    assert main(args) == 0
    here = json.loads(capsys.readouterr().out)
    assert main([*args, "--service", server]) == 0
    there = json.loads(capsys.readouterr().out)
    assert here[0]["plan_statuses"].get("rate_limited", 0) > 0
    assert here[0]["saturated_share"] > 0.1
    assert there == here


LIGHT_SCRIPT = """
import math, sys
from exoserve_client import Client, InvalidRequest, band, render
with Client(sys.argv[1]) as c, c.stream() as s:
    q = [0.7, 0.26, 0.78, 0.17]
    b = band([0.35, -0.25, -0.75], 100.0)
    one = s.plan(q, b, render=render(posture=q, hand_acceleration=[0.0, 0.0, 1.0]))
    two = s.plan(q, b, render=render(qd=[0.1, 0, 0, 0], hand_velocity=[0, 0, 0.1], intent_t=None))
    sent = s.last_sent
    print("opened", one.render.opened, two.render.opened, '"t":' in sent, '"render"' in sent)
    print("fed", max(abs(x) for x in one.render.feedforward_torque) > 1e-3)
    try:
        s.plan(q, b, render=render(hand_acceleration=[math.nan, 0, 0]))
    except InvalidRequest as exc:
        print("nan", exc.status_code, "hand_acceleration" in str(exc))
    plain = s.plan(q, b)
    print("plain", plain.render is None)
"""


def test_the_light_client_sends_t_qd_and_the_intended_motion_to_the_session(server, tmp_path):
    """clients/python (from its source, as a user runs it): ``render(...)`` opens and goes on in
    the session, ``t`` is added from the stream's clock, a NaN is the service's 422."""
    import os
    import subprocess
    import sys

    from tests.conftest import ROOT

    script = tmp_path / "light_render.py"
    script.write_text(LIGHT_SCRIPT)
    env = {**os.environ, "PYTHONPATH": str(ROOT / "clients" / "python" / "src")}
    r = subprocess.run(
        [sys.executable, str(script), server], capture_output=True, text=True, timeout=120, env=env
    )
    assert r.returncode == 0, r.stdout + r.stderr
    assert "opened True False True True" in r.stdout, r.stdout
    assert "fed True" in r.stdout and "nan 422 True" in r.stdout and "plain True" in r.stdout, r.stdout


@pytest.mark.parametrize("client_hz", [120.0, 90.0, 60.0, 45.0])
def test_a_client_slower_than_the_frame_rate_gets_commands_that_settle_on_the_plan(http, client_hz):
    """The valves' model decays over the messages' own interval (their t), so the lead inverts
    that interval when it is longer than ``[controller] frame_rate``'s frame: a client at 60 Hz
    (a browser's frame rate) or one answer every other 90 Hz frame (45 Hz: a WebGL player whose
    answers arrive a frame after they are sent) gets commands that settle on the plans. Before,
    the lead inverted the 90 Hz frame over any interval: with the default 30 ms valves the
    model's error grew 1.6 to 2.2 times a message, alternating in sign, and the commands swung
    60-75 kPa about the plan, high one message and low the next, for as long as the client kept
    its rate (a session's ramp from Safe never came within a frame of the valves' rate of them).
    The arm moves slowly, as the Unity sample's encoders do; t is the message's, so nothing here
    depends on how fast the messages go."""
    assert load_config(None).controller.frame_rate == 90.0
    with http.websocket_connect("/v1/plan/stream") as ws:
        gaps = []
        for k in range(60):
            t = 30.0 + k / client_hz
            q = [Q[j] + 0.05 * np.sin(0.7 * t + j) for j in range(4)]
            ws.send_text(json.dumps({"q": q, "target": BAND, "objective": "smooth", "t": t, "render": {}}))
            answer = json.loads(ws.receive_text())
            # ok, or capped where a bundle near 0 kPa cannot fall as fast as planned (the plan
            # kept within the lead's reach of the valves' model), the target still met
            assert "error" not in answer, answer
            assert answer["status"] == "ok" or (
                answer["status"] == "rate_limited" and "target met" in answer["message"]
            ), answer
            command = np.array(answer["pressure_a"] + answer["pressure_b"])
            plan = np.array(answer["render"]["plan_pressure_a"] + answer["render"]["plan_pressure_b"])
            gaps.append(float(np.max(np.abs(command - plan))))
    # The lead still leads (the plans move), but the last 20 commands are within a few kPa of
    # their plans: no bundle swings.
    assert max(gaps[-20:]) < 5.0, [round(g, 1) for g in gaps]

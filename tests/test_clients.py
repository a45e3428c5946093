"""The clients against the committed OpenAPI document and a live server (the C# harness)."""

from __future__ import annotations

import asyncio
import json
import re
import subprocess
import warnings

import httpx
import numpy as np
import pytest

from exoserve.api import schemas
from exoserve.client import Client, band
from tests.conftest import ROOT, mono_tools, start_server, stop_server

UNITY = ROOT / "clients" / "unity"
OPENAPI = json.loads((ROOT / "clients" / "openapi.json").read_text())
COMPONENTS = OPENAPI["components"]["schemas"]


def _csharp_fields() -> dict[str, tuple[str | None, set[str]]]:
    """C# class -> (base class, JSON names of its fields) from Runtime/Models.cs."""
    text = (UNITY / "Runtime" / "Models.cs").read_text()
    classes: dict[str, tuple[str | None, set[str]]] = {}
    for m in re.finditer(r"class (\w+)(?:\s*:\s*(\w+))?\s*\{(.*?)\n    \}", text, re.S):
        classes[m.group(1)] = (m.group(2), set(re.findall(r'JsonProperty\("(\w+)"', m.group(3))))
    return classes


def test_csharp_models_match_the_contract_both_ways():
    classes = _csharp_fields()
    checked = 0
    for name, (base, fields) in classes.items():
        if name not in COMPONENTS:
            assert name == "Target" or not fields, f"C# class {name} has no OpenAPI schema"
            continue
        inherited = classes.get(base, (None, set()))[1] if base else set()
        props = set(COMPONENTS[name].get("properties", {}))
        missing = (fields | inherited) - props
        assert not missing, f"C# {name} uses {missing}, not in clients/openapi.json"
        lacking = props - (fields | inherited)
        assert not lacking, f"clients/openapi.json's {name} has {lacking}, which the C# model lacks"
        checked += 1
    assert checked >= 15
    assert set(COMPONENTS) - set(classes) <= {"HTTPValidationError", "ValidationError"}


def test_python_client_sends_and_reads_only_contract_fields():
    sent: list[tuple[str, dict]] = []

    def capture(request: httpx.Request) -> httpx.Response:
        sent.append((request.url.path, json.loads(request.content or b"null")))
        return httpx.Response(500, json={"detail": "captured"})

    c = Client("http://test")
    c._http = httpx.Client(base_url="http://test", transport=httpx.MockTransport(capture))
    for call in (
        lambda: c.kinematics([0.1] * 4, wearer="male_75kg"),
        lambda: c.stiffness([0.1] * 4, [0] * 4, [0] * 4, wearer={"profile": "male_75kg", "support": 0.5}),
        lambda: c.plan(
            [0.1] * 4,
            band([0, 0, 0], 1.0),
            hand_force=[0, 0, 1],
            objective="smooth",
            previous={"pressure_a": [0] * 4},
            wearer="male_75kg",
        ),
        lambda: c.plan_trajectory(
            [{"q": [0.1] * 4, "target": band([0, 0, 0], 1.0)}], deadline_ms=1000.0, wearer="male_75kg"
        ),
    ):
        with pytest.raises(Exception, match="captured"):
            call()
    request_schema = {
        "/v1/kinematics": "KinematicsRequest",
        "/v1/stiffness": "StiffnessRequest",
        "/v1/plan": "PlanRequest",
        "/v1/plan/trajectory": "TrajectoryRequest",
    }
    assert len(sent) == 4 and all("wearer" in body for _, body in sent)
    for path, body in sent:
        props = set(COMPONENTS[request_schema[path]]["properties"])
        assert set(body) <= props, (path, set(body) - props)
    for model in (
        schemas.Health,
        schemas.ModelInfo,
        schemas.KinematicsResponse,
        schemas.StiffnessResponse,
        schemas.PlanResponse,
        schemas.TrajectoryResponse,
        schemas.StreamAnswer,
    ):
        assert set(model.model_fields) <= set(COMPONENTS[model.__name__]["properties"]), model


@pytest.fixture(scope="module")
def harness(tmp_path_factory) -> str:
    mcs, json_dll = mono_tools()
    exe = tmp_path_factory.mktemp("csharp") / "harness.exe"
    folders = ("Runtime", "Samples~/RubberBand")
    sources = [str(p) for folder in folders for p in sorted((UNITY / folder).glob("*.cs"))]
    sources.append(str(UNITY / "Tests~" / "Harness" / "Harness.cs"))
    r = subprocess.run(
        [mcs, "-nologo", "-warnaserror+", f"-out:{exe}", f"-r:{json_dll}", "-r:System.Net.Http.dll"]
        + sources,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    # The sample MonoBehaviour and the Vector3 helpers compile away without Unity.
    return str(exe)


def test_csharp_harness_against_a_live_server(harness, server):
    r = subprocess.run(["mono", harness, server], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "ALL PASSED" in r.stdout and "FAIL" not in r.stdout
    assert r.stdout.count("PASS ") >= 20


def test_csharp_harness_fails_when_the_service_refuses_it(harness):
    proc, url = start_server("--api-key", "not-given-to-the-harness")
    try:
        r = subprocess.run(["mono", harness, url], capture_output=True, text=True, timeout=300)
    finally:
        stop_server(proc)
    assert r.returncode == 1 and "FAIL" in r.stdout
    r_ok = None
    proc, url = start_server("--api-key", "k")
    try:
        r_ok = subprocess.run(["mono", harness, url, "k"], capture_output=True, text=True, timeout=300)
    finally:
        stop_server(proc)
    assert r_ok.returncode == 0, r_ok.stdout


def test_the_python_client_takes_numpy_arrays_of_any_dtype_and_types_its_context(server):
    """float32 and int arrays work as vectors; a service that does not answer raises the
    client's own error (status 0), not httpx's."""
    import numpy as np

    from exoserve.client import Client, ServiceError, band

    q = np.array([0.7, 0.26, 0.78, 0.17], dtype=np.float32)
    anchor = np.array([0, 0, -1], dtype=np.int64)
    with Client(server) as c:
        assert c.plan(q, band(anchor, 100)).status in ("ok", "saturated_low", "saturated_high")
    with Client("http://127.0.0.1:9", timeout=1) as dead, pytest.raises(ServiceError) as info:
        dead.health()
    assert info.value.status_code == 0


def _light_client_on_path() -> None:
    """clients/python/src importable (the light client needs only httpx, websockets and
    pydantic, all in the service's environment; tests/test_light_client.py installs it apart)."""
    import sys

    src = str(ROOT / "clients" / "python" / "src")
    if src not in sys.path:
        sys.path.insert(0, src)


def test_the_light_clients_slew_moves_no_bundle_faster_than_its_rate():
    """exoserve_client.Slew: toward each plan by at most max_rate x the time between the
    messages' t, per bundle; the first plan is the command as it is unless a start is given; a
    t not after the last moves nothing; bad rates and pressures are refused with what to fix."""
    _light_client_on_path()
    from exoserve_client import Slew

    s = Slew(1000.0)
    assert not s.known and s.previous() is None
    assert s.follow([100, 100, 100, 100], [0, 0, 0, 0], t=1.0) and not s.slewing
    assert not s.follow([600, 100, 100, 100], [0, 0, 0, 300], t=1.01)  # 10 kPa in 10 ms
    assert s.slewing and s.pressure_a == pytest.approx([110, 100, 100, 100])
    assert s.pressure_b == pytest.approx([0, 0, 0, 10])
    assert not s.follow([600, 100, 100, 100], [0, 0, 0, 300], t=1.01)  # no time: no motion
    assert s.pressure_a[0] == pytest.approx(110)
    assert s.follow([115, 100, 100, 100], [0, 0, 0, 15], t=1.02) and s.previous() == {
        "pressure_a": [115, 100, 100, 100],
        "pressure_b": [0, 0, 0, 15],
    }
    assert s.largest_step == pytest.approx(10)
    started = Slew(500.0, start=([0] * 4, [0] * 4))
    started.follow([600] * 4, [600] * 4, t=0.0)
    assert started.pressure_a == [0] * 4  # from the start: the first plan is approached
    started.follow([600] * 4, [600] * 4, t=0.1)
    assert started.pressure_a == pytest.approx([50] * 4) and started.slewing
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="max_rate"):
            Slew(bad)
    with pytest.raises(ValueError, match="4 finite pressures"):
        s.follow([1, 2, 3], [0] * 4, t=2.0)


def test_the_light_clients_stream_slews_sends_t_and_resends_previous_after_a_restart():
    """client.stream(slew=True) against a live service: the rate is /v1/model's valve rate;
    with a slow rate of its own the command lags moving plans (slewing) and never moves a
    bundle faster than that rate between two messages' t; every message carries t, increasing;
    the service is killed and restarted on its port: the first message on the new connection
    carries the command as `previous` (and t), the next ones do not."""
    _light_client_on_path()
    from exoserve_client import Client as Light
    from exoserve_client import band as light_band

    from tests.conftest import free_port

    port = free_port()
    proc, url = start_server(port=port)
    try:
        with Light(url) as c:
            rate = c.model().actuator.valve_max_rate
            with c.stream(slew=True) as s:
                assert s.command is not None and s.command.max_rate == rate > 0
            with c.stream(max_retries=30, slew=True, max_rate=200.0) as s:
                q = [0.7, 0.26, 0.78, 0.17]
                ts, commands, slewing = [], [], 0
                for i in range(30):
                    k = 60.0 if i % 10 < 5 else 600.0  # a band that changes: plans far apart
                    s.plan(q, light_band([0.25, -0.75, 0.35], k), frame="unity", objective="smooth")
                    sent = json.loads(s.last_sent)
                    ts.append(sent["t"])
                    commands.append(s.command.pressure_a + s.command.pressure_b)
                    slewing += s.command.slewing
                    assert ("previous" in sent) is False or i == 0
                assert all(b > a for a, b in zip(ts, ts[1:], strict=False))
                for (t0, c0), (t1, c1) in zip(
                    zip(ts, commands, strict=True), zip(ts[1:], commands[1:], strict=True), strict=False
                ):
                    assert max(abs(x - y) for x, y in zip(c0, c1, strict=True)) <= 200.0 * (t1 - t0) + 1e-9
                assert slewing > 0, "the command never lagged the plans"
                before = s.command.previous()
                proc.kill()
                proc.wait(timeout=30)
                proc, _ = start_server(port=port)
                s.plan(q, light_band([0.25, -0.75, 0.35], 60.0), frame="unity", objective="smooth")
                first = json.loads(s.last_sent)
                assert s.reconnects >= 1
                assert first["previous"] == before and first["t"] > ts[-1], first
                s.plan(q, light_band([0.25, -0.75, 0.35], 60.0), frame="unity", objective="smooth")
                assert "previous" not in json.loads(s.last_sent)
    finally:
        if proc.poll() is None:
            stop_server(proc)


def test_the_light_clients_async_stream_slews_at_the_valve_rate(server):
    """AsyncClient.stream(slew=True): the valve rate is asked from /v1/model when the stream
    opens; every message carries t, increasing; the command follows the answers."""
    import asyncio

    _light_client_on_path()
    from exoserve_client import AsyncClient
    from exoserve_client import band as light_band

    async def run() -> tuple[float, float, list[float], list[float]]:
        async with AsyncClient(server) as c:
            rate = (await c.model()).actuator.valve_max_rate
            async with c.stream(slew=True) as s:
                assert s.command is not None
                ts = []
                for k in (60.0, 600.0, 60.0):
                    plan = await s.plan(
                        [0.7, 0.26, 0.78, 0.17], light_band([0.25, -0.75, 0.35], k), frame="unity"
                    )
                    ts.append(json.loads(s.last_sent)["t"])
                return rate, s.command.max_rate, ts, plan.pressure_a

    rate, used, ts, _ = asyncio.run(run())
    assert used == rate > 0 and ts == sorted(ts) and len(set(ts)) == 3


def test_the_light_clients_lead_bound_lets_a_lead_through_and_bounds_the_valves_pressure():
    """Slew(time_constant=...): for a rendering session's leads, the bound is on the valves'
    pressure by the model (a first-order lag, at most max_rate), not on the command: a lead
    within max_rate * tau of that pressure passes as it is, though it steps further than
    max_rate * dt; a far plan is approached with the modelled pressure at max_rate and the
    command within max_rate * tau of it. The model's law against small Euler steps of
    dp/dt = clip((c - p) / tau, +-rate) and against the service's own (render.valve_response)."""
    _light_client_on_path()
    from exoserve_client import ArgumentError, Slew
    from exoserve_client.slew import valve_after

    from exoserve.planning.render import valve_response

    rate, tau, dt = 3000.0, 0.03, 0.011
    for c in (0.0, 60.0, 95.0, 400.0, 600.0):
        for h in (0.001, 0.011, 0.05):
            p, n = 100.0, 20_000
            for _ in range(n):
                p += h / n * max(-rate, min(rate, (c - p) / tau))
            assert valve_after(100.0, c, h, tau, rate) == pytest.approx(p, abs=0.02)
            assert valve_after(100.0, c, h, tau, rate) == pytest.approx(
                valve_response([100.0], [c], h, tau, rate)[0], abs=1e-9
            )
    s = Slew(rate, start=([200.0] * 4, [200.0] * 4), time_constant=tau)
    assert s.follow([200.0] * 4, [200.0] * 4, 0.0)  # the clock's start (a first t moves nothing)
    t, span = 0.0, rate * tau
    for k in range(30):
        model = [valve_after(m, c, dt, tau, rate) for m, c in zip(s.model_a, s.pressure_a, strict=True)]
        lead = [m + span * (0.6 if k % 2 == 0 else -0.3) for m in model]
        before, model_before = list(s.pressure_a), list(s.model_a)
        t += dt
        assert s.follow(lead, lead, t), k
        assert s.model_a == pytest.approx(model, abs=1e-12)  # advanced under the command before
        assert s.pressure_a == pytest.approx(lead, abs=1e-9)
        assert abs(s.pressure_a[0] - before[0]) > rate * dt  # the step a command slew would cut
        assert all(abs(m - m0) <= rate * dt + 1e-9 for m, m0 in zip(s.model_a, model_before, strict=True))
    far = Slew(rate, start=([100.0] * 4, [100.0] * 4), time_constant=tau)
    for k in range(1, 200):
        model_before = list(far.model_a)
        if far.follow([600.0] * 4, [600.0] * 4, k * dt):
            break
        assert far.slewing
        assert all(m - m0 <= rate * dt + 1e-9 for m, m0 in zip(far.model_a, model_before, strict=True))
        assert all(c - m <= span + 1e-9 for c, m in zip(far.pressure_a, far.model_a, strict=True))
    assert far.pressure_a == [600.0] * 4 and not far.slewing
    for bad in (0.0, -0.01, 0.2, 1.5, float("nan"), float("inf"), "0.03", True):
        with pytest.raises(ArgumentError, match="time_constant"):
            Slew(rate, time_constant=bad)
    with pytest.raises(ArgumentError, match="max_rate"):
        Slew(True)
    # A t not after the last moves nothing, the command neither; a service alternating 0 and
    # 600 kPa at 1 kHz: each command within the model's reach, a step at most rate * (dt + 2 tau)
    held = Slew(rate, start=([200.0] * 4, [200.0] * 4), time_constant=tau)
    assert not held.follow([600.0] * 4, [600.0] * 4, 0.0) and held.pressure_a == [200.0] * 4
    before = list(held.pressure_a)
    for k in range(1, 200):
        goal = [600.0 if k % 2 else 0.0] * 4
        held.follow(goal, goal, k * 0.001)
        assert (
            max(abs(x - y) for x, y in zip(held.pressure_a, before, strict=True))
            <= rate * (0.001 + 2 * tau) + 1e-9
        )
        assert all(abs(c - m) <= span + 1e-9 for c, m in zip(held.pressure_a, held.model_a, strict=True))
        before = list(held.pressure_a)
    from exoserve_client import Client as Light

    with pytest.raises(ArgumentError, match="slew=True"):
        Light("http://127.0.0.1:9").stream(lead=True)
    with pytest.raises(ArgumentError, match="time_constant"):
        Light("http://127.0.0.1:9").stream(slew=Slew(rate), lead=True)


def test_what_the_light_clients_lead_bound_commands_renders_what_the_simulation_measures():
    """The rendering session in the closed-loop simulation (the default scene at 0.3 m/s), its
    commands passed through the light client's Slew as a client would: with the lead bound
    (time_constant) the band renders as without a client (the simulation's figure); a slew of
    the command at the valves' rate (what a client did before) cuts the lead's steps and the
    band renders worse, which shows the client is in the loop."""
    _light_client_on_path()
    from exoserve_client import Slew

    from exoserve.simulation.run import Simulator
    from exoserve.simulation.scenario import load_scene_file, scenarios, with_changes
    from exoserve.simulation.summary import summarize

    sim = Simulator()
    sc = scenarios(with_changes(load_scene_file(), speeds=[0.3]), sim.arm, sim.config, sim.user.stiffness)[0]

    def run(slew_of):
        ctl = sim.controller("render", sc)
        plain = ctl.command
        slew: list = []

        def through_client(q, v, t=0.0, injected=None, wearer_hand=None):
            pa, pb = plain(q, v, t, injected, wearer_hand)
            if slew_of is None:
                return pa, pb
            if not slew:
                slew.append(slew_of(ctl.initial()))
            slew[0].follow(pa.tolist(), pb.tolist(), t)
            return np.array(slew[0].pressure_a), np.array(slew[0].pressure_b)

        ctl.command = through_client
        return summarize(sim.run(sc, ctl)).rms_error_swing_percent

    rate, tau = sim.valves.max_rate, sim.valves.time_constant
    alone = run(None)
    bounded = run(lambda start: Slew(rate, start=tuple(x.tolist() for x in start), time_constant=tau))
    cut = run(lambda start: Slew(rate, start=tuple(x.tolist() for x in start)))
    print(f"rms % of the swing: alone {alone:.3f}, lead bound {bounded:.3f}, command slew {cut:.3f}")
    assert abs(bounded - alone) <= 0.05, (alone, bounded)
    assert cut > alone + 0.5, (alone, cut)


def test_the_light_clients_stream_lets_a_live_rendering_sessions_lead_through():
    """client.stream(slew=True, lead=True) in a live service's rendering session: the slew's
    time constant is /v1/model's; each answer (a valve lead) is commanded as it is where it lies
    within rate * tau of the valves' pressure as the slew models it (else at that reach), so
    steps beyond rate * dt pass (the band's stiffness jumps: a command slew would cut them),
    and the modelled pressure never moves faster than the rate."""
    _light_client_on_path()
    from exoserve_client import Client as Light
    from exoserve_client import band as light_band
    from exoserve_client import render as light_render
    from exoserve_client.slew import valve_after

    proc, url = start_server()
    try:
        with Light(url) as c:
            actuator = c.model().actuator
            rate, tau = actuator.valve_max_rate, actuator.valve_time_constant
            with c.stream(slew=True, lead=True) as s:
                assert s.command is not None and s.command.time_constant == tau > 0
                q, dt, beyond = [0.7, 0.26, 0.78, 0.17], 1.0 / 90.0, 0
                for i in range(60):
                    k = 60.0 if i < 30 else 400.0
                    before = None if i == 0 else (list(s.command.pressure_a), list(s.command.model_a))
                    target = light_band([0.25, -0.75, 0.35], k)
                    a = s.plan(q, target, frame="unity", render=light_render(), t=i * dt)
                    if before is None:
                        continue
                    model = [valve_after(m, p, dt, tau, rate) for p, m in zip(*before, strict=True)]
                    assert s.command.model_a == pytest.approx(model, abs=1e-9)
                    for m0, m in zip(before[1], model, strict=True):
                        assert abs(m - m0) <= rate * dt + 1e-9
                    reach = rate * tau
                    for got, answered, m in zip(s.command.pressure_a, a.pressure_a, model, strict=True):
                        assert got == pytest.approx(min(max(answered, m - reach), m + reach), abs=1e-9)
                    step = max(abs(x - y) for x, y in zip(s.command.pressure_a, before[0], strict=True))
                    beyond += step > rate * dt
                assert beyond > 0, "no lead stepped beyond rate * dt: the case at issue did not arise"

        async def asynchronous():
            from exoserve_client import AsyncClient

            async with AsyncClient(url) as ac, ac.stream(slew=True, lead=True) as s:
                return s.command.max_rate, s.command.time_constant

        assert asyncio.run(asynchronous()) == (rate, tau)
        # a slew without lead in a rendering session cuts its leads: said once
        with Light(url) as c, c.stream(slew=True) as s:
            q, target = [0.7, 0.26, 0.78, 0.17], light_band([0.25, -0.75, 0.35], 60.0)
            with pytest.warns(RuntimeWarning, match="lead=True"):
                s.plan(q, target, frame="unity", render=light_render())
            with warnings.catch_warnings():
                warnings.simplefilter("error")
                s.plan(q, target, frame="unity", render=light_render())  # not again
                s.plan(q, target, frame="unity")
    finally:
        stop_server(proc)

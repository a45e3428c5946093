"""The clients against the committed OpenAPI document and a live server (the C# harness)."""

from __future__ import annotations

import json
import re
import subprocess

import httpx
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

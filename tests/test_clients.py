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
        lambda: c.kinematics([0.1] * 4),
        lambda: c.stiffness([0.1] * 4, [0] * 4, [0] * 4),
        lambda: c.plan(
            [0.1] * 4,
            band([0, 0, 0], 1.0),
            hand_force=[0, 0, 1],
            objective="smooth",
            previous={"pressure_a": [0] * 4},
        ),
        lambda: c.plan_trajectory([{"q": [0.1] * 4, "target": band([0, 0, 0], 1.0)}], deadline_ms=1000.0),
    ):
        with pytest.raises(Exception, match="captured"):
            call()
    request_schema = {
        "/v1/kinematics": "KinematicsRequest",
        "/v1/stiffness": "StiffnessRequest",
        "/v1/plan": "PlanRequest",
        "/v1/plan/trajectory": "TrajectoryRequest",
    }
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

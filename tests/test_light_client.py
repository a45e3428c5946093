"""The light Python client (clients/python) installed alone in a fresh venv: it needs no
robotics stack, and drives a live service (sync, async with the same calls, errors, a stream
that reconnects across a service restart, answers typed from the contract that keep what a
newer service adds). Installed twice: at the versions the tests pin (requirements/test.txt)
and at the lowest its pyproject.toml allows (websockets 12 lacked the asyncio client).
Its models are what clients/python/generate_models.py makes of clients/openapi.json, and its
examples (clients/python/examples/band.py, gymnastics.py) run against a live service."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import tomllib
import venv
from pathlib import Path

import pytest
from packaging.requirements import Requirement

from tests.conftest import ROOT, start_server, stop_server

CLIENT = ROOT / "clients" / "python"


def _constraints(kind: str) -> str:
    """name==version lines: the test lock's pins (without hashes: a hashed constraint puts pip
    in hash-checking mode for the client's own directory too), or each dependency's floor."""
    if kind == "locked":
        text = (ROOT / "requirements" / "test.txt").read_text()
        return "\n".join(re.findall(r"^[A-Za-z0-9._-]+==\S+", text, flags=re.M))
    meta = tomllib.loads((CLIENT / "pyproject.toml").read_text())["project"]
    reqs = [Requirement(r) for r in [*meta["dependencies"], *meta["optional-dependencies"]["numpy"]]]
    floors = []
    for req in reqs:
        low = [s.version for s in req.specifier if s.operator == ">="]
        assert low, f"{req} has no lower bound"
        floors.append(f"{req.name}=={low[0]}")
    return "\n".join(floors)


@pytest.fixture(scope="module", params=["locked", "floor"])
def light_python(request, tmp_path_factory) -> Path:
    work = tmp_path_factory.mktemp(f"light-{request.param}")
    env = work / "venv"
    venv.EnvBuilder(with_pip=True).create(env)
    py = env / "bin" / "python"
    (work / "constraints.txt").write_text(_constraints(request.param) + "\n")
    pip = [str(py), "-m", "pip", "install", "--quiet", "--disable-pip-version-check"]
    subprocess.run([*pip, "-c", str(work / "constraints.txt"), f"{CLIENT}[numpy]"], check=True, timeout=600)
    return py


def test_the_light_client_alone_against_a_live_service(light_python):
    proc, url = start_server()
    port = url.rsplit(":", 1)[1]
    drive = subprocess.Popen(
        [
            str(light_python),
            str(ROOT / "tests" / "light_client" / "drive.py"),
            url,
            str(ROOT / "clients" / "openapi.json"),
        ],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    lines = []
    try:
        for line in drive.stdout:
            lines.append(line.strip())
            if line.startswith("restart please"):
                stop_server(proc)
                proc, url2 = start_server(port=int(port))  # the same port, a new process
                assert url2 == url
                drive.stdin.write("go\n")
                drive.stdin.flush()
        assert drive.wait(timeout=120) == 0, "\n".join(lines)
    finally:
        stop_server(proc)
    out = "\n".join(lines)
    assert "no pinocchio" in out
    assert "contract literals ok" in out and "parity ok" in out, out
    assert "model typed ArmInfo JointInfo 2" in out, out
    assert "stiffness ok full 4" in out, out
    assert (
        "newer status held_by_a_newer_service str sideways [1, 2] held_by_a_newer_service degraded" in out
    ), out
    assert "sync plan ok" in out and "invalid 422 True" in out
    assert "trajectory 3 ['pressure_a', 'status']" in out
    assert "full trajectory ['PlanResponse', 'PlanResponse']" in out, out
    assert re.search(r"stream again ok reconnects 1", out), out
    assert "too large 413 reconnects 1" in out and "after too large ok" in out, out
    assert "async plans {'ok'}" in out and "async stream ok" in out
    assert "async model kinematics stiffness same" in out, out
    assert "unavailable 0" in out


def test_the_example_plans_a_band_against_a_live_service(light_python, server):
    r = subprocess.run(
        [str(light_python), str(CLIENT / "examples" / "band.py"), server],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    assert "plan ok: 100.000 N/m asked 100" in r.stdout, r.stdout
    assert "stiffness along the band at those pressures: 100.000 N/m" in r.stdout, r.stdout
    assert len(re.findall(r"^frame \d: ok 100\.0 N/m", r.stdout, flags=re.M)) == 5, r.stdout


def test_the_gymnastics_example_plans_the_trajectory_and_plots_it(light_python, server, tmp_path):
    """clients/python/examples/gymnastics.py plans the shipped scene's trajectory (its 4 points
    and 4 steps between each two: 16) in one request and prints a line per point; with --plot
    (matplotlib, here from the test venv, the client from its source) it draws the pressures
    and the stiffness along the band."""
    example = str(CLIENT / "examples" / "gymnastics.py")
    light = subprocess.run([str(light_python), example, server], capture_output=True, text=True, timeout=120)
    figure = tmp_path / "gymnastics.png"
    plotted = subprocess.run(
        [sys.executable, example, server, "--steps", "1", "--plot", str(figure)],
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "PYTHONPATH": str(CLIENT / "src")},
    )
    assert light.returncode == 0, light.stdout + light.stderr
    rows = re.findall(r"^\s*(\d+)\s+(\w+)\s+([\d.]+)\s", light.stdout, flags=re.M)
    assert [int(i) for i, _, _ in rows] == list(range(16)), light.stdout
    assert rows[0][1:] == ("ok", "100.00"), light.stdout  # the first point is met exactly
    assert {status for _, status, _ in rows} <= {"ok", "saturated_low", "saturated_high"}, light.stdout
    assert plotted.returncode == 0, plotted.stdout + plotted.stderr
    assert figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and figure.stat().st_size > 10_000


def test_the_models_are_what_the_contract_generates():
    """clients/python/src/exoserve_client/_generated.py is generate_models.py's output for
    clients/openapi.json as committed (regenerate after a contract change)."""
    r = subprocess.run(
        [sys.executable, str(CLIENT / "generate_models.py"), "--check"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stdout + r.stderr


def test_a_wrong_argument_is_the_client_s_own_typed_error_before_anything_is_sent():
    """plan_trajectory's and the targets' wrong arguments raise ArgumentError (an
    ExoserveError and a ValueError) naming what to fix, before any request (the client points
    at a port where nothing listens: a request would be Unavailable instead)."""
    sys.path.insert(0, str(CLIENT / "src"))
    try:
        from exoserve_client import ArgumentError, Client, ExoserveError, band
    finally:
        sys.path.remove(str(CLIENT / "src"))
    target = band([0.35, -0.25, -0.75], 100.0)
    q = [0.7, 0.26, 0.78, 0.17]
    with Client("http://127.0.0.1:9", timeout=2.0) as c:
        cases = [
            (([q, q],), "points[0] must be a (q, target) pair"),
            (([(q, "band")],), "points[0]: the target must be a dict"),
            (([(q[:3], target)],), "points[0].q must have 4 numbers, got 3"),
            (([(["a", 0, 0, 0], target)],), "points[0].q must be numbers"),
            ((42,), "points must be a sequence of (q, target) pairs"),
            (([(q, target)], "pressure_a"), "fields must be a list of field names"),
        ]
        for args, words in cases:
            with pytest.raises(ArgumentError) as info:
                c.plan_trajectory(*args)
            assert words in str(info.value) and info.value.status_code == 0, str(info.value)
            assert isinstance(info.value, ValueError) and isinstance(info.value, ExoserveError)
        with pytest.raises(ArgumentError, match=r"unknown option\(s\) \['deadline'\]"):
            c.plan_trajectory([(q, target)], deadline=5)
        # (plan and Stream.plan raised TypeError naming plan_body(), which nobody called)
        with pytest.raises(ArgumentError, match=r"^plan\(\) got unknown option\(s\) \['foo'\]"):
            c.plan(q, target, foo=1)
        stream = c.stream()
        with pytest.raises(ArgumentError, match=r"^Stream.plan\(\) got unknown option\(s\) \['foo'\]"):
            stream.plan(q, target, foo=1)
        points = ((q, target) for _ in range(2))  # a generator is read once, then sent
        with pytest.raises(ExoserveError) as sent:
            c.plan_trajectory(points, deadline_ms=100)
        assert not isinstance(sent.value, ArgumentError) and sent.value.status_code == 0  # nothing listens
    with pytest.raises(ArgumentError, match="anchor must have 3 numbers"):
        band([0.35, -0.25], 100.0)
    # a CLI user's findings: strings and booleans became vectors ("1111" planned at q = [1, 1, 1,
    # 1], band(A, True) at 1 N/m), and other wrong types raised the built-in errors
    with Client("http://127.0.0.1:9", timeout=2.0) as c:
        for args, kwargs, words in (
            (("1111", target), {}, "q must be numbers"),
            (([True, False, True, False], target), {}, "q must be numbers"),
            ((q, "band"), {}, "target must be a target dict"),
            ((q, target), {"pressure_weight": "x"}, "pressure_weight must be a number"),
            ((q, target), {"deadline_ms": "max"}, "deadline_ms must be a number"),
        ):
            with pytest.raises(ArgumentError) as info:
                c.plan(*args, **kwargs)
            assert words in str(info.value), str(info.value)
    for stiffness in (True, "abc", None):
        with pytest.raises(ArgumentError, match="stiffness must be a number"):
            band([0.35, -0.25, -0.75], stiffness)


def test_the_slew_refuses_a_time_that_is_not_finite():
    """A CLI user's finding: an infinite t jumped the command straight to the plan, and after it
    the slew never moved again (its t stayed infinite); a NaN t was taken silently."""
    sys.path.insert(0, str(CLIENT / "src"))
    try:
        from exoserve_client import ArgumentError
        from exoserve_client.slew import Slew
    finally:
        sys.path.remove(str(CLIENT / "src"))
    slew = Slew(100.0)
    slew.follow([0.0] * 4, [0.0] * 4, 1.0)
    for t in (float("inf"), float("nan"), "2.0", True):
        with pytest.raises(ArgumentError):
            slew.follow([500.0] * 4, [0.0] * 4, t)
    assert slew.pressure_a == [0.0] * 4 and slew.t == 1.0  # nothing moved
    assert not slew.follow([500.0] * 4, [0.0] * 4, 2.0) and slew.pressure_a == [100.0] * 4


def test_the_plot_extra_brings_matplotlib():
    meta = tomllib.loads((CLIENT / "pyproject.toml").read_text())["project"]
    assert [Requirement(r).name for r in meta["optional-dependencies"]["plot"]] == ["matplotlib"]
    example = (CLIENT / "examples" / "gymnastics.py").read_text()
    assert "pip install 'exoserve-client[plot]'" in example


def test_a_server_that_is_not_exoserve_is_unavailable_and_retries_are_checked():
    """A CLI user's findings: a 200 whose body is not JSON, or JSON that is not the answer,
    raised json's or pydantic's own errors; stream(max_retries=-1) left a call without an
    answer to read (UnboundLocalError). Now Unavailable, and ArgumentError."""
    import http.server
    import threading

    sys.path.insert(0, str(CLIENT / "src"))
    try:
        from exoserve_client import ArgumentError, Client, Unavailable
    finally:
        sys.path.remove(str(CLIENT / "src"))
    bodies = iter([b"not json!", b"{}", b"[1, 2]"])

    class Other(http.server.BaseHTTPRequestHandler):
        def do_GET(self):  # noqa: N802 - the stdlib's name
            body = next(bodies)
            self.send_response(200)
            self.send_header("content-type", "application/json")
            self.send_header("content-length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, *args):
            pass

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Other)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        with Client(f"http://127.0.0.1:{server.server_address[1]}", timeout=10.0) as c:
            for _ in range(3):
                with pytest.raises(Unavailable, match="no exoserve answer"):
                    c.health()
            for retries in (-1, 1.5, True):
                with pytest.raises(ArgumentError, match="max_retries"):
                    c.stream(max_retries=retries)
    finally:
        server.shutdown()


def test_a_client_it_cannot_use_is_an_argument_error_at_once():
    """A CLI user's findings: a base URL without http://, with a fragment or not a URL, a
    timeout that is not seconds > 0 and a key that is not ASCII raised httpx's, websockets' or
    the header encoder's own errors, some only at the first call."""
    sys.path.insert(0, str(CLIENT / "src"))
    try:
        from exoserve_client import ArgumentError, AsyncClient, Client
    finally:
        sys.path.remove(str(CLIENT / "src"))
    for make in (Client, AsyncClient):
        for kwargs, words in (
            ({"base_url": "http://[::1"}, "is not a URL"),
            ({"base_url": "127.0.0.1:8000"}, "http://"),
            ({"base_url": "http://127.0.0.1:8000#x"}, "host[:port]"),
            ({"timeout": -1}, "timeout"),
            ({"timeout": float("nan")}, "timeout"),
            ({"timeout": "5"}, "timeout"),
            ({"timeout": None}, "timeout"),
            ({"api_key": "ключ"}, "ASCII"),
        ):
            with pytest.raises(ArgumentError, match=words.replace("[", r"\[").replace("]", r"\]")):
                make(**kwargs)

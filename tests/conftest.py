"""Shared fixtures: the real default exoskeleton, built once per test session."""

from __future__ import annotations

import math
import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import numpy as np
import pytest

from exoserve.planning.planner import Planner
from exoserve.stiffness.exoskeleton import Exoskeleton

ROOT = Path(__file__).resolve().parents[1]


# The modules whose tests take longest (a minute or more each: harnesses through restarts, venvs
# built from the locks, the full model against nonlinear statics), run first: on several
# workers (scripts/test) a long test handed out last would run on alone at the end.
LONG_FIRST = (
    "test_unity_sample.py",
    "test_unity_webgl.py",
    "test_full_model.py",
    "test_install.py",
    "test_light_client.py",
    "test_viewer.py",
)


def pytest_collection_modifyitems(config, items):
    """The modules of :data:`LONG_FIRST` first, in that order; every module's own order kept."""
    rank = {name: i for i, name in enumerate(LONG_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(LONG_FIRST)))


def pytest_sessionfinish(session, exitstatus):
    """With REQUIRE_EVERY_TEST=1 (CI) a skipped test fails the run: a machine without Mono or
    a browser skips the C# and page tests, CI's must not. (On pytest-xdist's workers this is
    left to the controller, which gets every worker's reports.)"""
    if hasattr(session.config, "workerinput"):
        return
    reporter = session.config.pluginmanager.get_plugin("terminalreporter")
    skipped = reporter.stats.get("skipped", []) if reporter else []
    if os.environ.get("REQUIRE_EVERY_TEST") == "1" and skipped and exitstatus == 0:
        reporter.write_line(
            f"REQUIRE_EVERY_TEST: {len(skipped)} test(s) skipped; CI runs every test", red=True
        )
        session.exitstatus = 1


# The HTTP paths of the v1 contract (docs/api.md).
CONTRACT_PATHS = (
    "/v1/health",
    "/v1/model",
    "/v1/kinematics",
    "/v1/stiffness",
    "/v1/plan",
    "/v1/plan/trajectory",
)


def erd_robots_dir() -> Path:
    """example-robot-data's robots folder (its wheels ship files only, under cmeel.prefix)."""
    import site

    import cmeel  # noqa: F401  - present with every cmeel wheel

    for base in [*site.getsitepackages(), site.getusersitepackages()]:
        p = Path(base) / "cmeel.prefix" / "share" / "example-robot-data" / "robots"
        if p.is_dir():
            return p
    raise FileNotFoundError("example-robot-data robots not found under cmeel.prefix")


@pytest.fixture(scope="session")
def exo() -> Exoskeleton:
    return Exoskeleton.default()


@pytest.fixture(scope="session", params=["right", "left"])
def arm(request, exo):
    return exo.arm(request.param)


@pytest.fixture(scope="session")
def right(exo):
    return exo.arm("right")


@pytest.fixture(scope="session")
def planner(right) -> Planner:
    """The paper's joints-only planner (the full model is tested in test_full_model.py)."""
    return Planner(right, stiffness_model="joints")


def random_q(arm, rng: np.random.Generator, margin: float = 0.02) -> np.ndarray:
    """Random angles inside the actuation range [rad], ``margin`` from its ends, elbow bent."""
    lo = arm.joints.qmin + margin
    hi = arm.joints.qmax - margin
    q = rng.uniform(lo, hi)
    q[2] = max(q[2], math.radians(8.0))  # away from the stretched-arm singularity
    return q


# The servers tests start plan with a deadline and a trajectory time limit no test machine
# reaches, so that an answer never depends on how busy the machine is; tests of the deadline
# and the limit themselves set short ones (deadline_ms, or the variables in ``env``).
GENEROUS_DEADLINE_MS = 60_000.0
GENEROUS_SECONDS = 3600.0
GENEROUS_DEADLINE = {
    "EXOSERVE_PLAN_DEADLINE_MS": str(GENEROUS_DEADLINE_MS),
    "EXOSERVE_MAX_REQUEST_SECONDS": str(GENEROUS_SECONDS),
}


# The worst valid single plan known (issue 21): one 350-byte request whose matrix target with a
# hand force ran proxsuite's dense solve() 60-100 s, holding the GIL. Tests and benches share it.
WORST = {
    "q": [0.373827, 1.734422, 1.478462, -0.071316],
    "arm": "left",
    "target": {
        "kind": "matrix",
        "stiffness": [
            [4.511281, 1.035364, 2.311062],
            [1.035364, 5.754182, -3.086749],
            [2.311062, -3.086749, 3.906478],
        ],
    },
    "hand_force": [2.470826, 26.575709, -28.32224],
}

# Issue 28's reproducer: a smooth matrix plan with a hand force and a far previous, whose cut
# answer was labelled infeasible and stepped a bundle from 31 to 600 kPa. Tests and benches share it.
REPRO = {
    "q": [0.0, 0.2727, 1.551049, 1.028591],
    "target": {
        "kind": "matrix",
        "stiffness": [
            [711.72203, 529.239795, 12.476681],
            [529.239795, 641.236483, -347.375562],
            [12.476681, -347.375562, 667.116159],
        ],
    },
    "frame": "robot",
    "objective": "smooth",
    "previous": {
        "pressure_a": [368.554607, 448.39482, 68.232746, 34.010658],
        "pressure_b": [177.440741, 466.563125, 564.096989, 419.243042],
    },
    "hand_force": [-28.675353, 22.026177, -23.039852],
}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# How long start_server waits for /v1/health [s]: a server starts in a few seconds on a quiet
# machine and took 20-60 s beside the suite's other workers on a loaded 2-core one.
START_WAIT = 180.0


def start_server(
    *args: str, env: dict | None = None, port: int | None = None, prefix: tuple[str, ...] = ()
) -> tuple[subprocess.Popen, str]:
    """Start `exoserve serve` on a free loopback port (or ``port``); wait until /v1/health
    answers. ``prefix``: a command that runs it (e.g. ``setpriv`` with fewer capabilities)."""
    port = port or free_port()
    cmd = [
        *prefix,
        sys.executable,
        "-m",
        "exoserve.cli",
        "serve",
        "--host",
        "127.0.0.1",
        "--port",
        str(port),
        "--no-access-log",
        *args,
    ]
    proc = subprocess.Popen(
        cmd,
        env={**os.environ, **GENEROUS_DEADLINE, **(env or {})},
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + START_WAIT
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"exoserve serve exited: {proc.stdout.read()}")
        try:
            if httpx.get(url + "/v1/health", timeout=1).status_code == 200:
                return proc, url
        except httpx.TransportError:
            time.sleep(0.1)
    proc.kill()
    raise RuntimeError(f"exoserve serve did not become healthy in {START_WAIT:.0f} s")


def stop_server(proc: subprocess.Popen) -> None:
    proc.terminate()
    try:
        proc.wait(timeout=15)
    except subprocess.TimeoutExpired:
        proc.kill()


@pytest.fixture(scope="session")
def server():
    """A real service process on loopback: (url)."""
    proc, url = start_server()
    yield url
    stop_server(proc)


def check_band_round_trip(client, q, anchor, k):
    """Plan a band of stiffness k [N/m] through ``client``, then ask /v1/stiffness at the
    returned pressures: the torque equals the command and the stiffness along the band is k."""
    plan = client.plan(q, {"kind": "band", "anchor": list(anchor), "stiffness": k})
    assert plan.status == "ok" and plan.achieved_stiffness == pytest.approx(k, rel=1e-6)
    st = client.stiffness(q, plan.pressure_a, plan.pressure_b)
    np.testing.assert_allclose(st.joint_torque, plan.torque_command, atol=1e-8)
    c = np.array(plan.direction)
    assert 1.0 / (c @ np.array(st.cartesian_compliance) @ c) == pytest.approx(k, rel=1e-6)
    return plan, st


def mono_tools() -> tuple[str, str]:
    """(mcs, Json.NET's DLL) for the C# tests, found as Mono installs lay them out
    (tests/mono_env.py: pkg-config, the GAC, MONO_PATH, Homebrew's prefixes, NuGet's cache);
    skips, naming what to install, only when one is missing (CI: REQUIRE_EVERY_TEST fails it)."""
    from tests.mono_env import JSON_NET, find_assembly, missing_message

    mcs = shutil.which("mcs")
    if not (mcs and shutil.which("mono")):
        pytest.skip(missing_message("Mono's compiler and runtime (mcs, mono)"))
    dll = find_assembly(JSON_NET)
    if dll is None:
        pytest.skip(missing_message("Json.NET (Newtonsoft.Json.dll)"))
    return mcs, str(dll)

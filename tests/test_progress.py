"""Progress on long work: the CLI draws a bar (tqdm) on standard error while it is a terminal
(a real pty here), draws nothing when it is piped or with --quiet, and prints the same table
either way; the library's ``progress(done, total)`` callbacks count the runs of a simulate
table and of a valve sweep, and both Python clients' ``plan_trajectory`` report each answer
of a real service (with a short time limit: a long trajectory may be cut and resumed)."""

from __future__ import annotations

import fcntl
import os
import pty
import re
import select
import struct
import subprocess
import sys
import termios

import httpx
import pytest

from tests.conftest import ROOT, start_server, stop_server

SIMULATE = [sys.executable, "-m", "exoserve.cli", "simulate", "--controller", "held,replan", "--speed", "0.3"]


def _on_a_terminal(cmd: list[str]) -> tuple[int, str, str]:
    """Run ``cmd`` with its standard error on a pty (standard output piped): (exit code,
    stdout, what the terminal received)."""
    master, slave = pty.openpty()
    # a terminal of 24 rows by 100 columns (a new pty is 0 by 0: tqdm would draw an empty bar)
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 100, 0, 0))
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=slave, cwd=ROOT, env=_env())
    os.close(slave)
    seen = b""
    while True:
        ready, _, _ = select.select([master], [], [], 120)
        if not ready:
            proc.kill()
            break
        try:
            chunk = os.read(master, 4096)
        except OSError:  # the child closed its end (EIO on Linux)
            break
        if not chunk:
            break
        seen += chunk
    out = proc.stdout.read().decode() if proc.stdout else ""
    code = proc.wait(timeout=120)
    os.close(master)
    return code, out, seen.decode(errors="replace")


def _env() -> dict[str, str]:
    return {k: v for k, v in os.environ.items() if k not in ("COLUMNS", "LINES")}


def test_simulate_draws_a_bar_on_a_terminal_and_nothing_when_piped_or_quiet():
    code, out, terminal = _on_a_terminal(SIMULATE)
    assert code == 0, out + terminal
    assert "simulate" in terminal and re.search(r"\b1/2\b", terminal), repr(terminal)
    piped = subprocess.run(SIMULATE, capture_output=True, text=True, timeout=300, cwd=ROOT, env=_env())
    assert piped.returncode == 0, piped.stderr
    assert "simulate:" not in piped.stderr and "\r" not in piped.stderr and "1/2" not in piped.stderr
    quiet_code, quiet_out, quiet_terminal = _on_a_terminal([*SIMULATE, "--quiet"])
    assert quiet_code == 0, quiet_out + quiet_terminal
    assert "simulate:" not in quiet_terminal and "1/2" not in quiet_terminal, repr(quiet_terminal)
    # the table on standard output is the same with and without the bar
    assert out == piped.stdout == quiet_out and "replan" in out, (out, piped.stdout)


def test_the_simulation_counts_its_runs_through_the_sweep():
    from exoserve.simulation.scenario import load_scene_file
    from exoserve.simulation.study import run_table, valve_sweep

    scene = load_scene_file(None)
    calls: list[tuple[int, int]] = []
    summaries, _ = run_table(
        scene, controllers=["held", "replan"], speeds=[0.3], progress=lambda *c: calls.append(c)
    )
    assert calls == [(1, 2), (2, 2)] and len(summaries) == 2
    sweep: list[tuple[int, int]] = []
    valve_sweep(scene, [0.02, 0.04], controllers=["held"], speeds=[0.3], progress=lambda *c: sweep.append(c))
    assert sweep == [(1, 2), (2, 2)]


class _Counting(httpx.HTTPTransport):
    """The real transport, counting the trajectory requests it sends."""

    def __init__(self) -> None:
        super().__init__()
        self.trajectories = 0

    def handle_request(self, request: httpx.Request) -> httpx.Response:
        if request.url.path == "/v1/plan/trajectory":
            self.trajectories += 1
        return super().handle_request(request)


@pytest.fixture(scope="module")
def hurried_server():
    """A real service that stops a trajectory request after 2 s: a long trajectory may be cut
    and resumed (more than one answer) or planned in one request, as the machine allows; the
    check below counts the requests actually sent either way."""
    proc, url = start_server("--max-request-seconds", "2")
    yield url
    stop_server(proc)


Q = [0.7, 0.26, 0.78, 0.17]
BAND = {"kind": "band", "anchor": [0.35, -0.25, -0.75], "stiffness": 100.0}


def _check(calls: list[tuple[int, int]], requests: int, n: int) -> None:
    assert len(calls) == requests >= 1, (calls, requests)
    assert all(total == n for _, total in calls) and calls[-1] == (n, n), calls
    done = [d for d, _ in calls]
    assert done == sorted(done), calls


def test_the_light_client_reports_each_answer_of_a_long_trajectory(hurried_server):
    sys.path.insert(0, str(ROOT / "clients" / "python" / "src"))
    import exoserve_client as ec

    n = 1500
    transport = _Counting()
    calls: list[tuple[int, int]] = []
    with ec.Client(hurried_server, transport=transport) as c:
        answer = c.plan_trajectory(
            [(Q, BAND)] * n,
            fields=["status", "pressure_a", "pressure_b"],  # smooth resumes from the last pressures
            objective="smooth",
            progress=lambda *a: calls.append(a),
        )
    assert len(answer.points) == n
    _check(calls, transport.trajectories, n)


def test_the_service_client_reports_each_answer_of_a_long_trajectory(hurried_server):
    from exoserve.client import Client

    n = 1500
    calls: list[tuple[int, int]] = []
    with Client(hurried_server) as c:
        requests = 0

        def count(request: httpx.Request) -> None:
            nonlocal requests
            requests += request.url.path == "/v1/plan/trajectory"

        c._http.event_hooks["request"].append(count)
        answer = c.plan_trajectory(
            [{"q": Q, "target": BAND}] * n, objective="smooth", progress=lambda *a: calls.append(a)
        )
    assert len(answer.points) == n
    _check(calls, requests, n)

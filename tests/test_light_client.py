"""The light Python client (clients/python) installed alone in a fresh venv: it needs no
robotics stack, and drives a live service (sync, async, errors, a stream that reconnects
across a service restart)."""

from __future__ import annotations

import subprocess
import venv
from pathlib import Path

import pytest

from tests.conftest import ROOT, start_server, stop_server


@pytest.fixture(scope="module")
def light_python(tmp_path_factory) -> Path:
    env = tmp_path_factory.mktemp("light") / "venv"
    venv.EnvBuilder(with_pip=True).create(env)
    py = env / "bin" / "python"
    subprocess.run(
        [
            str(py),
            "-m",
            "pip",
            "install",
            "--quiet",
            "--disable-pip-version-check",
            f"{ROOT / 'clients' / 'python'}[numpy]",
        ],
        check=True,
        timeout=600,
    )
    return py


def test_the_light_client_alone_against_a_live_service(light_python):
    import re

    proc, url = start_server()
    port = url.rsplit(":", 1)[1]
    drive = subprocess.Popen(
        [str(light_python), str(ROOT / "tests" / "light_client" / "drive.py"), url],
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
    assert "sync plan ok" in out and "invalid 422 True" in out
    assert "trajectory 3 ['pressure_a', 'status']" in out
    assert re.search(r"stream again ok reconnects 1", out), out
    assert "too large 413 reconnects 1" in out and "after too large ok" in out, out
    assert "async plans {'ok'}" in out and "async stream ok" in out
    assert "unavailable 0" in out

"""HTTP fixtures: the real app in-process (TestClient) and a real `exoserve serve` process."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time

import httpx
import pytest
from fastapi.testclient import TestClient

from exoserve.api import create_app
from exoserve.api.settings import ServiceSettings
from exoserve.client import Client


@pytest.fixture(scope="session")
def app():
    return create_app(ServiceSettings(access_log=False, max_body_bytes=256 * 1024, max_trajectory_points=500))


@pytest.fixture(scope="session")
def http(app):
    with TestClient(app) as c:
        yield c


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_server(*args: str, env: dict | None = None) -> tuple[subprocess.Popen, str]:
    """Start `exoserve serve` on a free loopback port; wait until /v1/health answers."""
    port = free_port()
    cmd = [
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
        env={**os.environ, **(env or {})},
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"exoserve serve exited: {proc.stdout.read()}")
        try:
            if httpx.get(url + "/v1/health", timeout=1).status_code == 200:
                return proc, url
        except httpx.TransportError:
            time.sleep(0.1)
    proc.kill()
    raise RuntimeError("exoserve serve did not become healthy in 60 s")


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


@pytest.fixture()
def client(server):
    with Client(server) as c:
        yield c

"""HTTP fixtures: the real app in-process (TestClient); the live server is in tests/conftest.py."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient

from exoserve.api import create_app
from exoserve.api.settings import ServiceSettings
from exoserve.client import Client
from tests.conftest import GENEROUS_DEADLINE_MS


@pytest.fixture(scope="session")
def app():
    return create_app(
        ServiceSettings(
            access_log=False,
            max_body_bytes=256 * 1024,
            max_trajectory_points=500,
            plan_deadline_ms=GENEROUS_DEADLINE_MS,  # statuses independent of the machine's load
        )
    )


@pytest.fixture(scope="session")
def http(app):
    with TestClient(app) as c:
        yield c


@pytest.fixture()
def client(server):
    with Client(server) as c:
        yield c

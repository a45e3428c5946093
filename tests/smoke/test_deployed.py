"""Contract smoke test of a deployed service: EXOSERVE_URL (e.g. the Docker container), else a
server this test starts itself. Real round trips, bad input, the stream."""

from __future__ import annotations

import os

import httpx
import pytest

from exoserve.client import Client, ServiceError, band
from tests.conftest import CONTRACT_PATHS, check_band_round_trip, start_server, stop_server

Q = [0.7, 0.26, 0.78, 0.17]
ANCHOR = [0.35, -0.25, -0.75]


@pytest.fixture(scope="module")
def url():
    given = os.environ.get("EXOSERVE_URL")
    if given:
        yield given.rstrip("/")
        return
    proc, started = start_server()
    yield started
    stop_server(proc)


def test_openapi_lists_the_contract(url):
    doc = httpx.get(url + "/openapi.json", timeout=10).json()
    assert set(CONTRACT_PATHS) <= set(doc["paths"])


def test_plan_round_trip(url):
    with Client(url, api_key=os.environ.get("EXOSERVE_API_KEY")) as c:
        assert c.health().status == "ok"
        check_band_round_trip(c, Q, ANCHOR, 100.0)
        with pytest.raises(ServiceError) as info:
            c.kinematics([0.0, 0.0, 3.0, 0.0])
        assert info.value.status_code == 422 and "joint limits" in info.value.detail
        r = httpx.post(
            url + "/v1/kinematics",
            content='{"q": [0, 0, NaN, 0]}',
            timeout=10,
            headers={"content-type": "application/json"},
        )
        assert r.status_code == 422 and "finite" in r.json()["detail"]
        with c.stream() as s:
            assert s.plan(Q, band(ANCHOR, 60.0)).achieved_stiffness == pytest.approx(60.0, rel=1e-6)

"""A trajectory job plans in slices (so that the route can stop between them): slicing changes
nothing in the answers, the slices follow the points' work units (never the time they took), so
a trajectory with a deadline it does not reach gets exactly the in-process plan's answers, and a
trajectory stopped at its time limit answers the points it planned, exactly as planned without
the limit, and where to resume. The HTTP tests run a real server; none asserts a duration."""

from __future__ import annotations

import json

import httpx
import numpy as np
import pytest

from exoserve.api.encoding import dumps
from exoserve.api.schemas import TrajectoryRequest
from exoserve.api.service import Service, TrajectoryJob
from exoserve.api.settings import ServiceSettings
from exoserve.deadline import Deadline
from tests.conftest import GENEROUS_DEADLINE_MS, start_server, stop_server

ANCHOR = [0.35, -0.25, -0.75]


@pytest.fixture(scope="module")
def service() -> Service:
    # limits no test machine reaches: the answers must not depend on how busy it is
    return Service(
        ServiceSettings(
            plan_deadline_ms=GENEROUS_DEADLINE_MS,
            max_request_seconds=3600,
            max_request_cost=1e9,
            max_trajectory_points=100_000,
        )
    )


def path_body(objective: str, n: int = 240, **extra) -> dict:
    """A continuous path through the actuation range with one band target."""
    s = np.linspace(0.0, 1.0, n)[:, None]
    q = np.radians([15.0, 10.0, 20.0, 0.0]) + s * np.radians([75.0, 15.0, 60.0, 30.0])
    target = {"kind": "band", "anchor": ANCHOR, "stiffness": 80.0}
    return {"objective": objective, "points": [{"q": qi.tolist(), "target": target} for qi in q], **extra}


def path_request(objective: str, n: int = 240) -> TrajectoryRequest:
    return TrajectoryRequest.model_validate(path_body(objective, n))


def plan_all(job: TrajectoryJob) -> tuple[list[dict], list[int]]:
    answers, sizes = [], []
    while not job.finished:
        before = job.done
        answers.extend(job.plan_next())
        sizes.append(job.done - before)
    return answers, sizes


def without_deadline(service: Service, body: dict) -> list[dict]:
    """The in-process plan of a trajectory request with no deadline at all (no point's, no
    time limit), sliced as the service slices it; its answers as JSON reads them."""
    job = service.trajectory_job(TrajectoryRequest.model_validate(body))
    job.point_seconds = None
    job.until = Deadline(None)
    answers, _ = plan_all(job)
    return json.loads(dumps(answers))


@pytest.mark.parametrize("objective", ["min_pressure", "smooth"])
def test_slices_give_the_answers_of_one_slice(service, monkeypatch, objective):
    req = path_request(objective)
    monkeypatch.setattr(TrajectoryJob, "SLICE_WORK", 1e9)
    whole, sizes = plan_all(service.trajectory_job(req))
    assert sizes == [len(req.points)]
    monkeypatch.setattr(TrajectoryJob, "SLICE_WORK", 70.0 if objective == "smooth" else 7.0)
    sliced, sizes = plan_all(service.trajectory_job(req))
    assert set(sizes[:-1]) == {7} and sum(sizes) == len(req.points)
    assert len(sliced) == len(whole)
    for a, b in zip(sliced, whole, strict=True):
        assert a["status"] == b["status"]
        # smooth chains each point from the one before, across slices too; its convex solve
        # starts from an extrapolation of the last two plans (within a slice), so the answers
        # agree to the solver's tolerance
        tol = 1e-4 if objective == "smooth" else 1e-12
        np.testing.assert_allclose(a["pressure_a"], b["pressure_a"], atol=tol, rtol=0)
        np.testing.assert_allclose(a["pressure_b"], b["pressure_b"], atol=tol, rtol=0)


def test_slices_follow_the_work_units_not_the_time(service):
    req = path_request("smooth", 400)  # 10 units a point: SLICE_WORK / 10 points a slice
    _, sizes = plan_all(service.trajectory_job(req))
    per_slice = int(TrajectoryJob.SLICE_WORK / 10.0)
    assert sizes == [per_slice] * (400 // per_slice) + ([400 % per_slice] if 400 % per_slice else [])
    _, again = plan_all(service.trajectory_job(req))
    assert again == sizes


@pytest.fixture(scope="module")
def default_server():
    """A server with the default deadlines (plan_deadline_ms 50 ms, max_deadline_ms 10 s)."""
    fields = ServiceSettings.model_fields
    env = {
        "EXOSERVE_PLAN_DEADLINE_MS": str(fields["plan_deadline_ms"].default),
        "EXOSERVE_MAX_DEADLINE_MS": str(fields["max_deadline_ms"].default),
        "EXOSERVE_MAX_REQUEST_SECONDS": "3600",  # no time limit reached: the deadline is the test
    }
    proc, url = start_server(env=env)
    yield url
    stop_server(proc)


@pytest.mark.parametrize("objective", ["min_pressure", "smooth"])
def test_a_trajectory_with_a_long_deadline_equals_the_in_process_plan_without_one(
    service, default_server, objective
):
    """Offline work is deterministic: with deadline_ms = max_deadline_ms the service's answers
    are exactly those of the plan without any deadline, however busy the machine (3 slices)."""
    body = path_body(objective, 300, deadline_ms=10_000)
    r = httpx.post(default_server + "/v1/plan/trajectory", json=body, timeout=600)
    assert r.status_code == 200, r.text
    got = r.json()
    assert got["truncated"] is False and got["resume_from"] is None
    assert got["points"] == without_deadline(service, body)  # exactly: every float


def test_a_trajectory_stopped_at_its_limit_keeps_the_slices_it_finished(service):
    """In process, driven deterministically: the limit ends (cancelled) after two slices."""
    body = path_body("smooth", 400)
    job = service.trajectory_job(TrajectoryRequest.model_validate(body))
    first = job.plan_next() + job.plan_next()
    job.until.cancel()  # the time limit has passed
    assert job.plan_next() == [] and job.finished and job.truncated
    answer = json.loads(dumps(job.answer(first)))
    k = 2 * int(TrajectoryJob.SLICE_WORK / 10.0)
    assert answer["truncated"] is True and answer["resume_from"] == k == job.done
    assert f"after {k} of 400 points" in answer["message"] and f"points[{k}:]" in answer["message"]
    assert answer["points"] == without_deadline(service, body)[:k]


def test_a_trajectory_cut_at_its_limit_returns_its_planned_points(service):
    """Over HTTP, a trajectory far longer than its time limit: the answer holds the points of
    the slices finished before it, each exactly as planned without the limit, and says where to
    resume."""
    n = 20_000  # smooth points along a path, 0.1-1 ms each: far more than the 2 s limit
    env = {
        "EXOSERVE_MAX_REQUEST_SECONDS": "2",
        "EXOSERVE_MAX_REQUEST_COST": "1000000",
        "EXOSERVE_MAX_TRAJECTORY_POINTS": str(n),
    }
    proc, url = start_server(env=env)
    try:
        body = path_body("smooth", n, deadline_ms=10_000, fields=["status", "pressure_a", "pressure_b"])
        r = httpx.post(url + "/v1/plan/trajectory", json=body, timeout=600)
    finally:
        stop_server(proc)
    assert r.status_code == 200, r.text
    got = r.json()
    assert got["truncated"] is True
    k = got["resume_from"]
    assert 0 <= k < n and len(got["points"]) == k
    assert f"points[{k}:]" in got["message"] and "EXOSERVE_MAX_REQUEST_SECONDS" in got["message"]
    planned = without_deadline(service, {**body, "points": body["points"][: max(k, 1)]})
    assert got["points"] == planned[:k]  # exactly as planned without the limit

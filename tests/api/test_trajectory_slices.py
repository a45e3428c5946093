"""A trajectory job plans in slices (so that the route can stop between them): slicing changes
nothing in the answers, and the slices follow the time their points take."""

from __future__ import annotations

import numpy as np
import pytest

from exoserve.api.schemas import TrajectoryRequest
from exoserve.api.service import Service, TrajectoryJob
from exoserve.api.settings import ServiceSettings
from tests.conftest import GENEROUS_DEADLINE_MS

ANCHOR = [0.35, -0.25, -0.75]


@pytest.fixture(scope="module")
def service() -> Service:
    # limits no test machine reaches: the answers must not depend on how busy it is
    return Service(ServiceSettings(plan_deadline_ms=GENEROUS_DEADLINE_MS, max_request_seconds=3600))


def path_request(objective: str, n: int = 240) -> TrajectoryRequest:
    """A continuous path through the actuation range with one band target."""
    s = np.linspace(0.0, 1.0, n)[:, None]
    q = np.radians([15.0, 10.0, 20.0, 0.0]) + s * np.radians([75.0, 15.0, 60.0, 30.0])
    target = {"kind": "band", "anchor": ANCHOR, "stiffness": 80.0}
    return TrajectoryRequest.model_validate(
        {"objective": objective, "points": [{"q": qi.tolist(), "target": target} for qi in q]}
    )


def plan_all(job: TrajectoryJob) -> tuple[list[dict], list[int]]:
    answers, sizes = [], []
    while job.done < len(job.points):
        before = job.done
        answers.extend(job.plan_next())
        sizes.append(job.done - before)
    return answers, sizes


@pytest.mark.parametrize("objective", ["min_pressure", "smooth"])
def test_slices_give_the_answers_of_one_slice(service, monkeypatch, objective):
    req = path_request(objective)
    monkeypatch.setattr(TrajectoryJob, "FIRST_SLICE_WORK", 1e9)
    whole, sizes = plan_all(service.trajectory_job(req))
    assert sizes == [len(req.points)]
    monkeypatch.setattr(TrajectoryJob, "FIRST_SLICE_WORK", 70.0 if objective == "smooth" else 7.0)
    monkeypatch.setattr(TrajectoryJob, "SLICE_SECONDS", 1e-9)  # every later slice one point
    sliced, sizes = plan_all(service.trajectory_job(req))
    assert sizes[0] == 7 and set(sizes[1:]) == {1} and sum(sizes) == len(req.points)
    assert len(sliced) == len(whole)
    for a, b in zip(sliced, whole, strict=True):
        assert a["status"] == b["status"]
        # smooth chains each point from the one before, across slices too; its convex solve
        # starts from an extrapolation of the last two plans (within a slice), so the answers
        # agree to the solver's tolerance
        tol = 1e-4 if objective == "smooth" else 1e-12
        np.testing.assert_allclose(a["pressure_a"], b["pressure_a"], atol=tol, rtol=0)
        np.testing.assert_allclose(a["pressure_b"], b["pressure_b"], atol=tol, rtol=0)


def test_later_slices_follow_the_time_per_point(service, monkeypatch):
    monkeypatch.setattr(TrajectoryJob, "FIRST_SLICE_WORK", 20.0)
    job = service.trajectory_job(path_request("min_pressure", 400))
    job.plan_next()
    assert job.done == 20 and job.seconds > 0
    expected = max(1, int(job.SLICE_SECONDS / (job.seconds / job.done)))
    before = job.done
    job.plan_next()
    assert job.done - before == min(expected, 400 - before)

import time

from fastapi import APIRouter, Request
from starlette.responses import Response

from exoserve.api.bulk import BulkError
from exoserve.api.deps import LanesDep
from exoserve.api.errors import error_body
from exoserve.api.responses import ERRORS, FastJSON
from exoserve.api.schemas import PlanRequest, PlanResponse, TrajectoryResponse

router = APIRouter(tags=["planner"])


def over_time(done: int, n: int, elapsed: float, limit: float) -> str:
    """The 422 detail of a trajectory stopped at its time limit [s], with the points per request
    that would take about half of it."""
    per_request = max(1, int(0.5 * limit * done / elapsed))
    return (
        f"points: planning stopped after {done} of {n} points: this trajectory took more than "
        f"{limit:g} s (EXOSERVE_MAX_REQUEST_SECONDS; its points cost more than their work units, "
        "as smooth points far from the one before do): split it into requests of at most "
        f"{per_request} points (with objective smooth, pass the last answer's pressures as the "
        "next request's previous)"
    )


@router.post(
    "/v1/plan",
    response_model=PlanResponse,
    responses=ERRORS,
    summary="Pressures [kPa] giving a target natural stiffness at one point",
)
async def plan(req: PlanRequest, request: Request, lanes: LanesDep) -> FastJSON:
    lane = lanes.interactive
    answer, res = await lane.run(lane.service.plan, req)
    request.app.state.metrics.count_plan(res.status, res.stiffness_model, "plan")
    return FastJSON(answer)


@router.post(
    "/v1/plan/trajectory",
    response_model=TrajectoryResponse,
    responses=ERRORS,
    summary="One plan per point, in order (smooth: each relative to the one before)",
    openapi_extra={
        "requestBody": {
            "required": True,
            "content": {"application/json": {"schema": {"$ref": "#/components/schemas/TrajectoryRequest"}}},
        }
    },
)
async def plan_trajectory(request: Request, lanes: LanesDep) -> Response:
    """Everything heavy runs in the bulk process (:mod:`exoserve.api.bulk`): decoding and
    validating the body, planning slice by slice (a client that has gone away, or the time
    limit, stops the work) and writing the answer; the event loop only moves bytes."""
    bulk = lanes.bulk
    limit = lanes.settings.max_request_seconds
    raw = await request.body()
    async with bulk.lock:
        try:
            t0 = time.monotonic()
            progress = await bulk.call("start", raw)
            while progress[0] == "planning":
                _, done, n = progress
                if await request.is_disconnected():
                    await bulk.call("drop")
                    return Response(status_code=499)  # nobody to answer: no more work
                elapsed = time.monotonic() - t0
                if elapsed > limit:
                    await bulk.call("drop")
                    return error_body(422, over_time(done, n, elapsed, limit))
                progress = await bulk.call("slice")
            _, body, statuses, model = progress
        except BulkError as exc:
            return error_body(exc.status, exc.detail, exc.errors)
    for status, n in statuses.items():
        request.app.state.metrics.count_plan(status, model, "trajectory", n)
    return Response(body, media_type="application/json")

import asyncio
import math
import time

from fastapi import APIRouter, Request
from starlette.responses import Response

from exoserve.api.bulk import BulkError, PoolBusy
from exoserve.api.deps import LanesDep
from exoserve.api.errors import error_body
from exoserve.api.lane_work import PLAN, PlanOutcome, Work
from exoserve.api.responses import ERRORS
from exoserve.api.schemas import PlanRequest, PlanResponse, TrajectoryResponse
from exoserve.api.service import over_time

router = APIRouter(tags=["planner"])


@router.post(
    "/v1/plan",
    response_model=PlanResponse,
    responses=ERRORS,
    summary="Pressures [kPa] giving a target natural stiffness at one point",
)
async def plan(req: PlanRequest, request: Request, lanes: LanesDep) -> Response:
    """Planned on the interactive lane within the plan's deadline (counted from here); a client
    that hangs up cancels its plan (skipped if it has not started, stopped at its next check if
    it has)."""
    # The lane writes the answer's JSON; a lane whose process stopped: 503 with Retry-After
    # (LaneUnavailable, exoserve/api/app.py). The docstring is the OpenAPI description.
    seconds = lanes.service.deadline_seconds(req.deadline_ms)  # above the service's: 422
    work = Work(PLAN, req, await request.body(), time.monotonic() + seconds, seconds)
    fut = lanes.interactive.submit(work)
    gone = asyncio.ensure_future(request.receive())  # the body is read: the next is a disconnect
    try:
        await asyncio.wait((fut, gone), return_when=asyncio.FIRST_COMPLETED)
    finally:
        fut.cancel()  # if unanswered: the client hung up, or the server stops (this task cancelled)
        gone.cancel()
    if fut.cancelled():
        return Response(status_code=499)  # nobody to answer
    out: PlanOutcome = fut.result()  # LaneUnavailable: 503 (exoserve/api/app.py)
    request.app.state.metrics.count_plan(out.status, out.stiffness_model, "plan")
    return Response(out.body, media_type="application/json")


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
    """Everything heavy runs in a bulk process (:mod:`exoserve.api.bulk`): decoding and
    validating the body, planning slice by slice (a client that has gone away, or the time
    limit, stops the work; every point within its deadline) and writing the answer; the event
    loop only moves bytes. With every bulk process busy and as many requests waiting, a 503
    with Retry-After."""
    limit = lanes.settings.max_request_seconds
    t0 = time.monotonic()
    raw = await request.body()
    try:
        bulk = await lanes.bulk.acquire(limit - (time.monotonic() - t0))
    except PoolBusy:
        return error_body(
            503,
            "every trajectory process is busy and as many requests wait: this one would wait "
            f"past the time limit ({limit:g} s, EXOSERVE_MAX_REQUEST_SECONDS); retry "
            "after Retry-After seconds, or send fewer or shorter trajectories at once "
            "(EXOSERVE_BULK_PROCESSES sets how many plan at once)",
            headers={"Retry-After": str(max(1, math.ceil(limit)))},
        )
    try:
        progress = await bulk.call("start", (raw, limit - (time.monotonic() - t0)))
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
    finally:
        lanes.bulk.release(bulk)
    for status, n in statuses.items():
        request.app.state.metrics.count_plan(status, model, "trajectory", n)
    return Response(body, media_type="application/json")

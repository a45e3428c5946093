import asyncio
import time

from fastapi import APIRouter, Request
from starlette.responses import Response

from exoserve.api import on_time
from exoserve.api.bulk import BulkError, PoolBusy
from exoserve.api.deps import LanesDep
from exoserve.api.errors import error_body
from exoserve.api.lane_work import PLAN, PlanOutcome, Work
from exoserve.api.responses import ERRORS
from exoserve.api.schemas import PlanRequest, PlanResponse, TrajectoryResponse

router = APIRouter(tags=["planner"])


@router.post(
    "/v1/plan",
    response_model=PlanResponse,
    responses=ERRORS,
    summary="Pressures [kPa] giving a target natural stiffness at one point",
)
async def plan(req: PlanRequest, request: Request, lanes: LanesDep) -> Response:
    """Planned on the interactive lane within the plan's deadline (counted from here). A lane
    that has not answered by the deadline plus the margin (deadline_margin_ms) is cancelled and
    the service answers at once itself: status timed_out, within the valves' one-frame reach of
    the request's previous (the least-pressure plan that holds the torque command without it).
    A client that hangs up cancels its plan (skipped if it has not started, stopped at its next
    check if it has)."""
    # The lane writes the answer's JSON; a lane whose process stopped: 503 with Retry-After
    # (LaneUnavailable, exoserve/api/app.py). The docstring is the OpenAPI description.
    seconds = lanes.service.deadline_seconds(req.deadline_ms)  # above max_deadline_ms: 422
    until = time.monotonic() + seconds
    work = Work(PLAN, req, await request.body(), until, seconds)
    fut = lanes.interactive.submit(work)
    gone = asyncio.ensure_future(request.receive())  # the body is read: the next is a disconnect
    margin = lanes.settings.deadline_margin_ms * 1e-3
    spare = None
    try:
        answered = await on_time.wait_for_lane(fut, until, 0.0, gone)  # to the deadline
        if not answered and not gone.done():  # the worker's answer, ready before the margin ends
            spare = on_time.Spare(lambda: on_time.fallback(lanes.service, req, None, None))
            answered = await on_time.wait_for_lane(fut, until, margin, gone)
    finally:
        fut.cancel()  # if unanswered: late, the client hung up, or the server stops
        gone.cancel()
    if answered:
        out: PlanOutcome = fut.result()  # LaneUnavailable: 503 (exoserve/api/app.py)
    elif spare is None or gone.done():
        return Response(status_code=499)  # the client hung up: nobody to answer
    else:  # the lane is late: the answer that moves no bundle further than the valves in a frame
        out = spare.get()
    request.app.state.metrics.count_plan(out.status, out.stiffness_model, "plan")
    request.app.state.on_time.answered("plan", until, not answered)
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
    validating the body, planning slice by slice (a client that has gone away stops the work;
    every point within its deadline) and writing the answer; the event loop only moves bytes.
    The time limit counts from the request's arrival here: a trajectory still planning at it
    answers the points planned so far, truncated, with the index to resume from. With no
    trajectory process free and started, a 503 with Retry-After at once."""
    limit = lanes.settings.max_request_seconds
    until = time.monotonic() + limit
    try:
        bulk = lanes.bulk.take()
    except PoolBusy as busy:
        return error_body(
            503,
            "every trajectory process is busy (or starting): this trajectory was not started; "
            f"retry after {busy.retry_after} s (Retry-After), or send fewer trajectories at once "
            "(EXOSERVE_BULK_PROCESSES sets how many plan at once)",
            headers={"Retry-After": str(busy.retry_after)},
        )
    bulk.until = until
    try:
        raw = await request.body()
        progress = await bulk.call("start", (raw, until))
        while progress[0] == "planning":
            if await request.is_disconnected():
                await bulk.call("drop")
                return Response(status_code=499)  # nobody to answer: no more work
            progress = await bulk.call("slice")  # past the limit: the points so far, truncated
        _, body, statuses, model = progress
    except BulkError as exc:
        return error_body(exc.status, exc.detail, exc.errors)
    finally:
        lanes.bulk.release(bulk)
    for status, n in statuses.items():
        request.app.state.metrics.count_plan(status, model, "trajectory", n)
    return Response(body, media_type="application/json")

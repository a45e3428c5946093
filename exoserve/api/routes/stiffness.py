import time

from fastapi import APIRouter, Request
from starlette.responses import Response

from exoserve.api.deps import LanesDep
from exoserve.api.lane_work import STIFFNESS, Work
from exoserve.api.responses import ERRORS
from exoserve.api.schemas import StiffnessRequest, StiffnessResponse

router = APIRouter(tags=["model"])


@router.post(
    "/v1/stiffness",
    response_model=StiffnessResponse,
    responses=ERRORS,
    summary="Forward model at given pressures: torques, joint and Cartesian stiffness",
)
async def stiffness(req: StiffnessRequest, request: Request, lanes: LanesDep) -> Response:
    # On the interactive lane, which writes the JSON; a lane being replaced: 503 (app.py).
    seconds = lanes.service.deadline_seconds(None)  # no deadline inside: the stuck-lane watch's
    work = Work(STIFFNESS, req, await request.body(), time.monotonic() + seconds, seconds)
    return Response(await lanes.interactive.submit(work), media_type="application/json")

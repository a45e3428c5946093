import time

from fastapi import APIRouter, Request
from starlette.responses import Response

from exoserve.api.deps import LanesDep
from exoserve.api.lane_work import KINEMATICS, Work
from exoserve.api.responses import ERRORS
from exoserve.api.schemas import KinematicsRequest, KinematicsResponse

router = APIRouter(tags=["model"])


@router.post(
    "/v1/kinematics",
    response_model=KinematicsResponse,
    responses=ERRORS,
    summary="Hand position [m], Jacobian [m/rad] and gravity torques [N m] at q",
)
async def kinematics(req: KinematicsRequest, request: Request, lanes: LanesDep) -> Response:
    # On the interactive lane, which writes the JSON; a lane being replaced: 503 (app.py).
    seconds = lanes.service.deadline_seconds(None)  # no deadline inside: the stuck-lane watch's
    work = Work(KINEMATICS, req, await request.body(), time.monotonic() + seconds, seconds)
    return Response(await lanes.interactive.submit(work), media_type="application/json")

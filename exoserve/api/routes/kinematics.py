from fastapi import APIRouter

from exoserve.api.deps import LanesDep
from exoserve.api.responses import ERRORS, FastJSON
from exoserve.api.schemas import KinematicsRequest, KinematicsResponse

router = APIRouter(tags=["model"])


@router.post(
    "/v1/kinematics",
    response_model=KinematicsResponse,
    responses=ERRORS,
    summary="Hand position [m], Jacobian [m/rad] and gravity torques [N m] at q",
)
async def kinematics(req: KinematicsRequest, lanes: LanesDep) -> FastJSON:
    lane = lanes.interactive
    return FastJSON(await lane.run(lane.service.kinematics, req))

from fastapi import APIRouter

from exoserve.api.deps import LanesDep
from exoserve.api.responses import ERRORS, FastJSON
from exoserve.api.schemas import StiffnessRequest, StiffnessResponse

router = APIRouter(tags=["model"])


@router.post(
    "/v1/stiffness",
    response_model=StiffnessResponse,
    responses=ERRORS,
    summary="Forward model at given pressures: torques, joint and Cartesian stiffness",
)
async def stiffness(req: StiffnessRequest, lanes: LanesDep) -> FastJSON:
    lane = lanes.interactive
    return FastJSON(await lane.run(lane.service.stiffness, req))

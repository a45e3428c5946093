from fastapi import APIRouter

from exoserve.api.deps import ServiceDep
from exoserve.api.responses import ERRORS, FastJSON
from exoserve.api.schemas import ModelInfo

router = APIRouter(tags=["model"])


@router.get(
    "/v1/model",
    response_model=ModelInfo,
    responses={401: ERRORS[401]},
    summary="Arms, joints (limits and actuation ranges [rad]), actuator parameters",
)
async def model(service: ServiceDep) -> FastJSON:
    return FastJSON(service.model_info)

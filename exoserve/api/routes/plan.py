from fastapi import APIRouter

from exoserve.api.deps import ServiceDep
from exoserve.api.responses import ERRORS, FastJSON
from exoserve.api.schemas import PlanRequest, PlanResponse, TrajectoryRequest, TrajectoryResponse

router = APIRouter(tags=["planner"])


@router.post(
    "/v1/plan",
    response_model=PlanResponse,
    responses=ERRORS,
    summary="Pressures [kPa] giving a target natural stiffness at one point",
)
async def plan(req: PlanRequest, service: ServiceDep) -> FastJSON:
    return FastJSON(service.plan(req)[0])


@router.post(
    "/v1/plan/trajectory",
    response_model=TrajectoryResponse,
    responses=ERRORS,
    summary="One plan per point, in order (smooth: each relative to the one before)",
)
async def plan_trajectory(req: TrajectoryRequest, service: ServiceDep) -> FastJSON:
    return FastJSON(service.trajectory(req))

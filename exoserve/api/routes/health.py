from fastapi import APIRouter, Request

from exoserve.api.responses import FastJSON
from exoserve.api.schemas import Health

router = APIRouter(tags=["service"])


@router.get("/v1/health", response_model=Health, summary="Liveness: never needs the API key")
async def health(request: Request) -> FastJSON:
    return FastJSON(request.app.state.health)

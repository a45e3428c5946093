from fastapi import APIRouter

from exoserve.api.responses import FastJSON
from exoserve.api.schemas import Health

router = APIRouter(tags=["service"])


@router.get("/v1/health", response_model=Health, summary="Liveness: never needs the API key")
async def health() -> FastJSON:
    return FastJSON({"status": "ok"})

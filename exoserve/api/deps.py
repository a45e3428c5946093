"""Shared route dependencies: the service built at start-up, and the optional API key."""

from __future__ import annotations

import hmac
from typing import Annotated

from fastapi import Depends, HTTPException, Request, Security
from fastapi.security import APIKeyHeader

from exoserve.api.lanes import Lanes
from exoserve.api.service import Service

_api_key_header = APIKeyHeader(
    name="X-API-Key",
    auto_error=False,
    description="needed only when the service is configured with a key",
)


async def get_service(request: Request) -> Service:
    return request.app.state.service


async def get_lanes(request: Request) -> Lanes:
    return request.app.state.lanes


def key_matches(service: Service, given: str | None) -> bool:
    """Whether ``given`` is the configured key (always, with no key configured). Compared as
    UTF-8 bytes in constant time: any header value, ASCII or not, is just a wrong key."""
    expected = service.settings.api_key
    if expected is None:
        return True
    if given is None:
        return False
    return hmac.compare_digest(
        given.encode("utf-8", "surrogatepass"), expected.get_secret_value().encode("utf-8", "surrogatepass")
    )


async def require_api_key(
    service: Annotated[Service, Depends(get_service)],
    key: Annotated[str | None, Security(_api_key_header)] = None,
) -> None:
    if not key_matches(service, key):
        raise HTTPException(
            status_code=401,
            detail="missing or wrong X-API-Key header",
            headers={"WWW-Authenticate": "APIKey"},
        )


ServiceDep = Annotated[Service, Depends(get_service)]
LanesDep = Annotated[Lanes, Depends(get_lanes)]

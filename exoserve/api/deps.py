"""Shared route dependencies: the service built at start-up, the optional API key, and the
browser Origin check (HTTP routes that act: exoserve/api/middleware.py; the stream: its
handshake)."""

from __future__ import annotations

import hmac
from typing import Annotated
from urllib.parse import urlsplit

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


KEY_REFUSED = "missing or wrong X-API-Key header"  # the 401's detail on the keyed routes


async def require_api_key(
    service: Annotated[Service, Depends(get_service)],
    key: Annotated[str | None, Security(_api_key_header)] = None,
) -> None:
    if not key_matches(service, key):
        raise HTTPException(
            status_code=401,
            detail=KEY_REFUSED,
            headers={"WWW-Authenticate": "APIKey"},
        )


async def require_api_key_or_query(request: Request) -> None:
    """The key for an endpoint a browser page or a scraper opens (/docs, /openapi.json,
    /metrics, when settings.open_endpoints leaves them closed): X-API-Key or ``?api_key=``."""
    service: Service = request.app.state.service
    given = request.headers.get("x-api-key") or request.query_params.get("api_key")
    if not key_matches(service, given):
        raise HTTPException(
            status_code=401,
            detail="missing or wrong API key: send header X-API-Key or ?api_key= (this endpoint is "
            "not in the service's open_endpoints, EXOSERVE_OPEN_ENDPOINTS)",
            headers={"WWW-Authenticate": "APIKey"},
        )


_DEFAULT_PORTS = {"http": 80, "https": 443, "ws": 80, "wss": 443}


def _origin(text: str) -> tuple[str, str, int] | None:
    """(scheme, host, port) of an origin such as ``https://lab.example`` or
    ``http://127.0.0.1:8000``, case-folded, the port filled in from the scheme; None for the
    opaque origin ``null`` or anything that is not an origin."""
    try:
        url = urlsplit(text.strip())
        port = url.port
    except ValueError:
        return None
    scheme = url.scheme.lower()
    if scheme not in _DEFAULT_PORTS or not url.hostname:
        return None
    return scheme, url.hostname.lower(), port if port is not None else _DEFAULT_PORTS[scheme]


def _host(text: str, scheme: str) -> tuple[str, int] | None:
    """(host, port) of a ``Host`` header (``lab.example``, ``127.0.0.1:8000``, ``[::1]:8000``),
    the port from ``scheme`` when it carries none."""
    try:
        url = urlsplit("//" + text.strip())
        port = url.port
    except ValueError:
        return None
    if not url.hostname:
        return None
    return url.hostname.lower(), port if port is not None else _DEFAULT_PORTS[scheme]


def origin_allowed(origin: str, host: str | None, allowed: list[str]) -> bool:
    """Whether a browser page of ``origin`` may use the service: ``allowed`` (the CORS origins)
    holds ``*`` or that origin, or the origin is the service's own (its host and port are the
    request's ``Host``: Swagger UI at /docs, served by the service itself)."""
    if "*" in allowed or origin in allowed:
        return True
    parsed = _origin(origin)
    if parsed is None:
        return False
    if any(_origin(a) == parsed for a in allowed):
        return True
    scheme, name, port = parsed
    return host is not None and _host(host, scheme) == (name, port)


ServiceDep = Annotated[Service, Depends(get_service)]
LanesDep = Annotated[Lanes, Depends(get_lanes)]

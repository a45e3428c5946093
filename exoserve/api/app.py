"""The FastAPI application: heavy objects built once in the lifespan, routes only translate."""

from __future__ import annotations

import gc
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from typing import Any, Protocol

from fastapi import Depends, FastAPI, Request, Response
from fastapi.middleware.cors import CORSMiddleware

from exoserve import __version__
from exoserve.api import errors, realtime
from exoserve.api.deps import require_api_key, require_api_key_or_query
from exoserve.api.errors import error_body
from exoserve.api.lane_work import LaneUnavailable
from exoserve.api.lanes import LaneMetrics, Lanes
from exoserve.api.metrics import CONTENT_TYPE as METRICS_CONTENT_TYPE
from exoserve.api.metrics import Metrics
from exoserve.api.middleware import AccessLog, BodyLimit, Limits, OriginGuard, QuietEnds
from exoserve.api.on_time import OnTimeMetrics
from exoserve.api.routes import health, kinematics, model, plan, stiffness, stream
from exoserve.api.settings import ServiceSettings
from exoserve.model.config import load_config
from exoserve.model.joint import RANGE_TOLERANCE

DESCRIPTION = """Robot model and natural-stiffness planner of a pneumatic-muscle exoskeleton arm.

Units: SI; pressures in kPa; angles in radians. `frame`: `robot` (x forward, y left, z up) or
`unity` (x right, y up, z forward): every Cartesian input and output is in that frame.
Every 4xx answer is JSON with a `detail` saying what to fix. WebSocket stream:
`/v1/plan/stream` (one plan request per message, one answer per message)."""


class LiveTap(Protocol):
    """What the service feeds the last plan per arm to (the live viewer of ``exoserve serve
    --viewer``, :class:`exoserve.viewer.live.LiveViewer`, injected by the command line)."""

    def tap(self, arm: str, q: Any, target: Any, result: Any) -> None: ...

    def close(self) -> None: ...


def create_app(
    settings: ServiceSettings | None = None, live_viewer: Callable[[], LiveTap] | None = None
) -> FastAPI:
    """The application; the model and planners are built when it starts (lifespan).
    ``live_viewer``: builds the viewer that each plan is tapped to, started with the lanes
    (``settings.viewer`` needs it: the command line passes it)."""
    settings = settings or ServiceSettings()
    if settings.viewer and live_viewer is None:
        raise ValueError(
            "the live viewer (EXOSERVE_VIEWER) is started by `exoserve serve --viewer`, which "
            "passes it to create_app; an application built otherwise has none"
        )

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        if getattr(app.state, "lanes", None) is None:  # built once, even if restarted
            app.state.lanes = Lanes(settings, app.state.lane_metrics)
            try:  # serving once every lane has built its model and planned a point of each kind
                await app.state.lanes.start()
            except BaseException:
                app.state.lanes.close()
                app.state.lanes = None
                raise
            app.state.service = app.state.lanes.service  # settings, model info
            app.state.health = {
                "status": "ok",
                "version": __version__,
                "parameters_sha256": app.state.service.parameters_sha256,
            }
            app.state.viewer = None
            if live_viewer is not None:  # the browser viewer of the last plans, in its own process
                viewer = live_viewer()
                app.state.lanes.set_tap(viewer.tap)
                app.state.viewer = viewer
        # Everything built so far (Pinocchio, the planners, FastAPI's routes) lives as long as
        # the worker: out of the cyclic collector's sight, so that its full passes stay short
        # (one took 18 ms on the 80,000 objects of a service; frozen, well under 1 ms).
        gc.collect()
        gc.freeze()
        # The loop's thread under SCHED_RR where permitted (exoserve/api/realtime.py): the
        # answers by the deadline on a machine whose cores are all busy. Lanes keep the normal
        # policy (started before, and reset on fork for every later thread and process).
        app.state.realtime = realtime.start(
            settings.realtime_loop, settings.realtime_loop_cpu_share, app.state.metrics.report_realtime
        )
        try:
            yield
        finally:
            app.state.realtime.stop()
            if getattr(app.state, "viewer", None) is not None:
                app.state.viewer.close()
                app.state.viewer = None
            app.state.lanes.close()
            app.state.lanes = None

    # /docs from assets in a wheel (fastapi-offline's), not a CDN: it works offline
    keyed = settings.api_key is not None
    closed_docs = keyed and "docs" not in settings.open_endpoints
    app = FastAPI(
        title="exoserve",
        version=__version__,
        description=DESCRIPTION,
        lifespan=lifespan,
        docs_url=None,
        redoc_url=None,
        openapi_url=None if closed_docs else "/openapi.json",
    )
    _offline_docs(app, closed_docs)
    errors.install(app)
    app.include_router(health.router)
    # The key requirement (and its OpenAPI security scheme) exists only when a key is set.
    secured = [Depends(require_api_key)] if settings.api_key is not None else []
    for module in (model, kinematics, stiffness, plan):
        app.include_router(module.router, dependencies=secured)
    # (their paths: a body they cannot read is answered after the key, exoserve/api/errors.py)
    app.state.keyed_paths = frozenset(
        r.path for m in (model, kinematics, stiffness, plan) for r in m.router.routes if secured
    )
    app.include_router(stream.router)
    # Middleware, the last added outermost: AccessLog > QuietEnds > CORS > Limits > OriginGuard >
    # BodyLimit.
    # The limits, the Origin check and the body limit sit inside CORS, so that their 503, 403
    # and 413 carry the CORS headers a browser needs (exoserve/api/middleware.py).
    app.add_middleware(
        BodyLimit, max_body_bytes=settings.max_body_bytes, max_message_bytes=settings.max_message_bytes
    )
    app.add_middleware(OriginGuard, allowed=settings.cors_origins)
    app.add_middleware(Limits, max_requests=settings.max_connections, max_streams=settings.max_streams)
    if settings.cors_origins:
        app.add_middleware(
            CORSMiddleware,
            allow_origins=settings.cors_origins,
            allow_methods=["GET", "POST"],
            allow_headers=["*"],
        )
    metrics = Metrics()
    app.state.metrics = metrics
    app.state.lane_metrics = LaneMetrics(metrics.registry)  # cancelled plans, lane restarts
    app.state.on_time = OnTimeMetrics(metrics.registry)  # answers by the deadline
    app.add_exception_handler(LaneUnavailable, _lane_unavailable)

    closed_metrics = keyed and "metrics" not in settings.open_endpoints

    @app.get(
        "/metrics",
        include_in_schema=False,
        dependencies=[Depends(require_api_key_or_query)] if closed_metrics else [],
    )
    async def prometheus() -> Response:  # per worker; with a key, open unless open_endpoints says not
        return Response(metrics.exposition(), media_type=METRICS_CONTENT_TYPE)

    # a client gone mid-body, a request cut by the shutdown: 499 / 503 without a traceback
    app.add_middleware(QuietEnds)
    # request ids and latency metrics always, access lines if asked
    included = (health, model, kinematics, stiffness, plan)
    routes = [*app.routes, *(r for m in included for r in m.router.routes)]
    paths = frozenset(p for r in routes if isinstance(p := getattr(r, "path", None), str) and "{" not in p)
    app.add_middleware(AccessLog, log=settings.access_log, metrics=metrics, paths=paths)
    _customise_openapi(app, settings)
    return app


async def _lane_unavailable(_: Request, exc: Exception) -> Response:
    """A lane whose process stopped (its replacement is starting), or the service stopping:
    503 with Retry-After, never a hang or a 500."""
    assert isinstance(exc, LaneUnavailable)
    return error_body(503, str(exc), headers={"Retry-After": str(exc.retry_after)})


def _offline_docs(app: FastAPI, closed: bool) -> None:
    """Swagger UI at /docs, its JavaScript and CSS served from the files of the fastapi-offline
    wheel (a current Swagger UI, which reads OpenAPI 3.1). ``closed``: /docs and /openapi.json
    need the key (header or ``?api_key=``, which the page passes on to the schema's URL); the
    Swagger UI assets stay open (they are the wheel's files)."""
    from pathlib import Path
    from urllib.parse import urlencode

    import fastapi_offline
    from fastapi.openapi.docs import get_swagger_ui_html
    from fastapi.responses import JSONResponse
    from fastapi.staticfiles import StaticFiles

    assets = Path(fastapi_offline.__file__).parent / "static"
    app.mount("/docs/assets", StaticFiles(directory=str(assets)), name="docs-assets")

    guard = [Depends(require_api_key_or_query)] if closed else []

    if closed:

        @app.get("/openapi.json", include_in_schema=False, dependencies=guard)
        async def openapi_json() -> Response:
            return JSONResponse(app.openapi())

    @app.get("/docs", include_in_schema=False, dependencies=guard)
    async def docs(request: Request) -> Response:
        key = request.query_params.get("api_key") if closed else None
        return get_swagger_ui_html(
            openapi_url="/openapi.json" + ("" if key is None else "?" + urlencode({"api_key": key})),
            title="exoserve API",
            swagger_js_url="/docs/assets/swagger-ui-bundle.js",
            swagger_css_url="/docs/assets/swagger-ui.css",
            swagger_favicon_url="/docs/assets/favicon.png",
        )


def _ranges(settings: ServiceSettings):
    """Per-joint URDF limits and actuation ranges [rad], the supply range [kPa], input limits."""
    import math

    cfg = load_config(settings.config)
    limits = [[math.radians(v) for v in j.limits_deg] for j in cfg.joints]
    actuation = [list(j.actuation_range_rad) for j in cfg.joints]
    return limits, actuation, (cfg.pressure.min_kpa, cfg.pressure.max_kpa), cfg.limits


def _bound_items(prop: dict, bounds: list[list[float]], slack: float = 0.0) -> None:
    prop["prefixItems"] = [
        {"type": "number", "minimum": lo - slack, "maximum": hi + slack} for lo, hi in bounds
    ]


def _customise_openapi(app: FastAPI, settings: ServiceSettings) -> None:
    """Add to the generated OpenAPI what pydantic cannot know: each joint's valid range and
    the supply pressure range (from the parameter file), and the WebSocket stream's messages
    (OpenAPI has no WebSockets) with an ``x-websocket`` note."""
    from fastapi.openapi.utils import get_openapi
    from pydantic.json_schema import models_json_schema

    from exoserve.api.schemas import StreamAnswer, StreamError, StreamRequest, TrajectoryRequest

    limits, actuation, (p_min, p_max), inputs = _ranges(settings)

    def openapi() -> dict:
        if app.openapi_schema:
            return app.openapi_schema
        schema = get_openapi(
            title=app.title, version=app.version, description=app.description, routes=app.routes
        )
        # The trajectory route validates its body on the bulk lane (not as a FastAPI body
        # parameter), so its schema is added here like the stream's messages.
        _, defs = models_json_schema(
            [
                (m, "validation" if m in (StreamRequest, TrajectoryRequest) else "serialization")
                for m in (StreamRequest, StreamAnswer, StreamError, TrajectoryRequest)
            ],
            ref_template="#/components/schemas/{model}",
        )
        components = schema.setdefault("components", {}).setdefault("schemas", {})
        for name, body in defs.get("$defs", {}).items():
            components.setdefault(name, body)
        # Angles within RANGE_TOLERANCE of a bound are accepted (degree round trips).
        _bound_items(components["KinematicsRequest"]["properties"]["q"], limits, RANGE_TOLERANCE)
        for name in ("StiffnessRequest", "PlanRequest", "StreamRequest"):
            _bound_items(components[name]["properties"]["q"], actuation, RANGE_TOLERANCE)
        for name, field in (
            ("RenderFrame", "posture"),
            ("TrajectoryPoint", "q"),
            ("TrajectoryRequest", "posture"),
        ):
            for option in components[name]["properties"][field].get("anyOf", []):
                if option.get("type") == "array":  # optional angles (a posture reference, mode guide's q)
                    _bound_items(option, actuation, RANGE_TOLERANCE)
        pressure = [[p_min, p_max]] * len(actuation)
        for name, field in (
            ("StiffnessRequest", "pressure_a"),
            ("StiffnessRequest", "pressure_b"),
            ("Previous", "pressure_a"),
        ):
            _bound_items(components[name]["properties"][field], pressure)
        for option in components["Previous"]["properties"]["pressure_b"].get("anyOf", []):
            if option.get("type") == "array":
                _bound_items(option, pressure)
        force = [[-inputs.max_hand_force, inputs.max_hand_force]] * 3
        for name in ("PlanRequest", "StreamRequest", "TrajectoryPoint"):
            for option in components[name]["properties"]["hand_force"].get("anyOf", []):
                if option.get("type") == "array":
                    _bound_items(option, force)
        k_range = {"minimum": inputs.min_target_stiffness, "maximum": inputs.max_target_stiffness}
        components["DirectionTarget"]["properties"]["stiffness"].update(k_range)
        components["BandTarget"]["properties"]["stiffness"].update(k_range)
        components["MinStiffnessTarget"]["properties"]["stiffness"]["items"].update(k_range)
        schema["x-websocket"] = {
            "/v1/plan/stream": {
                "description": "one StreamRequest per text message; one StreamAnswer or "
                "StreamError per answer; the connection stays open after an error. A message "
                "with render plans in the arm's rendering session (needs t): the answer's "
                "pressures are then the valves' command and its render the plan it leads to",
                "request": {"$ref": "#/components/schemas/StreamRequest"},
                "answer": {"$ref": "#/components/schemas/StreamAnswer"},
                "error": {"$ref": "#/components/schemas/StreamError"},
            }
        }
        app.openapi_schema = schema
        return schema

    app.openapi = openapi  # type: ignore[method-assign]

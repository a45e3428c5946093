"""WebSocket stream for per-frame use: one plan request per message, one answer per message.

``/v1/plan/stream``: send a JSON :class:`~exoserve.api.schemas.StreamRequest` (a plan request
with an optional ``id``); receive a :class:`~exoserve.api.schemas.StreamAnswer` (the plan
answer with that ``id``) or a :class:`~exoserve.api.schemas.StreamError` (``{"id",
"status_code", "error": {"detail", "errors"}}``); the connection stays open after an error.
With objective ``smooth`` and no ``previous``, each answer is planned relative to the previous
answer on the same connection and arm; with either objective, an answer cut at its deadline
(``timed_out``) moves no bundle further from that previous answer than the valves go in one
frame (the message's ``t`` gives the time, else one frame at ``[controller] frame_rate``), and
so does the answer the worker gives itself when the lane has not answered by the deadline plus
``deadline_margin_ms`` (:mod:`exoserve.api.on_time`). The API key, when configured, goes in the
``X-API-Key`` header or the ``api_key`` query parameter (browsers cannot set WebSocket headers;
the log redacts it). Close codes: 4403 for an ``Origin`` header that is neither among the CORS
origins (``EXOSERVE_CORS_ORIGINS``) nor the service's own address (clients that send no Origin
are not checked), 4401 for a missing or wrong key, 1009 for a message above
``EXOSERVE_MAX_MESSAGE_BYTES``, 1013 when ``EXOSERVE_MAX_STREAMS`` streams are open
(exoserve/api/middleware.py), 1012 when the server stops.

A message with ``render`` plans in the arm's *rendering session* (opt-in; without it a message
plans as above): the connection keeps, per arm, the state of
:class:`exoserve.planning.render.Renderer` (the simulation's ``render`` controller) and the
answer's pressures are the valves' command that leads to the plan (docs/api.md).
"""

from __future__ import annotations

import asyncio
import json
import logging
import time

import numpy as np
from fastapi import APIRouter, WebSocket, WebSocketDisconnect
from pydantic import ValidationError

from exoserve.api import on_time
from exoserve.api.deps import key_matches, origin_allowed
from exoserve.api.errors import validation_errors
from exoserve.api.lane_work import PLAN, LaneUnavailable, PlanOutcome, Work
from exoserve.api.lanes import Lanes
from exoserve.api.responses import dumps
from exoserve.api.schemas import StreamRequest, message_id
from exoserve.api.service import RENDER_NEEDS_T, Service
from exoserve.errors import InputError
from exoserve.planning.render import SessionState, copy_state

router = APIRouter(tags=["planner"])
logger = logging.getLogger("exoserve.stream")


def _error(msg_id, status: int, detail: str, errors=None) -> str:
    body = {"id": msg_id, "status_code": status, "error": {"detail": detail, "errors": errors}}
    return dumps(body).decode()


@router.websocket("/v1/plan/stream")
async def plan_stream(ws: WebSocket) -> None:
    lanes: Lanes = ws.app.state.lanes
    service: Service = lanes.service  # its settings
    key = ws.headers.get("x-api-key") or ws.query_params.get("api_key")
    origin = ws.headers.get("origin")
    allowed = service.settings.cors_origins
    # Accept first, then close with the documented code (a close before accepting is an HTTP
    # 403 that a client cannot tell apart from any other refusal). The Origin first: a page of
    # another site learns nothing about the key.
    await ws.accept()
    if origin is not None and not origin_allowed(origin, ws.headers.get("host"), allowed):
        await ws.close(code=4403, reason="origin not allowed (EXOSERVE_CORS_ORIGINS, --cors-origins)")
        return
    if not key_matches(service, key):
        await ws.close(code=4401, reason="missing or wrong API key")
        return
    last: dict[str, tuple[list[float], list[float]]] = {}
    clock: dict[str, float] = {}  # per arm: the t of the message that gave the last answer [s]
    sessions: dict[str, SessionState] = {}  # per arm: its rendering session's state
    metrics = ws.app.state.metrics
    on_time_metrics = ws.app.state.on_time
    # The next message (or the disconnect) is read while a frame plans, so that a stream that
    # closes cancels the plan in progress; a message that arrives meanwhile waits its turn.
    incoming = asyncio.ensure_future(ws.receive())
    try:
        while True:
            message = await incoming
            if message["type"] == "websocket.disconnect":
                return
            incoming = asyncio.ensure_future(ws.receive())
            text = message.get("text")
            if text is None:  # a binary frame: answer, keep the connection
                await ws.send_text(_error(None, 422, "send each plan request as a text frame of JSON"))
                continue
            t0 = time.perf_counter()
            arrived = time.monotonic()  # the message's deadline counts from here
            answer, out = await _answer(
                lanes, text, (last, clock, sessions), incoming, arrived, on_time_metrics
            )
            if answer is None:  # the stream closed while its frame planned: the plan is cancelled
                return
            await ws.send_text(answer)
            metrics.stream.labels("error" if out is None else "plan").observe(time.perf_counter() - t0)
            if out is not None:
                metrics.count_plan(out.status, out.stiffness_model, "stream")
    except WebSocketDisconnect:
        return
    finally:
        incoming.cancel()


async def _answer(
    lanes: Lanes,
    text: str,
    kept: tuple[dict[str, tuple[list[float], list[float]]], dict[str, float], dict[str, SessionState]],
    incoming: asyncio.Future,
    arrived: float,
    metrics: on_time.OnTimeMetrics | None = None,
) -> tuple[str | None, PlanOutcome | None]:
    """One message's answer (a plan, or an error and None); never raises, so the stream stays
    open. Planned on the least busy stream lane, within the message's deadline (counted from
    its arrival, ``arrived`` [s, ``time.monotonic``]). A lane that has not answered by the
    deadline plus ``deadline_margin_ms`` is cancelled and the answer is the worker's own
    (:mod:`exoserve.api.on_time`): ``timed_out``, within the valves' one-frame reach of the
    stream's last answer on the arm (of the message's ``previous`` where it has one). (None,
    None) when the stream closed meanwhile (``incoming`` is the disconnect): the plan was
    cancelled. A message with ``t`` after one with ``t`` on the same arm is planned within the
    valves' reach from that one's answer (``rate_limited``). ``kept``: the connection's last
    answers, their t and the rendering sessions' states, per arm. A message with ``render``
    plans in the arm's rendering session (:meth:`~exoserve.api.service.Service.render`): its
    state goes to the lane with the message and comes back with the answer; a late answer
    (the worker's own) is recorded in it as the valves' command."""
    last, clock, sessions = kept
    msg_id = None
    try:
        req = StreamRequest.model_validate_json(text)
        msg_id = req.id
        seconds = lanes.service.deadline_seconds(req.deadline_ms)
        # the last answer on the arm: smooth's reference, and for every objective the command
        # that an answer cut at its deadline stays within one frame of the valves of
        previous = last.get(req.arm)
        since = None
        rendering = req.render is not None
        if rendering and req.t is None:
            raise InputError(RENDER_NEEDS_T)
        restart = rendering and req.render is not None and req.render.restart
        if req.t is not None and req.arm in clock and req.arm in last and not restart:
            dt = req.t - clock[req.arm]
            if not dt > 0.0:
                raise InputError(
                    f"t: {req.t:g} s is not after the previous message's t on the {req.arm} arm "
                    f"({clock[req.arm]:g} s): t must increase from one message to the next"
                )
            since = None if rendering else (*last[req.arm], dt)  # a session leads within reach
        session = sessions.get(req.arm) if rendering else None
        until = arrived + seconds
        margin = lanes.settings.deadline_margin_ms * 1e-3
        work = Work(PLAN, req, text.encode(), until, seconds, True, msg_id, previous, since, session)
        fut = lanes.stream_lane().submit(work)
        spare = None
        known = last.get(req.arm)
        try:
            for wait in (0.0, margin):  # to the deadline; then, the worker's answer ready, the margin
                if wait:
                    spare = on_time.Spare(
                        lambda: on_time.fallback(lanes.service, req, known, since, msg_id, True)
                    )
                while not await on_time.wait_for_lane(fut, until, wait, incoming):
                    if not incoming.done():
                        break  # past this wait
                    if _closed(incoming):
                        fut.cancel()
                        return None, None
                    # the next message waits for this answer (by the deadline, as any)
                    if not await on_time.wait_for_lane(fut, until, wait):
                        break
                if fut.done():
                    break
        finally:
            fut.cancel()  # if unanswered: late, or this task cancelled (the server stops)
        late = not fut.done() or fut.cancelled()
        if late:
            assert spare is not None
            out = spare.get()
        else:
            out = fut.result()
        if rendering:
            _keep_session(lanes.service, req, sessions, out, late)
        last[req.arm] = (out.pressure_a, out.pressure_b)
        if req.t is None:
            clock.pop(req.arm, None)  # the next message's t has nothing to count from
        else:
            clock[req.arm] = req.t
        if metrics is not None:
            metrics.answered("stream", until, late)
        return out.body.decode(), out
    except ValidationError as exc:
        detail, items = validation_errors(exc.errors(include_url=False, include_input=False))
        return _error(_peek_id(text), 422, detail, items), None
    except InputError as exc:
        return _error(msg_id, 422, str(exc)), None
    except LaneUnavailable as exc:
        return _error(msg_id, 503, str(exc)), None
    except (RecursionError, ValueError) as exc:  # e.g. JSON nested too deep for the parser
        return _error(
            None, 422, f"the message is not a plan request ({type(exc).__name__}); send one JSON object"
        ), None
    except Exception:  # a bug: logged, answered, and the stream goes on
        logger.exception("stream message failed")
        return _error(msg_id, 500, "internal error (logged); the stream stays open"), None


def _keep_session(
    service: Service, req: StreamRequest, sessions: dict[str, SessionState], out: PlanOutcome, late: bool
) -> None:
    """The arm's session after a rendering message: the lane's, or for the worker's own (late)
    answer the last one with that answer recorded as the valves' command (no session yet: none)."""
    if not late:
        if out.session is not None:
            sessions[req.arm] = out.session
        return
    state = sessions.get(req.arm)
    if state is None or (req.render is not None and req.render.restart):
        return
    state = copy_state(state)
    command = np.concatenate([out.pressure_a, out.pressure_b])
    service.renderer(req.arm).commanded(state, command, float(req.t or 0.0), np.array(req.q))
    sessions[req.arm] = state


def _closed(incoming: asyncio.Future) -> bool:
    """Whether the message read meanwhile is the stream's end (or reading it failed)."""
    if incoming.cancelled() or incoming.exception() is not None:
        return True
    return incoming.result()["type"] == "websocket.disconnect"


def _peek_id(text: str):
    """The id of a message that failed validation, if it can be read at all."""
    try:
        value = json.loads(text).get("id")
    except (ValueError, AttributeError, RecursionError):  # not JSON, not an object, too deep
        return None
    try:  # only an id the answer can carry, else none
        return message_id(value)
    except ValueError:
        return None

"""What a lane does with one request, the same on a lane thread and in a lane process.

A lane (:mod:`exoserve.api.lanes`) is handed a :class:`Work`: the operation, the request (the
validated model on a thread; its JSON on the way to a process, which validates it again, a few
microseconds off the event loop), and for a plan its deadline as an absolute
``time.monotonic`` time. :func:`execute` runs it on the lane's own
:class:`~exoserve.api.service.Service` and returns the answer as JSON bytes, so that the event
loop only moves bytes:

* ``plan`` (a single HTTP plan or a stream message): a :class:`PlanOutcome`;
* ``kinematics``, ``stiffness``: the answer's JSON bytes.

Input errors are raised as :class:`~exoserve.errors.InputError` (422), as the service raises
them.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from pydantic import BaseModel, ValidationError

from exoserve.api import schemas
from exoserve.api.encoding import dumps
from exoserve.api.service import Service
from exoserve.api.validation import validation_errors
from exoserve.deadline import Deadline
from exoserve.errors import InputError
from exoserve.planning.planner import Previous
from exoserve.planning.render import SessionState

PLAN = "plan"
KINEMATICS = "kinematics"
STIFFNESS = "stiffness"
OPS = (PLAN, KINEMATICS, STIFFNESS)

_MODELS: dict[tuple[str, bool], type[BaseModel]] = {
    (PLAN, False): schemas.PlanRequest,
    (PLAN, True): schemas.StreamRequest,
    (KINEMATICS, False): schemas.KinematicsRequest,
    (STIFFNESS, False): schemas.StiffnessRequest,
}

# The answer's ``id`` of a stream message (absent from an HTTP plan's answer).
NO_ID = object()


@dataclass(slots=True)
class Work:
    """One request for a lane.

    Attributes:
        op: ``plan``, ``kinematics`` or ``stiffness``.
        req: the validated request (a lane thread uses it as it is), or None.
        raw: the request's JSON (what a lane process is sent), or None.
        until: the plan's deadline [s, ``time.monotonic``], counted from the request's arrival.
        seconds: the deadline's length as asked for [s] (``timed_out`` answers report it).
        stream: a stream message (its answer carries ``id``).
        msg_id: the stream message's id.
        previous: on a stream, the last answer's (pressure_a, pressure_b) [kPa] on the arm
            (``smooth``'s reference; for either objective, a cut answer stays within one
            frame of the valves of it).
        since: a stream message with ``t``: the last answer's (pressure_a, pressure_b) [kPa]
            and the time from its ``t`` to this one's [s] (the valves' reach).
        session: a rendering-session message: the arm's
            :class:`~exoserve.planning.render.SessionState` before it (None: it opens the
            session). The lane keeps no session: the state travels with each message and its
            successor comes back in :attr:`PlanOutcome.session`.
    """

    op: str
    req: BaseModel | None
    raw: bytes | None
    until: float
    seconds: float
    stream: bool = False
    msg_id: Any = None
    previous: tuple[list[float], list[float]] | None = None
    since: tuple[list[float], list[float], float] | None = None
    session: SessionState | None = None

    def message(self, want_tap: bool) -> tuple:
        """What is sent to a lane process (picklable, without the model): the arguments of
        :func:`execute` after the service, the deadline as (until, seconds)."""
        return (
            self.op,
            self.raw,
            self.until,
            self.seconds,
            self.stream,
            self.msg_id,
            self.previous,
            want_tap,
            self.since,
            self.session,
        )

    def deadline(self) -> Deadline:
        return Deadline.until(self.until, self.seconds)


class LaneUnavailable(Exception):
    """The lane's process stopped (it crashed or was killed, or the service is stopping): the
    request is answered 503 with ``Retry-After`` (a new process is started in its place)."""

    def __init__(self, lane: str, retry_after: int, stopping: bool = False) -> None:
        self.lane, self.retry_after, self.stopping = lane, retry_after, stopping
        if stopping:
            detail = "the service is stopping: send the request again"
        else:
            detail = (
                f"the planning process of the {lane} lane stopped and is being replaced: "
                f"retry after {retry_after} s"
            )
        super().__init__(detail)


class PlanOutcome(NamedTuple):
    """A plan's answer: the JSON body, what the metrics and the stream keep (status, model,
    pressures [kPa]: a rendering session's command), and for the live viewer (arm, q, target,
    PlanResult) when asked."""

    body: bytes
    status: str
    stiffness_model: str
    pressure_a: list[float]
    pressure_b: list[float]
    tap: tuple | None = None
    session: SessionState | None = None  # a rendering-session message's state after it


class _Catch:
    """The service's tap: keeps the last plan's (arm, q, target, result) for the viewer."""

    __slots__ = ("last",)

    def __init__(self) -> None:
        self.last: tuple | None = None

    def __call__(self, *args: Any) -> None:
        self.last = args


def _validate(model: type[BaseModel], raw: bytes) -> BaseModel:
    """``raw`` as ``model``, as FastAPI read it on the event loop (UTF-8 JSON, or the UTF-16/32
    that ``json.loads`` also reads); the loop has already checked it, so an error is unexpected
    and answered 422 like any input error."""
    try:
        return model.model_validate_json(raw)
    except ValidationError as exc:
        try:
            return model.model_validate(json.loads(raw))
        except (ValueError, ValidationError):
            detail, _ = validation_errors(exc.errors(include_url=False, include_input=False))
            raise InputError(detail) from None


def execute(
    service: Service,
    op: str,
    req: BaseModel | None,
    raw: bytes | None,
    deadline: Deadline,
    stream: bool = False,
    msg_id: Any = None,
    previous: tuple | None = None,
    want_tap: bool = False,
    since: tuple | None = None,
    session: SessionState | None = None,
) -> PlanOutcome | bytes:
    """Run one request on ``service`` (see the module's docstring); a plan within
    ``deadline``, which the lane keeps so that it can cancel it (the client went away)."""
    if req is None:
        if raw is None:
            raise ValueError("a lane's work needs the request or its JSON")
        req = _validate(_MODELS[op, stream], raw)
    if op == KINEMATICS:
        return dumps(service.kinematics(req))  # type: ignore[arg-type]
    if op == STIFFNESS:
        return dumps(service.stiffness(req))  # type: ignore[arg-type]
    if op != PLAN:
        raise ValueError(f"unknown lane operation {op!r}")
    prev = None
    if previous is not None:
        a, b = previous
        prev = Previous(np.asarray(a, dtype=float), None if b is None else np.asarray(b, dtype=float))
    reach = None
    if since is not None:
        a, b, dt = since
        reach = (Previous(np.asarray(a, dtype=float), np.asarray(b, dtype=float)), float(dt))
    catch = _Catch() if want_tap else None
    service.tap = catch
    state = None
    if stream and getattr(req, "render", None) is not None:  # the arm's rendering session
        answer, res, state = service.render(req, session, deadline)  # type: ignore[arg-type]
    else:
        answer, res = service.plan(req, prev, deadline, reach)  # type: ignore[arg-type]
    if stream:
        answer["id"] = msg_id
    return PlanOutcome(
        dumps(answer),
        res.status,
        res.stiffness_model,
        np.asarray(answer["pressure_a"], dtype=float).tolist(),
        np.asarray(answer["pressure_b"], dtype=float).tolist(),
        None if catch is None else catch.last,
        state,
    )


def warm_up(service: Service) -> None:
    """Plan one point of each kind on each arm, so that what a first plan loads or builds
    lazily is done before the lane serves (the first real plans then meet their deadlines)."""
    q = [0.7, 0.26, 0.78, 0.17]
    targets: list[dict] = [
        {"kind": "band", "anchor": [0.35, -0.25, -0.75], "stiffness": 100.0},
        {"kind": "direction", "direction": [1.0, 0.0, 0.0], "stiffness": 150.0, "along": "motion"},
        {"kind": "matrix", "stiffness": [[150.0, 0, 0], [0, 200.0, 0], [0, 0, 250.0]]},
        {"kind": "min_stiffness", "directions": [[1, 0, 0], [0, 1, 0]], "stiffness": [80.0, 80.0]},
    ]
    wearer = service.exo.config.wearer
    for name in [] if wearer is None else list(wearer.profiles)[: service.settings.max_wearer_models]:
        service.with_wearer(name)  # the parameter file's wearers: built before the first plan
    for arm in service.planners:
        for target in targets:
            for objective in ("min_pressure", "smooth"):
                if objective == "smooth" and target.get("along") == "motion":
                    continue
                body = {"arm": arm, "q": q, "target": target, "objective": objective}
                try:
                    service.plan(schemas.PlanRequest.model_validate(body), None, Deadline(1.0))
                except InputError:  # a parameter file where this pose is out of range
                    pass
        service.kinematics(schemas.KinematicsRequest.model_validate({"arm": arm, "q": q}))

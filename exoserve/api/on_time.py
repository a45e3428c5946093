"""Answers by the deadline, however busy the machine: the worker answers when a lane is late.

A plan's deadline (``deadline_ms``, default ``plan_deadline_ms``) counts from the request's
arrival in the worker, and its lane stops planning just before it. On a machine whose cores are
all busy, though, the lane process may not get the CPU to finish, or its answer may wait to be
read: the deadline then bounded the plan's CPU time, not what the client waited. So the worker
waits for a lane's answer only until the deadline plus ``deadline_margin_ms`` (a setting, a few
ms). Past it, it answers at once itself, on the event loop and without a solver
(:meth:`~exoserve.api.service.Service.plan_fallback`, a fraction of a millisecond): status
``timed_out``, no bundle further from the known command (the request's ``previous``, the stream's
last answer on the arm, with ``t`` the valves' reach since the last message) than the valves go
in one frame, or the least-pressure plan that holds the torque command where none is known. The
lane's work is cancelled (skipped if it has not started, stopped at its next deadline check).

The metrics count those answers (``exoserve_plan_fallbacks_total{route}``) and how each plan's
answer stood against its deadline (``exoserve_plan_answer_lateness_seconds{route}``: when the
answer was handed to the connection, minus the deadline; negative before it), and the latest of
them (``exoserve_plan_answer_lateness_max_seconds{route}``).
"""

from __future__ import annotations

import asyncio
import math
import time
from typing import Any

import numpy as np
from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram

from exoserve.api import schemas
from exoserve.api.encoding import dumps
from exoserve.api.lane_work import PlanOutcome
from exoserve.api.service import Service
from exoserve.planning.planner import Previous

# Bounds [s] of the lateness histogram: fine around the deadline (the margin is a few ms).
LATENESS_BUCKETS = (
    -0.05,
    -0.02,
    -0.01,
    -0.005,
    -0.002,
    -0.001,
    0.0,
    0.0005,
    0.001,
    0.0015,
    0.002,
    0.0025,
    0.003,
    0.004,
    0.005,
    0.0075,
    0.01,
    0.02,
    0.05,
    0.1,
    0.5,
    1.0,
    float("inf"),
)


class OnTimeMetrics:
    """The instruments of answers by the deadline (made once per application)."""

    def __init__(self, registry: CollectorRegistry) -> None:
        self.fallbacks = Counter(
            "exoserve_plan_fallbacks",
            "single plans and stream frames whose lane had not answered by the deadline plus "
            "deadline_margin_ms: answered by the worker (timed_out, one frame of the valves from "
            "the known command) and the lane's work cancelled",
            ("route",),
            registry=registry,
        )
        self.lateness = Histogram(
            "exoserve_plan_answer_lateness_seconds",
            "when a plan's answer was handed to the connection minus its deadline [s] (negative: "
            "before it), by route and by who answered (lane, or worker: the lane was late)",
            ("route", "by"),
            buckets=LATENESS_BUCKETS,
            registry=registry,
        )
        self.latest = Gauge(
            "exoserve_plan_answer_lateness_max_seconds",
            "the latest a plan's answer was handed to the connection past its deadline since the "
            "worker started [s] (negative: every answer came before it)",
            ("route",),
            registry=registry,
        )
        self._latest: dict[str, float] = {}

    def answered(self, route: str, until: float, fallback: bool) -> None:
        """A plan of ``route`` (``plan``, ``stream``) answered now; its deadline ``until`` [s,
        ``time.monotonic``]."""
        late = time.monotonic() - until
        self.lateness.labels(route, "worker" if fallback else "lane").observe(late)
        if late > self._latest.get(route, -math.inf):
            self._latest[route] = late
            self.latest.labels(route).set(late)
        if fallback:
            self.fallbacks.labels(route).inc()


async def wait_for_lane(fut: asyncio.Future, until: float, margin: float, *others: asyncio.Future) -> bool:
    """Wait for the lane's answer ``fut`` until ``until`` + ``margin`` [s, ``time.monotonic``],
    or until one of ``others`` (a disconnect) is done. True when ``fut`` is done."""
    if not fut.done():
        left = until + margin - time.monotonic()
        if left > 0.0:
            await asyncio.wait((fut, *others), timeout=left, return_when=asyncio.FIRST_COMPLETED)
    return fut.done()


class Spare:
    """The worker's answer, computed ahead: at the deadline, when the lane has not answered yet,
    so that at the deadline plus the margin it is sent at once (its CPU time, a fraction of a
    millisecond on a quiet core, several on a busy one, is spent while the lane still may
    answer). An error it raised is raised where it is used."""

    __slots__ = ("error", "outcome")

    def __init__(self, make: Any) -> None:
        self.outcome: PlanOutcome | None = None
        self.error: BaseException | None = None
        try:
            self.outcome = make()
        except Exception as exc:  # (the request's own error: the lane would raise it too)
            self.error = exc

    def get(self) -> PlanOutcome:
        if self.error is not None:
            raise self.error
        assert self.outcome is not None
        return self.outcome


def fallback(
    service: Service,
    req: schemas.PlanRequest,
    previous: tuple[Any, Any] | None,
    since: tuple[Any, Any, float] | None,
    msg_id: Any = None,
    stream: bool = False,
) -> PlanOutcome:
    """The worker's own answer to a plan whose lane missed its deadline (the only call of
    :meth:`~exoserve.api.service.Service.plan_fallback`): ``previous``, the stream's last
    answer on the arm (pressure_a, pressure_b) [kPa] or None; ``since``, the last answer's
    (pressure_a, pressure_b) [kPa] and the time from its ``t`` to this message's [s] or None.

    Raises:
        InputError: as the lane would have (the request is checked again)."""
    prev = None if previous is None else _previous(previous[0], previous[1])
    reach = None if since is None else (_previous(since[0], since[1]), float(since[2]))
    answer, res = service.plan_fallback(req, prev, reach)
    if stream:
        answer["id"] = msg_id
    return PlanOutcome(
        dumps(answer), res.status, res.stiffness_model, res.pressure_a.tolist(), res.pressure_b.tolist()
    )


def _previous(a: Any, b: Any) -> Previous:
    return Previous(np.asarray(a, dtype=float), None if b is None else np.asarray(b, dtype=float))

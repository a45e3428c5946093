"""CPU work off the event loop: lanes per worker process.

Planning is CPU work (microseconds for one band point, up to one plan deadline for the worst
point) and the Pinocchio ``Data`` inside a model is not thread-safe. Each worker process
therefore has lanes, each with its own :class:`~exoserve.api.service.Service` (its own model
and planners):

* ``interactive``: single HTTP plans, kinematics and stiffness;
* ``streams``: ``stream_lanes`` lanes for the WebSocket stream's frames, each frame on the
  lane with the least work queued, so that a frame never waits behind an HTTP plan, and
  behind another client's slow frame only when every stream lane is busy (for at most one
  plan deadline each);
* ``bulk``: whole trajectories, in processes of their own (:mod:`exoserve.api.bulk`), run in
  slices so that the work stops when the client goes away.

With ``lanes = "processes"`` (the default, ``EXOSERVE_LANES``) the interactive and stream
lanes are processes too (:mod:`exoserve.api.lane_process`): no planning shares the event
loop's interpreter lock, so ``/v1/health`` and the stream answer within milliseconds however
heavy the plans on the other lanes are (docs/performance.md). With ``"threads"`` they are
threads of the worker, as before: less memory (no fork server, no ~10 MB of its own per lane
process), but a heavy plan holds the interpreter lock the loop needs (tens to hundreds of
milliseconds at the 99th percentile, placed by the OS on two cores).

Every plan has a deadline (:mod:`exoserve.deadline`) started when its request arrived, so a
plan that waited in a lane's queue answers at once (``timed_out``) rather than late, and one
whose caller has gone (an HTTP client that hung up, a stream that closed) is cancelled: skipped
if it is still queued, stopped at its next deadline check if it runs. Both are counted
(``exoserve_plans_cancelled_total``).
"""

from __future__ import annotations

import asyncio
import functools
import queue
import sys
import threading
from collections.abc import Callable
from typing import Any

from prometheus_client import CollectorRegistry, Counter, Gauge

from exoserve.api import fork_server
from exoserve.api.bulk import BulkPool
from exoserve.api.lane_process import ForkServerWatch, ProcessLane, release_fork_server, use_fork_server
from exoserve.api.lane_work import LaneUnavailable, PlanOutcome, Work, execute
from exoserve.api.service import Service
from exoserve.api.settings import ServiceSettings

# Seconds between the interpreter's thread switches (Python's default is 5 ms): with lanes as
# threads, a bound on how long the event loop waits for the GIL while a lane computes.
SWITCH_INTERVAL = 0.001
# How much lower a lane process's CPU priority is than the worker's (Unix nice increments; the
# bulk processes' is 10). The stream lanes plan per-frame haptics at the worker's priority; the
# interactive lane (single HTTP plans, the heaviest of them tens of ms) is 5 lower, so that on a
# shared core the event loop (health, metrics, every answer) and the stream's frames come first:
# beside the worst plan on one core, health p99 5.0 -> 3.7 ms and the stream's 6.6 -> 4.4 ms,
# with the same single plans per second (docs/performance.md). Where other work fills every
# core, single plans then get less of it (more of the heaviest answer timed_out). All lanes also
# yield the core at their deadline checks (exoserve.deadline.share_the_core).
INTERACTIVE_NICENESS = 5
STREAM_NICENESS = 0


class LaneMetrics:
    """The lanes' instruments, in the application's registry (made once per application)."""

    def __init__(self, registry: CollectorRegistry) -> None:
        self.cancelled = Counter(
            "exoserve_plans_cancelled",
            "single plans and stream frames whose caller had gone (client hung up, stream "
            "closed): skipped in a lane's queue (queued) or stopped at the next deadline "
            "check (running)",
            ("where",),
            registry=registry,
        )
        self.restarts = Counter(
            "exoserve_lane_restarts",
            "lane processes that stopped (crashed, killed, stuck) and were replaced",
            ("lane",),
            registry=registry,
        )
        self.pending = Gauge(
            "exoserve_lane_pending",
            "requests handed to a lane and not answered yet",
            ("lane",),
            registry=registry,
        )

    def count_cancelled(self, where: str) -> None:
        self.cancelled.labels(where).inc()

    def count_restart(self, lane: str) -> None:
        self.restarts.labels(lane).inc()


class ThreadLane:
    """One thread and the service it alone uses (``lanes = "threads"``).

    The loop hands work over through a C-implemented queue and the thread answers each item
    with one ``call_soon_threadsafe``: less work per hand-over than ``run_in_executor`` (no
    ``concurrent.futures`` future, condition variable or wrapper callbacks), worth about 12 %
    more single plans per second (docs/performance.md). An item whose caller has gone (its
    future cancelled) is skipped; a plan in progress whose caller goes is stopped at its next
    deadline check.
    """

    kind = "thread"
    retry_after = 1

    def __init__(
        self, name: str, service: Service, on_cancelled: Callable[[str], None] | None = None
    ) -> None:
        self.name = name
        self.service = service
        self.on_cancelled = on_cancelled
        self.tap: Callable | None = None
        self.pending = 0  # items handed over and not answered yet (counted on the loop)
        self.ready = True
        self.closing = False
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._lock = threading.Lock()
        self._running: tuple[asyncio.Future, Any] | None = None  # (future, its Deadline)
        self._thread = threading.Thread(target=self._work, name=f"exoserve-{name}", daemon=True)
        self._thread.start()

    async def start(self) -> None:
        """Nothing to wait for (the service was built with the lane)."""

    def submit(self, work: Work) -> asyncio.Future:
        """``work`` on this lane's thread: the future of its answer (cancel it when the caller
        has gone)."""
        loop = asyncio.get_running_loop()
        fut: asyncio.Future = loop.create_future()
        self.pending += 1
        fut.add_done_callback(self._done)
        self._queue.put((loop, fut, work))
        return fut

    def _done(self, fut: asyncio.Future) -> None:
        self.pending -= 1
        if fut.cancelled():
            with self._lock:
                running = self._running
                if running is not None and running[0] is fut:
                    running[1].cancel()  # the plan stops at its next deadline check
                    self._running = None
                    if self.on_cancelled is not None:
                        self.on_cancelled("running")

    def _work(self) -> None:
        get = self._queue.get
        while True:
            item = get()
            if item is None:
                return
            loop, fut, work = item
            deadline = work.deadline()
            with self._lock:
                skip = fut.cancelled()
                if not skip:
                    self._running = (fut, deadline)
            if skip:
                if self.on_cancelled is not None:
                    self.on_cancelled("queued")
                continue
            try:
                result = execute(
                    self.service,
                    work.op,
                    work.req,
                    work.raw,
                    deadline,
                    work.stream,
                    work.msg_id,
                    work.previous,
                    self.tap is not None,
                    work.since,
                    work.session,
                )
                error = None
            except BaseException as exc:  # handed to the awaiting route, which answers it
                result, error = None, exc
            with self._lock:
                self._running = None
            try:
                loop.call_soon_threadsafe(self._resolve, fut, result, error)
            except RuntimeError:  # the loop has closed: nobody waits any more
                return

    def _resolve(self, fut: asyncio.Future, result: Any, error: BaseException | None) -> None:
        if fut.done():  # cancelled meanwhile
            return
        if error is not None:
            fut.set_exception(error)
            return
        fut.set_result(result)
        if self.tap is not None and isinstance(result, PlanOutcome) and result.tap is not None:
            self.tap(*result.tap)

    def terminate(self) -> None:
        self.ready, self.closing = False, True
        self._queue.put(None)

    def close(self) -> None:
        self.terminate()


class Lanes:
    """The interactive lane, the stream lanes and the bulk processes of one worker process.

    ``service`` is the worker's own (settings, limits, model information, deadline checks);
    with lanes as processes it never plans."""

    def __init__(self, settings: ServiceSettings, metrics: LaneMetrics | None = None) -> None:
        sys.setswitchinterval(SWITCH_INTERVAL)
        self.settings = settings
        if settings.lanes == "processes":  # its preload builds the lanes' service meanwhile
            fork_server.start(settings)
        self.service = Service(settings)
        self.metrics = metrics
        cancelled = metrics.count_cancelled if metrics is not None else None
        names = ["interactive", *(f"stream-{i}" for i in range(settings.stream_lanes))]
        lanes: list[ProcessLane | ThreadLane]
        if settings.lanes == "processes":
            restart = metrics.count_restart if metrics is not None else None
            use_fork_server()
            lanes = [
                ProcessLane(
                    n,
                    settings,
                    INTERACTIVE_NICENESS if n == "interactive" else STREAM_NICENESS,
                    cancelled,
                    restart,
                )
                for n in names
            ]
        else:
            lanes = [ThreadLane(n, Service(settings), cancelled) for n in names]
        self.interactive = lanes[0]
        self.streams = lanes[1:]
        if metrics is not None:
            for lane in lanes:
                metrics.pending.labels(lane.name).set_function(functools.partial(_pending, lane))
        self.bulk = BulkPool(settings)
        self._released = False
        self.fork_watch: ForkServerWatch | None = None
        if settings.lanes == "processes":  # a fork server that dies is replaced at once
            replaced = None if metrics is None else functools.partial(metrics.count_restart, "fork-server")
            self.fork_watch = ForkServerWatch(settings, replaced)

    @property
    def all(self) -> list[ProcessLane | ThreadLane]:
        return [self.interactive, *self.streams]

    async def start(self) -> None:
        """Start every lane; return once each has built its model and warmed up (a process
        lane plans a point of every kind first, so that the first real plans meet their
        deadlines) and the first trajectory process has built its own (a trajectory that
        finds no started process is refused at once)."""
        await asyncio.gather(*(lane.start() for lane in self.all), self.bulk.start())
        if self.fork_watch is not None:
            self.fork_watch.watch(asyncio.get_running_loop())

    def stream_lane(self) -> ProcessLane | ThreadLane:
        """The serving stream lane with the least work queued (an idle one where there is one).

        Raises:
            LaneUnavailable: every stream lane's process is being replaced."""
        ready = [lane for lane in self.streams if lane.ready]
        if not ready:
            lane = self.streams[0]
            raise LaneUnavailable("stream", lane.retry_after, lane.closing)
        return min(ready, key=_pending)

    def set_tap(self, tap: Callable | None) -> None:
        """Call ``tap(arm, q, target, result)`` after every single plan (the live viewer)."""
        for lane in self.all:
            lane.tap = tap

    def close(self) -> None:
        if self.fork_watch is not None:  # stopping it is no death to make up for
            self.fork_watch.close()
        for lane in self.all:  # all at once, then wait: shutdown within about a second
            lane.terminate()
        if self.settings.lanes == "processes" and not self._released:
            self._released = True
            release_fork_server()
        self.bulk.close()
        for lane in self.all:
            lane.close()


def _pending(lane: ProcessLane | ThreadLane) -> float:
    return lane.pending

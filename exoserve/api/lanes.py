"""CPU work off the event loop: single-thread lanes per worker process.

Planning is CPU work (microseconds for one band point, up to one plan deadline for the worst
point) and the Pinocchio ``Data`` inside a model is not thread-safe. Each worker process
therefore has lanes, each with its own :class:`~exoserve.api.service.Service` (its own model
and planners):

* ``interactive``: single HTTP plans, kinematics and stiffness;
* ``streams``: ``stream_lanes`` lanes for the WebSocket stream's frames, each frame on the
  lane with the least work queued, so that a frame never waits behind an HTTP plan, and
  behind another client's slow frame only when every stream lane is busy (for at most one
  plan deadline each);
* ``bulk``: whole trajectories, in processes of their own (:mod:`exoserve.api.bulk`: no GIL
  shared with the loop), run in slices so that the work stops when the client goes away.

Every plan has a deadline (:mod:`exoserve.deadline`) started when its request arrived, so a
plan that waited in a lane's queue answers at once (``timed_out``) rather than late, and one
whose client hung up is cancelled. The event loop only parses, validates and answers, so
``/v1/health`` and ``/v1/model`` answer within milliseconds while a lane computes. Python's GIL
is shared: the switch interval is set to 1 ms so the loop's thread gets the interpreter at
least that often while a lane computes (every native call a plan makes is bounded: see
:mod:`exoserve.qp`).
"""

from __future__ import annotations

import asyncio
import queue
import sys
import threading
from collections.abc import Callable
from typing import Any, TypeVar

from exoserve.api.bulk import BulkPool
from exoserve.api.service import Service
from exoserve.api.settings import ServiceSettings

_T = TypeVar("_T")

# Seconds between the interpreter's thread switches while a lane computes (Python's default is
# 5 ms): a bound on how long the event loop waits for the GIL.
SWITCH_INTERVAL = 0.001


class Lane:
    """One thread and the service it alone uses.

    The loop hands work over through a C-implemented queue and the thread answers each item
    with one ``call_soon_threadsafe``: less work per hand-over than ``run_in_executor`` (no
    ``concurrent.futures`` future, condition variable or wrapper callbacks), worth about 12 %
    more single plans per second (docs/performance.md). An item whose caller has gone (its
    future cancelled) is skipped.
    """

    def __init__(self, name: str, service: Service) -> None:
        self.name = name
        self.service = service
        self.pending = 0  # items handed over and not answered yet (counted on the loop)
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._work, name=f"exoserve-{name}", daemon=True)
        self._thread.start()

    def submit(self, fn: Callable[..., _T], *args: Any) -> asyncio.Future[_T]:
        """``fn(*args)`` on this lane's thread: the future of its result (cancel it to skip the
        work if it has not started)."""
        loop = asyncio.get_running_loop()
        fut: asyncio.Future[_T] = loop.create_future()
        self.pending += 1
        fut.add_done_callback(self._done)
        self._queue.put((loop, fut, fn, args))
        return fut

    def _done(self, _: asyncio.Future) -> None:
        self.pending -= 1

    async def run(self, fn: Callable[..., _T], *args: Any) -> _T:
        """``fn(*args)`` on this lane's thread; the caller awaits without blocking the loop."""
        return await self.submit(fn, *args)

    def _work(self) -> None:
        get = self._queue.get
        while True:
            item = get()
            if item is None:
                return
            loop, fut, fn, args = item
            if fut.cancelled():
                continue
            try:
                result, error = fn(*args), None
            except BaseException as exc:  # handed to the awaiting route, which answers it
                result, error = None, exc
            try:
                loop.call_soon_threadsafe(_resolve, fut, result, error)
            except RuntimeError:  # the loop has closed: nobody waits any more
                return

    def close(self) -> None:
        self._queue.put(None)


def _resolve(fut: asyncio.Future, result: Any, error: BaseException | None) -> None:
    if fut.done():  # cancelled meanwhile
        return
    if error is not None:
        fut.set_exception(error)
    else:
        fut.set_result(result)


class Lanes:
    """The interactive lane, the stream lanes (threads) and the bulk processes of one worker
    process."""

    def __init__(self, settings: ServiceSettings) -> None:
        sys.setswitchinterval(SWITCH_INTERVAL)
        self.settings = settings
        self.interactive = Lane("interactive", Service(settings))
        self.streams = [Lane(f"stream-{i}", Service(settings)) for i in range(settings.stream_lanes)]
        self.bulk = BulkPool(settings)

    def stream_lane(self) -> Lane:
        """The stream lane with the least work queued (an idle one where there is one)."""
        return min(self.streams, key=_pending)

    def set_tap(self, tap: Callable | None) -> None:
        """Call ``tap(arm, q, target, result)`` after every single plan (the live viewer)."""
        for lane in (self.interactive, *self.streams):
            lane.service.tap = tap

    def close(self) -> None:
        self.interactive.close()
        for lane in self.streams:
            lane.close()
        self.bulk.close()


def _pending(lane: Lane) -> int:
    return lane.pending

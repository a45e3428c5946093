"""CPU work off the event loop: two single-thread lanes per worker process.

Planning is CPU work (microseconds for one band point, up to seconds for a long ``smooth``
trajectory) and the Pinocchio ``Data`` inside a model is not thread-safe. Each worker process
therefore has two lanes, each with its own :class:`~exoserve.api.service.Service` (its own model and
planners):

* ``interactive``: single plans, the WebSocket stream, kinematics and stiffness — what a game
  engine asks per frame;
* ``bulk``: whole trajectories, in a process of its own (:mod:`exoserve.api.bulk`: no GIL
  shared with the loop), run in slices so that the work stops when the client goes away.

The event loop only parses, validates and answers, so ``/v1/health`` and ``/v1/model`` answer
within milliseconds while a lane computes; a long trajectory does not queue a frame's plan
behind it. Python's GIL is shared: the switch interval is set to 1 ms so the loop's thread gets
the interpreter at least that often while a lane computes.
"""

from __future__ import annotations

import asyncio
import queue
import sys
import threading
from collections.abc import Callable
from typing import Any, TypeVar

from exoserve.api.bulk import BulkProcess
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
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._work, name=f"exoserve-{name}", daemon=True)
        self._thread.start()

    async def run(self, fn: Callable[..., _T], *args: Any) -> _T:
        """``fn(*args)`` on this lane's thread; the caller awaits without blocking the loop."""
        loop = asyncio.get_running_loop()
        fut: asyncio.Future[_T] = loop.create_future()
        self._queue.put((loop, fut, fn, args))
        return await fut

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
    """The interactive lane (a thread) and the bulk process of one worker process."""

    def __init__(self, settings: ServiceSettings) -> None:
        sys.setswitchinterval(SWITCH_INTERVAL)
        self.settings = settings
        self.interactive = Lane("interactive", Service(settings))
        self.bulk = BulkProcess(settings)

    def close(self) -> None:
        self.interactive.close()
        self.bulk.close()

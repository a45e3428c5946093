"""Whole trajectories in processes of their own, so that they share no GIL with the event loop.

A thread that plans holds Python's interpreter lock most of the time; the event loop and the
interactive lane then wait for it at every hand-over (tens of milliseconds at the 99th
percentile). Each bulk process has its own interpreter and its own
:class:`~exoserve.api.service.Service`; the server talks to it over a pipe, one job at a time.
:class:`BulkPool` holds up to ``bulk_processes`` of them (started as they are first needed) and
hands a request the first free one; a request that would wait past the time limit is refused
at once (:class:`PoolBusy`: 503 with Retry-After). The operations:

* ``start((raw body, seconds left))``: decode, validate, check the budget, prepare, plan the
  first slice (every point within its deadline, the job within the seconds left: past them,
  a 422 saying how far it got);
* ``slice()``: plan the next slice (about 25 ms of work; the route checks for a disconnected
  client and the time limit between slices);
* both answer ``("planning", points done, points)``, or, once every point is planned,
  ``("done", the JSON answer as bytes, statuses, stiffness model)``: a trajectory of one slice
  (1000 ``min_pressure`` band points) takes one round trip;
* ``drop()``: forget the job (the client went away).

Every message carries a sequence number, so an answer to a call whose request was cancelled is
recognised and dropped. Errors come back as (status, detail, errors) and are answered like any
other error. At shutdown the process is terminated: a long job never delays a SIGTERM.
"""

from __future__ import annotations

import asyncio
import logging
import multiprocessing
import os
import threading
from multiprocessing.connection import Connection
from typing import Any

from pydantic import ValidationError

from exoserve.api.settings import ServiceSettings

logger = logging.getLogger("exoserve.bulk")


# How much lower the bulk process's CPU priority is (Unix nice increment).
BULK_NICENESS = 10


class BulkError(Exception):
    """An error answer from the bulk process: HTTP status, detail, validation items."""

    def __init__(self, status: int, detail: str, errors: list | None = None) -> None:
        super().__init__(detail)
        self.status, self.detail, self.errors = status, detail, errors


def _serve(conn: Connection, settings: ServiceSettings) -> None:
    """The bulk process's loop (runs in the child)."""
    # Below the server's priority: where the interactive lane and the bulk process share a
    # core, the scheduler serves the interactive one first (health, plans, the stream). First
    # of all: the imports and the model below take about a second of CPU, which the workers
    # starting beside it (each spawns its bulk process as it starts) need more.
    try:
        os.nice(BULK_NICENESS)
    except OSError:  # not permitted here: the same priority, as before
        pass
    from exoserve.api.encoding import dumps
    from exoserve.api.lane_process import name_process
    from exoserve.api.schemas import TrajectoryRequest
    from exoserve.api.service import Service
    from exoserve.api.validation import validation_errors
    from exoserve.errors import InputError

    name_process("bulk")  # exo-bulk in ps; killed by the kernel if the worker dies (Linux)
    service = Service(settings)
    job = None
    points: list[dict] = []
    conn.send((0, "ok", "ready"))
    while True:
        try:
            seq, op, arg = conn.recv()
        except (EOFError, OSError):
            return
        try:
            if op in ("start", "slice"):
                if op == "start":
                    raw, seconds = arg
                    job = service.trajectory_job(TrajectoryRequest.model_validate_json(raw), seconds)
                    points = []
                assert job is not None
                points.extend(job.plan_next())
                result: Any = ("planning", job.done, len(job.points))
                if job.done == len(job.points):  # the answer, and the statuses for the metrics
                    result = ("done", dumps({"points": points}), dict(job.statuses), job.req.stiffness_model)
                    job, points = None, []
            elif op == "drop":
                job, points = None, []
                result = None
            else:
                raise ValueError(f"unknown operation {op!r}")
            conn.send((seq, "ok", result))
        except ValidationError as exc:
            detail, items = validation_errors(exc.errors(include_url=False, include_input=False))
            conn.send((seq, "error", (422, detail, items)))
        except InputError as exc:
            job, points = None, []
            conn.send((seq, "error", (422, str(exc), None)))
        except Exception:
            logging.getLogger("exoserve.bulk").exception("bulk job failed")
            job, points = None, []
            conn.send((seq, "error", (500, "internal error (logged) in a trajectory plan", None)))


class BulkProcess:
    """The server's side: starts the process, runs one job at a time, terminates it."""

    def __init__(self, settings: ServiceSettings) -> None:
        ctx = multiprocessing.get_context("spawn")  # a fresh interpreter: no inherited threads
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_serve, args=(child, settings), name="exoserve-bulk", daemon=True)
        self._proc.start()
        child.close()
        self._seq = 0
        self._pending: dict[int, asyncio.Future] = {}
        self._loop: asyncio.AbstractEventLoop | None = None
        self._reader: threading.Thread | None = None

    @property
    def alive(self) -> bool:
        """Whether the process still runs (a crashed one is replaced by the pool)."""
        return self._proc.is_alive()

    def _read_forever(self) -> None:
        """The one reader of the pipe: each answer resolves the future of its sequence number
        (an answer nobody waits for any more, its request cancelled, is dropped)."""
        assert self._loop is not None
        try:
            while True:
                try:
                    seq, kind, value = self._conn.recv()
                except (EOFError, OSError):
                    break
                self._loop.call_soon_threadsafe(self._resolve, seq, kind, value)
            self._loop.call_soon_threadsafe(self._fail_all)
        except RuntimeError:  # the loop has closed (the server stopped): nobody waits any more
            pass

    def _resolve(self, seq: int, kind: str, value: Any) -> None:
        fut = self._pending.pop(seq, None)
        if fut is None or fut.done():
            return
        if kind == "error":
            fut.set_exception(BulkError(*value))
        else:
            fut.set_result(value)

    def _fail_all(self) -> None:
        for fut in self._pending.values():
            if not fut.done():
                fut.set_exception(BulkError(503, "the trajectory process stopped; retry"))
        self._pending.clear()

    async def call(self, op: str, arg: Any = None) -> Any:
        """One operation on the bulk process (its caller holds it for a whole job: see
        :meth:`BulkPool.acquire`)."""
        loop = asyncio.get_running_loop()
        if self._reader is None:
            self._loop = loop
            ready = loop.create_future()
            self._pending[0] = ready  # the child's "ready" (it builds the model first)
            self._reader = threading.Thread(target=self._read_forever, name="exoserve-bulk-pipe", daemon=True)
            self._reader.start()
            await ready
        self._seq += 1
        fut = loop.create_future()
        self._pending[self._seq] = fut
        self._conn.send((self._seq, op, arg))
        return await fut

    def terminate(self) -> None:
        """Ask the process to stop (SIGTERM); :meth:`close` waits for it."""
        self._proc.terminate()

    def close(self) -> None:
        self._proc.terminate()
        self._proc.join(timeout=0.5)
        if self._proc.is_alive():  # a long native call ignores SIGTERM's handler: kill it
            self._proc.kill()
            self._proc.join(timeout=0.5)
        self._conn.close()


class PoolBusy(Exception):
    """Every bulk process is busy and as many requests already wait: one more would wait past
    the time limit."""


class BulkPool:
    """Up to ``settings.bulk_processes`` bulk processes, the first started at once, the others
    when every started one is busy. :meth:`acquire` gives a free one; a request waits only
    while fewer requests wait than there are processes (each running job ends within its time
    limit plus one plan deadline, so a waiting request gets one within about that long), and
    never longer than the limit."""

    def __init__(self, settings: ServiceSettings) -> None:
        self.settings = settings
        self.size = settings.bulk_processes
        self.processes = [BulkProcess(settings)]
        self._free: asyncio.Queue[BulkProcess] | None = None
        self._waiting = 0

    def _queue(self) -> asyncio.Queue[BulkProcess]:
        if self._free is None:  # made on the event loop, at the first request
            self._free = asyncio.Queue()
            for proc in self.processes:
                self._free.put_nowait(proc)
        return self._free

    async def acquire(self, timeout: float) -> BulkProcess:
        """A free process (release it after the job).

        Raises:
            PoolBusy: one more waiting request would wait past ``timeout`` [s]."""
        free = self._queue()
        if not free.empty():
            return free.get_nowait()
        if len(self.processes) < self.size:
            proc = BulkProcess(self.settings)
            self.processes.append(proc)
            return proc
        if self._waiting >= len(self.processes) or timeout <= 0.0:
            raise PoolBusy
        self._waiting += 1
        try:
            return await asyncio.wait_for(free.get(), timeout)
        except TimeoutError:
            raise PoolBusy from None
        finally:
            self._waiting -= 1

    def release(self, proc: BulkProcess) -> None:
        if not proc.alive:  # it crashed (its requests got a 503): a new one in its place
            proc.close()
            self.processes.remove(proc)
            proc = BulkProcess(self.settings)
            self.processes.append(proc)
        self._queue().put_nowait(proc)

    def close(self) -> None:
        for proc in self.processes:  # all at once, then wait: shutdown within about a second
            proc.terminate()
        for proc in self.processes:
            proc.close()

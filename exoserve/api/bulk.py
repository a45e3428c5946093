"""Whole trajectories in processes of their own, so that they share no GIL with the event loop.

A thread that plans holds Python's interpreter lock most of the time; the event loop and the
interactive lane then wait for it at every hand-over (tens of milliseconds at the 99th
percentile). Each bulk process has its own interpreter and its own
:class:`~exoserve.api.service.Service`; the server talks to it over a pipe, one job at a time.
:class:`BulkPool` holds up to ``bulk_processes`` of them: the first started with the worker, each
next one as soon as every started one is taken, so that a spare is usually ready. A request is
handed a free, started process at once, or refused at once (:class:`PoolBusy`: 503 with
Retry-After): a request never waits for a process, nor for a process's start (its imports and
model take a second or more of CPU, far more on a busy machine). The operations:

* ``start((raw body, until))``: decode, validate, check the budget, prepare, plan the first
  slice; ``until`` is the end of the request's time limit [s, ``time.monotonic``], counted from
  its arrival in the worker (every point within its deadline, the job within the limit);
* ``slice()``: plan the next slice (the route checks for a disconnected client between
  slices);
* both answer ``("planning", points done, points)``, or, once every point is planned or the
  time limit has passed, ``("done", the JSON answer as bytes, statuses, stiffness model)``: a
  trajectory stopped at its limit answers the points of the slices it finished, ``truncated``
  with ``resume_from`` (:class:`~exoserve.api.service.TrajectoryJob`); a trajectory of one slice
  (1000 ``min_pressure`` band points) takes one round trip;
* ``drop()``: forget the job (the client went away).

Every message carries a sequence number, so an answer to a call whose request was cancelled is
recognised and dropped. Errors come back as (status, detail, errors) and are answered like any
other error. At shutdown the process is terminated: a long job never delays a SIGTERM.
"""

from __future__ import annotations

import asyncio
import logging
import math
import multiprocessing
import os
import signal
import threading
import time
from collections.abc import Callable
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
    # Ctrl-C reaches the whole process group: the worker stops this process (terminate, or
    # the closed pipe); here it printed a KeyboardInterrupt traceback
    signal.signal(signal.SIGINT, signal.SIG_IGN)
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
                    raw, until = arg
                    req = TrajectoryRequest.model_validate_json(raw)
                    job = service.trajectory_job(req, until - time.monotonic())
                    points = []
                assert job is not None
                points.extend(job.plan_next())
                result: Any = ("planning", job.done, len(job.points))
                if job.finished:  # the answer, and the statuses for the metrics
                    result = ("done", dumps(job.answer(points)), dict(job.statuses), job.req.stiffness_model)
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
    """The server's side: starts the process, runs one job at a time, terminates it.

    ``on_ready(proc)`` is called on the event loop once the process has built its service,
    ``on_exit(proc)`` once its pipe has closed (it exited: crashed, killed, terminated)."""

    def __init__(
        self,
        settings: ServiceSettings,
        on_ready: Callable[[BulkProcess], None] | None = None,
        on_exit: Callable[[BulkProcess], None] | None = None,
    ) -> None:
        ctx = multiprocessing.get_context("spawn")  # a fresh interpreter: no inherited threads
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_serve, args=(child, settings), name="exoserve-bulk", daemon=True)
        self.started_at = time.monotonic()
        self._proc.start()
        child.close()
        self.ready = False  # its service is built: it plans at once
        self.exited = False  # its pipe closed
        self.until: float | None = None  # the running job's time limit [s, time.monotonic]
        self.on_ready, self.on_exit = on_ready, on_exit
        self._seq = 0
        self._pending: dict[int, asyncio.Future] = {}
        self._loop: asyncio.AbstractEventLoop | None = None
        self._reader: threading.Thread | None = None

    @property
    def alive(self) -> bool:
        """Whether the process still runs (a crashed one is replaced by the pool)."""
        return not self.exited and self._proc.is_alive()

    def listen(self, loop: asyncio.AbstractEventLoop) -> None:
        """Start reading its pipe (answers are resolved on ``loop``)."""
        if self._reader is None:
            self._loop = loop
            self._reader = threading.Thread(target=self._read_forever, name="exoserve-bulk-pipe", daemon=True)
            self._reader.start()

    async def wait_ready(self) -> None:
        """Return once the process has built its service (or raise if it exited first)."""
        if self.ready:
            return
        loop = asyncio.get_running_loop()
        self.listen(loop)
        fut = self._pending.get(0)
        if fut is None:
            fut = self._pending[0] = loop.create_future()
        await asyncio.shield(fut)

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
        if seq == 0:  # "ready": its service is built
            self.ready = True
            if self.on_ready is not None:
                self.on_ready(self)
        fut = self._pending.pop(seq, None)
        if fut is None or fut.done():
            return
        if kind == "error":
            fut.set_exception(BulkError(*value))
        else:
            fut.set_result(value)

    def _fail_all(self) -> None:
        self.ready, self.exited = False, True
        for seq, fut in self._pending.items():
            if not fut.done():
                if seq == 0:
                    fut.set_exception(RuntimeError("a trajectory process exited while starting"))
                    fut.exception()  # retrieved: whoever waits gets it
                else:
                    fut.set_exception(BulkError(503, "the trajectory process stopped; retry"))
        self._pending.clear()
        if self.on_exit is not None:
            self.on_exit(self)

    async def call(self, op: str, arg: Any = None) -> Any:
        """One operation on the bulk process (its caller holds it for a whole job: see
        :meth:`BulkPool.take`)."""
        loop = asyncio.get_running_loop()
        self.listen(loop)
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
    """No trajectory process is free and started: the request is refused at once.

    Attributes:
        retry_after: seconds after which one should be [s, whole, at least 1]: the soonest
            of a starting process's expected start and a running job's time limit."""

    def __init__(self, retry_after: int) -> None:
        super().__init__("every trajectory process is busy or starting")
        self.retry_after = retry_after


class BulkPool:
    """Up to ``settings.bulk_processes`` bulk processes: the first started at once, each next
    one as soon as every started one is taken (so that a spare is usually ready), a crashed one
    replaced. :meth:`take` gives a free, started process at once or raises :class:`PoolBusy`
    (no request waits for a process)."""

    # How long a process's start is expected to take [s] before the first has started (the
    # Retry-After of a request that finds only starting processes; then the measured start).
    START_GUESS_S = 2.0

    def __init__(self, settings: ServiceSettings) -> None:
        self.settings = settings
        self.size = settings.bulk_processes
        self.processes: list[BulkProcess] = []
        self._free: list[BulkProcess] = []  # started, idle
        self._loop: asyncio.AbstractEventLoop | None = None
        self._closed = False
        self.start_seconds = self.START_GUESS_S  # how long the last start took [s]
        self._spawn()

    def _spawn(self) -> BulkProcess:
        proc = BulkProcess(self.settings, self._ready, self._exited)
        self.processes.append(proc)
        if self._loop is not None:
            proc.listen(self._loop)
        return proc

    async def start(self) -> None:
        """Listen to the processes; return once the first has built its service."""
        self._loop = asyncio.get_running_loop()
        for proc in self.processes:
            proc.listen(self._loop)
        await self.processes[0].wait_ready()

    def _ready(self, proc: BulkProcess) -> None:
        self.start_seconds = time.monotonic() - proc.started_at
        if proc in self.processes and not self._closed:
            self._free.append(proc)

    def _exited(self, proc: BulkProcess) -> None:
        """A process's pipe closed: one that was idle is replaced now (a busy one when its job
        is released)."""
        if self._closed or proc not in self.processes:
            return
        if proc in self._free:
            self._free.remove(proc)
            self._replace(proc)

    def _replace(self, proc: BulkProcess) -> None:
        logger.warning("a trajectory process exited (code %s): starting a new one", proc._proc.exitcode)
        proc.close()
        self.processes.remove(proc)
        self._spawn()

    def take(self) -> BulkProcess:
        """A free, started process (give it back with :meth:`release` after the job).

        Raises:
            PoolBusy: none is free and started now (with the seconds to retry after)."""
        if self._loop is None:
            self._loop = asyncio.get_running_loop()
            for p in self.processes:
                p.listen(self._loop)
        while self._free:
            proc = self._free.pop()
            if proc.alive:
                if not self._free and len(self.processes) < self.size:
                    self._spawn()  # every started one is taken: a spare for the next request
                return proc
            self._replace(proc)
        if len(self.processes) < self.size:
            self._spawn()
        raise PoolBusy(self._retry_after())

    def _retry_after(self) -> int:
        now = time.monotonic()
        soonest = math.inf
        for proc in self.processes:
            if not proc.ready:  # starting: about as long as the last start took
                soonest = min(soonest, proc.started_at + self.start_seconds - now)
            elif proc.until is not None:  # planning: it ends by its time limit
                soonest = min(soonest, proc.until - now)
        if not math.isfinite(soonest):
            soonest = self.start_seconds
        return max(1, math.ceil(soonest))

    def release(self, proc: BulkProcess) -> None:
        proc.until = None
        if self._closed or proc not in self.processes:
            return
        if not proc.alive:  # it crashed (its requests got a 503): a new one in its place
            self._replace(proc)
            return
        self._free.append(proc)

    def close(self) -> None:
        self._closed = True
        for proc in self.processes:  # all at once, then wait: shutdown within about a second
            proc.terminate()
        for proc in self.processes:
            proc.close()

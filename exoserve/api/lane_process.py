"""A lane in a process of its own: single plans and stream frames share no interpreter lock with
the event loop.

A planning thread holds Python's interpreter lock most of the time (Python and NumPy calls too
short to release it), so while it planned the event loop waited for the lock at every turn:
``/v1/health`` and stream round trips of ~150 ms at the 99th percentile while the worst valid
plan ran back to back (docs/performance.md). A :class:`ProcessLane` plans in a child process
(forked from a fork server: a fresh interpreter) that builds its
:class:`~exoserve.api.service.Service` once, plans a point of every kind
(:func:`~exoserve.api.lane_work.warm_up`) and then serves requests over Unix socket pairs:

* the server's side is an asyncio protocol on the event loop (no thread of its own): a request
  is one write, an answer one read, each a length-prefixed pickle;
* the child's main thread reads the requests and plans them in order (no hand-over between
  threads on the way); a second socket carries cancellations, which a listener thread acts on
  at once: a request not read yet is skipped, the plan in progress is stopped at its next
  deadline check (its :class:`~exoserve.deadline.Deadline` is cancelled);
* each request carries its deadline as an absolute ``time.monotonic`` time (one clock for the
  machine's processes on Linux), so time queued counts, as on a thread;
* the answer is JSON bytes written in the child (:mod:`exoserve.api.lane_work`): the loop
  only moves bytes;
* the child yields its core at each deadline check, at most every 0.5 ms, to a process woken
  meanwhile (:func:`exoserve.deadline.share_the_core`): where it shares a core with the event
  loop or a client, they wait for the planner's next check rather than for the end of its
  time slice.

A child that dies (crash, OOM kill, a signal) closes its sockets: every request it held is
answered 503 with ``Retry-After`` (:class:`~exoserve.api.lane_work.LaneUnavailable`) and a new
process is started, serving once it is warm (new requests get 503 until then). A child that
stops answering (a plan past its deadline by :data:`STUCK_AFTER_S`) is killed and replaced the
same way. The child dies with the server: it exits when its sockets close, and on Linux the
kernel kills it when its parent, the fork server, ends (``PR_SET_PDEATHSIG``; the fork server
ends with the worker); at shutdown it is terminated (SIGTERM; it installs no handler, so a long
native call does not delay it).
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import ctypes
import ctypes.util
import functools
import gc
import importlib
import logging
import os
import pickle
import signal
import socket
import struct
import sys
import threading
import time
import traceback
from collections.abc import Callable, Iterator
from typing import Any

from exoserve.api import fork_server
from exoserve.api.lane_work import LaneUnavailable, PlanOutcome, Work

logger = logging.getLogger("exoserve.lanes")

_HEAD = struct.Struct("<I")
_CANCEL = "cancel"
_READY = 0  # the sequence number of the child's first message
# A plan still unanswered this long [s] after its deadline: its process is stuck (a native call
# that does not return) and is replaced. Deadline checks stop every plan within milliseconds.
STUCK_AFTER_S = 10.0
# How long a lane process may take to build its model and warm up [s] before the start fails.
START_TIMEOUT_S = 120.0
# Lane processes are forked from a fork server (one per worker: exoserve.api.fork_server), a
# fresh single-threaded interpreter that has imported the service's modules and built a warm
# service once. A lane then starts in milliseconds instead of importing everything again
# (~1.4 s of CPU each), shares that memory with its siblings until it writes to it, and
# inherits no thread or lock of the worker (which a plain fork of the running server would).
_CTX = fork_server.CONTEXT


_STARTER: concurrent.futures.ThreadPoolExecutor | None = None


def _starter() -> concurrent.futures.ThreadPoolExecutor:
    """The one thread that starts lane processes, one at a time, off the event loop."""
    global _STARTER
    if _STARTER is None:
        _STARTER = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="exoserve-lane-start")
    return _STARTER


_USERS = 0  # Lanes of this process that use the fork server (tests build several apps)


def use_fork_server() -> None:
    """Count one more user of the fork server (a :class:`~exoserve.api.lanes.Lanes` with
    process lanes): it is stopped only when the last one closes (its lanes die with it)."""
    global _USERS
    _USERS += 1


def release_fork_server() -> None:
    """One user fewer; the last one stops the fork server (:func:`stop_fork_server`)."""
    global _USERS
    _USERS = max(0, _USERS - 1)
    if _USERS == 0:
        stop_fork_server()


def stop_fork_server() -> None:
    """Terminate the lanes' fork server (SIGTERM: it installs no handler for it, so it ends at
    once) and reap it, so that a later lane start begins a new one rather than forking from
    the dying one (whose children the kernel kills as it exits). Left to notice the worker's
    exit, it would first finalise everything it imported, a few tenths of a second at
    shutdown."""
    from multiprocessing import forkserver

    server = getattr(forkserver, "_forkserver", None)
    pid = getattr(server, "_forkserver_pid", None)
    if not pid:
        return
    with contextlib.suppress(OSError):
        os.kill(pid, signal.SIGTERM)
    stop = getattr(server, "_stop", None)  # closes its pipe, waits for it, forgets it
    if stop is not None:
        with contextlib.suppress(OSError, ChildProcessError):
            stop()


def _frame(msg: Any) -> bytes:
    payload = pickle.dumps(msg, protocol=pickle.HIGHEST_PROTOCOL)
    return _HEAD.pack(len(payload)) + payload


# -- the child ------------------------------------------------------------------------------------
def name_process(name: str, die_with_parent: bool = True) -> None:
    """Name this process (``ps``, ``top``: ``exo-<name>``) and, with ``die_with_parent``, have
    the kernel kill it when its parent ends (the bulk process's parent is the worker). A lane
    does not die with its parent, the fork server: a fork server that dies (killed, the OOM
    killer) leaves its lanes serving, and a new one is started for the next lane start
    (:class:`ForkServerWatch`); a lane exits when its sockets to the worker close (the worker
    ended). Linux only."""
    if not sys.platform.startswith("linux"):
        return
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        libc.prctl(15, ctypes.c_char_p(f"exo-{name}"[:15].encode()), 0, 0, 0)  # PR_SET_NAME
        if die_with_parent:
            libc.prctl(1, signal.SIGKILL, 0, 0, 0)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


class PidHandle:
    """A process of the machine by a handle that outlives its parent's bookkeeping: a lane is
    the fork server's child, so once the fork server has died, multiprocessing reports it dead
    (exit code 255) though it still runs. On Linux a pidfd (never another process that reuses
    the pid); elsewhere the pid."""

    def __init__(self, pid: int) -> None:
        self.pid = pid
        self.fd: int | None = None
        opener = getattr(os, "pidfd_open", None)
        if opener is not None:
            with contextlib.suppress(OSError):
                self.fd = opener(pid)

    def alive(self) -> bool:
        """Whether the process has not exited yet."""
        if self.fd is not None:
            import select

            readable, _, _ = select.select([self.fd], [], [], 0)
            return not readable  # a pidfd turns readable when its process exits
        try:
            os.kill(self.pid, 0)
        except ProcessLookupError:
            return False
        except PermissionError:
            return True
        return True

    def signal(self, sig: int) -> None:
        """Send ``sig`` (if it still runs)."""
        with contextlib.suppress(ProcessLookupError, OSError):
            if self.fd is not None:
                signal.pidfd_send_signal(self.fd, sig)
            else:
                os.kill(self.pid, sig)

    def wait(self, timeout: float) -> bool:
        """Wait up to ``timeout`` [s] for the process to exit; whether it has."""
        if self.fd is not None:
            import select

            readable, _, _ = select.select([self.fd], [], [], max(0.0, timeout))
            return bool(readable)
        end = time.monotonic() + timeout
        while self.alive():
            if time.monotonic() >= end:
                return False
            time.sleep(0.01)
        return True

    def close(self) -> None:
        if self.fd is not None:
            os.close(self.fd)
            self.fd = None


def fork_server_pid() -> int | None:
    """The pid of this process's lanes' fork server (None: none started)."""
    from multiprocessing import forkserver

    return getattr(getattr(forkserver, "_forkserver", None), "_forkserver_pid", None)


class ForkServerWatch:
    """Watches the lanes' fork server from the event loop; when it exits (killed, the OOM
    killer), a new one is started at once (its preload builds the lanes' warm service again),
    so that the next lane that has to start forks from it. The lanes it forked keep serving
    meanwhile (they do not die with it: :func:`name_process`)."""

    def __init__(self, settings: Any, on_replaced: Callable[[], None] | None = None) -> None:
        self.settings = settings
        self.on_replaced = on_replaced
        self._handle: PidHandle | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._closed = False
        self.replaced = 0  # fork servers started in place of one that died

    def watch(self, loop: asyncio.AbstractEventLoop) -> None:
        """Watch the running fork server (none running: nothing to watch)."""
        self._loop = loop
        pid = fork_server_pid()
        if pid is None or self._closed:
            return
        handle = PidHandle(pid)
        if handle.fd is None:  # no pidfd: no watch (the next lane start starts a new server)
            return
        self._handle = handle
        loop.add_reader(handle.fd, self._exited)

    def _exited(self) -> None:
        handle, self._handle = self._handle, None
        if handle is None or self._loop is None:
            return
        if handle.fd is not None:
            self._loop.remove_reader(handle.fd)
        handle.close()
        if self._closed:
            return
        logger.warning("the lanes' fork server (pid %s) exited: starting a new one", handle.pid)
        self._loop.create_task(self._restart())

    async def _restart(self) -> None:
        assert self._loop is not None
        try:  # (off the loop: it takes the fork server's lock, which a lane start may hold)
            await self._loop.run_in_executor(_starter(), fork_server.start, self.settings)
        except Exception:
            logger.exception("a new fork server for the lanes did not start")
            return
        if self._closed:
            return
        self.replaced += 1
        logger.warning("the lanes' new fork server (pid %s) is starting", fork_server_pid())
        if self.on_replaced is not None:
            self.on_replaced()
        self.watch(self._loop)

    def close(self) -> None:
        self._closed = True
        handle, self._handle = self._handle, None
        if handle is not None and handle.fd is not None and self._loop is not None:
            with contextlib.suppress(Exception):
                self._loop.remove_reader(handle.fd)
            handle.close()


class _Child:
    """The lane process's two threads: the main thread reads requests from the request socket
    and plans them in order (a request is one read away from its plan: no hand-over between
    threads); the listener reads the control socket and cancels (a plan in progress at its
    next deadline check, a request not read yet when it is read)."""

    def __init__(self, sock: socket.socket, control: socket.socket, service: Any) -> None:
        self.sock = sock
        self.control = control
        self.service = service
        self.lock = threading.Lock()
        self.started = 0  # the last sequence number read
        self.running = 0  # the one being planned (0: none)
        self.deadline: Any = None  # its Deadline
        self.stopped = False  # the one being planned was cancelled
        self.cancelled: set[int] = set()  # ones not read yet whose callers have gone

    def send(self, msg: tuple) -> None:
        self.sock.sendall(_frame(msg))

    def listen(self) -> None:
        """Read cancellations until the server closes the socket, then end the process
        (nobody waits for an answer any more; the main thread may be inside a native call)."""
        try:
            for msg in _frames(self.control):
                self.cancel(msg[1])
        except Exception:  # a broken socket or message: the server's side is gone or wrong
            logger.exception("lane process: reading from the server failed")
        finally:
            os._exit(0)

    def cancel(self, seq: int) -> None:
        with self.lock:
            if seq == self.running:
                self.deadline.cancel()  # the plan stops at its next deadline check
                self.stopped = True
            elif seq > self.started:  # not read yet (else answered already: nothing to do)
                self.cancelled.add(seq)

    def serve(self) -> None:
        from exoserve.api.lane_work import execute
        from exoserve.deadline import Deadline
        from exoserve.errors import InputError

        service = self.service
        for seq, msg in _frames(self.sock):
            op, raw, until, seconds, stream, msg_id, previous, want_tap, since, session = msg
            deadline = Deadline.until(until, seconds)
            with self.lock:
                self.started = seq
                skip = seq in self.cancelled
                if skip:
                    self.cancelled.discard(seq)
                else:
                    self.running, self.deadline, self.stopped = seq, deadline, False
            if skip:
                self.send((seq, "cancelled", None, "queued"))
                continue
            kind, value = "ok", None
            try:
                value = execute(
                    service, op, None, raw, deadline, stream, msg_id, previous, want_tap, since, session
                )
            except BaseException as exc:  # handed to the awaiting route, which answers it
                kind = "error"
                if not isinstance(exc, InputError):  # a bug: its traceback goes with it
                    exc.add_note(f"in lane process {os.getpid()}:\n{traceback.format_exc()}")
                value = _pickled_error(exc)
            with self.lock:
                stopped = self.stopped
                self.running, self.deadline = 0, None
            if stopped:  # its caller has gone: no answer to send, only the count
                self.send((seq, "cancelled", None, "running"))
            else:
                self.send((seq, kind, value, None))
        os._exit(0)  # the server closed the socket


def _frames(sock: socket.socket) -> Iterator[Any]:
    """The messages read from ``sock`` until it closes."""
    rfile = sock.makefile("rb")
    read = rfile.read
    size = _HEAD.size
    while True:
        head = read(size)
        if len(head) < size:
            return
        (n,) = _HEAD.unpack(head)
        data = read(n)
        if len(data) < n:
            return
        yield pickle.loads(data)


def _pickled_error(exc: BaseException) -> bytes:
    """The exception as the server rebuilds it (:func:`_rebuilt_error`): its class by name, its
    ``args`` and attributes. Pickling the exception itself would call its class with ``args``,
    which fails for errors with their own ``__init__`` (``OutOfJointLimits(name, i, v, lo,
    hi)``). Anything unpicklable in it: a RuntimeError with its text."""
    cls = type(exc)
    try:
        return pickle.dumps((cls.__module__, cls.__qualname__, exc.args, dict(vars(exc))))
    except Exception:
        text = "".join(traceback.format_exception(exc))
        return pickle.dumps(("builtins", "RuntimeError", (f"{cls.__name__}: {exc}\n{text}",), {}))


def _rebuilt_error(data: bytes) -> BaseException:
    """The exception :func:`_pickled_error` sent, without calling its ``__init__``."""
    module, qualname, args, state = pickle.loads(data)
    cls: Any = importlib.import_module(module)
    for part in qualname.split("."):
        cls = getattr(cls, part)
    if not (isinstance(cls, type) and issubclass(cls, BaseException)):
        raise TypeError(f"{module}.{qualname} is not an exception")
    exc = cls.__new__(cls, *args)
    exc.args = args
    vars(exc).update(state)
    return exc


def serve(sock: socket.socket, control: socket.socket, settings: Any, name: str, niceness: int) -> None:
    """The lane process (runs in the child): build, warm up, say ready, serve."""
    # Ctrl-C reaches the whole process group: the worker stops its lanes (SIGTERM, or the
    # closed socket); here it printed a KeyboardInterrupt traceback
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # What the fork server imported is shared with it until written: out of the collector's
    # sight at once, so that a collection does not touch (and so copy) every page of it.
    gc.freeze()
    name_process(name, die_with_parent=False)  # a dead fork server leaves its lanes serving
    if niceness:
        with contextlib.suppress(OSError):  # not permitted here: the server's priority
            os.nice(niceness)
    from exoserve import deadline
    from exoserve.api.lane_work import warm_up
    from exoserve.api.service import Service

    # A woken event loop or co-located client gets the core at the plan's next deadline check
    # (every 1-2 ms in the worst plan) rather than when the scheduler's time slice ends.
    deadline.share_the_core()

    t0 = time.monotonic()
    preloaded: Any = sys.modules.get(fork_server.PRELOAD)  # the fork server's warm service
    key = fork_server.settings_key(settings)
    service = None
    if preloaded is not None and preloaded.KEY == key:
        service = preloaded.SERVICE
    warm = service is not None
    if service is None:  # other settings (or no fork server): build and warm up here
        service = Service(settings)
        warm_up(service)
    # the model and planners live as long as the process: out of the cyclic collector's sight
    gc.collect()
    gc.freeze()
    child = _Child(sock, control, service)
    info = {"pid": os.getpid(), "seconds": time.monotonic() - t0, "preloaded": warm}
    child.send((_READY, "ready", info, None))
    threading.Thread(target=child.listen, name="exoserve-lane-control", daemon=True).start()
    child.serve()


# -- the server's side ----------------------------------------------------------------------------
class _Protocol(asyncio.Protocol):
    """One lane process's request socket on the event loop: frames in, one callback per
    message. ``gen`` tells a process replaced since from the current one."""

    def __init__(self, lane: ProcessLane, gen: int) -> None:
        self.lane = lane
        self.gen = gen
        self.buf = bytearray()
        self.control: asyncio.BaseTransport | None = None  # its control socket's transport

    def data_received(self, data: bytes) -> None:
        buf = self.buf
        buf += data
        start = 0
        size = len(buf)
        while size - start >= _HEAD.size:
            (n,) = _HEAD.unpack_from(buf, start)
            end = start + _HEAD.size + n
            if end > size:
                break
            self.lane._message(self.gen, bytes(buf[start + _HEAD.size : end]))
            start = end
        if start:
            del buf[:start]

    def connection_lost(self, exc: Exception | None) -> None:
        if self.control is not None:
            self.control.close()
        self.lane._lost(self.gen)


class ProcessLane:
    """The server's side of one lane process (made and used on the event loop).

    Args:
        name: the lane's name (``interactive``, ``stream-0``, ...): logs, metrics, ``ps``.
        settings: the service's settings (the child builds its service from them).
        niceness: how much lower the child's CPU priority is (Unix nice increment).
        on_cancelled: called with ``"queued"`` or ``"running"`` for each request whose caller
            had gone: skipped in the child's queue, or its plan stopped.
        on_restart: called with the lane's name when its process is replaced.
    """

    kind = "process"

    def __init__(
        self,
        name: str,
        settings: Any,
        niceness: int = 0,
        on_cancelled: Callable[[str], None] | None = None,
        on_restart: Callable[[str], None] | None = None,
    ) -> None:
        self.name = name
        self.settings = settings
        self.niceness = niceness
        self.on_cancelled = on_cancelled
        self.on_restart = on_restart
        self.tap: Callable | None = None
        self.pending = 0  # requests handed over and not answered yet
        self.ready = False
        self.pid: int | None = None
        self.preloaded = False
        self.start_seconds = 2.0  # how long the last start took (Retry-After while restarting)
        self.closing = False
        self._seq = _READY
        self._futures: dict[int, asyncio.Future] = {}
        self._inflight: dict[int, float] = {}  # seq -> deadline, until the child answers it
        self._proc: Any = None
        self._transport: asyncio.Transport | None = None  # requests and answers
        self._control: asyncio.Transport | None = None  # cancellations
        self._started: asyncio.Future | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._restart: asyncio.Task | None = None
        self._watch: asyncio.TimerHandle | None = None
        self._gen = 0  # which process is the current one (each start makes a new one)
        self._handle: PidHandle | None = None  # the current process, once it said ready

    # -- life -----------------------------------------------------------------------------------
    async def start(self, timeout: float = START_TIMEOUT_S) -> None:
        """Start the process; return once it has built its model and warmed up."""
        loop = self._loop = asyncio.get_running_loop()
        t0 = time.monotonic()
        self._gen += 1
        gen = self._gen
        mine, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_STREAM)
        control, their_control = socket.socketpair(socket.AF_UNIX, socket.SOCK_STREAM)
        fork_server.start(self.settings)  # (if none runs yet: its preload builds the service)
        proc = _CTX.Process(
            target=serve,
            args=(theirs, their_control, self.settings, self.name, self.niceness),
            name=f"exoserve-{self.name}",
            daemon=True,
        )
        try:
            # off the loop: the first start waits for the fork server to import the service
            await loop.run_in_executor(_starter(), proc.start)
        except BaseException:
            for sock in (mine, theirs, control, their_control):
                sock.close()
            raise
        theirs.close()
        their_control.close()
        self._proc = proc
        if self._handle is not None:  # the process this one replaces
            self._handle.close()
            self._handle = None
        if self.closing:  # the service stopped meanwhile
            proc.kill()
            mine.close()
            control.close()
            return
        self._started = loop.create_future()
        protocol = _Protocol(self, gen)
        self._transport, _ = await loop.create_unix_connection(lambda: protocol, sock=mine)
        self._control, _ = await loop.create_unix_connection(asyncio.Protocol, sock=control)
        protocol.control = self._control
        try:
            info = await asyncio.wait_for(self._started, timeout)
        except BaseException:
            self._kill()
            raise
        if self.closing:
            self._kill()
            return
        self.pid = info["pid"]
        self._handle = PidHandle(self.pid)  # signals reach it even once its fork server died
        self.preloaded = bool(info.get("preloaded"))  # forked with the fork server's service
        self.start_seconds = time.monotonic() - t0
        self.ready = True
        if self._watch is None:
            self._watch = loop.call_later(1.0, self._watchdog)

    def terminate(self) -> None:
        """Stop serving and ask the process to stop (SIGTERM); :meth:`close` waits for it."""
        self.closing = True
        self.ready = False
        if self._watch is not None:
            self._watch.cancel()
        if self._restart is not None:
            self._restart.cancel()
        self._signal(signal.SIGTERM)

    def close(self) -> None:
        self.terminate()
        handle = self._handle
        if handle is not None:
            if not handle.wait(0.5):
                handle.signal(signal.SIGKILL)
                handle.wait(0.5)
            handle.close()
            self._handle = None
        proc = self._proc
        if proc is not None:
            proc.join(timeout=0.5 if handle is None else 0.05)
            if proc.is_alive():
                proc.kill()
                proc.join(timeout=0.5)
        for transport in (self._transport, self._control):
            if transport is not None:
                transport.close()

    def _signal(self, sig: int) -> None:
        """``sig`` to the current process: by its pid handle once it has said ready (its
        fork server may have died, and multiprocessing then takes it for dead), else through
        multiprocessing (a process still starting)."""
        if self._handle is not None:
            self._handle.signal(sig)
        elif self._proc is not None and self._proc.is_alive():
            if sig == signal.SIGKILL:
                self._proc.kill()
            else:
                self._proc.terminate()

    def _kill(self) -> None:
        self._signal(signal.SIGKILL)

    # -- requests -------------------------------------------------------------------------------
    def submit(self, work: Work) -> asyncio.Future:
        """Hand ``work`` to the process: the future of its answer (cancel it when the caller
        has gone: the child skips it, or stops its plan).

        Raises:
            LaneUnavailable: the process is being replaced (or the service is stopping)."""
        if not self.ready or self._transport is None or self._loop is None:
            raise LaneUnavailable(self.name, self.retry_after, self.closing)
        self._seq += 1
        seq = self._seq
        fut = self._loop.create_future()
        self._futures[seq] = fut
        self._inflight[seq] = work.until
        self.pending += 1
        fut.add_done_callback(functools.partial(self._done, seq))
        self._transport.write(_frame((seq, work.message(self.tap is not None))))
        return fut

    @property
    def retry_after(self) -> int:
        """Seconds a client should wait while the process is replaced (its last start time)."""
        return max(1, int(self.start_seconds + 0.999))

    def _done(self, seq: int, fut: asyncio.Future) -> None:
        self.pending -= 1
        if fut.cancelled() and self._futures.pop(seq, None) is not None and self._control is not None:
            self._control.write(_frame((_CANCEL, seq)))

    def _message(self, gen: int, data: bytes) -> None:
        if gen != self._gen:  # a process replaced since (killed while it answered)
            return
        try:
            seq, kind, value, cancelled = pickle.loads(data)
        except Exception:
            logger.exception("lane %s: an answer could not be read", self.name)
            return
        if seq == _READY:
            if self._started is not None and not self._started.done():
                self._started.set_result(value)
            return
        self._inflight.pop(seq, None)
        if cancelled is not None and self.on_cancelled is not None:
            self.on_cancelled(cancelled)
        fut = self._futures.pop(seq, None)
        if fut is None or fut.done():
            return
        if kind == "ok":
            fut.set_result(value)
            if self.tap is not None and isinstance(value, PlanOutcome) and value.tap is not None:
                self.tap(*value.tap)
        elif kind == "error":
            try:
                exc = _rebuilt_error(value)
            except Exception as load_error:
                exc = RuntimeError(f"lane {self.name}: an error could not be read: {load_error!r}")
            fut.set_exception(exc)
        else:  # "cancelled", though the caller still waits (cannot happen): answer it anyway
            fut.set_exception(LaneUnavailable(self.name, self.retry_after, self.closing))

    # -- failures -------------------------------------------------------------------------------
    def _lost(self, gen: int) -> None:
        """The socket closed: the process has gone. Its callers get 503; a new one starts (if
        it had been serving: one that fails while starting fails its start)."""
        if gen != self._gen:  # a process replaced already (a start that failed)
            return
        serving, self.ready = self.ready, False
        self._transport = self._control = None
        futures, self._futures = self._futures, {}
        self._inflight.clear()
        for fut in futures.values():
            if not fut.done():
                fut.set_exception(LaneUnavailable(self.name, self.retry_after, self.closing))
        if self._started is not None and not self._started.done():
            self._started.set_exception(RuntimeError(f"the {self.name} lane's process exited while starting"))
            self._started.exception()  # retrieved: start() raises it, if anyone still waits
        if not serving or self.closing or self._loop is None or self._loop.is_closed():
            return
        if self._restart is None or self._restart.done():
            self._restart = self._loop.create_task(self._replace(len(futures)))

    async def _replace(self, lost: int) -> None:
        proc, handle = self._proc, self._handle
        for _ in range(100):  # it exits as its socket closes (its exit code, for the log)
            if handle is not None and not handle.alive():
                break
            if handle is None and (proc is None or proc.exitcode is not None):
                break
            await asyncio.sleep(0.01)
        else:
            self._kill()
            await asyncio.sleep(0.05)
        code = None if proc is None else proc.exitcode  # 255 where its fork server had died
        logger.warning(
            "lane %s: its process (pid %s) exited with code %s; %d request(s) answered 503; "
            "starting a new one",
            self.name,
            self.pid,
            code,
            lost,
        )
        if self.on_restart is not None:
            self.on_restart(self.name)
        while not self.closing:
            try:
                await self.start()
                logger.warning("lane %s: new process (pid %s) serving", self.name, self.pid)
                return
            except asyncio.CancelledError:
                raise
            except Exception:
                logger.exception("lane %s: a new process did not start; trying again in 1 s", self.name)
                await asyncio.sleep(1.0)

    def _watchdog(self) -> None:
        """Once a second: a process whose oldest unanswered request is past its deadline by
        :data:`STUCK_AFTER_S` is stuck; it is killed (and so replaced)."""
        self._watch = None
        if self.closing or self._loop is None:
            return
        if self.ready and self._inflight:
            seq, until = next(iter(self._inflight.items()))
            if time.monotonic() > until + STUCK_AFTER_S:
                logger.error(
                    "lane %s: request %d is %.0f s past its deadline: killing the process (pid %s)",
                    self.name,
                    seq,
                    time.monotonic() - until,
                    self.pid,
                )
                self._kill()
        self._watch = self._loop.call_later(1.0, self._watchdog)

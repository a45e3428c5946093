"""Wall-clock deadlines for plans: every solver loop asks :func:`check` whether to go on.

A plan runs within one deadline (``with within(seconds):``); the solvers' loops call
:func:`check` once per iteration, which raises :class:`TimedOut` once the deadline has passed
(or the plan was cancelled, e.g. its client hung up). The exception carries the solver's last
iterate that is known to be stable, where it has one, so that the planner can answer at once
with the best plan found so far (status ``timed_out``). Native calls are bounded by iteration
caps (:mod:`exoserve.planning.qp`), so one iteration never runs unbounded between two checks.

The deadline is per thread (a lane of the service plans on one thread of its process), so
nothing is passed through the solvers' signatures. Outside ``within`` there is no deadline:
library calls run to their iteration caps, as before.

Units: seconds of ``time.monotonic``. On Linux that is CLOCK_MONOTONIC, one clock for every
process of the machine, so a deadline can be handed to another process as an absolute time
(:meth:`Deadline.until`): the server's event loop starts it when a request arrives and the lane
process that plans it stops at the same instant, time spent queued included.
"""

from __future__ import annotations

import math
import os
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np

from exoserve.errors import ExoserveError

_clock = time.monotonic  # system-wide on Linux (CLOCK_MONOTONIC): see Deadline.until


class TimedOut(ExoserveError):
    """A plan passed its deadline.

    Attributes:
        best: the solver's last iterate known to be stable, as joint stiffnesses D [N m/rad],
            or None where the solver had none yet.
        done: in a trajectory stopped at its time limit, how many of its points were planned
            (where known; else 0).
    """

    def __init__(self, best: np.ndarray | None = None, done: int = 0) -> None:
        super().__init__("the plan passed its deadline")
        self.best = best
        self.done = done


class Deadline:
    """One plan's deadline: ``at`` [s, ``time.monotonic`` clock]; ``seconds``: its length as
    asked for (what a ``timed_out`` answer reports); :meth:`cancel` ends it now (from any
    thread: a client that hung up)."""

    __slots__ = ("at", "seconds")

    def __init__(self, seconds: float | None) -> None:
        self.seconds = math.inf if seconds is None else float(seconds)
        self.at = _clock() + self.seconds

    @classmethod
    def until(cls, at: float, seconds: float) -> Deadline:
        """The deadline that ends at ``at`` [s, ``time.monotonic``; taken in this or another
        process of the machine], ``seconds`` long as asked for."""
        d = cls.__new__(cls)
        d.at = float(at)
        d.seconds = float(seconds)
        return d

    @classmethod
    def after_checks(cls, n: int) -> Deadline:
        """A work budget: a deadline that lets ``n`` deadline checks pass and stops the plan
        at the next one, whatever the clock says (deterministic cuts for tests and benches;
        ``seconds`` is inf). Its checks cost what a clock deadline's do: the budget is counted
        where :func:`check` reads :attr:`at`."""
        if not (isinstance(n, int) and n >= 0):
            raise ValueError(f"a work budget is a number of checks >= 0, got {n!r}")
        return _Budget(n)

    def cancel(self) -> None:
        """End the plan at its next check."""
        self.at = -math.inf

    def expired(self) -> bool:
        return _clock() > self.at

    def remaining(self) -> float:
        """Seconds left (negative once passed)."""
        return self.at - _clock()


class _Budget(Deadline):
    """A deadline of ``n`` checks (:meth:`Deadline.after_checks`): each read of :attr:`at`
    (one per check) spends one; once none is left :attr:`at` is -inf."""

    __slots__ = ("left",)

    def __init__(self, n: int) -> None:  # noqa: D107 (see after_checks)
        self.seconds = math.inf
        self.left = n

    @property  # type: ignore[override]
    def at(self) -> float:  # type: ignore[override]
        self.left -= 1
        return math.inf if self.left >= 0 else -math.inf

    @at.setter
    def at(self, value: float) -> None:  # cancel(): no check left
        self.left = -1 if value == -math.inf else self.left

    def expired(self) -> bool:
        return self.left <= 0

    def remaining(self) -> float:
        return math.inf if self.left > 0 else -math.inf


_NONE = Deadline(None)


# A check stops the plan when the next check, one interval like the last one away (at most
# this long [s]), would come after the deadline: the plan then ends just before its deadline
# rather than up to one interval (1-3 ms in the heaviest plans) after it.
LOOKAHEAD_MAX = 0.003
# ... and leaves this long [s] for the answer after the last check (the stopped plan's stiffness
# and statics at its best iterate): two in 200,000 random plans had ended 0.06-0.28 ms past the
# deadline + 2 ms without it.
ANSWER_RESERVE = 0.001


class _Current(threading.local):
    deadline: Deadline = _NONE
    last: float = 0.0  # when this thread last checked (or entered ``within``) [s]


_current = _Current()


@contextmanager
def within(deadline: Deadline | float | None) -> Iterator[Deadline]:
    """Run the block with ``deadline`` (a :class:`Deadline`, seconds from now, or None for no
    deadline) as this thread's; the one before is restored after."""
    d = deadline if isinstance(deadline, Deadline) else Deadline(deadline)
    before, last = _current.deadline, _current.last
    _current.deadline, _current.last = d, _clock()
    try:
        yield d
    finally:
        _current.deadline, _current.last = before, last


def current() -> Deadline:
    """This thread's deadline (one that never passes outside :func:`within`)."""
    return _current.deadline


def _check(best: np.ndarray | None = None) -> None:
    """Raise :class:`TimedOut` (carrying ``best``, joint stiffnesses [N m/rad] known to be
    stable, or None) if this thread's deadline has passed, or would have by the next check
    (expected one interval like the last one away, at most :data:`LOOKAHEAD_MAX`), with
    :data:`ANSWER_RESERVE` left for the answer."""
    now = _clock()
    cur = _current
    if now + min(now - cur.last, LOOKAHEAD_MAX) + ANSWER_RESERVE > cur.deadline.at:
        raise TimedOut(best)
    cur.last = now


check = _check

# share_the_core(): at most one yield of the core per this many seconds [s]
_yield_every = 0.0
_next_yield = 0.0


def _check_sharing(best: np.ndarray | None = None) -> None:
    """:func:`check`, and at most once every ``_yield_every`` seconds, the core handed to any
    process that waits for it (``os.sched_yield``; a few hundred nanoseconds when none does)."""
    global _next_yield
    now = _clock()
    cur = _current
    if now + min(now - cur.last, LOOKAHEAD_MAX) + ANSWER_RESERVE > cur.deadline.at:
        raise TimedOut(best)
    cur.last = now
    if now >= _next_yield:
        _next_yield = now + _yield_every
        os.sched_yield()


def share_the_core(every: float | None = 0.0005) -> None:
    """In a process that plans beside latency-bound ones on the same core (a lane process
    beside the event loop and a co-located client): every deadline check also yields the core,
    at most once every ``every`` seconds, to a process woken meanwhile. Without it a woken
    process waits until the scheduler preempts the planner, up to a whole time slice (Linux's
    EEVDF: milliseconds), once per wake-up: a health round trip beside the worst plan on one
    core waited several of them. None: checks only check (the default)."""
    global check, _yield_every
    if every is None or not hasattr(os, "sched_yield"):
        check = _check
        return
    _yield_every = float(every)
    check = _check_sharing


def expired() -> bool:
    """Whether this thread's deadline has passed."""
    return _clock() > _current.deadline.at

"""Wall-clock deadlines for plans: every solver loop asks :func:`check` whether to go on.

A plan runs within one deadline (``with within(seconds):``); the solvers' loops call
:func:`check` once per iteration, which raises :class:`TimedOut` once the deadline has passed
(or the plan was cancelled, e.g. its client hung up). The exception carries the solver's last
iterate that is known to be stable, where it has one, so that the planner can answer at once
with the best plan found so far (status ``timed_out``). Native calls are bounded by iteration
caps (:mod:`exoserve.planning.qp`), so one iteration never runs unbounded between two checks.

The deadline is per thread (each lane of the service plans on its own thread), so nothing is
passed through the solvers' signatures. Outside ``within`` there is no deadline: library calls
run to their iteration caps, as before.

Units: seconds (``time.perf_counter`` clock).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np

from exoserve.errors import ExoserveError

_clock = time.perf_counter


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
    """One plan's deadline: ``at`` [s, perf_counter clock]; :meth:`cancel` ends it now (from
    any thread: a client that hung up)."""

    __slots__ = ("at", "seconds")

    def __init__(self, seconds: float | None) -> None:
        self.seconds = math.inf if seconds is None else float(seconds)
        self.at = _clock() + self.seconds

    def cancel(self) -> None:
        """End the plan at its next check."""
        self.at = -math.inf

    def expired(self) -> bool:
        return _clock() > self.at

    def remaining(self) -> float:
        """Seconds left (negative once passed)."""
        return self.at - _clock()


_NONE = Deadline(None)


class _Current(threading.local):
    deadline: Deadline = _NONE


_current = _Current()


@contextmanager
def within(deadline: Deadline | float | None) -> Iterator[Deadline]:
    """Run the block with ``deadline`` (a :class:`Deadline`, seconds from now, or None for no
    deadline) as this thread's; the one before is restored after."""
    d = deadline if isinstance(deadline, Deadline) else Deadline(deadline)
    before = _current.deadline
    _current.deadline = d
    try:
        yield d
    finally:
        _current.deadline = before


def current() -> Deadline:
    """This thread's deadline (one that never passes outside :func:`within`)."""
    return _current.deadline


def check(best: np.ndarray | None = None) -> None:
    """Raise :class:`TimedOut` (carrying ``best``, joint stiffnesses [N m/rad] known to be
    stable, or None) if this thread's deadline has passed."""
    if _clock() > _current.deadline.at:
        raise TimedOut(best)


def expired() -> bool:
    """Whether this thread's deadline has passed."""
    return _clock() > _current.deadline.at

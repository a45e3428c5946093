"""The worker's event loop under a real-time policy, where the process may (issue 28, item 4).

The worker answers a plan whose lane is late at the deadline plus ``deadline_margin_ms``
(:mod:`exoserve.api.on_time`), on its event loop. On a machine whose cores are all busy, a
loop thread of the normal policy (``SCHED_OTHER``) wakes from its timer or from a lane's answer
only when the kernel's fair share gives it a core: single plans under one CPU hog per core then
came back up to tens of milliseconds past their deadline (docs/performance.md). So, where the
process may (root, or the ``CAP_SYS_NICE`` capability, or an ``RLIMIT_RTPRIO`` of at least the
priority), the loop's thread alone runs ``SCHED_RR`` at the lowest real-time priority
(:data:`PRIORITY`): it preempts every normal task the moment it has work, and gives the core
back as soon as it waits again.

What keeps that safe:

* **No planner maths on it.** The loop only parses, validates and moves bytes; planning runs
  in the lanes (processes, or threads with ``lanes = "threads"``). The policy carries
  ``SCHED_RESET_ON_FORK``: every thread and process started from the loop (lane threads,
  the fork server's replacement, trajectory processes, executor threads) starts at the normal
  policy. The one computation on the loop is the worker's own closed-form answer at the
  deadline (no solver, no iteration: a fraction of a millisecond).
* **A CPU budget.** A watchdog thread (real-time one priority above the loop, awake
  :data:`WATCH_PERIOD_S` at a time) reads the loop thread's CPU clock. Where the loop used more
  than ``realtime_loop_cpu_share`` of a core over a watch period (a flood of requests), it is
  put back to the normal policy and counted (``exoserve_realtime_loop_demotions_total``);
  after :data:`COOL_DOWN_S` of periods within the budget it is raised again. Linux's own
  real-time throttling (``kernel.sched_rt_runtime_us``, by default 95 % of each second) is a
  further bound where the machine keeps it on.

The setting ``realtime_loop`` (``EXOSERVE_REALTIME_LOOP``): ``when_permitted`` (the default)
tries and falls back to the normal policy, logging why; ``off`` never tries. The state is
logged at start-up and reported in ``/metrics`` (``exoserve_realtime_loop``: 1 while in effect,
labelled with the setting and the reason).

Plain ``os`` and ``threading``: no web imports.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

logger = logging.getLogger("exoserve.realtime")

# The loop's real-time priority (1 is the lowest of 1..99: any other real-time task, such as
# the kernel's own threads, comes first) and the watchdog's, one above it.
PRIORITY = 1
WATCH_PRIORITY = PRIORITY + 1
# How often the watchdog reads the loop's CPU clock [s] (ASSUMED: long enough to be free, short
# enough that a runaway loop holds a core for at most this long).
WATCH_PERIOD_S = 0.25
# How long the loop's CPU share must stay within the budget before it is raised again [s]
# (ASSUMED).
COOL_DOWN_S = 5.0

NOT_PERMITTED = (
    "not permitted: the process needs root, the CAP_SYS_NICE capability (Docker/compose: "
    "cap_add: [SYS_NICE]; Kubernetes: securityContext.capabilities.add: [SYS_NICE]) or an "
    "RLIMIT_RTPRIO of at least {priority} (systemd: LimitRTPRIO={priority})"
)


@dataclass
class RealtimeLoop:
    """Whether the event loop's thread runs under the real-time policy, and why (not)."""

    setting: str  # realtime_loop: when_permitted, off
    in_effect: bool = False
    reason: str = ""
    demotions: int = 0  # times the CPU budget put the loop back to the normal policy
    cpu_share: float = 0.5  # the budget [fraction of one core per watch period]
    _tid: int = 0  # the loop's thread: its kernel id, and Python's
    _ident: int = 0
    _stop: threading.Event = field(default_factory=threading.Event)
    _watch: threading.Thread | None = None
    on_change: Callable[[RealtimeLoop], None] | None = None

    @property
    def policy(self) -> str:
        return "SCHED_RR" if self.in_effect else "SCHED_OTHER"

    def stop(self) -> None:
        """Stop the watchdog and put the loop's thread back to the normal policy."""
        self._stop.set()
        if self._watch is not None:
            self._watch.join(timeout=2 * WATCH_PERIOD_S)
            self._watch = None
        if self.in_effect:
            _normal(self._tid)
            self.in_effect = False
            self.reason = "stopped"
            self._changed()

    def _changed(self) -> None:
        if self.on_change is not None:
            self.on_change(self)

    def _watchdog(self, raised: bool) -> None:
        """Every watch period: the loop's CPU share; demote over the budget, raise again after
        the cool-down."""
        if raised:  # the watchdog itself: one priority above the loop (it must run to demote it)
            _set_rr(0, WATCH_PRIORITY)
        clock = time.pthread_getcpuclockid(self._ident)
        cpu0, wall0 = time.clock_gettime(clock), time.monotonic()
        calm_since: float | None = None
        while not self._stop.wait(WATCH_PERIOD_S):
            try:
                cpu, wall = time.clock_gettime(clock), time.monotonic()
            except OSError:  # the loop's thread has ended
                return
            share = (cpu - cpu0) / max(wall - wall0, 1e-9)
            cpu0, wall0 = cpu, wall
            if self.in_effect and share > self.cpu_share:
                _normal(self._tid)
                self.in_effect = False
                self.demotions += 1
                self.reason = (
                    f"demoted: the event loop used {share:.0%} of a core over {WATCH_PERIOD_S:g} s, "
                    f"more than realtime_loop_cpu_share ({self.cpu_share:.0%}); raised again after "
                    f"{COOL_DOWN_S:g} s within it"
                )
                logger.warning("realtime loop %s", self.reason)
                calm_since = None
                self._changed()
            elif not self.in_effect and self.demotions and share <= self.cpu_share:
                calm_since = wall if calm_since is None else calm_since
                if wall - calm_since >= COOL_DOWN_S and _set_rr(self._tid, PRIORITY) is None:
                    self.in_effect = True
                    self.reason = f"SCHED_RR priority {PRIORITY} again after a demotion"
                    logger.info("realtime loop: %s", self.reason)
                    self._changed()
            else:
                calm_since = None


def start(
    setting: str, cpu_share: float, on_change: Callable[[RealtimeLoop], None] | None = None
) -> RealtimeLoop:
    """Put the calling thread (the event loop's) under ``SCHED_RR`` priority :data:`PRIORITY`
    with ``SCHED_RESET_ON_FORK``, as ``setting`` says (``when_permitted``: try, and fall back to
    the normal policy where not permitted; ``off``: never), and start its watchdog with the CPU
    budget ``cpu_share`` [fraction of one core]. ``on_change`` is called with the state at once
    and whenever it changes (from the watchdog's thread). Never raises for a refusal: the
    reason is logged and kept in the state."""
    state = RealtimeLoop(setting=setting, cpu_share=cpu_share, on_change=on_change)
    state._tid, state._ident = threading.get_native_id(), threading.get_ident()
    if setting == "off":
        state.reason = "off (EXOSERVE_REALTIME_LOOP=off)"
    elif not hasattr(os, "sched_setscheduler") or not hasattr(os, "SCHED_RESET_ON_FORK"):
        state.reason = "not supported on this operating system (Linux only)"
    else:
        refused = _set_rr(0, PRIORITY)
        if refused is None:
            state.in_effect = True
            state.reason = (
                f"SCHED_RR priority {PRIORITY} (reset on fork), CPU budget {cpu_share:.0%} of a core"
            )
        else:
            state.reason = refused
    if state.in_effect:
        logger.info("realtime loop: the event loop runs %s", state.reason)
        state._watch = threading.Thread(
            target=state._watchdog, args=(True,), name="exoserve-realtime-watch", daemon=True
        )
        state._watch.start()
    else:
        logger.info("realtime loop: the event loop runs SCHED_OTHER: %s", state.reason)
    state._changed()
    return state


def _set_rr(tid: int, priority: int) -> str | None:
    """``SCHED_RR`` at ``priority``, reset on fork, for thread ``tid`` (0: the caller); None
    when done, else why not."""
    try:
        os.sched_setscheduler(tid, os.SCHED_RR | os.SCHED_RESET_ON_FORK, os.sched_param(priority))
    except PermissionError:
        return NOT_PERMITTED.format(priority=priority)
    except OSError as exc:
        return f"refused by the kernel: {exc.strerror or exc}"
    return None


def _normal(tid: int) -> None:
    """The normal policy (``SCHED_OTHER``) for thread ``tid``; a thread that has ended is left."""
    try:
        os.sched_setscheduler(tid, os.SCHED_OTHER | os.SCHED_RESET_ON_FORK, os.sched_param(0))
    except OSError:
        pass

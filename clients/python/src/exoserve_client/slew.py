"""A pressure command that follows plans no faster than the valves: the stream helper's slew.

``client.stream(slew=True)`` keeps one :class:`Slew` as ``stream.command``: after each answer the
command moves toward the answer's pressures by at most ``max_rate`` [kPa/s] times the time
between the two messages' ``t`` [s], on every bundle (``slewing`` says it has not reached the
plan yet). ``max_rate`` is the service's valve rate (``GET /v1/model``'s
``actuator.valve_max_rate``) unless given.

A rendering session's answers are valve leads: commands that run ahead of the valves' pressure
by up to ``valve_max_rate * valve_time_constant``, so that the valves' lag makes the plan on
time; a lead's step is larger than the rate times the frame, by design, and a slew of the
command cuts it. With ``time_constant`` [s] (``client.stream(slew=True, lead=True)``: the
service's ``actuator.valve_time_constant``) the slew bounds the valves' pressure instead: it
keeps a model of the valves under its own commands (a first-order lag of ``time_constant``, at
most ``max_rate``: the law the service's lead inverts) and each command within ``max_rate *
time_constant`` of that pressure, so the modelled valves follow the command on their lag alone,
never at their rate limit ((command - pressure) / time_constant <= max_rate), which is the law
the service's lead is computed for, and a lead passes as it is. The bound rests on the model:
valves faster than it (a real lag shorter than ``time_constant``) move up to ``max_rate *
time_constant / their lag``; without ``time_constant`` the command itself is bounded. Plain
Python: no I/O here.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

from exoserve_client.errors import ArgumentError
from exoserve_client.targets import number, vector

# The longest valve lag [s] a Slew's time_constant takes (pneumatic valves lag 10-100 ms; the
# lead's reach is max_rate x this, 300 kPa at 3000 kPa/s; at 1 s it would be no bound at all).
# Assumed, not measured.
MAX_TIME_CONSTANT = 0.1


class Slew:
    """The command's bundle pressures [kPa] (4 per side) and the rate bounding their change.

    ``start``: the pressures the valves are at now, ``(pressure_a, pressure_b)`` [kPa]; the
    first plan is then approached from there. Without it the first plan is the command as it is
    (nothing is known to slew from). ``time_constant``: the valves' lag [s] (at most
    :data:`MAX_TIME_CONSTANT`) for a rendering session's leads (module doc); None: the command
    itself moves no faster than ``max_rate``.
    """

    def __init__(
        self,
        max_rate: float,
        start: tuple[Iterable[float], Iterable[float]] | None = None,
        time_constant: float | None = None,
    ) -> None:
        if not (_real(max_rate) and math.isfinite(max_rate) and max_rate > 0):
            raise ArgumentError(f"max_rate must be a finite rate > 0 kPa/s, got {max_rate!r}")
        if time_constant is not None and not (
            _real(time_constant) and 0 < time_constant <= MAX_TIME_CONSTANT
        ):
            raise ArgumentError(
                f"time_constant must be the valves' lag in (0, {MAX_TIME_CONSTANT}] s, got {time_constant!r}"
            )
        self.max_rate = float(max_rate)
        self.time_constant = None if time_constant is None else float(time_constant)
        # the valves' pressures [kPa] by the model, under the commands given (time_constant only)
        self.model_a: list[float] | None = None
        self.model_b: list[float] | None = None
        self.pressure_a: list[float] | None = None
        self.pressure_b: list[float] | None = None
        if start is not None:
            self.pressure_a, self.pressure_b = _four(start[0], "start[0]"), _four(start[1], "start[1]")
            self.model_a, self.model_b = list(self.pressure_a), list(self.pressure_b)
        self.t: float | None = None  # the t [s] of the last plan followed
        self.slewing = False  # the command has not reached the last plan yet
        self.largest_step = 0.0  # the largest change of a bundle in one follow() so far [kPa]

    @property
    def known(self) -> bool:
        """Whether there is a command (after the first plan, or with ``start``)."""
        return self.pressure_a is not None

    def follow(self, pressure_a: Iterable[float], pressure_b: Iterable[float], t: float) -> bool:
        """Move toward a plan's pressures [kPa], planned for time ``t`` [s] (the message's
        ``t``): at most ``max_rate`` x (t - the last t) per bundle; with ``time_constant``, the
        valves' modelled pressure moved over that time under the command before, then the
        command the plan within ``max_rate * time_constant`` of it (so a step is at most
        ``max_rate * (t - the last t + 2 time_constant)``). True when the command is the plan.
        A ``t`` not after the last one moves nothing (the model neither)."""
        goal_a, goal_b = _four(pressure_a, "pressure_a"), _four(pressure_b, "pressure_b")
        t = number(t, "t")
        if not math.isfinite(t):  # an infinite t jumped to the plan and then froze the command
            raise ArgumentError(f"t must be a finite time [s], got {t!r}")
        if self.pressure_a is None or self.pressure_b is None:
            self.pressure_a, self.pressure_b, self.t, self.slewing = goal_a, goal_b, t, False
            self.model_a, self.model_b = list(goal_a), list(goal_b)
            return True
        dt = 0.0 if self.t is None else max(0.0, t - self.t)
        self.t = t if self.t is None else max(self.t, t)
        tau = self.time_constant
        if tau is not None and self.model_a is not None and self.model_b is not None:
            rate, span = self.max_rate, self.max_rate * tau
            self.model_a = _valves(self.model_a, self.pressure_a, dt, tau, rate)
            self.model_b = _valves(self.model_b, self.pressure_b, dt, tau, rate)
            if dt > 0:  # (no time: nothing moves)
                moved_a = [min(max(g, m - span), m + span) for g, m in zip(goal_a, self.model_a, strict=True)]
                moved_b = [min(max(g, m - span), m + span) for g, m in zip(goal_b, self.model_b, strict=True)]
            else:
                moved_a, moved_b = list(self.pressure_a), list(self.pressure_b)
        else:
            step = self.max_rate * dt
            moved_a = [_toward(p, g, step) for p, g in zip(self.pressure_a, goal_a, strict=True)]
            moved_b = [_toward(p, g, step) for p, g in zip(self.pressure_b, goal_b, strict=True)]
        self.largest_step = max(
            self.largest_step,
            *(abs(m - p) for m, p in zip(moved_a + moved_b, self.pressure_a + self.pressure_b, strict=True)),
        )
        self.pressure_a, self.pressure_b = moved_a, moved_b
        self.slewing = moved_a != goal_a or moved_b != goal_b
        return not self.slewing

    def previous(self) -> dict | None:
        """The command as a request's ``previous`` (None before there is one)."""
        if self.pressure_a is None or self.pressure_b is None:
            return None
        return {"pressure_a": list(self.pressure_a), "pressure_b": list(self.pressure_b)}


def valve_after(p: float, command: float, dt: float, tau: float, rate: float) -> float:
    """A valve's pressure [kPa] dt [s] after ``p`` [kPa] under the held ``command`` [kPa]:
    dp/dt = (command - p) / tau [s], at most ``rate`` [kPa/s] either way, solved exactly (at the
    rate while the gap exceeds rate * tau, then the lag; the service's model of the valves).
    dt <= 0: ``p``; tau <= 0 (no lag): the rate alone."""
    if not dt > 0:
        return p
    if not tau > 0:
        return _toward(p, command, rate * dt)
    e = command - p
    size, knee = abs(e), rate * tau
    if size <= knee:
        left = size * math.exp(-dt / tau)
    else:
        linear = (size - knee) / rate  # [s] at the rate
        left = size - rate * dt if dt <= linear else knee * math.exp(-(dt - linear) / tau)
    return command - math.copysign(left, e)


def _real(x: object) -> bool:
    """An int or a float, not a bool (True is no rate [kPa/s] nor time [s])."""
    return isinstance(x, int | float) and not isinstance(x, bool)


def _valves(model: list[float], command: list[float], dt: float, tau: float, rate: float) -> list[float]:
    """:func:`valve_after` per bundle: the modelled pressures [kPa] dt [s] on under ``command``."""
    return [valve_after(m, c, dt, tau, rate) for m, c in zip(model, command, strict=True)]


def _four(values: Iterable[float], name: str) -> list[float]:
    out = vector(values, None, name)
    if len(out) != 4 or not all(math.isfinite(v) for v in out):
        raise ArgumentError(f"{name} must be 4 finite pressures [kPa], got {out}")
    return out


def _toward(value: float, goal: float, step: float) -> float:
    return max(goal, value - step) if value > goal else min(goal, value + step)

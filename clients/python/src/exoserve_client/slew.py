"""A pressure command that follows plans no faster than the valves: the stream helper's slew.

``client.stream(slew=True)`` keeps one :class:`Slew` as ``stream.command``: after each answer the
command moves toward the answer's pressures by at most ``max_rate`` [kPa/s] times the time
between the two messages' ``t`` [s], on every bundle (``slewing`` says it has not reached the
plan yet). ``max_rate`` is the service's valve rate (``GET /v1/model``'s
``actuator.valve_max_rate``) unless given. Plain Python: no I/O here.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

from exoserve_client.errors import ArgumentError
from exoserve_client.targets import number, vector


class Slew:
    """The command's bundle pressures [kPa] (4 per side) and the rate bounding their change.

    ``start``: the pressures the valves are at now, ``(pressure_a, pressure_b)`` [kPa]; the
    first plan is then approached from there. Without it the first plan is the command as it is
    (nothing is known to slew from).
    """

    def __init__(self, max_rate: float, start: tuple[Iterable[float], Iterable[float]] | None = None) -> None:
        if not (isinstance(max_rate, int | float) and math.isfinite(max_rate) and max_rate > 0):
            raise ArgumentError(f"max_rate must be a finite rate > 0 kPa/s, got {max_rate!r}")
        self.max_rate = float(max_rate)
        self.pressure_a: list[float] | None = None
        self.pressure_b: list[float] | None = None
        if start is not None:
            self.pressure_a, self.pressure_b = _four(start[0], "start[0]"), _four(start[1], "start[1]")
        self.t: float | None = None  # the t [s] of the last plan followed
        self.slewing = False  # the command has not reached the last plan yet
        self.largest_step = 0.0  # the largest change of a bundle in one follow() so far [kPa]

    @property
    def known(self) -> bool:
        """Whether there is a command (after the first plan, or with ``start``)."""
        return self.pressure_a is not None

    def follow(self, pressure_a: Iterable[float], pressure_b: Iterable[float], t: float) -> bool:
        """Move toward a plan's pressures [kPa], planned for time ``t`` [s] (the message's
        ``t``): at most ``max_rate`` x (t - the last t) per bundle. True when the command is
        the plan. A ``t`` not after the last one moves nothing."""
        goal_a, goal_b = _four(pressure_a, "pressure_a"), _four(pressure_b, "pressure_b")
        t = number(t, "t")
        if not math.isfinite(t):  # an infinite t jumped to the plan and then froze the command
            raise ArgumentError(f"t must be a finite time [s], got {t!r}")
        if self.pressure_a is None or self.pressure_b is None:
            self.pressure_a, self.pressure_b, self.t, self.slewing = goal_a, goal_b, t, False
            return True
        dt = 0.0 if self.t is None else max(0.0, t - self.t)
        self.t = t if self.t is None else max(self.t, t)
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


def _four(values: Iterable[float], name: str) -> list[float]:
    out = vector(values, None, name)
    if len(out) != 4 or not all(math.isfinite(v) for v in out):
        raise ArgumentError(f"{name} must be 4 finite pressures [kPa], got {out}")
    return out


def _toward(value: float, goal: float, step: float) -> float:
    return max(goal, value - step) if value > goal else min(goal, value + step)

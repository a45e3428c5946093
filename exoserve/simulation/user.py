r"""The user: a hand moved along a path, coupled to the device's hand by a human arm's impedance.

.. math::

    F_u = K_u (X_u - X) + D_u (\dot X_u - \dot X)

F_u [N] is the force the user applies to the device's hand; the device applies -F_u to the
user. K_u [N/m] and D_u [N s/m] are assumed (the parameter file's ``[user]``).
:class:`StretchPath` moves the user's hand from a start point along a unit direction by a
stretch and back, each way at a constant speed reached and left with a constant acceleration,
with a pause before and after. Or the user pushes with a given force instead:
:class:`ForceProfile` is F_u(t) itself, piecewise linear between samples (no coupling: the
hand goes where that force and the device take it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np


@dataclass(frozen=True)
class HandCoupling:
    """The user's arm impedance: stiffness K_u [N/m], damping D_u [N s/m]."""

    stiffness: float
    damping: float

    def force(self, x_user: np.ndarray, v_user: np.ndarray, x: np.ndarray, v: np.ndarray) -> np.ndarray:
        """F_u [N] on the device's hand at X [m], dX/dt [m/s] from the user's hand X_u [m],
        dX_u/dt [m/s]."""
        return self.stiffness * (x_user - x) + self.damping * (v_user - v)


@dataclass(frozen=True)
class _Leg:
    """Distance [m] at a top speed [m/s] with an acceleration [m/s^2]: a trapezoid (or a
    triangle where the distance is too short to reach the speed)."""

    distance: float
    speed: float
    acceleration: float

    # ramp, duration and a path's leg: computed once per object (each frame of a run read them
    # several times; cached_property writes past the frozen dataclass's __setattr__)
    @cached_property
    def ramp(self) -> float:
        """Time [s] to reach the top speed (or the peak of a triangle)."""
        return min(self.speed / self.acceleration, math.sqrt(self.distance / self.acceleration))

    @cached_property
    def duration(self) -> float:
        """Time [s] of the whole leg."""
        top = self.acceleration * self.ramp
        cruise = (self.distance - top * self.ramp) / top
        return 2.0 * self.ramp + cruise

    def at(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(distance [m], speed [m/s]) covered at times t [s] into the leg (clipped to it)."""
        a, ramp, total = self.acceleration, self.ramp, self.duration
        top = a * ramp
        t = np.clip(t, 0.0, total)
        s = np.where(
            t < ramp,
            0.5 * a * t * t,
            np.where(
                t <= total - ramp,
                0.5 * a * ramp * ramp + top * (t - ramp),
                self.distance - 0.5 * a * (total - t) ** 2,
            ),
        )
        v = np.where(t < ramp, a * t, np.where(t <= total - ramp, top, a * (total - t)))
        return s, v

    def at_time(self, t: float, ramp: float, total: float) -> tuple[float, float]:
        """:meth:`at` at one time t [s] (floats; ``ramp`` and ``total``: :attr:`ramp` and
        :attr:`duration` [s], given since they are the same at every t)."""
        a = self.acceleration
        t = min(max(t, 0.0), total)
        if t < ramp:
            return 0.5 * a * t * t, a * t
        if t <= total - ramp:
            return 0.5 * a * ramp * ramp + a * ramp * (t - ramp), a * ramp
        rest = total - t
        return self.distance - 0.5 * a * (rest * rest), a * rest


@dataclass(frozen=True)
class StretchPath:
    """The user's hand from ``start`` [m] along unit ``direction`` by ``stretch`` [m] and back,
    at ``speed`` [m/s] (``acceleration`` [m/s^2] to reach it), still for ``pause`` [s] before
    and after."""

    start: np.ndarray
    direction: np.ndarray
    stretch: float
    speed: float
    acceleration: float
    pause: float

    @cached_property
    def leg(self) -> _Leg:
        return _Leg(self.stretch, self.speed, self.acceleration)

    @cached_property
    def duration(self) -> float:
        """The whole run [s]: pause, out, back, pause."""
        return 2.0 * self.pause + 2.0 * self.leg.duration

    def at(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The user's hand position (N, 3) [m] and velocity (N, 3) [m/s] at times t (N,) [s]."""
        t = np.asarray(t, float)
        leg = self.leg
        out_t = t - self.pause
        s_out, v_out = leg.at(out_t)
        s_back, v_back = leg.at(out_t - leg.duration)
        s = s_out - s_back
        v = np.where(out_t < leg.duration, v_out, -v_back)
        v = np.where((out_t < 0.0) | (out_t > 2.0 * leg.duration), 0.0, v)
        return self.start + s[:, None] * self.direction, v[:, None] * self.direction

    def motion(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The intended motion at time t [s]: the user's hand position (3,) [m], velocity (3,)
        [m/s] and acceleration (3,) [m/s^2] (the acceleration of the path's ramps; zero while
        cruising or still)."""
        leg = self.leg
        ramp, dur = leg.ramp, leg.duration
        u = t - self.pause
        s_out, v_out = leg.at_time(u, ramp, dur)  # :meth:`at` at one time, on floats
        s_back, v_back = leg.at_time(u - dur, ramp, dur)
        speed = v_out if u < dur else -v_back
        if u < 0.0 or u > 2.0 * dur:
            speed = 0.0
        x, v = self.start + (s_out - s_back) * self.direction, speed * self.direction
        a = 0.0
        for start, sign in ((0.0, 1.0), (dur, -1.0)):
            w = u - start
            if 0.0 <= w < ramp:
                a = sign * leg.acceleration
            elif dur - ramp < w <= dur:
                a = -sign * leg.acceleration
        return x, v, a * self.direction


@dataclass(frozen=True)
class ForceProfile:
    """The user's force on the device's hand F_u [N] (robot frame) against time: ``times``
    (N,) [s], increasing from 0, and ``forces`` (N, 3) [N], linear in between and the last
    sample's after."""

    times: np.ndarray
    forces: np.ndarray

    def __post_init__(self) -> None:
        t, f = np.asarray(self.times, float), np.asarray(self.forces, float)
        if t.ndim != 1 or t.size < 1 or f.shape != (t.size, 3):
            raise ValueError(f"a force profile needs N times and (N, 3) forces, got {t.shape} and {f.shape}")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(f))):
            raise ValueError("a force profile's times and forces must be finite")
        if t[0] != 0.0 or np.any(np.diff(t) <= 0.0):
            raise ValueError("a force profile's times must start at 0 s and increase")
        object.__setattr__(self, "times", t)
        object.__setattr__(self, "forces", f)

    @property
    def duration(self) -> float:
        """The last sample's time [s]."""
        return float(self.times[-1])

    def at(self, t: np.ndarray) -> np.ndarray:
        """F_u (N, 3) [N] at times t (N,) [s]."""
        t = np.asarray(t, float)
        return np.stack([np.interp(t, self.times, self.forces[:, i]) for i in range(3)], axis=1)


def load_force_profile(path: str) -> ForceProfile:
    """A force profile from a CSV file with the header ``t,fx,fy,fz`` ([s], [N], robot frame)."""
    try:
        with open(path, encoding="utf-8") as f:
            header = f.readline().strip().replace(" ", "").split(",")
            if header != ["t", "fx", "fy", "fz"]:
                raise ValueError(f"{path}: the first line must be t,fx,fy,fz, got {','.join(header)}")
            rows = np.loadtxt(f, delimiter=",", ndmin=2)
    except OSError as exc:
        raise ValueError(f"cannot read {path}: {exc.strerror}") from None
    if rows.shape[1:] != (4,):
        raise ValueError(f"{path}: each line needs 4 numbers (t, fx, fy, fz), got {rows.shape[1:]}")
    try:
        return ForceProfile(rows[:, 0], rows[:, 1:])
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None

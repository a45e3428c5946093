r"""Robot-in-charge guidance, planned offline: pressures that carry the arm along a timed path.

The input is a timed path of joint angles :math:`q_i` [rad] at times :math:`t_i` [s] (strictly
increasing) and the guidance stiffness around each point (a direction target: k [N/m] along a
unit c; or a matrix target: a 3x3 stiffness [N/m]). For each point the planner
(:class:`~exoserve.planning.planner.Planner`, whose arm carries whatever load its model has:
the empty exoskeleton, or the exoskeleton with a wearer's arm) is asked for the pressures whose
natural equilibrium is :math:`q_i` with that stiffness around it, with the path's own dynamic
torque fed forward:

.. math::

    \tau_{ff,i} = M(q_i)\,\ddot q_i + C(q_i, \dot q_i)\,\dot q_i + D\,\dot q_i

(Pinocchio's RNEA, :class:`~exoserve.stiffness.inverse_dynamics.InverseDynamics`; exact, since
the motion is known in advance). :math:`\dot q, \ddot q` are given, or are the timing's own:
second-order finite differences of the given samples on their (possibly uneven) times
(:func:`joint_motion`; exact for a quadratic in t).

**Valves.** Each bundle's pressure follows its command with a first-order lag
:math:`\tau_v` [s] and a rate limit [kPa/s] (the parameter file's ``[valves]``). The plan
:math:`P_i` is the pressure the path needs at :math:`t_i`. With the valve lead, the command
sent at :math:`t_i` and held until :math:`t_{i+1}` is the one whose lag brings the valves from
their state :math:`p_i` to a state :math:`s_{i+1}` exactly at :math:`t_{i+1}` (dead-beat: no
ringing):

.. math::

    c_i = p_i + (s_{i+1} - p_i) / (1 - e^{-x}), \qquad x = \Delta_i/\tau_v, \quad
    \Delta_i = t_{i+1} - t_i

Aimed at the plan itself (:math:`s_{i+1} = P_{i+1}`), the lag's curve runs ahead of the plan
between the points: its mean over the interval is a share :math:`\bar f = 1/(1 - e^{-x}) - 1/x`
(0.53 at 90 Hz and 30 ms) of the change, not a half, the pressure about
:math:`\Delta^2/(12\tau_v)` (0.34 ms) early, and the arm, which follows the torque's mean, runs
ahead of the path. So the lead aims short by :math:`a = \bar f - 1/2` of the interval's change,

.. math::

    s_{i+1} = P_{i+1} - a\,(P_{i+1} - P_i),

and the valves' mean over each interval is then the mean of its two plans, to
:math:`(a/2 - a^2)` of the plans' second difference. Each point is planned within the reach that
keeps :math:`|c_i - p_i| \le \dot p_{max}\,\tau_v` (where the valves' own rate limit never binds:
a change of at most :math:`\dot p_{max}\,\tau_v\,(1 - e^{-x})` per interval) and the command
inside the supply range (a bundle falls toward the supply's floor no faster than
:math:`p_{min} + (p_i - p_{min})e^{-x}`, and rises no faster toward its ceiling), through the
planner's ``rate_limit`` (status ``rate_limited`` where that binds; the plan then holds its
torque and its target where the reachable pressures allow, as it reports). :math:`s_{i+1}` is
kept inside the same reach. A command beyond the supply range (rounding only, counted in
``clipped`` beyond :data:`CLIP_TOLERANCE`) is clipped, and the valves' modelled state then
follows the clipped command. Without the lead, the command is the plan itself and the reach is
:math:`\dot p_{max}\,\Delta`. The first point's valves are assumed at its plan (the exercise
starts at rest there).

**Deterministic.** No wall clock: each point's plan gets a work budget of
:data:`POINT_CHECKS` deadline checks (:meth:`~exoserve.deadline.Deadline.after_checks`), so the
same input gives the same pressures on any machine and any load. :class:`Guide` plans point by
point (a caller may stop between points and go on later, as the service's trajectory slices
do); :func:`plan_guidance` plans them all.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from exoserve.deadline import Deadline
from exoserve.errors import InputError, InvalidTarget, NonFiniteInput, ShapeError
from exoserve.planning.planner import Planner
from exoserve.planning.plans import PlanResult, Previous
from exoserve.planning.rate_limit import RateLimit, reachable
from exoserve.planning.targets import BandTarget, Target
from exoserve.stiffness.inverse_dynamics import InverseDynamics

# Fewest points of a guided path (a second difference needs three).
MIN_POINTS = 3
# Each point's work budget [deadline checks]: far above what a plan needs (about 13 for a
# smooth plan, a few hundred for the heaviest), so the budget never cuts a plan in practice,
# and where it would, the cut is the same on every machine.
POINT_CHECKS = 100_000
# A command beyond the supply range by more than this [kPa] counts as clipped (less is rounding).
CLIP_TOLERANCE = 1e-6


@dataclass(frozen=True)
class GuidedPath:
    """A timed path to guide the arm along.

    Attributes:
        t: (N,) times [s], strictly increasing, N >= :data:`MIN_POINTS`.
        q: (N, 4) joint angles [rad].
        targets: the guidance stiffness around every point (one target) or around each (N
            targets): direction, matrix or min_stiffness targets [N/m]; not a band (a band
            pulls the hand off the path).
        qd, qdd: (N, 4) joint velocities [rad/s] and accelerations [rad/s^2]; default: the
            timing's own (:func:`joint_motion`).
    """

    t: np.ndarray
    q: np.ndarray
    targets: Target | Sequence[Target]
    qd: np.ndarray | None = None
    qdd: np.ndarray | None = None

    def __post_init__(self) -> None:
        t = np.asarray(self.t, dtype=float)
        if t.ndim != 1:
            raise ShapeError(f"t must be a list of times [s], got shape {t.shape}")
        n = t.size
        if n < MIN_POINTS:
            raise InputError(f"a guided path needs at least {MIN_POINTS} points (t and q), got {n}")
        if not np.all(np.isfinite(t)):
            raise NonFiniteInput("t contains NaN or Infinity")
        bad = np.flatnonzero(np.diff(t) <= 0.0)
        if bad.size:
            i = int(bad[0]) + 1
            raise InputError(
                f"t[{i}] = {t[i]:g} s is not after t[{i - 1}] = {t[i - 1]:g} s: t must increase strictly"
            )
        with np.errstate(over="ignore"):
            span = t[-1] - t[0]
        if not np.isfinite(span):
            raise InputError(f"t spans {t[0]:g} .. {t[-1]:g} s: too long a span to difference; shift t")
        object.__setattr__(self, "t", t)
        for name in ("q", "qd", "qdd"):
            v = getattr(self, name)
            if v is None:
                continue
            a = np.asarray(v, dtype=float)
            if a.ndim != 2 or a.shape[0] != n or (name != "q" and a.shape != self.q.shape):
                raise ShapeError(f"{name} must have one row per time ({n}), as q, got shape {a.shape}")
            if not np.all(np.isfinite(a)):
                raise NonFiniteInput(f"{name} contains NaN or Infinity")
            object.__setattr__(self, name, a)
        if (self.qd is None) != (self.qdd is None):
            raise InputError("give both qd and qdd, or neither (then they are the timing's own)")
        targets = self.targets
        if isinstance(targets, Sequence) and not isinstance(targets, str):
            if len(targets) != n:
                raise ShapeError(f"{len(targets)} targets for {n} points: give one, or one per point")
            listed: tuple[Target, ...] = tuple(targets)
        else:
            listed = (targets,)  # type: ignore[assignment]
        for target in listed:
            if isinstance(target, BandTarget):
                raise InvalidTarget(
                    "guidance holds the hand on the path: give a direction or matrix target "
                    "(the stiffness around each point), not a band"
                )
        object.__setattr__(self, "targets", listed)

    def __len__(self) -> int:
        return int(self.t.size)

    def target(self, i: int) -> Target:
        """The guidance target at point i."""
        listed = self.targets
        return listed[0] if len(listed) == 1 else listed[i]  # type: ignore[index, arg-type]

    def motion(self) -> tuple[np.ndarray, np.ndarray]:
        """(qd [rad/s], qdd [rad/s^2]), each (N, 4): the given ones, else :func:`joint_motion`."""
        if self.qd is not None and self.qdd is not None:
            return self.qd, self.qdd
        return joint_motion(self.t, self.q)


def joint_motion(t: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Velocities [rad/s] and accelerations [rad/s^2] of samples q (N, 4) [rad] at times t (N,)
    [s]: second-order finite differences on the (possibly uneven) times, one-sided at the ends
    (numpy.gradient, edge_order 2), the acceleration the velocity's own differences."""
    with np.errstate(all="ignore"):  # times too close give non-finite values: the caller says so
        qd = np.gradient(q, t, axis=0, edge_order=2)
        qdd = np.gradient(qd, t, axis=0, edge_order=2)
    return qd, qdd


@dataclass(frozen=True)
class ValveModel:
    """The valves the plan leads: time constant tau_v [s], rate limit [kPa/s], supply range
    [kPa] (the parameter file's ``[valves]`` and ``[pressure]``)."""

    time_constant: float
    max_rate: float
    p_min: float = 0.0
    p_max: float = 600.0

    def reach_rate(self, dt: float, lead: bool) -> float:
        """The rate [kPa/s] a plan may change at over dt [s]: with the lead, what keeps the
        leading command within max_rate * tau_v of the valves' state; without, max_rate."""
        if not lead:
            return self.max_rate
        tau = self.time_constant
        return self.max_rate * tau * -math.expm1(-dt / tau) / dt


@dataclass(frozen=True)
class GuidedPoint:
    """One point of a guided plan.

    Attributes:
        t: its time [s].
        plan: the planner's answer at the point (pressures the valves must have at t [kPa],
            status, stiffness, torque command including the feedforward [N m]).
        feedforward: (4,) the path's dynamic torque fed forward [N m] (zeros without it).
        qd, qdd: (4,) the joint velocity [rad/s] and acceleration [rad/s^2] used.
        valves: (8,) the valves' modelled state at t [kPa] (pa then pb): with the lead, the
            plan less :func:`lead_share` of its change from the point before (module doc).
        command_a, command_b: (4,) the command to send at t and hold until the next point [kPa]
            (the lead toward the next point's plan; the last point: its own plan). Known once
            the next point is planned (:meth:`Guide.commands`).
    """

    t: float
    plan: PlanResult
    feedforward: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    valves: np.ndarray


@dataclass
class GuidedPlan:
    """A whole guided path's plan: the points and the commands [kPa] (N, 4) each bundle, with
    how many commands the supply range clipped (then the valves miss the next plan)."""

    points: list[GuidedPoint]
    command_a: np.ndarray
    command_b: np.ndarray
    clipped: int

    @property
    def statuses(self) -> dict[str, int]:
        """How many points have each status."""
        out: dict[str, int] = {}
        for p in self.points:
            out[p.plan.status] = out.get(p.plan.status, 0) + 1
        return out


class Guide:
    """Plans a :class:`GuidedPath` point by point (module doc); deterministic.

    Args:
        planner: the arm's planner (its model is the load carried: with a wearer, the
            wearer's arm too).
        dynamics: the arm's inverse dynamics (the same model), for the feedforward.
        valves: the valves to lead and respect.
        path: the path.
        feedforward: feed the path's dynamic torque forward (False: quasi-static plans).
        valve_lead: lead the valves' lag (False: command each point's plan at its time).
        stiffness_model: the planner's ``full`` (default: what the hand feels) or ``joints``.
        objective: ``min_pressure`` (default) or ``smooth`` (least change from the point before).
    """

    def __init__(
        self,
        planner: Planner,
        dynamics: InverseDynamics,
        valves: ValveModel,
        path: GuidedPath,
        feedforward: bool = True,
        valve_lead: bool = True,
        stiffness_model: str | None = None,
        objective: str = "min_pressure",
    ) -> None:
        if dynamics.nq != planner.h:
            raise ValueError("the inverse dynamics and the planner must be of one arm")
        if path.q.shape[1] != planner.h:
            raise ShapeError(f"q must have {planner.h} angles per point (rad), got {path.q.shape[1]}")
        self.planner, self.dynamics, self.valves, self.path = planner, dynamics, valves, path
        self.feedforward, self.valve_lead = bool(feedforward), bool(valve_lead)
        self.stiffness_model, self.objective = stiffness_model, objective
        self.qd, self.qdd = path.motion()
        bad = np.flatnonzero(~(np.isfinite(self.qd).all(axis=1) & np.isfinite(self.qdd).all(axis=1)))
        if bad.size:
            i = int(bad[0])
            raise InputError(
                f"points[{i}]: the path's joint velocities or accelerations are not finite (points "
                f"too close in t for their change in q, at t = {path.t[i]:g} s): spread t"
            )
        self.points: list[GuidedPoint] = []
        self._commands: list[np.ndarray] = []  # (8,) command at each point but the last
        self.clipped = 0

    @property
    def done(self) -> int:
        """Points planned so far."""
        return len(self.points)

    def step(self) -> GuidedPoint:
        """Plan the next point (and the command of the point before it).

        Raises:
            InputError and its children, naming the point (``point i: ...``)."""
        i, path, h = self.done, self.path, self.planner.h
        qd, qdd = self.qd[i], self.qdd[i]
        ff = self.dynamics.inertia_coriolis_damping_torque(path.q[i], qd, qdd) if self.feedforward else None
        limit = previous = None
        if self.points:
            before = self.points[-1].valves
            previous = Previous(before[:h].copy(), before[h:].copy())
            dt = float(path.t[i] - path.t[i - 1])
            decay = math.exp(-dt / self.valves.time_constant) if self.valve_lead else 0.0
            limit = RateLimit(previous, dt, self.valves.reach_rate(dt, self.valve_lead), decay)
        try:
            res = self.planner.plan(
                path.q[i],
                path.target(i),
                objective=self.objective,
                previous=previous,
                stiffness_model=self.stiffness_model,
                deadline=Deadline.after_checks(POINT_CHECKS),
                rate_limit=limit,
                torque_feedforward=ff,
            )
        except InputError as exc:
            exc.args = (f"point {i}: {exc}",)
            raise
        want = np.concatenate([res.pressure_a, res.pressure_b])
        state = want if not self.points else self._lead(want, float(path.t[i] - path.t[i - 1]))
        point = GuidedPoint(
            t=float(path.t[i]),
            plan=res,
            feedforward=np.zeros(h) if ff is None else ff,
            qd=qd.copy(),
            qdd=qdd.copy(),
            valves=state,
        )
        self.points.append(point)
        return point

    def _lead(self, want: np.ndarray, dt: float) -> np.ndarray:
        """Append the command of the point before (toward the plan ``want`` [kPa] in dt [s])
        and return the valves' modelled state [kPa] this point then has."""
        v, before = self.valves, self.points[-1]
        p = before.valves
        if self.valve_lead:
            x = dt / v.time_constant
            gain = -math.expm1(-x)  # 1 - exp(-dt / tau)
            plan = np.concatenate([before.plan.pressure_a, before.plan.pressure_b])
            aim = want - lead_share(x) * (want - plan)
            lo, hi = reachable(p, v.max_rate * v.time_constant * gain, math.exp(-x), v.p_min, v.p_max)
            command = p + (np.minimum(np.maximum(aim, lo), hi) - p) / gain
        else:
            command = want.copy()
        # np.minimum / np.maximum: np.clip's result, at a fraction of its cost on 8 numbers
        held = np.minimum(np.maximum(command, v.p_min), v.p_max)
        if float(np.max(np.abs(held - command))) > CLIP_TOLERANCE:
            self.clipped += 1
        self._commands.append(held)
        # the valves after dt under that command: the lag (rate capped), within the supply
        decay = math.exp(-dt / v.time_constant)
        reach = v.max_rate * dt
        change = np.minimum(np.maximum((held - p) * (1.0 - decay), -reach), reach)
        return np.minimum(np.maximum(p + change, v.p_min), v.p_max)

    def commands(self) -> tuple[np.ndarray, np.ndarray]:
        """(command_a, command_b) [kPa], (done, 4) each: each planned point's command, the
        last planned point's its own plan (held)."""
        h = self.planner.h
        rows = list(self._commands)
        if self.points:
            last = self.points[-1].plan
            rows.append(np.concatenate([last.pressure_a, last.pressure_b]))
        c = np.array(rows, dtype=float).reshape(-1, 2 * h)
        return c[:, :h], c[:, h:]

    def plan(self) -> GuidedPlan:
        """Plan every point left; the whole plan."""
        while self.done < len(self.path):
            self.step()
        a, b = self.commands()
        return GuidedPlan(list(self.points), a, b, self.clipped)


def lead_share(x: float) -> float:
    """The share a of an interval's change by which the valve lead aims short (module doc):
    :math:`1/(1 - e^{-x}) - 1/x - 1/2` for x = dt / tau_v (dimensionless, > 0), about x / 12."""
    if x < 1e-3:  # the closed form cancels; its series to x^3
        return x / 12.0 - x**3 / 720.0
    return 1.0 / -math.expm1(-x) - 1.0 / x - 0.5


def plan_guidance(
    planner: Planner,
    dynamics: InverseDynamics,
    valves: ValveModel,
    path: GuidedPath,
    feedforward: bool = True,
    valve_lead: bool = True,
) -> GuidedPlan:
    """The guided plan of ``path`` (:class:`Guide`; pressures [kPa], torques [N m])."""
    return Guide(planner, dynamics, valves, path, feedforward=feedforward, valve_lead=valve_lead).plan()


def minimum_jerk(
    q0: np.ndarray, q1: np.ndarray, duration: float, t: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The minimum-jerk move from q0 to q1 [rad] in ``duration`` [s] at times t (N,) [s]:
    (q [rad], q' [rad/s], q'' [rad/s^2]), each (N, 4); q = q0 + (q1 - q0)(10 s^3 - 15 s^4 +
    6 s^5), s = t / duration, still before 0 and after ``duration``."""
    d = float(duration)
    s = np.clip(np.asarray(t, float) / d, 0.0, 1.0)[:, None]
    span = np.asarray(q1, float) - np.asarray(q0, float)
    q = np.asarray(q0, float) + span * (10.0 * s**3 - 15.0 * s**4 + 6.0 * s**5)
    qd = span * (30.0 * s**2 - 60.0 * s**3 + 30.0 * s**4) / d
    qdd = span * (60.0 * s - 180.0 * s**2 + 120.0 * s**3) / d**2
    return q, qd, qdd

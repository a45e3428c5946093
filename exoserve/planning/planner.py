r"""Natural-stiffness planner: muscle pressures from a target stiffness (model.md §6, eqs. 46-52).

The facade: it checks the input, prepares the point (the torque command Q = G + J^T F [N m],
the joint stiffness boxes [N m/rad]) and hands it to the task of the target's kind through the
table of :mod:`exoserve.planning.tasks` (``direction``/``band``, ``min_stiffness``, ``matrix``)
with an objective object (:mod:`~exoserve.planning.objectives`: least total pressure [kPa] or
least squared change [kPa^2]); :mod:`~exoserve.planning.forward` recovers the pressures and
recomputes every torque and stiffness by the forward model. Trajectories of direction and band
targets take the batch path (:mod:`~exoserve.planning.batch_planner`). docs/architecture.md.
"""

from __future__ import annotations

from collections.abc import Sequence
from contextlib import nullcontext

import numpy as np

from exoserve import deadline
from exoserve.deadline import Deadline, TimedOut
from exoserve.deadline import within as deadline_within
from exoserve.errors import InputError
from exoserve.planning.batch_planner import plan_directions_batch, plan_smooth_batch
from exoserve.planning.context import PlanContext
from exoserve.planning.forward import finish
from exoserve.planning.frame_step import LANE_MISSED, Reach, cut_answer, reach_of, stopped_why
from exoserve.planning.objectives import LeastChange, LeastPressure, PlanObjective
from exoserve.planning.plans import OBJECTIVES, STATUSES, PlanResult, Previous, TrajectoryPoint
from exoserve.planning.problem import Point
from exoserve.planning.rate_limit import RateLimit, plan_rate_limited
from exoserve.planning.targets import BandTarget, DirectionTarget, Target
from exoserve.planning.tasks import check_target, task_for

__all__ = ["OBJECTIVES", "STATUSES", "PlanResult", "Planner", "Previous", "TrajectoryPoint"]


class Planner(PlanContext):
    """Plans pressures for one arm. Build once; not thread-safe (one per thread or process).
    The arguments are :class:`~exoserve.planning.context.PlanContext`'s."""

    def check_target(self, target: Target) -> None:
        """Target stiffness within the configured range [N/m]."""
        check_target(self, target)

    def plan(
        self,
        q: np.ndarray,
        target: Target,
        hand_force: np.ndarray | None = None,
        objective: str = "min_pressure",
        previous: Previous | None = None,
        stiffness_model: str | None = None,
        pressure_weight: float | None = None,
        deadline: Deadline | float | None = None,
        rate_limit: RateLimit | None = None,
        torque_feedforward: np.ndarray | None = None,
    ) -> PlanResult:
        """Plan pressures at joint angles q [rad] for ``target`` (robot frame).

        Args:
            q: (4,) joint angles within their actuation ranges [rad].
            target: a :mod:`exoserve.planning.targets` target.
            hand_force: (3,) force the device applies to the hand [N]; default zero.
            objective: ``min_pressure`` or ``smooth``.
            previous: the previous point's pressures [kPa]: ``smooth``'s reference, and with
                either objective the command a ``timed_out`` answer stays within one frame of.
            stiffness_model: ``full`` (muscles + gravity + load: what the hand feels) or
                ``joints`` (the paper's joints-only chain); default: the planner's.
            pressure_weight: smooth only: weight rho [kPa] of the total pressure added to the
                squared change [kPa^2]; default from the parameter file.
            deadline: wall-clock limit of this plan, seconds from now or a
                :class:`~exoserve.deadline.Deadline` (:meth:`~exoserve.deadline.Deadline.after_checks`:
                a work budget); default: the calling thread's (none outside
                :func:`exoserve.deadline.within`). A plan stopped at it has status
                ``timed_out``, whatever happened before (a clamped joint, a rate limit): one
                frame of the valves from the known previous command (``rate_limit``'s, else
                ``previous``, for either objective) toward the best stable plan found by then,
                or with none known the least-pressure holding plan
                (:mod:`exoserve.planning.frame_step`).
            rate_limit: the valves' reach by the next frame (previous commanded pressures
                [kPa], dt [s], rate [kPa/s]): where the plan needs more change, the reachable
                plan closest to the target, status ``rate_limited``
                (:mod:`exoserve.planning.rate_limit`).
            torque_feedforward: (4,) torque [N m] added to the torque command, e.g. the arm's
                inverse dynamics M q'' + C q' + D q' of the intended motion
                (:mod:`exoserve.stiffness.inverse_dynamics`); default none (quasi-static).

        Raises:
            InputError and its children, before any solve.
        """
        stiffness_model = self._checked(
            objective, stiffness_model, pressure_weight, target, previous=previous, rate_limit=rate_limit
        )
        goal = _objective(objective, previous, self.rho(pressure_weight))
        reach = reach_of(self, previous, rate_limit)
        if rate_limit is not None:
            with deadline_within(deadline) if deadline is not None else nullcontext():
                prep = self.prepare(q, hand_force, target, stiffness_model, torque_feedforward)
                return plan_rate_limited(self, prep, rate_limit, lambda p: self._plan(p, target, goal, reach))
        ff = torque_feedforward
        if deadline is None:
            return self._plan(self.prepare(q, hand_force, target, stiffness_model, ff), target, goal, reach)
        with deadline_within(deadline):
            return self._plan(self.prepare(q, hand_force, target, stiffness_model, ff), target, goal, reach)

    def fallback(
        self,
        q: np.ndarray,
        target: Target,
        hand_force: np.ndarray | None = None,
        objective: str = "min_pressure",
        previous: Previous | None = None,
        stiffness_model: str | None = None,
        rate_limit: RateLimit | None = None,
        why: str = LANE_MISSED,
    ) -> PlanResult:
        """The answer :meth:`plan` gives when it is stopped before its solver's first stable
        iterate, computed with no solver and no deadline check (closed form, a fraction of a
        millisecond): status ``timed_out``; one frame of the valves from the known previous
        command (``rate_limit``'s [kPa, s], else ``previous`` [kPa] over one frame at
        ``[controller] frame_rate``) toward the least-pressure holding plan, or that plan
        where none is known (:mod:`exoserve.planning.frame_step`). ``why``: the message's
        first words. The arguments are :meth:`plan`'s, checked the same way.

        Raises:
            InputError and its children."""
        stiffness_model = self._checked(
            objective, stiffness_model, None, target, previous=previous, rate_limit=rate_limit
        )
        p = self.prepare(q, hand_force, target, stiffness_model)
        return cut_answer(self, p, None, target, reach_of(self, previous, rate_limit), why=why)

    def _checked(
        self,
        objective: str,
        stiffness_model: str | None,
        pressure_weight: float | None,
        target: Target,
        previous: Previous | None,
        rate_limit: RateLimit | None,
    ) -> str:
        """Check :meth:`plan`'s and :meth:`fallback`'s inputs (options, previous pressures
        [kPa], the target, the rate limit's previous pressures [kPa]); the stiffness model to
        use (the call's, else the planner's).

        Raises:
            InputError and its children."""
        model = stiffness_model or self.stiffness_model
        self.check_options(objective, model, pressure_weight, target)
        if previous is not None:
            self.check_previous(previous)
        self.check_target(target)
        if rate_limit is not None:
            self.check_previous(rate_limit.previous)
        return model

    def plan_trajectory(
        self,
        points: Sequence[TrajectoryPoint],
        objective: str = "min_pressure",
        previous: Previous | None = None,
        stiffness_model: str | None = None,
        pressure_weight: float | None = None,
        deadline: float | None = None,
    ) -> list[PlanResult]:
        """Plan points in order. With ``smooth`` each point is planned relative to the one before
        (the first relative to ``previous``, if given). Every point is checked before any solve;
        an error names the point's index.

        ``deadline`` [s]: each point's wall-clock limit (a point stopped at it has status
        ``timed_out``); default none. The calling thread's deadline
        (:func:`exoserve.deadline.within`) bounds the whole trajectory: once it passes,
        :class:`~exoserve.deadline.TimedOut` is raised (within one point's deadline)."""
        model = stiffness_model or self.stiffness_model
        i = 0
        try:  # (one try for the loop: a context manager per point costs 5 us)
            for i, pt in enumerate(points):  # noqa: B007 (i names the point in the error)
                self.check_options(objective, model, pressure_weight, pt.target)
        except InputError as exc:
            _name(exc, i)
            raise
        if previous is not None:
            self.check_previous(previous)
        rho = self.rho(pressure_weight)

        def alone(i: int, prev: Previous | None) -> PlanResult:  # one point, checked, in its deadline
            pt = points[i]  # (prev: the point before's pressures, smooth's and the reach's)
            try:
                prep = self.prepare(pt.q, pt.hand_force, pt.target, model)
                goal = _objective(objective, prev, rho)
                return self.plan_point(deadline, prep, pt.target, goal, reach_of(self, prev, None))
            except InputError as exc:
                _name(exc, i)
                raise

        if len(points) > 1 and all(_directional_force(pt.target) for pt in points):
            if objective == "min_pressure":
                batch = plan_directions_batch(self, points, model)
                # a point the batch leaves (infeasible, unstable, margin binding): alone, within
                # the valves' reach of the point before if it is cut short
                planned: list[PlanResult] = []
                for i, r in enumerate(batch):
                    before = Previous(planned[-1].pressure_a, planned[-1].pressure_b) if planned else previous
                    planned.append(alone(i, before) if r is None else r)
                return planned
            if model == "full":
                chained = plan_smooth_batch(self, points, previous, rho, alone)
                if chained is not None:
                    return chained
        prepared = []
        try:
            for i, pt in enumerate(points):  # noqa: B007 (i names the point in the error)
                self.check_target(pt.target)
                prepared.append(self.prepare(pt.q, pt.hand_force, pt.target, model))
        except InputError as exc:
            _name(exc, i)
            raise
        out: list[PlanResult] = []
        for pt, prep in zip(points, prepared, strict=True):
            # smooth: the two last plans, extrapolated, start the convex solve (a start only:
            # that problem has one optimum, so the answer does not depend on it)
            start = None
            if objective == "smooth" and len(out) >= 2:
                start = 2.0 * out[-1].joint_stiffness - out[-2].joint_stiffness
            before = Previous(out[-1].pressure_a, out[-1].pressure_b) if out else previous
            try:
                goal = _objective(objective, previous, rho, start)
                res = self.plan_point(deadline, prep, pt.target, goal, reach_of(self, before, None))
            except TimedOut as exc:  # the trajectory's time limit, after this point
                exc.done = len(out) + 1
                raise
            out.append(res)
            if objective == "smooth":
                previous = Previous(res.pressure_a, res.pressure_b)
        return out

    def plan_point(
        self,
        seconds: float | None,
        p: Point,
        target: Target,
        objective: PlanObjective,
        reach: Reach | None = None,
    ) -> PlanResult:
        """One prepared point of a trajectory within ``seconds`` [s] (None: the thread's
        deadline alone; ``reach``: the previous point's, for an answer cut short), never past
        the thread's deadline; raises
        :class:`~exoserve.deadline.TimedOut` after the point if the thread's deadline has passed
        (the trajectory's time limit)."""
        if seconds is None:
            res = self._plan(p, target, objective, reach)
        else:
            outer = deadline.current()
            with deadline_within(Deadline(min(seconds, outer.remaining()))):
                res = self._plan(p, target, objective, reach)
        deadline.check()
        return res

    def _plan(
        self, p: Point, target: Target, objective: PlanObjective, reach: Reach | None = None
    ) -> PlanResult:
        """The plan of a prepared point by its target's task; one stopped at the thread's
        deadline is answered within ``reach`` of the known previous command, toward the best
        stable plan found by then (:func:`~exoserve.planning.frame_step.cut_answer`)."""
        try:
            return finish(self, p, task_for(target).solve(self, p, target, objective), target)
        except TimedOut as exc:
            why = stopped_why(deadline.current().seconds)
            return cut_answer(self, p, exc.best, target, reach, why=why)


def _objective(
    name: str, previous: Previous | None, rho: float, start: np.ndarray | None = None
) -> PlanObjective:
    """``smooth`` with a previous point is least change; anything else least pressure."""
    if name == "smooth" and previous is not None:
        return LeastChange(previous=previous, rho=rho, start=start)
    return _LEAST_PRESSURE


_LEAST_PRESSURE = LeastPressure()


def _directional_force(target: Target) -> bool:
    """A direction or band target measured along the force (the batch path's targets)."""
    return isinstance(target, DirectionTarget | BandTarget) and target.along == "force"


def _name(exc: InputError, i: int) -> None:
    """Prefix the message of ``exc`` with ``point i:``."""
    exc.args = (f"point {i}: {exc}",)

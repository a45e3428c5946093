r"""The answer of a plan that did not finish: one frame of the valves toward the best plan found.

A plan stopped at its deadline (or one the service answers without planning, when its lane
missed the deadline) has no finished plan to return. Its answer, status ``timed_out``, is built
here in closed form, with no solver:

1. **The goal**: where the previous command is known, the solver's best stable iterate D
   [N m/rad] where it has one (stable with the margin for the tasks whose answers keep it),
   else (and always where no previous command is known) the *least-pressure holding plan*
   (:func:`least_pressure_holding`): each joint at the softest stiffness of its box (the box of
   stiffnesses whose pressures hold the joint's torque command), raised along the segment from
   the softest D_lo toward the stiffest D_hi, :math:`D(\lambda) = D_{lo} + \lambda (D_{hi} -
   D_{lo})`, only as far as stability with the margin in the full model needs (the least
   such :math:`\lambda`: K = diag(D) + H - margin I grows with :math:`\lambda`, so the stable
   :math:`\lambda` are an interval up to 1, whose end is one 4 x 4 eigenvalue problem). A joint's total
   pressure grows with its stiffness, so this is the least total pressure on that segment, and
   the least in the whole box wherever the softest plan is stable. It is never the stiffest
   plan, except where no plan of the box is stable (then every answer is unstable and the
   stiffest is the nearest to stable, as the finished plan returns).
2. **The reach**: where the previous command is known (:class:`Reach`: a request's
   ``previous``, a stream's last answer on the arm, a trajectory's previous point, a rate
   limit's previous), each bundle can move at most ``step`` = ``[valves] max_rate`` dt [kPa]
   from it, dt the rate limit's (a message's ``t``) or one frame at ``[controller]
   frame_rate``. Each joint's stiffness box is cut to the stiffnesses that reachable pressures
   give while holding its torque (:func:`~exoserve.planning.rate_limit.limited_point`; a joint
   that cannot hold it within the reach is pinned at the reachable pressures closest to
   holding it), and the goal is clipped into that box: per joint the reachable holding
   pressures closest to the goal's. Where the clipped plan breaks stability with the margin, it
   is raised along the segment toward the stiffest reachable plan, as in 1. With only
   ``pressure_a`` known, bundle a is held within its reach and bundle b is free in the supply
   range (its previous is unknown).
3. Pressures by the joint controller, every torque and stiffness recomputed by the forward
   model (:func:`~exoserve.planning.forward.finish`); ``stable`` and the torque left
   unbalanced (``torque_command - joint_torque``, also in the message) are reported as they are.

Units: kPa, kPa/s, s, N m, N m/rad.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from exoserve.planning.context import PlanContext
from exoserve.planning.forward import TIMED_OUT, finish
from exoserve.planning.plans import PlanResult, Previous
from exoserve.planning.problem import Point, Solution
from exoserve.planning.rate_limit import RateLimit, limited_point, reachable
from exoserve.planning.targets import MatrixTarget, Target
from exoserve.planning.tasks import task_for
from exoserve.stiffness.joint_space import is_stable

# Bisection steps on lambda in [0, 1]: the stiffness found is within 2^-32 of the box's width
# above the least stable one (about 1e-7 N m/rad for the widest boxes).
BISECTIONS = 32
LANE_MISSED = "the plan's lane did not answer by its deadline, so the service answered without planning"


@dataclass(frozen=True)
class Reach:
    """Where the valves can take each bundle by the next frame.

    Attributes:
        previous: the command they follow now [kPa] (``pressure_b`` None: bundle b unknown,
            left free in the supply range).
        dt: time to the next frame [s] (> 0).
        max_rate: the valves' rate limit [kPa/s] (> 0).
        decay: a led plan's lag over dt (:class:`~exoserve.planning.rate_limit.RateLimit`'s;
            0: none).
    """

    previous: Previous
    dt: float
    max_rate: float
    decay: float = 0.0

    @property
    def step(self) -> float:
        """The most a bundle moves by the next frame [kPa]."""
        return self.max_rate * self.dt

    def box(self, p_min: float, p_max: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(lo_a, hi_a, lo_b, hi_b) [kPa]: each bundle's reachable pressures (a led plan's
        ``decay``: :class:`~exoserve.planning.rate_limit.RateLimit`'s)."""
        step = self.step
        pa = np.asarray(self.previous.pressure_a, float)
        lo_a, hi_a = reachable(pa, step, self.decay, p_min, p_max)
        if self.previous.pressure_b is None:
            return lo_a, hi_a, np.full_like(pa, p_min), np.full_like(pa, p_max)
        pb = np.asarray(self.previous.pressure_b, float)
        return (lo_a, hi_a, *reachable(pb, step, self.decay, p_min, p_max))


def reach_of(ctx: PlanContext, previous: Previous | None, rate_limit: RateLimit | None) -> Reach | None:
    """The known previous command's reach: the rate limit's (its dt [s]), else ``previous``'s
    over one frame (``1 / [controller] frame_rate`` [s]); None where neither is given."""
    if rate_limit is not None:
        return Reach(rate_limit.previous, rate_limit.dt, rate_limit.max_rate, rate_limit.decay)
    if previous is not None:
        return Reach(previous, ctx.frame_seconds, ctx.max_rate)
    return None


def _least_stable_on(lo: np.ndarray, hi: np.ndarray, h: np.ndarray, margin: float) -> np.ndarray:
    """The least-stiffness D [N m/rad] on the segment lo -> hi with diag(D) + H - margin I
    positive definite; requires hi stable with ``margin`` (lo is returned where it is).

    With A = diag(lo) + H - margin I and the spans S = hi - lo, the least lambda is the
    largest eigenvalue of -S_f^(-1/2) A' S_f^(-1/2) over the joints f with a span (A' = A's
    Schur complement of the pinned joints, which are positive definite there as at hi): one
    small symmetric eigenvalue problem, nudged up until the Cholesky test passes (bisection
    where that fails)."""
    if is_stable(lo, h, margin):
        return lo
    span = hi - lo
    free = span > 0.0
    a = h + np.diag(lo - margin)
    if bool(free.any()):
        if not bool(free.all()):
            pinned = ~free
            a = a[np.ix_(free, free)] - a[np.ix_(free, pinned)] @ np.linalg.solve(
                a[np.ix_(pinned, pinned)], a[np.ix_(pinned, free)]
            )
        r = 1.0 / np.sqrt(span[free])
        lam = float(-np.linalg.eigvalsh(a * r[:, None] * r[None, :])[0])
        for nudge in (1e-12, 1e-10, 1e-8):
            at = min(1.0, lam + nudge * max(1.0, abs(lam)))
            if is_stable(lo + at * span, h, margin):
                return lo + at * span
    low, high = 0.0, 1.0
    for _ in range(BISECTIONS):
        mid = 0.5 * (low + high)
        if is_stable(lo + mid * span, h, margin):
            high = mid
        else:
            low = mid
    return lo + high * span


def least_pressure_holding(ctx: PlanContext, p: Point) -> tuple[np.ndarray, str]:
    """The least-pressure holding plan of the prepared point (see the module docstring) as
    joint stiffnesses D [N m/rad], and a phrase saying what it is."""
    lo, hi, h = p.d_lo, p.d_hi, p.coupling
    if p.model == "joints":
        return lo, "the least-pressure plan that holds the torque command (each joint at its softest)"
    margin = ctx.margin(p.model)
    what = (
        "the least-pressure plan that holds the torque command (each joint at its softest, "
        "stiffened toward its stiffest only as far as stability with the margin needs)"
    )
    if is_stable(hi, h, margin):
        return _least_stable_on(lo, hi, h, margin), what
    if is_stable(hi, h):
        return _least_stable_on(lo, hi, h, 0.0), what.replace("with the margin", "(without the margin)")
    return hi, "the stiffest plan (no pressures give a stable equilibrium here)"


def _within_reach(
    ctx: PlanContext, p: Point, goal: np.ndarray, reach: Reach, margin: float
) -> tuple[Point, np.ndarray]:
    """The point cut to the reach, and the plan in it nearest ``goal`` [N m/rad] per joint,
    raised toward the stiffest reachable plan where it breaks stability with ``margin``."""
    box = reach.box(ctx.joints.p_min, ctx.joints.p_max)
    cut = limited_point(ctx, p, box)
    lo, hi, h = cut.d_lo, cut.d_hi, cut.coupling
    d = np.minimum(np.maximum(goal, lo), hi)
    if p.model == "full" and not is_stable(d, h, margin):
        if is_stable(hi, h, margin):
            d = _least_stable_on(d, hi, h, margin)
        elif is_stable(hi, h):
            d = _least_stable_on(d, hi, h, 0.0)
        else:
            d = hi  # nothing in reach is stable: the stiffest reachable, nearest to stable
    return cut, d


def cut_answer(
    ctx: PlanContext,
    p: Point,
    best: np.ndarray | None,
    target: Target,
    reach: Reach | None,
    why: str,
) -> PlanResult:
    """The ``timed_out`` answer at the prepared point (the module docstring's rule).

    Args:
        ctx: the arm's planning context.
        p: the prepared point.
        best: the solver's best stable iterate D [N m/rad], or None (none yet; no solver); used
            only with a ``reach`` (with none, the answer is the least-pressure holding plan).
        target: the plan's target (its directions and stiffness are reported against it).
        reach: the known previous command's reach, or None.
        why: the first words of the message: why no finished plan is returned.
    """
    task = task_for(target)
    lo, hi, h = p.d_lo, p.d_hi, p.coupling
    margin = ctx.margin(p.model)
    # The matrix solver keeps its iterates stable without the margin (as its answers do);
    # the others' answers keep the margin, and so must this one.
    keep = margin if task.keeps_margin_when_stopped else 0.0
    goal = None
    # with no previous command known the answer is the documented least-pressure plan: a
    # solver stopped early may hold an iterate still at its start (often the stiffest plan)
    if reach is not None and best is not None and np.all(np.isfinite(best)):
        d = np.minimum(np.maximum(best, lo), hi)
        if p.model == "joints" or is_stable(d, h, keep):
            goal, what = d, "the solver's best stable iterate"
    if goal is None:
        goal, what = least_pressure_holding(ctx, p)
        keep = margin
    if reach is None:
        point, d = p, goal
        says = f"these pressures are {what}"
    else:
        point, d = _within_reach(ctx, p, goal, reach, keep)
        reached = float(np.max(np.abs(d - goal))) <= 1e-9 * (1.0 + float(np.max(goal)))
        says = (
            f"these pressures move each bundle at most {reach.step:.4g} kPa from the previous "
            f"command (the valves' {reach.max_rate:g} kPa/s over {reach.dt:.4g} s) toward {what}"
            + (" and reach it" if reached else ", not yet reached: plan the next frame from these pressures")
        )
    message = (
        f"{why}: {says}; the stiffness reported is the one they give, not the target "
        "(a longer deadline_ms, up to the service's plan_deadline_ms, may reach the target)"
    )
    res = finish(
        ctx,
        point,
        Solution.of_stiffness(d, TIMED_OUT, message),
        target,
        "even at the pressure limits" if reach is None else "within the valves' reach",
    )
    if reach is not None or res.infeasible_joints:
        short = res.torque_command - res.joint_torque
        if float(np.abs(short).max()) > 0.0:
            res = res._replace(
                message=f"{res.message}; torque left unbalanced {np.round(short, 6).tolist()} N m"
            )
    if isinstance(target, MatrixTarget) and res.cartesian_compliance is not None:
        b_t = target.compliance
        residual = float(np.linalg.norm(res.cartesian_compliance - b_t) / np.linalg.norm(b_t))
        res = res._replace(residual=residual)
    return res


def stopped_why(seconds: float) -> str:
    """The first words of a plan stopped at a deadline of ``seconds`` [s] (inf: a work budget)."""
    if math.isfinite(seconds):
        return f"planning stopped at its deadline ({seconds * 1e3:.4g} ms) before the target was met"
    return "planning stopped at its work budget before the target was met"

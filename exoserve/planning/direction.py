r"""The ``direction`` and ``band`` targets: stiffness k [N/m] along one unit direction c.

Their piece of the problem, in the joint stiffnesses D = diag(Kq) [N m/rad]: the compliance
along c, :math:`\varphi(D) = w^T (D + H)^{-1} w = 1/k` with w = J^T c (eq. 55; H = 0 in the
joints model, where it is linear in s = 1/D), or for ``along: motion`` the stiffness
:math:`c^T K_c c \ge k`. A k outside the reachable range is clipped to the nearest end:
``saturated_low`` / ``saturated_high`` (the paper's cases a and c); a binding stability margin
is planned on it (docs/model.md §6b).

Least pressure (:class:`~exoserve.planning.objectives.LeastPressure`): the joints model's
closed form (:mod:`exoserve.planning.least_pressure`), the full model's exact active set
(:func:`exoserve.planning.least_pressure_coupled.least_pressure`), the barrier method
(:mod:`exoserve.planning.barrier`) where the margin binds. Least change
(:class:`~exoserve.planning.objectives.LeastChange`): its convex case, else multi-start
KKT-Newton, in both models.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from exoserve.deadline import TimedOut
from exoserve.errors import SingularConfiguration
from exoserve.planning import barrier, least_change, least_pressure_coupled, stability_margin
from exoserve.planning.context import PlanContext
from exoserve.planning.least_pressure import least_inverse_sum
from exoserve.planning.least_pressure_coupled import DirectionSolution
from exoserve.planning.objectives import LeastChange, PlanObjective, SmoothTerms, smooth_terms
from exoserve.planning.plans import EDGE_TOLERANCE, SINGULAR_DIRECTION, direction_status
from exoserve.planning.problem import (
    UNSTABLE,
    Point,
    Solution,
    acting,
    moves_along,
    total_pressure,
)
from exoserve.planning.targets import BandTarget, DirectionTarget
from exoserve.stiffness.compliance import cartesian_stiffness
from exoserve.stiffness.joint_space import (
    compliance_along,
    compliance_only,
    is_stable,
    joint_space_state,
    motion_stiffness_along,
)

_REACHED_ON_MARGIN = (
    "the stability margin binds: the least-pressure plan that keeps it is stiffer than the "
    "target, so the target is planned on the margin, where least pressure is not a convex "
    "problem: these pressures are a local optimum"
)
_REACHED_UNOPTIMISED = (
    "the stability margin binds: the target is met on the margin, but the total pressure was "
    "not minimised (no strictly feasible start for the local solver)"
)
_REACHED_CUT = (
    "the stability margin binds: the target is met on the margin, but the total pressure was "
    f"not minimised (the local solver stopped at its budget of {stability_margin._BUDGET} Newton "
    "steps before it converged)"
)


@dataclass(frozen=True)
class AlongProblem:
    """phi(D) = w^T (D + H)^-1 w = b along one direction: w = J^T c [m/rad], H [N m/rad],
    b [m/N], the box lo <= D <= hi [N m/rad] and the stability margin [N m/rad] kept."""

    w: np.ndarray
    h: np.ndarray
    b: float
    lo: np.ndarray
    hi: np.ndarray
    margin: float


@dataclass(frozen=True)
class ConvexCase:
    """Smooth's convex case: the preferred point [N m/rad] (the objective's own minimiser in
    the box), whether it is too soft (then the problem is convex) and the solution (None where
    the general method is needed)."""

    preferred: np.ndarray
    convex: bool
    solution: DirectionSolution | None
    refused: bool = False  # converged to the optimum, and it breaks the stability margin


def direction_of(p: Point, target: DirectionTarget | BandTarget) -> np.ndarray:
    """The unit direction [-] of a direction or band target at the prepared point."""
    c = target.direction if isinstance(target, DirectionTarget) else p.band_direction
    if c is None:  # a point prepared without its target
        assert isinstance(target, BandTarget)
        c = target.direction_from(p.position)
    return c


class DirectionTask:
    """Stiffness along one direction (``direction``) or toward a band's anchor (``band``)."""

    keeps_margin_when_stopped = True  # a plan stopped at its deadline keeps the margin

    @staticmethod
    def check(ctx: PlanContext, target: DirectionTarget | BandTarget) -> None:
        """The target stiffness [N/m] within the configured range."""
        lo, hi = ctx.limits.min_target_stiffness, ctx.limits.max_target_stiffness
        if isinstance(target.stiffness, float):  # one direction or a band: no arrays
            if lo <= target.stiffness <= hi:
                return
            values = np.array([target.stiffness])
        else:
            values = np.atleast_1d(target.stiffness)
        ctx.check_stiffness(values, "target.stiffness")

    @staticmethod
    def directions(p: Point, target: DirectionTarget | BandTarget) -> tuple[np.ndarray, np.ndarray]:
        """(1, 3) unit direction and (1,) target stiffness [N/m]."""
        return direction_of(p, target)[None, :], np.array([target.stiffness])

    @staticmethod
    def solve(
        ctx: PlanContext, p: Point, target: DirectionTarget | BandTarget, objective: PlanObjective
    ) -> Solution:
        c = direction_of(p, target)
        k = target.stiffness
        if getattr(target, "along", "force") == "motion":
            return solve_motion(ctx, p, c, k)
        if isinstance(objective, LeastChange):
            return solve_smooth(ctx, p, c, k, objective)
        if p.model == "joints":
            return solve_joints(ctx, p, c, k)
        return solve_full(ctx, p, c, k)


def solve_joints(ctx: PlanContext, p: Point, c: np.ndarray, k: float) -> Solution:
    """Joints model, least pressure: the exact closed form in the compliances s."""
    w = ctx.weights_along(p, c)
    b = 1.0 / k  # target compliance along c [m/N]
    b_min = sum(wi * si for wi, si in zip(w, p.s_lo, strict=True))
    b_max = sum(wi * si for wi, si in zip(w, p.s_hi, strict=True))
    high, low = b < b_min * (1.0 - EDGE_TOLERANCE), b > b_max * (1.0 + EDGE_TOLERANCE)
    status, message = direction_status(high, low, k, 1.0 / b_min, 1.0 / b_max)
    if high:  # the joints acting along c pinned at their stiffest
        s = [lo if wi > 0 else hi for wi, lo, hi in zip(w, p.s_lo, p.s_hi, strict=True)]
        return Solution(s=s, status=status, message=message)
    if low:  # ... at their softest
        return Solution(s=list(p.s_hi), status=status, message=message)
    b = min(max(b, b_min), b_max)
    beta = [iv.total_pressure_slope() for iv in p.intervals]
    return Solution(s=least_inverse_sum(beta, w, b, p.s_lo, p.s_hi), status=status, message=message)


def _range(ctx: PlanContext, p: Point, w: np.ndarray, k: float) -> tuple[str, str, np.ndarray | None]:
    """Reachable range along c with coupling: (status, message, d_saturated or None)."""
    if not moves_along(w, p.jacobian):
        raise SingularConfiguration(SINGULAR_DIRECTION)
    lo, hi, h = p.d_lo, p.d_hi, p.coupling
    phi_hi, phi_lo = least_pressure_coupled.reach(lo, hi, h, w)  # +inf: unstable there
    if phi_hi == np.inf:
        return "unstable", UNSTABLE, hi
    b = 1.0 / k
    if b < phi_hi * (1.0 - EDGE_TOLERANCE):
        status, message = direction_status(True, False, k, 1.0 / phi_hi, 0.0)
        return status, message, hi
    if phi_lo < np.inf and b > phi_lo * (1.0 + EDGE_TOLERANCE):
        if p.model == "full" and not is_stable(lo, h, ctx.planning.stability_margin):
            d, status, message, _ = _softest_with_margin(ctx, p, w, k)  # lo breaks the margin
            return status, message, d
        status, message = direction_status(False, True, k, 1.0 / phi_hi, 1.0 / phi_lo)
        return status, message, lo
    return "ok", "", None


def solve_full(ctx: PlanContext, p: Point, c: np.ndarray, k: float) -> Solution:
    """Full model, least pressure: exact active set, KKT-Newton where it does not settle.

    The softest plan's compliance is computed only where the active set finds no optimum
    (a target softer than every plan is one such case), not on the common path."""
    w = acting(c @ p.jacobian, p.jacobian)
    lo, hi, h = p.d_lo, p.d_hi, p.coupling
    phi_hi = compliance_only(hi, h, w)  # +inf: the stiffest plan is unstable
    if phi_hi == np.inf:
        return Solution.of_stiffness(hi, "unstable", UNSTABLE)
    b = 1.0 / k
    if b < phi_hi * (1.0 - EDGE_TOLERANCE):
        status, message = direction_status(True, False, k, 1.0 / phi_hi, 0.0)
        return Solution.of_stiffness(hi, status, message)
    beta = p.beta
    margin = ctx.margin(p.model)
    sol = least_pressure_coupled.least_pressure(beta, w, h, b, lo=lo, hi=hi, margin=margin)
    if sol.converged:  # (the active set checks the margin itself)
        return Solution.of_stiffness(sol.d, "ok", "", sol.iterations)
    phi_lo = compliance_only(lo, h, w)
    if phi_lo < np.inf and b > phi_lo * (1.0 + EDGE_TOLERANCE):
        if is_stable(lo, h, margin):
            status, message = direction_status(False, True, k, 1.0 / phi_hi, 1.0 / phi_lo)
            return Solution.of_stiffness(lo, status, message)
        # softer than every plan, and the softest plans break the margin: the softest with it
        d, status, message, iterations = _softest_with_margin(ctx, p, w, k)
        return Solution.of_stiffness(d, status, message, iterations)
    if sol.margin_binds:  # the optimum without the margin breaks it (Newton would find it too)
        return _least_pressure_with_margin(ctx, p, w, k)
    # the active set did not settle: Newton on the KKT conditions
    zero = np.zeros(ctx.h)
    sol = least_change.least_change(
        zero, zero, beta, w, h=h, b=b, lo=lo, hi=hi, starts=[hi.copy()], margin=margin
    )
    if sol.converged and is_stable(sol.d, h, margin):
        return Solution.of_stiffness(sol.d, "ok", "", sol.iterations)
    return _least_pressure_with_margin(ctx, p, w, k)


def _if_even_the_softest_is_stiffer(soft: DirectionSolution, k: float, margin: float) -> Solution | None:
    """The softest plan with the margin [N m/rad] (``soft``, of
    :func:`~exoserve.planning.stability_margin.softest_with_margin`) as the answer where even it
    is stiffer than the target k [N/m] (``saturated_low``: no plan with the margin reaches it);
    else None."""
    if soft.value * (1.0 + 1e-7) < 1.0 / k:
        status, message = _honest_status(1.0 / soft.value, k, True, margin)
        return Solution.of_stiffness(soft.d, status, message, soft.iterations)
    return None


def _least_pressure_with_margin(ctx: PlanContext, p: Point, w: np.ndarray, k: float) -> Solution:
    """Least pressure with phi(D) <= 1/k and lambda_min(D + H) >= margin (both convex):
    :func:`exoserve.planning.barrier.solve`. The softest plan with the margin
    (:func:`exoserve.planning.stability_margin.softest_with_margin`) says whether any plan
    reaches the target: if none does, that softest plan is returned, ``saturated_low``, with no
    barrier solve. Where the barrier's plan comes out stiffer than a reachable target (the
    margin binds, and softening costs pressure), the target is planned on the margin
    (:func:`exoserve.planning.stability_margin.least_pressure_reaching`, a local optimum: that
    problem is not convex)."""
    lo, hi, h = p.d_lo, p.d_hi, p.coupling
    margin = ctx.margin(p.model)
    if not is_stable(hi, h, margin):
        return Solution.of_stiffness(hi, "unstable", UNSTABLE)
    beta = p.beta
    b = 1.0 / k
    # The softest plan with the margin (1-3 ms) is needed where no plan with it reaches the
    # target (then it is the answer, without the barrier's solve) and where the barrier's plan
    # is stiffer than the target (the reaching solve starts from it). Where a plan with the
    # margin is known to be as soft as the target (a lower bound on the softest's phi, ~30
    # factorisations), the first cannot be, and the barrier goes first: where its plan meets
    # the target (about 70 % of those plans), the search is not needed at all.
    soft = None
    if stability_margin.softest_lower_bound(w, h, lo, hi, margin) * (1.0 + 1e-7) < b:
        soft = stability_margin.softest_with_margin(w, h, lo, hi, margin)
        if (answer := _if_even_the_softest_is_stiffer(soft, k, margin)) is not None:
            return answer

    sol = barrier.solve_along(beta, w, h, b=b, lo=lo, hi=hi, margin=margin, start=hi)
    d = sol.d if sol.iterations else hi  # no step: the target is (just) the stiffest plan
    achieved = 1.0 / compliance_along(d, h, w)[0]
    status, message = _honest_status(achieved, k, sol.converged, margin)
    if status != "saturated_low":
        return Solution.of_stiffness(d, status, message, sol.iterations)
    if soft is None:
        soft = stability_margin.softest_with_margin(w, h, lo, hi, margin)
        # (where its lower bound said otherwise: the search's rounding)
        if (answer := _if_even_the_softest_is_stiffer(soft, k, margin)) is not None:
            return answer
    # The least-pressure plan with the margin is stiffer than the target: a softer plan
    # costs more pressure, and the softest plan with the margin reaches it.
    if soft.value <= b:  # the softest plan is (just) the target
        return Solution.of_stiffness(soft.d, "ok", "", sol.iterations + soft.iterations)
    reach = stability_margin.least_pressure_reaching(
        beta, w, h, b, lo=lo, hi=hi, margin=margin, soft=soft.d, cheap=d
    )
    iters = sol.iterations + soft.iterations + reach.iterations
    if not reach.converged:
        why = _REACHED_CUT if reach.cut else _REACHED_UNOPTIMISED
        return Solution.of_stiffness(reach.d, "approximate", why, iters)
    return Solution.of_stiffness(reach.d, "ok", _REACHED_ON_MARGIN, iters)


def _softest_with_margin(
    ctx: PlanContext, p: Point, w: np.ndarray, k: float
) -> tuple[np.ndarray, str, str, int]:
    """A target softer than every plan in the box, where the softest plans break the
    stability margin: the softest plan that keeps it [N m/rad], ``saturated_low``, the
    message and the iterations."""
    lo, hi, h = p.d_lo, p.d_hi, p.coupling
    margin = ctx.planning.stability_margin
    if not is_stable(hi, h, margin):
        return hi, "unstable", UNSTABLE, 0
    soft = stability_margin.softest_with_margin(w, h, lo, hi, margin)
    status, message = _honest_status(1.0 / soft.value, k, True, margin)
    return soft.d, status, message, soft.iterations


def _starts(ctx: PlanContext, p: Point, problem: AlongProblem, preferred: np.ndarray) -> list[np.ndarray]:
    """Deterministic starts for the KKT-Newton method: the preferred point, the stiffest
    point, and every subset of joints softened together (from the preferred point, or from
    the stiffest where the preferred point is already too soft) until phi = b."""
    w, b = problem.w, problem.b
    starts = [np.minimum(np.maximum(preferred, p.d_lo), p.d_hi), p.d_hi.copy()]
    base = starts[0] if compliance_only(starts[0], p.coupling, w) < b else p.d_hi
    for size in range(1, ctx.h + 1):
        for subset in itertools.combinations(range(ctx.h), size):
            d = least_change.soften_set(subset, base, w, h=p.coupling, b=b, lo=p.d_lo)
            if d is not None:
                starts.append(d)
    return starts


def smooth_convex(
    terms: SmoothTerms,
    problem: AlongProblem,
    starts: list[np.ndarray] | np.ndarray | None = None,
    then: list[np.ndarray] | None = None,
) -> ConvexCase:
    """Smooth's convex case (docs/model.md §6). Where the preferred point (the objective's own
    minimiser in the box) is too soft, the optimum is where phi <= b [m/N] first holds: a
    convex problem (phi convex, the objective convex) whose KKT point is global. The solve
    starts at each of ``starts`` [N m/rad] (a trajectory's guess), then at the point on phi = b
    between the stiffest plan and the preferred point (:func:`_segment_start`), then at each of
    ``then`` (the least-pressure plan), then at the previous plan held at this pose, then at the
    stiffest plan (stable: the caller checked); the starts change the work, not the answer. No
    solution where no start converges or the stability margin does not hold there (the
    caller's general method)."""
    cc, t, beta_rho = terms.cc, terms.t, terms.beta_rho
    w, h, b, lo, hi = problem.w, problem.h, problem.b, problem.lo, problem.hi
    preferred = np.minimum(np.maximum(t - beta_rho / np.where(cc > 0, 2.0 * cc, 1.0), lo), hi)
    if not compliance_only(preferred, h, w) > b:
        return ConvexCase(preferred=preferred, convex=False, solution=None)
    if starts is None:
        starts = []
    elif isinstance(starts, np.ndarray):
        starts = [starts]
    for d0 in [*starts, "segment", *(then or []), None, hi]:
        if isinstance(d0, str):
            d0 = _segment_start(problem, preferred)
            if d0 is None:
                continue
        elif d0 is None:
            d0 = np.minimum(np.maximum(t, lo), hi)
        sol = least_change.least_change_convex(
            cc, t, beta_rho, w, h=h, b=b, lo=lo, hi=hi, start=d0, margin=problem.margin
        )
        if sol.converged:
            if is_stable(sol.d, h, problem.margin):
                return ConvexCase(preferred=preferred, convex=True, solution=sol)
            return ConvexCase(preferred=preferred, convex=True, solution=None, refused=True)
    return ConvexCase(preferred=preferred, convex=True, solution=None)


def _segment_start(problem: AlongProblem, preferred: np.ndarray) -> np.ndarray | None:
    """The convex case's start on phi = b [m/N]: the stiffest plan softened toward the
    preferred point [N m/rad] (every joint together, :func:`least_change.soften_set`) until phi
    = b, from the stiff side; None where the edge of stability comes first.

    It meets the target and lies between the two points the optimum is pulled between (the
    objective's minimiser and the stiff plans that meet the target), so the Newton method
    starts on the constraint near the optimum. From the least-pressure plan or the stiffest
    plan some solves instead ran 20-60 damped steps, and those from the stiffest plan, whose
    first multiplier estimate is far too large (1e8), stepped to the edge of stability at once
    and crept along it (issue 28: direction:1211 of bench/bench_plan_cpu.py converged at the
    60th step from the stiffest plan, at the 4th from this start)."""
    return least_change.soften_set(
        tuple(range(len(problem.w))), problem.hi, problem.w, h=problem.h, b=problem.b, lo=preferred
    )


def solve_smooth(ctx: PlanContext, p: Point, c: np.ndarray, k: float, objective: LeastChange) -> Solution:
    """Least change from ``objective.previous`` (plus rho times the total pressure), either
    model; ``objective.start`` [N m/rad]: where the convex case's solve starts first."""
    w = acting(c @ p.jacobian, p.jacobian)
    status, message, d_sat = _range(ctx, p, w, k)
    if d_sat is not None:
        return Solution.of_stiffness(d_sat, status, message)
    terms = smooth_terms(p, objective)
    b = 1.0 / k
    lo, hi, h = p.d_lo, p.d_hi, p.coupling
    margin = ctx.margin(p.model)
    problem = AlongProblem(w=w, h=h, b=b, lo=lo, hi=hi, margin=margin)
    # The least-pressure plan first (tens of microseconds): it meets the target, so it is the
    # convex solve's best start (from a far previous point, e.g. every bundle at 0 kPa, the
    # preferred point and the stiffest plan took up to 60 damped steps each), and it is the
    # plan a stopped solve answers with until an iterate improves on it (see _anytime).
    lp = least_pressure_coupled.least_pressure(p.beta, w, h, b, lo=lo, hi=hi)
    fallback = lp.d if lp.converged and is_stable(lp.d, h, margin) else None
    try:
        return _solve_smooth(
            ctx, p, c, k, objective, terms=terms, problem=problem, lp=lp, status=status, message=message
        )
    except TimedOut as exc:
        if exc.best is None or not is_stable(exc.best, h, margin):
            raise TimedOut(fallback) from None
        raise


def _solve_smooth(ctx, p, c, k, objective, terms, problem, lp, status, message) -> Solution:
    """:func:`solve_smooth` past its range checks, with the least-pressure plan ``lp``."""
    w, b = problem.w, problem.b
    m = problem.margin
    if p.model == "full" and m > 0.0 and b * m > float(w @ w) * (1.0 + 1e-6):
        # No plan that keeps the margin is this soft: phi <= |w|^2 / lambda_min(D + H) <=
        # |w|^2 / margin < b. Every least-change plan (phi = b) would be refused for the margin
        # after its solves (up to 60 damped steps from each start near the edge of stability).
        if is_stable(p.d_hi, p.coupling, m):
            return _margin_fallback(ctx, p, c, k)
    starts0 = [] if objective.start is None else [objective.start]
    case = smooth_convex(terms, problem, starts0, [lp.d] if lp.converged else None)
    if case.solution is not None:
        return Solution.of_stiffness(case.solution.d, status, message, case.solution.iterations)
    if case.convex:  # the general method from the preferred point (a fallback)
        if case.refused and bool(np.all(terms.cc > 0.0)):
            # The optimum breaks the margin, and so would every answer of the general method:
            # with the preferred point too soft, every KKT point of phi = b in the box is one of
            # phi <= b (docs/model.md §6), i.e. that optimum (unique: the objective is
            # strictly convex where every c_i > 0).
            return _margin_fallback(ctx, p, c, k)
        starts = [case.preferred]
    else:  # too stiff: softening is not convex; every start of the fixed list
        if p.model == "full" and not is_stable(p.d_lo, p.coupling, problem.margin):
            # Where even the softest plan with the margin is stiffer than the target, no plan
            # that meets it keeps the margin: the least-change solves would all be rejected
            # (near the edge of stability, where they crawl), so the fallback at once.
            soft = stability_margin.softest_with_margin(w, p.coupling, p.d_lo, p.d_hi, problem.margin)
            if soft.value * (1.0 + 1e-7) < b and is_stable(p.d_hi, p.coupling, problem.margin):
                return _margin_fallback(ctx, p, c, k)
        starts = _starts(ctx, p, problem, case.preferred)
    if lp.converged:
        starts.insert(1, lp.d)
    # The starts stop once the best so far breaks the margin and no plan that keeps it is
    # cheaper (a proof): the best of all starts, no costlier, would break it too, and the
    # fallback would answer all the same (issue 28: the doomed solve was the largest part of
    # the margin class's slowest smooth plans).
    settled = (
        least_change.settled_by_margin(
            terms.cc,
            terms.t,
            terms.beta_rho,
            w,
            h=p.coupling,
            b=b,
            lo=p.d_lo,
            hi=p.d_hi,
            margin=problem.margin,
            refuses=lambda d: not _margin_ok(ctx, p, d),
        )
        if problem.margin > 0.0
        else None
    )
    sol = least_change.least_change(
        terms.cc,
        terms.t,
        terms.beta_rho,
        w,
        h=p.coupling,
        b=b,
        lo=p.d_lo,
        hi=p.d_hi,
        starts=starts,
        margin=problem.margin,
        settled=settled,
    )
    if not sol.converged:
        return _margin_fallback(ctx, p, c, k, _budget_note(False) if sol.cut else None)
    if not _margin_ok(ctx, p, sol.d):
        return _margin_fallback(ctx, p, c, k)
    if sol.cut:  # the best of the starts the budget ran: a local optimum, maybe not the least change
        message = (message + "; " if message else "") + _budget_note(True)
    return Solution.of_stiffness(sol.d, status, message, sol.iterations)


_NO_CLOSER = "smooth: no plan closer to the previous point keeps the stability margin"


def _budget_note(found: bool) -> str:
    """What a message says where smooth's least change stopped at its budget of Newton steps."""
    spent = f"smooth: the least-change search stopped at its budget of {least_change._BUDGET} Newton steps"
    if found:
        return f"{spent}; this is the closest plan to the previous point of the starts it ran"
    return f"{spent} without a plan; this is the least-pressure plan"


def _margin_fallback(
    ctx: PlanContext, p: Point, c: np.ndarray, k: float, note: str | None = None
) -> Solution:
    """No stable least-change point with the margin (or, ``note``, none found: the message's
    reason): the least-pressure plan with it."""
    lp_sol = solve_full(ctx, p, c, k)
    note = _NO_CLOSER if note is None else note
    lp_sol.message = (lp_sol.message + "; " if lp_sol.message else "") + note
    return lp_sol


def _margin_ok(ctx: PlanContext, p: Point, d: np.ndarray) -> bool:
    return p.model == "joints" or is_stable(d, p.coupling, ctx.planning.stability_margin)


def solve_motion(ctx: PlanContext, p: Point, c: np.ndarray, k: float) -> Solution:
    """Least pressure with c^T Kc c >= k (a hand moved along c), a convex problem (psi is
    concave in D; the bound is active at the optimum): :func:`exoserve.planning.barrier.solve`."""
    lo, hi, h, jac = p.d_lo, p.d_hi, p.coupling, p.jacobian
    ctx.weights_along(p, c)  # raises where the arm cannot move along c
    if not is_stable(hi, h):
        return Solution.of_stiffness(hi, "unstable", UNSTABLE)
    stiffest = joint_space_state(jac, hi, h).compliance
    assert stiffest is not None
    cartesian_stiffness(stiffest)  # raises SingularConfiguration where Kc is unbounded
    psi_hi = motion_stiffness_along(hi, h, jac, c)[0]
    if k > psi_hi * (1.0 + EDGE_TOLERANCE):
        status, message = direction_status(True, False, k, psi_hi, 0.0)
        return Solution.of_stiffness(hi, status, message)
    if is_stable(lo, h):
        psi_lo = motion_stiffness_along(lo, h, jac, c)[0]
        if k < psi_lo * (1.0 - EDGE_TOLERANCE):
            status, message = direction_status(False, True, k, psi_hi, psi_lo)
            return Solution.of_stiffness(lo, status, message)
    beta = p.beta
    scale = float(beta @ hi)

    value = total_pressure(beta, scale)

    def g(d):
        psi, grad, hess = motion_stiffness_along(d, h, jac, c)
        return 1.0 - psi / k, -grad / k, -hess / k

    margin = ctx.margin(p.model)
    if not is_stable(hi, h, margin):
        return Solution.of_stiffness(hi, "unstable", UNSTABLE)
    sol = barrier.solve(value, [g], lo, hi, h=h, margin=margin, start=hi)
    d = sol.d if sol.iterations else hi  # no step: the target is (just) the stiffest plan
    status, message = _honest_status(motion_stiffness_along(d, h, jac, c)[0], k, sol.converged, margin)
    return Solution.of_stiffness(d, status, message, sol.iterations)


def _honest_status(achieved: float, k: float, converged: bool, margin: float) -> tuple[str, str]:
    """Status of a least-pressure plan along one direction whose stiffness is at least k [N/m]:
    ``ok`` when it meets k; ``saturated_low`` when the stability margin [N m/rad] keeps every
    plan stiffer; ``approximate`` when the solver stopped before its tolerance."""
    if not converged:
        return "approximate", (
            f"the solver stopped before its tolerance: {achieved:.6g} N/m along the target "
            f"direction for a target of {k:.6g} N/m"
        )
    if achieved > k * (1.0 + 1e-7):
        return "saturated_low", (
            f"target {k:.6g} N/m is below the softest plan that keeps the stability margin "
            f"({margin:g} N m/rad): {achieved:.6g} N/m"
        )
    return "ok", ""

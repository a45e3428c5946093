r"""Least change along one direction with the coupling H (objective ``smooth``; docs/model.md §6).

Variables and notation as in :mod:`exoserve.planning.least_pressure_coupled`: the joint
stiffnesses D [N m/rad] in their boxes [lo, hi], H [N m/rad], w = J^T c [m/rad], the compliance
along c phi(D) = w^T (D + H)^-1 w [m/N], b = 1/k [m/N]; c_i [kPa^2 per (N m/rad)^2] weigh the
change from the preferred point d [N m/rad] and beta_rho [kPa per N m/rad] the pressure.

**Least change** (:func:`least_change`, objective ``smooth``): :math:`\min \sum_i c_i (D_i -
d_i)^2 + \beta_\rho^T D` s.t. :math:`\varphi(D) = b`, box, stable. Where the preferred point d is
too soft this is convex (the constraint may be written :math:`\varphi \le b`); where d is too
stiff the feasible side :math:`\varphi \ge b` is not convex and local optima exist (a joint
softened a lot can be cheaper than all softened a little). :func:`least_change` runs a damped
Newton method on the KKT conditions, with box active sets, from every start in a fixed list
(the preferred point, the stiffest and the least-pressure points, and every subset of joints
softened together from the preferred point; every start is polished) and keeps
the best; the result depends on the input only. The starts share what they found: a start that
nears a known optimum, or reaches a face's stationary point an earlier start went on from, is
given up (it would end where that one did), and a start next to an earlier one is not run.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from operator import mul, sub

import numpy as np

from exoserve import deadline
from exoserve.planning.least_pressure_coupled import KKT_TOLERANCE, DirectionSolution
from exoserve.planning.small_linalg import (
    chol_inverse,
    chol_inverse4,
    chol_solve,
    chol_solve2,
    chol_solve3,
    chol_solve4,
    cholesky,
    cholesky4,
    floats,
    gauss_solve,
    lowest_eigenvalue,
    phi_factor,
    phi_factor4,
    phi_floats,
    phi_floats4,
    shifted,
)

_MAX_NEWTON = 60
# least change's Newton method gives a start up after successive steps that its line search cut
# below a fraction of the longest: 6 below 1e-3, 10 below 5e-3 or 10 below 0.1. Such starts crept
# (toward the edge of stability, or away from phi = b under a large inertia shift, or along
# phi = b at 1/16-1/32 of each step, the whole step refused by the merit) for all their 60
# steps, up to 40 ms each, and never converged; over 410 starts that converged (600 random
# smooth plans of each of direction, band, band with rest_length) the longest such runs were 2
# and 7 (the first two), and the third changed no answer of 9,039 random smooth plans (issue 28)
_CRAWLS = ((1e-3, 6), (5e-3, 10), (0.1, 10))
# ... and gives a start up once its iterate is this close (relative) to an optimum found from
# another start: it would converge there (issue 28: 40 % of all iterations were such starts'
# last steps into the optimum at 1e-4; over 2,200 random smooth plans, no start that came
# within 1e-2 of a known optimum converged anywhere else, and 1,187 steps came within 1e-3
# before the start was given up at 1e-4)
_NEAR_OPTIMUM = 1e-3
# A start this close to an earlier start is not run
# (its path is the earlier one's: the soften_set starts of a subset with a joint only just
# above its lower bound are the smaller subset's, up to ~1e-5), and a start that reaches a
# stationary point of a face (the joints held at their bounds) that an earlier start reached
# is given up there: from it the method repeats that start's path (it releases the same bound
# and steps as it did; the step depends on the iterate and the face alone, the merit's
# penalty aside), to the optimum found from it, or to the point where that start was given up.
# On the slowest smooth plans (issue 28) up to 4 of 17 starts walked to one face's stationary
# point and then repeated the first start's 10-20 iterations from it
_BASIN = 1e-4
# ... and gives a start up after this many successive Newton steps from an iterate that breaks
# the stability margin whose whole step left the stable set: such a start heads for the edge of
# stability (where phi = b runs into it), where every point breaks the margin. Such starts crept
# along that edge at 1/8-1/32 of their steps for all 60 iterations, up to 10 ms each, and
# rarely converged (issue 28: on 9,039 random smooth plans, 3 answers changed, each to a plan
# that keeps the margin where the least-pressure fallback was answered before)
_BLOCKED = 3
# ... and corrects a refused whole Newton step back onto phi = b up to this many times (each
# along phi's gradient at the point it corrects), judging each corrected point by the merit.
# One correction was not enough where the penalty nu had grown large (1e8 after a start's
# first steps): the whole step's objective fell 296,185 of 333,605, its violation of phi = b
# went from 0.06 to 0.016 with one correction and to ~1e-3 with two, and the start crept on at
# 1/8-1/16 of each step for 15 iterations (direction:60 of bench/bench_plan_cpu.py, issue 28).
# least_change_convex corrects a refused whole step too (it had none): from the stiffest plan
# its first multiplier estimate (1e8) set the penalty, and its starts crept at 1/32-1/64 for
# all 60 iterations (10-12 ms, the slowest smooth plans from 0 kPa), now 13-19
_CORRECTIONS = 4
# ... or after this many successive iterations that only moved joints on and off their bounds
# (no step: the active set cycled, e.g. for all 60 iterations at the stiffest plan), or at
# once where such an iteration comes back to a face it held since the last step: without a
# step the faces follow from the face alone, so they cycle from there (the stiffest start
# cycled so for 13 iterations in 106 of 2,200 random smooth plans, 13 % of all iterations)
_NO_STEP = 12
# least_change_convex gives a start up (unconverged; the caller tries its next start) after
# this many successive iterations that moved neither the iterate nor the multiplier: a face
# whose Newton multiplier would be negative (clamped at 0) steps nowhere, e.g. from the
# least-pressure plan with one joint free; such starts stood still for all 60 iterations
# (30 ms), while converging runs stood still at most 3 times in a row (645 convex solves of
# 4,500 random smooth plans, issue 28)
_STILL = 6
# ... or after this many successive steps that its line search cut below this fraction: starts
# that crept at 1/128 or less (down to 1e-11) every step for all 60 iterations never converged
# (those creeping at 1/64-1/32 still run their 60).
# On those 645 solves no converging run was given up; at 1/20 instead of 1/100, 1 was (it
# converged at its 40th step), and 2 of 15,013 random smooth plans then fell back to least
# pressure where main had converged at the 31st and 43rd step (bench/bench_answers_equal.py)
_CRAWL_CONVEX = (1e-2, 10)
# ... or after this many successive steps from iterates that break the stability margin whose
# violation |phi - b| the step did not halve (the Newton step aims at phi = b): the linear
# model of phi fails there, near the edge of stability (phi's curvature grows without bound),
# where every point breaks the margin. Such starts converged to a point on the edge where
# phi != b (the l1 merit lowered the objective alone; the multiplier estimate, and with it
# the penalty, fell as (D + H)^-1 w grew) for all their 60 steps (direction:1051 of
# bench/bench_plan_cpu.py: 60 steps from each of two starts, 7 ms each). Over 9,000 random
# smooth bodies (3,000 of each of direction, band, band_rest; 514 convex solves that
# converged to an optimum that keeps the margin, each from the first start that converged)
# no such run had more than 2 in a row; of those whose optimum breaks the margin (refused),
# up to 46. Not a proof: from the stiffest plan, direction:1211's solve had 42 in a row and
# then converged at its 60th step to an optimum that keeps the margin (it is now given up at
# its 12th; the start on phi = b before it converges in 4). On 15,013 random smooth bodies
# no answer was lost (bench/bench_answers_equal.py, issue 28)
_EDGE = (0.5, 6)
# least_change's starts together take at most this many Newton steps (a bound by design: the
# list of up to 18 starts of up to _MAX_NEWTON steps each could take 1,080, about 55 ms; this
# is about 8 ms at today's step). Over 140,000 random smooth bodies of bench/bench_plan_cpu.py
# (direction, band and band_rest, indices 0-99,999; 12,548 multi-starts) the starts took up to
# 249 steps and found their best by step 140 (p99 62): 150 changes none of their answers, 120
# changed 3 and 100 changed 6 (issue 28). Where the budget ends the search, the best of the
# starts run is the answer and the caller says so (DirectionSolution.cut)
_BUDGET = 150


# The Newton method's small arithmetic written out (the objective at 4 joints and the Lagrangian's
# Hessian on 4 free joints; the pivot basis's reduced matrix and its KKT solve on 2-4): the loops'
# operations in their order, so the same bits; False runs the loops (tests/test_solver_starts.py
# compares them, every start's end to the bit). Issue 28: the least change of the slowest plans
# -12.7 % CPU (docs/performance.md, round 13)
_WRITTEN_OUT = True

# Least change's Newton method for one start, compiled (exoserve/planning/_least_change_newton.c,
# built by the install): the same operations in the same order as :func:`_kkt_newton`'s Python
# (tests/test_least_change_native.py compares every start's end), at about a microsecond a step
# where the Python takes 50-70 us (issue 28: it was 6-12 ms of the slowest plans). False, or a
# checkout that was not built, or more than 4 joints: the Python method (its reference).
try:
    from exoserve.planning import _least_change_newton as _native
except ImportError:  # a source tree that was not installed (e.g. a bench's --checkout)
    _native = None  # type: ignore[assignment]
_NATIVE = True


def least_change(
    c: np.ndarray,
    target_d: np.ndarray,
    beta: np.ndarray,
    w: np.ndarray,
    h: np.ndarray,
    b: float,
    lo: np.ndarray,
    hi: np.ndarray,
    starts: list[np.ndarray],
    margin: float = 0.0,
    settled: Callable[[DirectionSolution], bool] | None = None,
    budget: int | None = None,
) -> DirectionSolution:
    """Best local minimiser over ``starts`` of sum c_i (D_i - target_d_i)^2 + beta.D with
    phi(D) = b, lo <= D <= hi, D + H > 0 (c >= 0 [kPa^2 per (N m/rad)^2], beta [kPa per N m/rad]).

    Each start is a stable point in the box; the Newton method keeps every iterate stable. The
    stability ``margin`` [N m/rad] (lambda_min(D + H) >= margin) only gives up starts that head
    for the edge of stability from iterates that break it (see :func:`_kkt_newton`); the caller
    checks the answer against it.

    ``settled``: called with each new best; where it returns True the remaining starts are not
    run and that best is returned. For a caller whose verdict on the answer the later starts
    provably cannot change (e.g. it refuses a best that breaks the margin, and
    :func:`no_cheaper_with_margin` proves no answer that keeps it can be cheaper).

    ``budget``: the most Newton steps of all starts together (None: :data:`_BUDGET`). Where it is
    spent before the last start has ended, the search stops there: the best so far is returned
    with ``cut`` True (unconverged, also ``cut``, where no start had converged).
    """
    left = _BUDGET if budget is None else int(budget)
    cut = False
    best: DirectionSolution | None = None
    seen: list[tuple[list[float], float]] = []  # the starts run, and their largest entries
    found: list[np.ndarray] = []  # the local optima found so far
    faces: list[tuple[tuple[int, ...], list[float], float]] = []  # the faces' stationary points met
    for start in starts:
        start_l = floats(start)
        if any(max(map(abs, map(sub, start_l, s0))) <= _BASIN * s0_max for s0, s0_max in seen):
            continue  # the same start twice (up to _BASIN: it would take the same path)
        if left <= 0:  # the budget is spent: the best of the starts run
            cut = True
            break
        seen.append((start_l, max(map(abs, start_l))))
        try:
            sol = _kkt_newton(
                c,
                target_d,
                beta,
                w=w,
                h=h,
                b=b,
                lo=lo,
                hi=hi,
                start=start,
                known=found,
                margin=margin,
                faces=faces,
                steps=left,
            )
        except deadline.TimedOut:  # stopped: the best local optimum of the starts before, if any
            if best is not None:
                raise deadline.TimedOut(best.d) from None
            raise
        left -= sol.iterations
        cut = cut or sol.cut
        if sol.converged:
            found.append(sol.d)
        if sol.converged and (best is None or sol.value < best.value * (1.0 - 1e-12) - 1e-15):
            best = sol
            if settled is not None and settled(best):
                return best
    if best is None:
        return DirectionSolution(np.asarray(starts[0], float), math.inf, False, 0, cut=cut)
    return best._replace(cut=True) if cut else best


def _objective_loop(cl: list[float], tl: list[float], bl: list[float]) -> Callable[[list[float]], float]:
    """The least change's objective sum c_i (z_i - t_i)^2 + beta_i z_i [kPa^2] on floats, as a
    loop over the joints (the convex solve's, and the Newton method's off 4 joints)."""
    joints = range(len(cl))

    def objective(z: list[float]) -> float:
        total = 0.0
        for i in joints:
            e = z[i] - tl[i]
            total += cl[i] * e * e + bl[i] * z[i]
        return total

    return objective


def least_change_convex(
    c: np.ndarray,
    target_d: np.ndarray,
    beta: np.ndarray,
    w: np.ndarray,
    h: np.ndarray,
    b: float,
    lo: np.ndarray,
    hi: np.ndarray,
    start: np.ndarray,
    margin: float = 0.0,
) -> DirectionSolution:
    """The global minimiser of sum c_i (D_i - target_d_i)^2 + beta.D [kPa^2] with
    phi(D) <= b [m/N], lo <= D <= hi [N m/rad], D + H > 0, where the objective's own minimiser
    in the box is too soft (phi > b there), so the constraint is active at the optimum.

    Convex (phi convex on the stable set, the objective convex), so the KKT point this finds is
    the global optimum. A primal-dual Newton method on the free joints and the multiplier
    lambda >= 0 of phi <= b: the Lagrangian's Hessian diag(2 c) + 2 lambda (y y^T o (D + H)^-1)
    is positive definite (c > 0 plus a Hadamard product of two positive semi-definite
    matrices), so each Newton step is two Cholesky solves and no inertia correction is needed.
    A free joint whose step leaves the box is held at the bound it crosses and the step solved
    again; l1-merit backtracking keeps every iterate stable. Python floats (n is 4: several
    times quicker than NumPy on 4-element arrays). ``converged`` is False (the caller then
    falls back to :func:`least_change`) where it does not settle within its iteration cap, or
    where it stands still or creeps (:data:`_STILL`, :data:`_CRAWL_CONVEX`: given up early),
    or heads for the edge of stability from iterates that break the ``margin``
    (:data:`_EDGE`).

    Anytime: each iterate lowers the l1 merit (the objective plus the penalised violation of
    phi = b); one stopped at the deadline raises :class:`~exoserve.deadline.TimedOut` with the
    last iterate that keeps the stability ``margin`` [N m/rad] (lambda_min(D + H) >= margin),
    or None before the first such iterate. Start at a plan that meets the target (the
    least-pressure plan) and every iterate stays close to it.
    """
    cl, tl, bl, wl, hl, lol, hil = (floats(x) for x in (c, target_d, beta, w, h, lo, hi))
    n = len(wl)
    if _NATIVE and _native is not None and n <= 4:  # compiled: the same operations, the same bits
        code, d_l, value, iterations = _native.convex_newton(
            c=cl, target_d=tl, beta=bl, w=wl, h=hl, lo=lol, hi=hil, b=float(b), start=floats(start),
            margin=float(margin), check=deadline.check, timed_out=deadline.TimedOut,
            kkt_tolerance=KKT_TOLERANCE, limits=(_MAX_NEWTON, _CORRECTIONS, _STILL, _CRAWL_CONVEX, _EDGE),
        )  # fmt: skip
        if code == 2:  # the last iterate that keeps the margin, if any
            raise deadline.TimedOut(None if d_l is None else np.array(d_l))
        return DirectionSolution(np.array(d_l), value, code == 1, iterations)
    k_phi, k_chol, k_inv = (
        (phi_floats4, cholesky4, chol_inverse4) if n == 4 else (phi_floats, cholesky, chol_inverse)
    )
    joints = range(n)
    d = [
        lo_i if x < lo_i else hi_i if x > hi_i else x
        for x, lo_i, hi_i in zip(floats(start), lol, hil, strict=True)
    ]

    objective = _objective_loop(cl, tl, bl)

    def fail(it: int) -> DirectionSolution:
        return DirectionSolution(np.array(d), math.inf, False, it)

    phi, chol, y = k_phi(d, hl, wl)
    if chol is None:
        return fail(0)
    status = [-1 if d[i] <= lol[i] else 1 if d[i] >= hil[i] else 0 for i in joints]
    two_c = [2.0 * x for x in cl]
    scale_f = (
        max(map(abs, bl)) + max(abs(tc * (u - v)) for tc, u, v in zip(two_c, hil, lol, strict=True)) + 1e-300
    )
    g_tol = 1e-9 * scale_f
    lam = -1.0  # estimated at the first iterate
    nu = 0.0
    best = None  # the last iterate that keeps the margin
    h_shift = shifted(hl, margin)
    still = crawl = edge = 0  # successive iterations that stood still, short steps, _EDGE steps
    for it in range(1, _MAX_NEWTON + 1):
        breaks = margin > 0.0 and k_chol(h_shift, d) is None
        if not breaks:
            best = d
        deadline.check(None if best is None else np.array(best))  # stable, with the margin
        # phi, y and the factor of D + H at d come from the last line search (or the start)
        y2 = [x * x for x in y]
        grad_f = [bl[i] + two_c[i] * (d[i] - tl[i]) for i in joints]
        free = [i for i in joints if status[i] == 0]
        if lam < 0.0:  # the least-squares multiplier on the free joints
            pool = free or list(joints)
            den = sum(y2[i] * y2[i] for i in pool)
            lam = max(sum(grad_f[i] * y2[i] for i in pool) / den if den > 0.0 else 0.0, 0.0)
        g = [grad_f[i] - lam * y2[i] for i in joints]
        res_c = (phi - b) / b
        if abs(res_c) <= KKT_TOLERANCE and all(abs(g[i]) <= g_tol for i in free):
            # Stationary on this face: a bound whose multiplier has the wrong sign is released.
            j, worst = -1, g_tol
            for i in joints:
                bad = -g[i] if status[i] == -1 else g[i] if status[i] == 1 else -math.inf
                if bad > worst:
                    j, worst = i, bad
            if j >= 0:
                status[j] = 0
                continue
            return DirectionSolution(np.array(d), objective(d), True, it)
        if not free:  # every joint at a bound and phi != b: free those that move phi toward b
            side = -1 if phi > b else 1  # too soft: the joints at lo may stiffen; too stiff: at hi
            pool = [i for i in joints if status[i] == side and y2[i] > 0.0]
            if not pool:
                return fail(it)
            for i in pool:
                status[i] = 0
            continue
        # The Newton step of the box-constrained subproblem, the free joints' Hessian block
        # W = diag(2c) + 2 lambda (y y^T o inv) by Cholesky: W p - y^2 dl = -g, -y^2.p = b - phi.
        # A free joint whose step leaves the box is held at that bound (its step prescribed).
        inv = k_inv(chol)
        two_lam = 2.0 * lam
        hess = [[two_lam * y[i] * y[j] * inv[i][j] for j in joints] for i in joints]
        for i in joints:
            hess[i][i] += two_c[i]
        step = [0.0] * n
        held: list[int] = []
        while True:
            rhs_g = [-g[i] - sum(hess[i][j] * step[j] for j in held) for i in free]
            rhs_c = b - phi + sum(y2[j] * step[j] for j in held)
            w_chol = cholesky([[hess[i][j] for j in free] for i in free])
            if w_chol is None:
                return fail(it)
            x1 = chol_solve(w_chol, rhs_g)
            a_f = [y2[i] for i in free]
            x2 = chol_solve(w_chol, a_f)
            den = sum(a * x for a, x in zip(a_f, x2, strict=True))
            if not den > 0.0:
                return fail(it)
            d_lam = -(rhs_c + sum(a * x for a, x in zip(a_f, x1, strict=True))) / den
            p_f = [u + d_lam * v for u, v in zip(x1, x2, strict=True)]
            k_bad, worst, side = -1, KKT_TOLERANCE, 0
            for k, i in enumerate(free):
                new = d[i] + p_f[k]
                over, under = (new - hil[i]) / hil[i], (lol[i] - new) / lol[i]
                if over > worst:
                    k_bad, worst, side = k, over, 1
                if under > worst:
                    k_bad, worst, side = k, under, -1
            if k_bad < 0:
                for k, i in enumerate(free):
                    step[i] = p_f[k]
                break
            j = free.pop(k_bad)  # held at the bound it crossed, for this step and after
            status[j] = side
            step[j] = (hil[j] if side == 1 else lol[j]) - d[j]
            held.append(j)
            if not free:  # the last free joint: the step to its bound (the next frees others)
                d_lam = 0.0
                break
        nu = max(nu, 2.0 * abs(lam + d_lam) * b + 1e-12 * scale_f)
        viol = abs(phi - b) / b
        m0 = objective(d) + nu * viol
        slope = sum(grad_f[i] * step[i] for i in joints) - nu * viol
        alpha = 1.0
        corrected = False
        while True:
            trial = [d[i] + alpha * step[i] for i in joints]
            trial = [
                lo_i if x < lo_i else hi_i if x > hi_i else x
                for x, lo_i, hi_i in zip(trial, lol, hil, strict=True)
            ]
            phi_t, chol_t, y_t = k_phi(trial, hl, wl)
            if chol_t is not None:
                m_t = objective(trial) + nu * abs(phi_t - b) / b
                if m_t <= m0 + 1e-4 * alpha * min(slope, 0.0) + 1e-14 * abs(m0):
                    break
                if alpha == 1.0 and free:  # corrected back onto phi = b (see _CORRECTIONS)
                    onto = _onto_level(trial, phi_t, y_t, free=free, b=b, hl=hl, wl=wl, lol=lol, hil=hil)
                    if onto is not None:
                        soc, phi_c, chol_c, y_c = onto
                        if objective(soc) + nu * abs(phi_c - b) / b <= m0 + 1e-4 * min(
                            slope, 0.0
                        ) + 1e-14 * abs(m0):
                            trial, phi_t, chol_t, y_t = soc, phi_c, chol_c, y_c
                            corrected = True
                            break
            alpha *= 0.5
            if alpha < 1e-12:
                return fail(it)
        # lambda > 0 at the optimum (the constraint is active there): a step that would make
        # it negative is cut short (its Newton estimate far from the optimum)
        lam_before = lam
        lam = max(lam + alpha * d_lam, 0.1 * lam)
        if corrected:  # on phi = b, the primal step ahead of the multiplier: both estimated again
            lam, nu = -1.0, 0.0  # (the penalty from the multiplier, not from far-off estimates)
        moved = max(abs(u - v) for u, v in zip(trial, d, strict=True))
        edge = edge + 1 if breaks and abs(phi_t - b) > _EDGE[0] * abs(phi - b) else 0
        if edge >= _EDGE[1]:  # heading for the edge of stability (see _EDGE)
            return fail(it)
        d, chol, phi, y = trial, chol_t, phi_t, y_t
        if moved <= 1e-13 * max(map(abs, d)) and abs(lam - lam_before) <= 1e-12 * lam:
            still += 1
            if still >= _STILL:  # no step and no change of the multiplier: stuck on this face
                return fail(it)
        else:
            still = 0
        crawl = crawl + 1 if alpha < _CRAWL_CONVEX[0] else 0
        if crawl >= _CRAWL_CONVEX[1]:  # creeping: this start does not converge; the next may
            return fail(it)
        for j in held:  # a shortened step left a joint short of the bound it was held at
            if d[j] != (hil[j] if status[j] == 1 else lol[j]):
                status[j] = 0
    return fail(_MAX_NEWTON)


def _onto_level(trial, phi_t, y_t, *, free, b, hl, wl, lol, hil):
    """``trial`` [N m/rad] moved back onto phi = b [m/N] along phi's gradient (-y^2 on the
    ``free`` joints), Newton's method on that line from each corrected point, at most
    :data:`_CORRECTIONS` times and while phi closes in on b by half or more each time: (D, phi,
    its factor, y) at the last stable point, or None where none is stable or closer."""
    soc, phi_s, y_s = trial, phi_t, y_t
    out = None
    for _ in range(_CORRECTIONS):
        g2 = [y_s[i] * y_s[i] for i in free]
        gg = sum(x * x for x in g2)
        if not gg > 0.0:
            break
        step = (phi_s - b) / gg  # phi(D + step g2) ~ phi - step |g2|^2 = b
        soc = soc[:]
        for k, i in enumerate(free):
            x = soc[i] + step * g2[k]
            soc[i] = lol[i] if x < lol[i] else hil[i] if x > hil[i] else x
        phi_c, chol_c, y_c = (phi_floats4 if len(wl) == 4 else phi_floats)(soc, hl, wl)
        if chol_c is None or not abs(phi_c - b) <= 0.5 * abs(phi_s - b):
            break
        out = (soc, phi_c, chol_c, y_c)
        phi_s, y_s = phi_c, y_c
        if abs(phi_c - b) <= KKT_TOLERANCE * b:
            break
    return out


def _kkt_newton(
    c, target_d, beta, w, h, b, lo, hi, start, known=(), margin=0.0, faces=None, steps=_MAX_NEWTON
) -> DirectionSolution:
    """A local SQP for :func:`least_change`: Newton steps on the KKT system of the free joints
    (the Lagrangian's Hessian shifted until the KKT matrix has the inertia of a minimum), an
    l1 exact-penalty merit f + nu |phi - b| / b with Armijo backtracking, and a box active set
    (a joint that reaches a bound is held there until its multiplier asks to leave).

    ``known``: local optima found from other starts; a start whose iterate comes within
    (relative, :data:`_NEAR_OPTIMUM`) of one is given up (unconverged): it would converge there.
    ``faces``: the stationary points of faces (status, iterate, its largest entry [N m/rad])
    where earlier starts released a bound; a start that reaches one of them on the same face is
    given up there (it would repeat that start's path), and each one this start reaches is
    added to the list.

    ``margin`` [N m/rad]: a start whose iterate breaks the stability margin (lambda_min(D + H)
    < margin) and whose whole Newton step leaves the stable set :data:`_BLOCKED` times in a row
    is given up (it heads for the edge of stability, where every point breaks the margin); one
    whose iterations only move joints on and off their bounds :data:`_NO_STEP` times in a row
    too (the active set cycles). ``steps``: at most this many iterations (at most
    :data:`_MAX_NEWTON`): what is left of :func:`least_change`'s budget; where a start ends by
    this cap before :data:`_MAX_NEWTON`, its result says ``cut``.

    Python floats (n is 4: several times quicker than NumPy on 4-element arrays; the 4 x 4
    factorisations, solves and inverses written out, :func:`~exoserve.planning.small_linalg.
    phi_factor4` and its kin, the same bits as the loops). The KKT matrix [[W + s I, a], [a^T,
    0]] (a != 0) has the inertia of a minimum exactly where Z^T (W + s I) Z is positive definite
    for a basis Z of a's null space (any basis: Sylvester's law of inertia), so the inertia is
    read from the Cholesky factorisation of that (m - 1) x (m - 1) matrix in the pivot basis Z =
    [e_j - r_j e_k] (:func:`_pivot_basis`), and the same factor solves the Newton step
    (:func:`_kkt_solve`); the shift s from the least eigenvalue of the reduced Hessian in an
    orthonormal basis (:func:`_orthonormal_reduced`). Issue 28: Gaussian elimination on the
    5 x 5 KKT matrix, a Householder basis for the inertia and LAPACK's eigvalsh for the shift
    were half of each step's time."""
    cl, tl, bl, wl, hl, lol, hil = (floats(x) for x in (c, target_d, beta, w, h, lo, hi))
    n = len(wl)
    if _NATIVE and _native is not None and n <= 4:
        code, d_l, value, iterations, capped = _native.kkt_newton(
            c=cl, target_d=tl, beta=bl, w=wl, h=hl, lo=lol, hi=hil, b=float(b), start=floats(start),
            known=[floats(k) for k in known], margin=float(margin), faces=faces, steps=int(steps),
            check=deadline.check, timed_out=deadline.TimedOut, kkt_tolerance=KKT_TOLERANCE,
            limits=(_MAX_NEWTON, _NEAR_OPTIMUM, _BASIN, _BLOCKED, _NO_STEP, _CORRECTIONS, _CRAWLS),  # as now
        )  # fmt: skip
        if code == 2:
            raise deadline.TimedOut(np.array(d_l))  # every iterate is stable
        return DirectionSolution(np.array(d_l), value, code == 1, iterations, cut=bool(capped))
    k_factor, k_chol, k_solve, k_inv = (
        (phi_factor4, cholesky4, chol_solve4, chol_inverse4)
        if n == 4
        else (phi_factor, cholesky, chol_solve, chol_inverse)
    )  # the same bits
    joints = range(n)
    d = [
        lo_i if x < lo_i else hi_i if x > hi_i else x
        for x, lo_i, hi_i in zip(floats(start), lol, hil, strict=True)
    ]
    chol = k_chol(hl, d)
    if chol is None:
        return DirectionSolution(np.array(d), math.inf, False, 0)
    h_margin = [[hl[i][j] - (margin if i == j else 0.0) for j in joints] for i in joints]
    known_l = [(k_l, max(map(abs, k_l))) for k_l in map(floats, known)]
    status = [-1 if d[i] <= lol[i] else 1 if d[i] >= hil[i] else 0 for i in joints]
    nu = 0.0
    two_c = [2.0 * x for x in cl]
    scale_f = (
        max(map(abs, bl)) + max(abs(tc * (u - v)) for tc, u, v in zip(two_c, hil, lol, strict=True)) + 1e-300
    )
    g_tol = 1e-9 * scale_f

    objective: Callable[[list[float]], float]
    if n == 4 and _WRITTEN_OUT:  # _objective_loop written out (the same operations, the same bits)
        (c0, c1, c2, c3), (t0, t1, t2, t3), (b0, b1, b2, b3) = cl, tl, bl

        def objective(z: list[float]) -> float:
            z0, z1, z2, z3 = z
            e0, e1, e2, e3 = z0 - t0, z1 - t1, z2 - t2, z3 - t3
            return (
                0.0
                + (c0 * e0 * e0 + b0 * z0)
                + (c1 * e1 * e1 + b1 * z1)
                + (c2 * e2 * e2 + b2 * z2)
                + (c3 * e3 * e3 + b3 * z3)
            )

    else:
        objective = _objective_loop(cl, tl, bl)

    def clamp(z: list[float]) -> list[float]:
        return [
            lo_i if x < lo_i else hi_i if x > hi_i else x for x, lo_i, hi_i in zip(z, lol, hil, strict=True)
        ]

    def met_before() -> bool:
        """Whether an earlier start (or this one) released a bound at this face's stationary
        point d (within :data:`_BASIN`); if not, d is recorded."""
        if faces is None:
            return False
        face = tuple(status)
        for face0, d0, d0_max in faces:
            if face0 == face and max(abs(x - u) for x, u in zip(d, d0, strict=True)) <= _BASIN * d0_max:
                return True
        faces.append((face, d[:], max(map(abs, d))))
        return False

    def wrong_bound(res_f: list[float]) -> tuple[int, float]:
        """The held joint whose multiplier has the most wrong sign (first of ties), and by how much."""
        j, worst = 0, -math.inf
        for i in joints:
            bad = -res_f[i] if status[i] == -1 else res_f[i] if status[i] == 1 else -math.inf
            if bad > worst:
                j, worst = i, bad
        return j, worst

    crawling = [0] * len(_CRAWLS)  # successive steps cut below each _CRAWLS fraction
    blocked = 0  # successive steps from an iterate that breaks the margin out of the stable set
    no_step = 0  # successive iterations without a step
    held: set[tuple[int, ...]] = set()  # the faces held since the last step
    cap = min(_MAX_NEWTON, steps)
    for it in range(1, cap + 1):
        face = tuple(status)
        if no_step > _NO_STEP or face in held:
            return DirectionSolution(np.array(d), math.inf, False, it)  # the active set cycles
        held.add(face)
        no_step += 1
        try:
            deadline.check()
        except deadline.TimedOut:
            raise deadline.TimedOut(np.array(d)) from None  # every iterate is stable
        for optimum, optimum_max in known_l:
            if max(map(abs, map(sub, d, optimum))) <= _NEAR_OPTIMUM * optimum_max:
                return DirectionSolution(np.array(d), math.inf, False, it)  # a known optimum's basin
        y = k_solve(chol, wl)
        phi = sum(map(mul, wl, y))  # (as sum(a * x for ...): the same bits)
        inv = k_inv(chol)
        grad_f = [bl[i] + two_c[i] * (d[i] - tl[i]) for i in joints]
        y2 = [x * x for x in y]
        idx = [i for i in joints if status[i] == 0]
        m = len(idx)
        den = sum(y2[i] * y2[i] for i in idx)
        mu = sum(grad_f[i] * y2[i] for i in idx) / den if den > 0 else 0.0
        res_c = (phi - b) / b
        res_f = [grad_f[i] - mu * y2[i] for i in joints]
        if abs(res_c) <= KKT_TOLERANCE and (m == 0 or max(abs(res_f[i]) for i in idx) <= g_tol):
            # Stationary on this face: release a bound whose multiplier has the wrong sign.
            j, worst = wrong_bound(res_f)
            if m < n and worst > g_tol:
                if met_before():  # an earlier start's path from here on
                    return DirectionSolution(np.array(d), math.inf, False, it)
                status[j] = 0
                continue
            return DirectionSolution(np.array(d), objective(d), True, it)
        if m == 0:  # every joint at a bound but the constraint unmet: free the most effective
            gain = [y2[i] * (hil[i] - lol[i]) for i in joints]
            status[max(joints, key=lambda i: (gain[i], -i))] = 0
            continue
        two_mu = 2.0 * mu
        if m == 4 and _WRITTEN_OUT:  # written out: the same operations (two_mu y_i first), in order
            u0, u1, u2, u3 = y
            m0_, m1_, m2_, m3_ = two_mu * u0, two_mu * u1, two_mu * u2, two_mu * u3
            (i00, i01, i02, i03), (i10, i11, i12, i13), (i20, i21, i22, i23), (i30, i31, i32, i33) = inv
            hess = [
                [m0_ * u0 * i00 + two_c[0], m0_ * u1 * i01, m0_ * u2 * i02, m0_ * u3 * i03],
                [m1_ * u0 * i10, m1_ * u1 * i11 + two_c[1], m1_ * u2 * i12, m1_ * u3 * i13],
                [m2_ * u0 * i20, m2_ * u1 * i21, m2_ * u2 * i22 + two_c[2], m2_ * u3 * i23],
                [m3_ * u0 * i30, m3_ * u1 * i31, m3_ * u2 * i32, m3_ * u3 * i33 + two_c[3]],
            ]
        else:
            hess = [[two_mu * y[i] * y[j] * inv[i][j] for j in idx] for i in idx]
            for k, i in enumerate(idx):
                hess[k][k] += two_c[i]
        a = [-y2[i] / b for i in idx]  # gradient of (phi - b)/b on the free joints
        if not (all(all(map(math.isfinite, row)) for row in hess) and all(map(math.isfinite, a))) or not any(
            a
        ):  # overflowed, or the free joints do not move phi: no Newton step here
            return DirectionSolution(np.array(d), math.inf, False, it)
        # Inertia (m, 1) means a minimum on the constraint's tangent space {a.p = 0}: the reduced
        # Hessian Z^T W Z must be positive definite. Start from twice what it lacks (a damped
        # step; the bare deficit leaves it nearly singular and the steps huge).
        h_max = max(max(map(abs, row)) for row in hess) + 1e-300
        shift = 0.0
        basis = _pivot_basis(a)  # Z = [e_j - r_j e_k]: Z^T W Z has the reduced Hessian's inertia
        z_chol = None
        if m > 1:
            z_mat = _pivot_projected(hess, basis, 0.0)
            z_chol = cholesky(z_mat)
            if z_chol is None:  # the shift from the reduced Hessian's least eigenvalue
                low = lowest_eigenvalue(_orthonormal_reduced(z_mat, basis))
                if low <= 0.0:
                    shift = 2.0 * (-low) + 1e-8 * h_max
                for _ in range(60):  # make sure: raise the shift until the inertia is (m, 1)
                    try:
                        deadline.check()
                    except deadline.TimedOut:
                        raise deadline.TimedOut(np.array(d)) from None
                    z_chol = cholesky(_pivot_projected(hess, basis, shift))
                    if z_chol is not None:
                        break
                    shift = max(2.0 * shift, 1e-8 * h_max)
        rhs_g = [-grad_f[i] for i in idx]
        sol = _kkt_solve(hess, a, rhs_g, -res_c, shift=shift, basis=basis, z_chol=z_chol)
        if sol is None:  # (rounding: the pivot basis's reduced matrix not positive definite)
            kkt = [[hess[r][s] + (shift if r == s else 0.0) for s in range(m)] + [a[r]] for r in range(m)]
            kkt.append(a + [0.0])
            sol = gauss_solve(kkt, rhs_g + [-res_c])
        if sol is None:
            return DirectionSolution(np.array(d), math.inf, False, it)
        step = [0.0] * n
        for k, i in enumerate(idx):
            step[i] = sol[k]
        nu = max(nu, 2.0 * abs(sol[m]) + 1e-12 * scale_f)
        # Ratio test: the longest step that stays in the box, and the joint that stops it.
        blocking, room_min = 0, math.inf
        for i in idx:
            s = step[i]
            room = (lol[i] - d[i]) / s if s < 0.0 else (hil[i] - d[i]) / s if s > 0.0 else math.inf
            if room < room_min:
                blocking, room_min = i, room
        alpha_max = min(1.0, room_min)
        if max(map(abs, step)) * max(alpha_max, 1e-300) <= 1e-13 * max(map(abs, d)):
            if alpha_max < 1.0:  # pressed against a bound: hold it there
                status[blocking] = -1 if step[blocking] < 0 else 1
                continue
            # no progress possible on this face: stationary up to rounding
            j, worst = wrong_bound(res_f)
            if m < n and worst > g_tol:
                if met_before():
                    return DirectionSolution(np.array(d), math.inf, False, it)
                status[j] = 0
                continue
            if abs(res_c) <= 1e-7:
                return DirectionSolution(np.array(d), objective(d), True, it)
            return DirectionSolution(np.array(d), math.inf, False, it)
        m0 = objective(d) + nu * abs(phi - b) / b
        slope = sum(grad_f[i] * sol[k] for k, i in enumerate(idx)) - nu * abs(res_c)
        accept = m0 + 1e-4 * min(slope, 0.0) + 1e-14 * abs(m0)  # at alpha = 1
        alpha = alpha_max
        no_step = 0
        held.clear()
        while alpha > 1e-12 * alpha_max:
            trial = [  # clamp(d + alpha step), fused
                lo_i if (x_t := d_i + alpha * s_i) < lo_i else hi_i if x_t > hi_i else x_t
                for d_i, s_i, lo_i, hi_i in zip(d, step, lol, hil, strict=True)
            ]
            if alpha == alpha_max and alpha_max < 1.0:  # (a bound is its own clamp)
                trial[blocking] = lol[blocking] if step[blocking] < 0 else hil[blocking]
            phi_t, chol_t = k_factor(trial, hl, wl)
            if alpha == alpha_max:  # the whole step
                if chol_t is None and margin > 0.0 and k_chol(h_margin, d) is None:
                    blocked += 1
                    if blocked >= _BLOCKED:  # heading for the edge of stability
                        return DirectionSolution(np.array(d), math.inf, False, it)
                else:
                    blocked = 0
            m_t = objective(trial) + nu * abs(phi_t - b) / b if chol_t is not None else math.inf
            if m_t <= m0 + 1e-4 * alpha * min(slope, 0.0) + 1e-14 * abs(m0):
                break
            if alpha == 1.0 and math.isfinite(m_t):
                # A second-order correction (the Maratos effect: near a curved phi = b the l1
                # merit refuses whole Newton steps, which then crept at 1/16 of their length
                # for all 60 iterations): back onto phi = b along its gradient, then judged;
                # where one correction is not enough (a large penalty nu), up to
                # _CORRECTIONS along the gradient at the corrected point (:data:`_CORRECTIONS`)
                aa = sum(x * x for x in a)
                soc, phi_s, a_s = trial, phi_t, a
                corrected = False
                for _ in range(_CORRECTIONS):
                    soc = soc[:]
                    for k, i in enumerate(idx):
                        soc[i] -= ((phi_s - b) / b) * a_s[k] / aa
                    soc = clamp(soc)
                    phi_c, chol_s = k_factor(soc, hl, wl)
                    if chol_s is None:
                        break
                    if objective(soc) + nu * abs(phi_c - b) / b <= accept:
                        corrected = True
                        break
                    if not abs(phi_c - b) <= 0.5 * abs(phi_s - b):  # not closing in on phi = b
                        break
                    phi_s = phi_c
                    y_s = k_solve(chol_s, wl)
                    a_s = [-y_s[i] * y_s[i] / b for i in idx]
                    aa = sum(x * x for x in a_s)
                if corrected:
                    trial, chol_t = soc, chol_s
                    break
            alpha *= 0.5
        else:
            return DirectionSolution(np.array(d), math.inf, False, it)
        if alpha == alpha_max and alpha_max < 1.0:
            status[blocking] = -1 if step[blocking] < 0 else 1
        for j, (cut, steps) in enumerate(_CRAWLS):
            crawling[j] = crawling[j] + 1 if alpha < cut * alpha_max else 0
            if crawling[j] >= steps:  # crawling: this start does not converge; the next may
                return DirectionSolution(np.array(trial), math.inf, False, it)
        assert chol_t is not None  # (the line search stops only at a stable point)
        d, chol = trial, chol_t
    return DirectionSolution(np.array(d), math.inf, False, cap, cut=cap < _MAX_NEWTON)


def _pivot_basis(a: list[float]) -> tuple[int, list[float]]:
    """A basis of {p : a.p = 0} (a != 0): the pivot k, the entry of a largest in size (the first
    of ties), and r = a / a_k; the columns are e_j - r_j e_k, j != k."""
    k, best = 0, abs(a[0])
    for j in range(1, len(a)):
        if abs(a[j]) > best:
            k, best = j, abs(a[j])
    a_k = a[k]
    return k, [x / a_k for x in a]


def _pivot_projected(
    hess: list[list[float]], basis: tuple[int, list[float]], shift: float
) -> list[list[float]]:
    """Z^T (W + shift I) Z for the pivot basis Z of :func:`_pivot_basis` ((m - 1) x (m - 1)):
    W_ij - r_j W_ik - r_i W_kj + r_i r_j W_kk (+ shift (delta_ij + r_i r_j)), i, j != k.
    Written out at m = 2-4 (:func:`_pivot_projected4` and kin, the same bits)."""
    k, r = basis
    kernel = _PROJECTED.get(len(r), _pivot_projected_loop) if _WRITTEN_OUT else _pivot_projected_loop
    return kernel(hess, k, r, shift)


def _pivot_projected_loop(hess: list[list[float]], k: int, r: list[float], shift: float) -> list[list[float]]:
    """:func:`_pivot_projected` at any m, the loops (the oracle of :func:`_pivot_projected4`)."""
    others = [j for j in range(len(r)) if j != k]
    row_k = hess[k]
    w_kk = row_k[k] + shift
    out = []
    for i in others:
        row_i, r_i = hess[i], r[i]
        w_ik = row_i[k]
        out.append(
            [
                row_i[j] - r[j] * w_ik - r_i * row_k[j] + r_i * r[j] * w_kk + (shift if i == j else 0.0)
                for j in others
            ]
        )
    return out


_OTHERS4 = ((1, 2, 3), (0, 2, 3), (0, 1, 3), (0, 1, 2))  # the joints but the pivot, at m = 4


def _pivot_projected4(hess: list[list[float]], k: int, r: list[float], shift: float) -> list[list[float]]:
    """:func:`_pivot_projected` at m = 4 written out: the loops' operations in their order,
    ``+ 0.0`` off the diagonal included (it turns -0.0 into 0.0), so the same bits."""
    o0, o1, o2 = _OTHERS4[k]
    row_k = hess[k]
    w_kk = row_k[k] + shift
    r0, r1, r2 = r[o0], r[o1], r[o2]
    k0, k1, k2 = row_k[o0], row_k[o1], row_k[o2]
    h0, h1, h2 = hess[o0], hess[o1], hess[o2]
    a0, a1, a2 = h0[k], h1[k], h2[k]
    return [
        [
            h0[o0] - r0 * a0 - r0 * k0 + r0 * r0 * w_kk + shift,
            h0[o1] - r1 * a0 - r0 * k1 + r0 * r1 * w_kk + 0.0,
            h0[o2] - r2 * a0 - r0 * k2 + r0 * r2 * w_kk + 0.0,
        ],
        [
            h1[o0] - r0 * a1 - r1 * k0 + r1 * r0 * w_kk + 0.0,
            h1[o1] - r1 * a1 - r1 * k1 + r1 * r1 * w_kk + shift,
            h1[o2] - r2 * a1 - r1 * k2 + r1 * r2 * w_kk + 0.0,
        ],
        [
            h2[o0] - r0 * a2 - r2 * k0 + r2 * r0 * w_kk + 0.0,
            h2[o1] - r1 * a2 - r2 * k1 + r2 * r1 * w_kk + 0.0,
            h2[o2] - r2 * a2 - r2 * k2 + r2 * r2 * w_kk + shift,
        ],
    ]


def _pivot_projected3(hess: list[list[float]], k: int, r: list[float], shift: float) -> list[list[float]]:
    """:func:`_pivot_projected` at m = 3 written out (as :func:`_pivot_projected4`)."""
    o0, o1 = _OTHERS3[k]
    row_k = hess[k]
    w_kk = row_k[k] + shift
    r0, r1 = r[o0], r[o1]
    k0, k1 = row_k[o0], row_k[o1]
    h0, h1 = hess[o0], hess[o1]
    a0, a1 = h0[k], h1[k]
    return [
        [
            h0[o0] - r0 * a0 - r0 * k0 + r0 * r0 * w_kk + shift,
            h0[o1] - r1 * a0 - r0 * k1 + r0 * r1 * w_kk + 0.0,
        ],
        [
            h1[o0] - r0 * a1 - r1 * k0 + r1 * r0 * w_kk + 0.0,
            h1[o1] - r1 * a1 - r1 * k1 + r1 * r1 * w_kk + shift,
        ],
    ]


def _pivot_projected2(hess: list[list[float]], k: int, r: list[float], shift: float) -> list[list[float]]:
    """:func:`_pivot_projected` at m = 2 written out (as :func:`_pivot_projected4`)."""
    o0 = 1 - k
    row_k = hess[k]
    w_kk = row_k[k] + shift
    r0, h0 = r[o0], hess[o0]
    return [[h0[o0] - r0 * h0[k] - r0 * row_k[o0] + r0 * r0 * w_kk + shift]]


_OTHERS3 = ((1, 2), (0, 2), (0, 1))  # the joints but the pivot, at m = 3
_PROJECTED = {4: _pivot_projected4, 3: _pivot_projected3, 2: _pivot_projected2}


def _orthonormal_reduced(z_mat: list[list[float]], basis: tuple[int, list[float]]) -> list[list[float]]:
    """The reduced Hessian in an orthonormal basis of {p : a.p = 0}, up to an orthogonal change
    of basis (so its eigenvalues), from ``z_mat`` = Z^T W Z in the pivot basis Z of
    :func:`_pivot_basis`: S Z^T W Z S with S = (Z^T Z)^(-1/2) = (I + r r^T)^(-1/2) = I +
    gamma r r^T, gamma = (1 / sqrt(1 + |r|^2) - 1) / |r|^2 (r over the joints but the pivot)."""
    k, r_all = basis
    r = [x for j, x in enumerate(r_all) if j != k]
    rr = sum(x * x for x in r)
    if rr == 0.0:
        return z_mat
    gamma = (1.0 / math.sqrt(1.0 + rr) - 1.0) / rr
    ar = [sum(map(mul, row, r)) for row in z_mat]
    rar = sum(map(mul, r, ar))
    g2 = gamma * gamma * rar
    return [
        [z_mat[i][j] + gamma * (r[i] * ar[j] + ar[i] * r[j]) + g2 * r[i] * r[j] for j in range(len(r))]
        for i in range(len(r))
    ]


def _kkt_solve(hess, a, rhs_g, rhs_c, *, shift, basis, z_chol) -> list[float] | None:
    """(p, lambda) with (W + shift I) p + a lambda = rhs_g and a.p = rhs_c, by the pivot basis
    Z of :func:`_pivot_basis` (p = p_n + Z u, p_n = rhs_c / a_k e_k, Z^T (W + shift I) Z u =
    Z^T (rhs_g - (W + shift I) p_n) from ``z_chol``, its Cholesky factor; lambda from row k):
    one 3 x 3 solve on 4 free joints where Gaussian elimination on the 5 x 5 KKT matrix cost
    three times as much. None without the factor (m > 1). Written out at m = 2-4
    (:func:`_kkt_solve4` and kin, the same bits)."""
    k, r = basis
    m = len(a)
    p_k = rhs_c / a[k]
    if m == 1:
        return [p_k, (rhs_g[0] - (hess[0][0] + shift) * p_k) / a[0]]
    if z_chol is None:
        return None
    solve = _KKT_SOLVES.get(m, _kkt_solve_loop) if _WRITTEN_OUT else _kkt_solve_loop
    return solve(hess, a, rhs_g, p_k, shift=shift, basis=basis, z_chol=z_chol)


def _kkt_solve_loop(hess, a, rhs_g, p_k, *, shift, basis, z_chol) -> list[float]:
    """:func:`_kkt_solve` past its checks at any m > 1 (``p_k`` = rhs_c / a_k), the loops (the
    oracle of :func:`_kkt_solve4`)."""
    k, r = basis
    m = len(a)
    t = [rhs_g[i] - (hess[i][k] + (shift if i == k else 0.0)) * p_k for i in range(m)]
    t_k = t[k]
    others = [j for j in range(m) if j != k]
    u = chol_solve(z_chol, [t[j] - r[j] * t_k for j in others])
    p = [0.0] * m
    for q, j in enumerate(others):
        p[j] = u[q]
        p_k -= r[j] * u[q]
    p[k] = p_k
    row_k = hess[k]
    lam = rhs_g[k] - sum(row_k[j] * p[j] for j in range(m)) - shift * p_k
    return p + [lam / a[k]]


def _kkt_solve4(hess, a, rhs_g, p_k, *, shift, basis, z_chol) -> list[float]:
    """:func:`_kkt_solve` at m = 4 written out (its operations in their order; ``sum`` as
    ``0.0 + ...``, which is how CPython 3.11 adds floats from its start 0): the same bits."""
    k, r = basis
    o0, o1, o2 = _OTHERS4[k]
    t = [rhs_g[i] - (hess[i][k] + (shift if i == k else 0.0)) * p_k for i in range(4)]
    t_k = t[k]
    u0, u1, u2 = chol_solve3(z_chol, [t[o0] - r[o0] * t_k, t[o1] - r[o1] * t_k, t[o2] - r[o2] * t_k])
    p = [0.0] * 4
    p[o0] = u0
    p[o1] = u1
    p[o2] = u2
    p_k = p_k - r[o0] * u0 - r[o1] * u1 - r[o2] * u2
    p[k] = p_k
    row_k = hess[k]
    dot = 0.0 + row_k[0] * p[0] + row_k[1] * p[1] + row_k[2] * p[2] + row_k[3] * p[3]
    lam = rhs_g[k] - dot - shift * p_k
    return p + [lam / a[k]]


def _kkt_solve3(hess, a, rhs_g, p_k, *, shift, basis, z_chol) -> list[float]:
    """:func:`_kkt_solve` at m = 3 written out (as :func:`_kkt_solve4`)."""
    k, r = basis
    o0, o1 = _OTHERS3[k]
    t = [rhs_g[i] - (hess[i][k] + (shift if i == k else 0.0)) * p_k for i in range(3)]
    t_k = t[k]
    u0, u1 = chol_solve2(z_chol, [t[o0] - r[o0] * t_k, t[o1] - r[o1] * t_k])
    p = [0.0] * 3
    p[o0] = u0
    p[o1] = u1
    p_k = p_k - r[o0] * u0 - r[o1] * u1
    p[k] = p_k
    row_k = hess[k]
    dot = 0.0 + row_k[0] * p[0] + row_k[1] * p[1] + row_k[2] * p[2]
    lam = rhs_g[k] - dot - shift * p_k
    return p + [lam / a[k]]


def _kkt_solve2(hess, a, rhs_g, p_k, *, shift, basis, z_chol) -> list[float]:
    """:func:`_kkt_solve` at m = 2 written out (as :func:`_kkt_solve4`; the 1 x 1 solve as the
    loops do it, z = rhs / l then x = z / l)."""
    k, r = basis
    o0 = 1 - k
    t_o = rhs_g[o0] - (hess[o0][k] + 0.0) * p_k
    t_k = rhs_g[k] - (hess[k][k] + shift) * p_k
    l00 = z_chol[0][0]
    u0 = (t_o - r[o0] * t_k) / l00 / l00
    p = [0.0] * 2
    p[o0] = u0
    p_k = p_k - r[o0] * u0
    p[k] = p_k
    row_k = hess[k]
    dot = 0.0 + row_k[0] * p[0] + row_k[1] * p[1]
    lam = rhs_g[k] - dot - shift * p_k
    return p + [lam / a[k]]


_KKT_SOLVES = {4: _kkt_solve4, 3: _kkt_solve3, 2: _kkt_solve2}


def soften_set(
    joints: tuple[int, ...], base: np.ndarray, w: np.ndarray, h: np.ndarray, b: float, lo: np.ndarray
) -> np.ndarray | None:
    """``base`` with the given joints softened together, D_S = base_S - tau (base_S - lo_S), tau
    in [0, 1] such that phi = b [m/N] (from the stiff side: phi <= b); None if even tau = 1 (or
    the edge of stability) does not soften enough. Python floats.

    phi(tau) is increasing and convex (phi is convex in D on the stable set, decreasing in each
    D_i, and D(tau) affine), so the root is bracketed and found by regula falsi with the
    Illinois modification (bisection while the soft end is unstable), stopped once phi is
    within 1e-9 of b or the bracket is 2^-20 wide: 5-8 factorisations of a 4 x 4 matrix where
    bisection to 2^-20 took 20 (a start needs no more than ~1e-6 in tau)."""
    base_l, lo_l, wl, hl = floats(base), floats(lo), floats(w), floats(h)
    if _NATIVE and _native is not None and len(wl) <= 4:  # compiled: the same operations, the same bits
        found = _native.soften_set(joints=joints, base=base_l, w=wl, h=hl, b=float(b), lo=lo_l)
        return None if found is None else np.array(found)
    sel = set(joints)
    k_factor = phi_factor4 if len(wl) == 4 else phi_factor  # (the same bits)
    gap = [u - v if i in sel else 0.0 for i, (u, v) in enumerate(zip(base_l, lo_l, strict=True))]

    def softened(tau: float) -> list[float]:
        return [u - tau * g if g else u for u, g in zip(base_l, gap, strict=True)]

    d = [v if i in sel else u for i, (u, v) in enumerate(zip(base_l, lo_l, strict=True))]
    f_low = k_factor(d, hl, wl)[0] - b  # at tau = 1 (+inf: unstable)
    if f_low < 0.0:
        return None
    low, top = 1.0, 0.0  # tau: phi(top) <= b < phi(low)
    f_top = k_factor(base_l, hl, wl)[0] - b
    if f_top >= 0.0:  # the base is (just) soft enough
        return np.array(base_l)
    gap_top = -f_top  # b - phi(top) > 0, the stopping test
    side = 0  # the end kept last time (Illinois: the other end's weight halved when kept twice)
    for _ in range(40):
        if low - top <= 2.0**-20 or gap_top <= 1e-9 * b:
            break
        if math.isfinite(f_low):
            mid = top - f_top * (low - top) / (f_low - f_top)
            if not top < mid < low:
                mid = 0.5 * (low + top)
        else:
            mid = 0.5 * (low + top)
        f_mid = k_factor(softened(mid), hl, wl)[0] - b
        if f_mid > 0.0:
            low, f_low = mid, f_mid
            if side == -1:
                f_top *= 0.5
            side = -1
        else:
            top, f_top, gap_top = mid, f_mid, -f_mid
            if side == 1:
                f_low *= 0.5
            side = 1
    return np.array(softened(top))


def settled_by_margin(
    c: np.ndarray,
    target_d: np.ndarray,
    beta: np.ndarray,
    w: np.ndarray,
    *,
    h: np.ndarray,
    b: float,
    lo: np.ndarray,
    hi: np.ndarray,
    margin: float,
    refuses: Callable[[np.ndarray], bool],
) -> Callable[[DirectionSolution], bool]:
    """:func:`least_change`'s ``settled`` for a caller that refuses (``refuses(D)``, D [N m/rad])
    an answer that breaks the stability ``margin`` [N m/rad]: True where the best so far is
    refused and :func:`no_cheaper_with_margin` proves that no answer keeping the margin is
    cheaper, so the best of all starts (no costlier) would be refused too. A best whose
    Cholesky test of D + H - margin I passes (it keeps the margin, up to rounding) is not
    settled at once; the caller's own test decides the rest."""
    h_shift = shifted(floats(h), margin)
    k_chol = cholesky4 if len(h_shift) == 4 else cholesky

    def settled(best: DirectionSolution) -> bool:
        if k_chol(h_shift, floats(best.d)) is not None:
            return False
        return refuses(best.d) and no_cheaper_with_margin(
            c, target_d, beta, w, h=h, b=b, lo=lo, hi=hi, margin=margin, value=best.value
        )

    return settled


# no_cheaper_with_margin's pieces at most (each an eigendecomposition and a search of theta,
# ~50 us); where the bound is not below b on every piece by then, nothing is claimed. The
# bench's bodies 0-20,000 and 60,000-80,000 of direction, band and band_rest hold 207 smooth
# plans whose least change ends refused. In the 187 that converged, asked at the best's value,
# 8 pieces proved 62, 16 proved 82 and 64 proved 107. But past 8 the pieces cost more than the
# starts they spared: that least change's CPU fell 8 % at 8, 5 % at 16 and 0 at 32 (issue 28)
_PROOF_PIECES = 8
_THETAS = 16  # cuts of its search of theta in (theta_0, 1]


def no_cheaper_with_margin(
    c: np.ndarray,
    target_d: np.ndarray,
    beta: np.ndarray,
    w: np.ndarray,
    *,
    h: np.ndarray,
    b: float,
    lo: np.ndarray,
    hi: np.ndarray,
    margin: float,
    value: float,
    pieces: int | None = None,
) -> bool:
    r"""A proof that no D in the box lo <= D <= hi [N m/rad] with lambda_min(D + H) >=
    ``margin`` [N m/rad] and phi(D) within 1e-6 (relative) of b [m/N] has an objective sum c_i
    (D_i - target_d_i)^2 + beta.D [kPa^2] below ``value``: True where proved, False where not
    (nothing is claimed then). For :func:`least_change`'s ``settled``: its later starts cannot
    give an answer that keeps the margin and is cheaper than a best that breaks it.

    The objective is separable and convex with its minimiser p over the box, so it is at least
    its value at p plus sum c_i (D_i - p_i)^2: below ``value`` each D lies in the ellipsoid
    sum c_i (D_i - p_i)^2 <= R = ``value`` - objective(p), and in a box of it (a piece) each
    joint is bounded from below, L_i = p_i - sqrt((R - the other joints' least terms in the
    piece) / c_i) (lo_i where c_i = 0). Every D >= L that keeps the margin has D + H >= m I
    and D + H >= L + H, so D + H >= (1 - theta)(L + H) + theta m I for each theta in [0, 1],
    and where that is positive definite (eigenvalues (1 - theta) lambda_k + theta m, lambda_k
    those of L + H; phi falls as D + H grows) phi(D) <= sum_k z_k^2 / ((1 - theta) lambda_k +
    theta m), z = Q^T w. A piece is done where that bound is below b at one theta of a scan;
    otherwise it is split in two along the joint with the widest soft side (up to ``pieces``
    pieces, :data:`_PROOF_PIECES` by default). theta = 1 alone is the bound |w|^2 / m. The
    slack (1e-6 of b and of the margin, 1e-9 of R) covers the converged answers' tolerance on
    phi = b (1e-7) and rounding in the margin's Cholesky test.
    """
    if not (margin > 0.0 and math.isfinite(value)):
        return False
    cl, tl, bl, wl, lol, hil = (floats(x) for x in (c, target_d, beta, w, lo, hi))
    h_arr = np.asarray(h, float)
    joints = range(len(wl))
    p = [
        (lo_i if x < lo_i else hi_i if x > hi_i else x) if c_i > 0.0 else (lo_i if b_i > 0.0 else hi_i)
        for x, c_i, b_i, lo_i, hi_i in zip(
            (t_i - b_i / (2.0 * c_i) if c_i > 0.0 else 0.0 for t_i, b_i, c_i in zip(tl, bl, cl, strict=True)),
            cl,
            bl,
            lol,
            hil,
            strict=True,
        )
    ]
    f_p = 0.0
    for i in joints:
        f_p += cl[i] * (p[i] - tl[i]) ** 2 + bl[i] * p[i]
    r = value - f_p + 1e-9 * (abs(value) + abs(f_p))
    if not (r >= 0.0 and math.isfinite(f_p)):
        return False
    m = margin * (1.0 - 1e-6) - 1e-12 * (float(np.max(np.abs(h_arr))) + max(map(abs, hil)))
    target = b * (1.0 - 1e-6)
    tiny = 1e-9 * (math.sqrt(r) + 1e-300)
    rad = [math.sqrt(r / c_i) if c_i > 0.0 else math.inf for c_i in cl]
    stack = [([max(lol[i], p[i] - rad[i]) for i in joints], [min(hil[i], p[i] + rad[i]) for i in joints])]
    budget = _PROOF_PIECES if pieces is None else pieces
    done = 0
    while stack:
        a, e = stack.pop()
        done += 1
        least = [
            cl[i] * (a[i] - p[i]) ** 2 if p[i] < a[i] else cl[i] * (p[i] - e[i]) ** 2 if p[i] > e[i] else 0.0
            for i in joints
        ]
        total = sum(least)
        if total > r:
            continue  # the piece lies outside the ellipsoid
        low = [
            max(a[i], p[i] - math.sqrt((r - total + least[i]) / cl[i])) if cl[i] > 0.0 else a[i]
            for i in joints
        ]
        if _phi_bound_below(low, h_arr, wl, m, target):
            continue
        j, widest = -1, tiny
        for i in joints:
            if cl[i] > 0.0:
                width = (min(e[i], p[i]) - low[i]) * math.sqrt(cl[i])
                if width > widest:
                    j, widest = i, width
        if j < 0:
            return False
        if done + len(stack) + 2 > budget:
            return False  # each piece left takes one more bound at least: past the budget
        mid = 0.5 * (low[j] + min(e[j], p[j]))
        e1 = e[:]
        e1[j] = mid
        a2 = low[:]
        a2[j] = mid
        stack += [(low, e1), (a2, e)]
    return True


def _phi_bound_below(low: list[float], h: np.ndarray, w: list[float], m: float, target: float) -> bool:
    """Whether phi(D) < ``target`` [m/N] is proved for every D >= ``low`` [N m/rad] with
    D + H >= m I [N m/rad] (:func:`no_cheaper_with_margin`'s bound g(theta), convex in theta,
    finite on (theta_0, 1]): True at the first theta where g is below ``target`` (any theta
    proves it). The search cuts its bracket at the crossing of the tangents at its ends and
    ends (False) once those tangents show g stays above ``target`` in the bracket."""
    lam_a, q = np.linalg.eigh(h + np.diag(low))
    lam = lam_a.tolist()
    z2 = [x * x for x in (q.T @ np.asarray(w)).tolist()]
    if not all(map(math.isfinite, lam + z2)):
        return False
    floor = 1e-9 * (max(map(abs, lam)) + m)
    slopes = [m - x for x in lam]

    def g(theta: float) -> tuple[float, float]:  # the bound and its derivative
        total = d1 = 0.0
        for lam_k, z2_k, u in zip(lam, z2, slopes, strict=True):
            s = lam_k + theta * u
            if not s > floor:
                return math.inf, -math.inf
            r = z2_k / s
            total += r
            d1 -= r * u / s
        return total, d1

    t_r = 1.0
    g_r, d_r = g(t_r)
    if g_r < target:
        return True
    if not d_r > 0.0:  # g falls up to theta = 1: its least value there
        return False
    theta_0 = max([0.0] + [-x / u for x, u in zip(lam, slopes, strict=True) if x <= 0.0])
    t_l, (g_l, d_l) = theta_0, g(theta_0)
    while not math.isfinite(g_l):  # g is unbounded at theta_0 > 0: a point to its right
        t_l = 0.5 * (t_l + t_r) if t_l > theta_0 else theta_0 + 1e-3 * (t_r - theta_0)
        g_l, d_l = g(t_l)
        if t_r - t_l <= 1e-12:
            return False
    for _ in range(_THETAS):
        if g_l < target:
            return True
        if not d_l < 0.0:  # g rises from t_l: its least value there
            return False
        # the tangents at both ends cross at t_x, below g: g >= their value there
        t_x = (g_r - g_l + d_l * t_l - d_r * t_r) / (d_l - d_r)
        if not g_l + d_l * (t_x - t_l) < target:
            return False
        t = t_x if t_l < t_x < t_r else 0.5 * (t_l + t_r)
        g_t, d_t = g(t)
        if g_t < target:
            return True
        if d_t > 0.0:
            t_r, g_r, d_r = t, g_t, d_t
        else:
            t_l, g_l, d_l = t, g_t, d_t
    return False

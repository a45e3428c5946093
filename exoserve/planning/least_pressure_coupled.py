r"""One stiffness along one direction with the gravity/load coupling H (docs/model.md §5b, §6).

Variables: the joint stiffnesses :math:`D_i = K_{q,i}` [N m/rad] in their reachable boxes
:math:`[\ell_i, u_i]`; H (n x n) [N m/rad] is fixed by the pose and the torque command. With
:math:`w = J^T c` [m/rad] and :math:`y = (D + H)^{-1} w`, the compliance along c is
:math:`\varphi(D) = w^T y` [m/N] (:mod:`exoserve.stiffness.joint_space`). The problems of this module and of
:mod:`~exoserve.planning.least_change` and :mod:`~exoserve.planning.stability_margin` ask for
:math:`\varphi(D) = b` (b = 1/k, the target compliance along c) on the stable set D + H > 0.

**Least pressure** (:func:`least_pressure`). The total pressure is :math:`\beta^T D` + const
(each joint's two pressures are affine in its stiffness, slope :math:`\beta_i > 0` kPa per
N m/rad). Since :math:`\varphi` is convex and non-increasing in D, the problem
:math:`\min \beta^T D` s.t. :math:`\varphi(D) \le b`, :math:`\ell \le D \le u` is convex and its
constraint is active at the optimum, so its KKT point is the global optimum. Stationarity reads
:math:`\beta_i = \lambda y_i^2` for every joint strictly inside its box, so with
:math:`t = \lambda^{-1/2}` those joints have :math:`y_i = \sigma_i t \sqrt{\beta_i}`; for the
joints held at a bound (set B) the rows of :math:`(D + H) y = w` give
:math:`y_B = (D_B + H_{BB})^{-1}(w_B - t H_{BF} v_F)`, affine in t, and
:math:`\varphi = w^T y = b` fixes t. The free joints' stiffnesses follow in closed form,
:math:`D_i = (w_i - (H y)_i) / y_i`. An active-set loop moves joints between the free set and
their bounds until every KKT condition holds (bounds, multiplier signs
:math:`\beta_i t^2 \gtrless y_i^2`, t > 0, D + H > 0); with H = 0 it is the closed form of
:mod:`exoserve.planning.least_pressure`.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from exoserve import deadline
from exoserve.planning.small_linalg import floats, solve_small
from exoserve.stiffness.joint_space import compliance_along, compliance_only, is_stable

# Relative tolerance of the KKT checks (bounds, multipliers, the constraint).
KKT_TOLERANCE = 1e-9
MAX_ACTIVE_SET = 16  # most active-set steps of one least-pressure solve


class DirectionSolution(NamedTuple):
    """A stiffness plan along one direction: D [N m/rad], the objective value, and whether
    every KKT condition was met (``converged``); ``iterations`` counts active-set or Newton steps;
    ``margin_binds``: (least pressure) the optimum without the stability margin was found and
    breaks the margin, so the problem with it is the caller's; ``cut``: (least change) its
    starts stopped at their budget of Newton steps, the best of those run; (the reaching solve
    on the stability margin) it stopped at its budget before it converged."""

    d: np.ndarray
    value: float
    converged: bool
    iterations: int
    margin_binds: bool = False
    cut: bool = False


def reach(lo: np.ndarray, hi: np.ndarray, h: np.ndarray, w: np.ndarray) -> tuple[float, float]:
    """(phi at the stiffest plan D = hi, phi at the softest D = lo) [m/N]: the reachable
    compliance along c; +inf where that plan is unstable (phi is then unbounded near it)."""
    return compliance_only(hi, h, w), compliance_only(lo, h, w)


def _solve_fixed(a, r1, r2):
    """x1, x2 with a x1 = r1 and a x2 = r2 for the 1-3 joints held at a bound (a is their block
    of D + H): explicit formulas, floats (a tenth of a general elimination's cost at these
    sizes); None where a is singular."""
    m = len(r1)
    if m == 1:
        d = a[0][0]
        if d == 0.0:
            return None
        return [r1[0] / d], [r2[0] / d]
    if m == 2:
        (p, q), (r, s) = a
        det = p * s - q * r
        if det == 0.0:
            return None
        inv = 1.0 / det
        return (
            [(s * r1[0] - q * r1[1]) * inv, (p * r1[1] - r * r1[0]) * inv],
            [(s * r2[0] - q * r2[1]) * inv, (p * r2[1] - r * r2[0]) * inv],
        )
    if m == 3:
        (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = a
        c00 = a11 * a22 - a12 * a21
        c01 = a12 * a20 - a10 * a22
        c02 = a10 * a21 - a11 * a20
        det = a00 * c00 + a01 * c01 + a02 * c02
        if det == 0.0:
            return None
        inv = 1.0 / det
        # the inverse's rows from the cofactors (adjugate / det)
        i0 = (c00 * inv, (a02 * a21 - a01 * a22) * inv, (a01 * a12 - a02 * a11) * inv)
        i1 = (c01 * inv, (a00 * a22 - a02 * a20) * inv, (a02 * a10 - a00 * a12) * inv)
        i2 = (c02 * inv, (a01 * a20 - a00 * a21) * inv, (a00 * a11 - a01 * a10) * inv)
        return (
            [r[0] * r1[0] + r[1] * r1[1] + r[2] * r1[2] for r in (i0, i1, i2)],
            [r[0] * r2[0] + r[1] * r2[1] + r[2] * r2[2] for r in (i0, i1, i2)],
        )
    x1 = solve_small(a, r1)
    x2 = solve_small(a, r2)
    return None if x1 is None or x2 is None else (x1, x2)


def _candidate(free, fixed, d_fixed, sigma, beta, w, h, b):
    """The KKT candidate for a free set (lists of joint indices; floats and lists of floats):
    (y, D, t), or None where t <= 0 or a system is singular."""
    n = len(w)
    v = [0.0] * n
    den = 0.0
    for i in free:
        vi = sigma[i] * math.sqrt(beta[i])
        v[i] = vi
        den += w[i] * vi
    num = b
    if fixed:
        a = []
        r1 = []
        r2 = []
        for i in fixed:
            hi_row = h[i]
            row = [hi_row[j] for j in fixed]
            a.append(row)
            r1.append(w[i])
            r2.append(sum(hi_row[j] * v[j] for j in free))
        for k, i in enumerate(fixed):
            a[k][k] += d_fixed[i]
        sol = _solve_fixed(a, r1, r2)
        if sol is None:
            return None
        p, q = sol
        for k, i in enumerate(fixed):
            den -= w[i] * q[k]
            num -= w[i] * p[k]
    if not den != 0.0:
        return None
    t = num / den
    if not t > 0.0:
        return None
    y = [t * vi for vi in v]
    if fixed:
        for k, i in enumerate(fixed):
            y[i] = p[k] - t * q[k]
    d = list(d_fixed)
    for i in free:
        hi_row = h[i]
        hy = 0.0
        for j in range(n):
            hy += hi_row[j] * y[j]
        d[i] = (w[i] - hy) / y[i]
    # A denominator that is rounding alone (joints that do not act along c, coupled to the
    # rest by subnormal entries of H: den ~1e-310) makes t overflow and D NaN, which every
    # comparison after this passed (band_rest:74892 of bench/bench_plan_cpu.py answered NaN
    # pressures as infeasible): no candidate
    if not math.isfinite(t) or not all(map(math.isfinite, d)):
        return None
    return y, d, t


def least_pressure(
    beta: np.ndarray,
    w: np.ndarray,
    h: np.ndarray,
    b: float,
    lo: np.ndarray,
    hi: np.ndarray,
    margin: float = 0.0,
) -> DirectionSolution:
    """Least beta.D [kPa + const] with phi(D) = b [m/N], lo <= D <= hi [N m/rad], D + H > 0.

    ``converged`` also requires lambda_min(D + H) >= ``margin`` [N m/rad] (where the margin
    binds, the optimum is not a KKT point of this loop's problem: the caller solves it).

    Requires phi(hi) <= b (the target is not stiffer than the stiffest plan) and, where lo is
    stable, phi(lo) >= b. Returns ``converged=False`` when the active-set loop does not reach a
    KKT point (the caller then solves the convex problem by SQP). Python floats: n is 4.
    """
    n = len(w)
    bl, wl, hl, lol, hil = (floats(x) for x in (beta, w, h, lo, hi))
    # Start with every joint that acts along c free: the first candidate usually clamps the
    # joints that leave their box, and the second is the optimum (warm-starting from the
    # closed form without coupling took longer than the step it saves).
    # a joint whose box is one point (infeasible, pinned at its closest pressures) stays held:
    # both its bounds are active, so its multiplier has no sign to check (freed, it cycled)
    pinned = [u - v <= 1e-12 * max(abs(u), 1.0) for u, v in zip(hil, lol, strict=True)]
    all_free = [0 if wi != 0.0 and not pin else -1 for wi, pin in zip(wl, pinned, strict=True)]
    status = list(all_free)  # 0 free, -1 at lo, +1 at hi
    sigma = [1.0 if wi >= 0.0 else -1.0 for wi in wl]
    visited: set[tuple[int, ...]] = set()
    joints = range(n)
    retried = False

    def coupled() -> tuple[list[int], list[float]]:
        """The second start: every joint free, the joints that do not act along c too (with
        coupling they may have to leave their bound), signs from the stiffest plan."""
        y_hi = compliance_along(np.array(hil), h, np.array(wl))[1].tolist()
        st = [0 if not pin and yi != 0.0 else -1 for yi, pin in zip(y_hi, pinned, strict=True)]
        return st, [1.0 if yi >= 0.0 else -1.0 for yi in y_hi]

    for it in range(1, 2 * MAX_ACTIVE_SET + 1):
        deadline.check()  # the active set's candidates need not be stable: no best yet
        key = tuple(status)
        if key in visited or it == MAX_ACTIVE_SET + 1 or status[0] == 2:  # came back, stuck or too long:
            if retried or not is_stable(np.array(hil), h):  # the second start, then the caller's
                break
            (status, sigma), retried = coupled(), True
            visited.clear()
            key = tuple(status)
        visited.add(key)
        free = [i for i in joints if status[i] == 0]
        fixed = [i for i in joints if status[i] != 0]
        d_fixed = [hil[i] if status[i] == 1 else lol[i] for i in joints]
        if not free:
            # Every joint at a bound: a KKT point only if phi equals b there.
            d_arr = np.array(d_fixed)
            if not is_stable(d_arr, h):
                status = [2] * n  # no KKT point here: the second start (next step)
                continue
            phi, y_arr, _ = compliance_along(d_arr, h, np.array(wl))
            if abs(phi - b) <= KKT_TOLERANCE * b and is_stable(d_arr, h, margin):
                value = sum(x * y for x, y in zip(bl, d_fixed, strict=True))
                return DirectionSolution(d_arr, value, True, it)
            # At a KKT point the joints held stiffest have the largest y^2/beta, those held
            # softest the smallest: too soft, free the softest-held joint with the largest
            # ratio; too stiff, the stiffest-held one with the smallest.
            ratio = [yi * yi / bi for yi, bi in zip(y_arr.tolist(), bl, strict=True)]
            side = -1 if phi > b else 1
            pool = [i for i in range(n) if status[i] == side and wl[i] != 0.0 and not pinned[i]] or [
                i for i in range(n) if status[i] == side and not pinned[i]
            ]
            if not pool:
                status = [2] * n  # the second start (next step)
                continue
            j = max(pool, key=lambda i: ratio[i]) if side == -1 else min(pool, key=lambda i: ratio[i])
            status[j] = 0
            sigma[j] = 1.0 if y_arr[j] >= 0.0 else -1.0
            continue
        cand = _candidate(free, fixed, d_fixed, sigma=sigma, beta=bl, w=wl, h=hl, b=b)
        if cand is None:  # no multiplier for this set (the coupling changed a sign): all free
            if status == all_free:  # ... already: the second start (next step)
                status = [2] * n
            else:
                status = list(all_free)
                sigma = [1.0 if wi >= 0.0 else -1.0 for wi in wl]
            continue
        y, d, t = cand
        # Free joints outside their box: clamp the worst offender.
        worst, worst_by, side = -1, KKT_TOLERANCE, 0
        for i in free:
            over, under = (d[i] - hil[i]) / hil[i], (lol[i] - d[i]) / lol[i]
            if over > worst_by:
                worst, worst_by, side = i, over, 1
            if under > worst_by:
                worst, worst_by, side = i, under, -1
        if worst >= 0:
            status[worst] = side
            continue
        for i in free:  # within the tolerance: onto the box
            d[i] = lol[i] if d[i] < lol[i] else hil[i] if d[i] > hil[i] else d[i]
        # Bound multipliers: at lo, y_i^2 <= beta_i t^2; at hi, y_i^2 >= beta_i t^2.
        worst, worst_by = -1, KKT_TOLERANCE
        for i in fixed:
            if pinned[i]:
                continue
            share = y[i] * y[i] / (bl[i] * t * t)
            bad = share - 1.0 if status[i] == -1 else 1.0 - share
            if bad > worst_by:
                worst, worst_by = i, bad
        if worst >= 0:
            status[worst] = 0
            sigma[worst] = 1.0 if y[worst] >= 0.0 else -1.0
            continue
        d_arr = np.array(d)
        value = sum(x * y for x, y in zip(bl, d, strict=True))
        if not is_stable(d_arr, h, margin):  # the optimum without the margin breaks it
            return DirectionSolution(d_arr, value, False, it, is_stable(d_arr, h))
        return DirectionSolution(d_arr, value, True, it)
    return DirectionSolution(
        np.array(hil), sum(x * y for x, y in zip(bl, hil, strict=True)), False, MAX_ACTIVE_SET
    )

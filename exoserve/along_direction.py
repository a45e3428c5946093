r"""One stiffness along one direction with the gravity/load coupling H (docs/model.md §5b, §6).

Variables: the joint stiffnesses :math:`D_i = K_{q,i}` [N m/rad] in their reachable boxes
:math:`[\ell_i, u_i]`; H (n x n) [N m/rad] is fixed by the pose and the torque command. With
:math:`w = J^T c` [m/rad] and :math:`y = (D + H)^{-1} w`, the compliance along c is
:math:`\varphi(D) = w^T y` [m/N] (:mod:`exoserve.joint_space`). Both problems below ask for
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
:mod:`exoserve.least_pressure`.

**Least change** (:func:`least_change`, objective ``smooth``): :math:`\min \sum_i c_i (D_i -
d_i)^2 + \beta_\rho^T D` s.t. :math:`\varphi(D) = b`, box, stable. Where the preferred point d is
too soft this is convex (the constraint may be written :math:`\varphi \le b`); where d is too
stiff the feasible side :math:`\varphi \ge b` is not convex and local optima exist (a joint
softened a lot can be cheaper than all softened a little). :func:`least_change` runs a damped
Newton method on the KKT conditions, with box active sets, from every start in a fixed list
(the preferred point, the least-pressure point, and each single joint softened alone) and keeps
the best; the result depends on the input only.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from exoserve.joint_space import compliance_along, is_stable

# Relative tolerance of the KKT checks (bounds, multipliers, the constraint).
KKT_TOLERANCE = 1e-9
_MAX_ACTIVE_SET = 16
_MAX_NEWTON = 40


class DirectionSolution(NamedTuple):
    """A stiffness plan along one direction: D [N m/rad], the objective value, and whether
    every KKT condition was met (``converged``); ``iterations`` counts active-set or Newton steps."""

    d: np.ndarray
    value: float
    converged: bool
    iterations: int


def _candidate(free, fixed, d_fixed, sigma, beta, w, h, b):
    """The KKT candidate for a free set: (y, D, t) or None where t <= 0 or a system is singular."""
    n = len(w)
    y = np.zeros(n)
    v_f = sigma[free] * np.sqrt(beta[free])
    if fixed.size:
        a = h[np.ix_(fixed, fixed)] + np.diag(d_fixed[fixed])
        try:
            p = np.linalg.solve(a, w[fixed])
            r = -np.linalg.solve(a, h[np.ix_(fixed, free)] @ v_f)
        except np.linalg.LinAlgError:
            return None
        den = float(w[free] @ v_f + w[fixed] @ r)
        num = b - float(w[fixed] @ p)
    else:
        p = r = np.zeros(0)
        den = float(w[free] @ v_f)
        num = b
    if not den != 0.0:
        return None
    t = num / den
    if not t > 0.0:
        return None
    y[free] = t * v_f
    if fixed.size:
        y[fixed] = p + t * r
    d = d_fixed.copy()
    hy = h @ y
    d[free] = (w[free] - hy[free]) / y[free]
    return y, d, t


def least_pressure(
    beta: np.ndarray, w: np.ndarray, h: np.ndarray, b: float, lo: np.ndarray, hi: np.ndarray
) -> DirectionSolution:
    """Least beta.D [kPa + const] with phi(D) = b [m/N], lo <= D <= hi [N m/rad], D + H > 0.

    Requires phi(hi) <= b (the target is not stiffer than the stiffest plan) and, where lo is
    stable, phi(lo) >= b. Returns ``converged=False`` when the active-set loop does not reach a
    KKT point (the caller then uses :func:`least_change`'s Newton method, which handles c = 0).
    """
    n = len(w)
    beta = np.asarray(beta, float)
    # Start: the joints-only closed form's pattern, each joint's stiffness shifted by H_ii.
    scale = np.abs(w) * np.sqrt(1.0 / beta)
    status = np.zeros(n, dtype=np.int8)  # 0 free, -1 at lo, +1 at hi
    status[scale == 0.0] = -1
    sigma = np.where(w >= 0.0, 1.0, -1.0)
    d_fixed = np.where(status == 1, hi, lo).astype(float)
    for it in range(1, _MAX_ACTIVE_SET + 1):
        free = np.flatnonzero(status == 0)
        fixed = np.flatnonzero(status != 0)
        d_fixed = np.where(status == 1, hi, lo).astype(float)
        if free.size == 0:
            # Every joint at a bound: a KKT point only if phi equals b there.
            if not is_stable(d_fixed, h):
                break
            phi, _, _ = compliance_along(d_fixed, h, w)
            if abs(phi - b) <= KKT_TOLERANCE * b:
                return DirectionSolution(d_fixed, float(beta @ d_fixed), True, it)
            # free the joint whose bound is most costly per unit of compliance it removes
            status[int(np.argmax(np.abs(w) / np.sqrt(beta)))] = 0
            continue
        cand = _candidate(free, fixed, d_fixed, sigma, beta, w, h, b)
        if cand is None:
            break
        y, d, t = cand
        # Free joints outside their box: clamp the worst offender.
        over = (d - hi) / hi
        under = (lo - d) / lo
        worst_over = int(np.argmax(np.where(status == 0, over, -np.inf)))
        worst_under = int(np.argmax(np.where(status == 0, under, -np.inf)))
        if max(over[worst_over], under[worst_under]) > KKT_TOLERANCE:
            if over[worst_over] >= under[worst_under]:
                status[worst_over] = 1
            else:
                status[worst_under] = -1
            continue
        d = np.minimum(np.maximum(d, lo), hi)
        # Bound multipliers: at lo, y_i^2 <= beta_i t^2; at hi, y_i^2 >= beta_i t^2.
        ratio = y * y / (beta * t * t)
        bad = np.where(status == -1, ratio - 1.0, np.where(status == 1, 1.0 - ratio, -np.inf))
        j = int(np.argmax(bad))
        if bad[j] > KKT_TOLERANCE:
            status[j] = 0
            sigma[j] = 1.0 if y[j] >= 0.0 else -1.0
            continue
        if not is_stable(d, h):
            break
        return DirectionSolution(d, float(beta @ d), True, it)
    return DirectionSolution(np.asarray(hi, float).copy(), float(beta @ hi), False, _MAX_ACTIVE_SET)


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
) -> DirectionSolution:
    """Best local minimiser over ``starts`` of sum c_i (D_i - target_d_i)^2 + beta.D with
    phi(D) = b, lo <= D <= hi, D + H > 0 (c >= 0 [kPa^2 per (N m/rad)^2], beta [kPa per N m/rad]).

    Each start is a stable point in the box; the Newton method keeps every iterate stable.
    """
    best: DirectionSolution | None = None
    for start in starts:
        sol = _kkt_newton(c, target_d, beta, w, h, b, lo, hi, start)
        if sol.converged and (best is None or sol.value < best.value * (1.0 - 1e-12) - 1e-15):
            best = sol
    if best is None:
        return DirectionSolution(np.asarray(starts[0], float), math.inf, False, 0)
    return best


def _objective(c, target_d, beta, d) -> float:
    e = d - target_d
    return float(c @ (e * e) + beta @ d)


def _kkt_newton(c, target_d, beta, w, h, b, lo, hi, start) -> DirectionSolution:
    """Damped Newton on the KKT conditions of :func:`least_change` with a box active set."""
    n = len(w)
    d = np.minimum(np.maximum(np.asarray(start, float), lo), hi)
    if not is_stable(d, h):
        return DirectionSolution(d, math.inf, False, 0)
    status = np.zeros(n, dtype=np.int8)
    mu = None
    for it in range(1, _MAX_NEWTON + 1):
        phi, y, inv = compliance_along(d, h, w)
        grad_f = beta + 2.0 * c * (d - target_d)
        y2 = y * y
        free = status == 0
        if mu is None:  # least-squares multiplier from stationarity on the free joints
            den = float(y2[free] @ y2[free])
            mu = float(grad_f[free] @ y2[free]) / den if den > 0 else 0.0
        res_f = grad_f - mu * y2  # dL/dD_i
        res_c = phi - b
        # KKT met? (constraint, free stationarity, bound multipliers with the right sign)
        scale_g = float(np.abs(grad_f).max()) + 1e-300
        ok_c = abs(res_c) <= KKT_TOLERANCE * b
        ok_f = bool(np.all(np.abs(res_f[free]) <= 1e-9 * scale_g))
        if ok_c and ok_f:
            wrong = np.where(status == -1, -res_f, np.where(status == 1, res_f, -np.inf))
            j = int(np.argmax(wrong))
            if wrong[j] > 1e-9 * scale_g:
                status[j] = 0
                continue
            return DirectionSolution(d, _objective(c, target_d, beta, d), True, it)
        idx = np.flatnonzero(free)
        m = idx.size
        # Newton system in (D_free, mu):
        #   [2 diag(c) + 2 mu (y y^T o M^-1)   -y^2] [dD ]   [-res_f]
        #   [-(y^2)^T                             0] [dmu] = [-res_c]
        big = np.zeros((m + 1, m + 1))
        big[:m, :m] = np.diag(2.0 * c[idx]) + 2.0 * mu * np.outer(y[idx], y[idx]) * inv[np.ix_(idx, idx)]
        big[:m, m] = -y2[idx]
        big[m, :m] = -y2[idx]
        rhs = -np.concatenate([res_f[idx], [res_c]])
        try:
            step = np.linalg.solve(big, rhs)
        except np.linalg.LinAlgError:
            step = np.linalg.lstsq(big, rhs, rcond=None)[0]
        dd = np.zeros(n)
        dd[idx] = step[:m]
        dmu = float(step[m])
        # Damping: stay stable and shrink steps that leave the box by more than clamping fixes.
        alpha = 1.0
        norm0 = _kkt_norm(res_f[free], res_c / b * scale_g)
        accepted = False
        for _ in range(30):
            trial = d + alpha * dd
            hit_lo = (trial < lo) & free
            hit_hi = (trial > hi) & free
            trial = np.minimum(np.maximum(trial, lo), hi)
            if is_stable(trial, h):
                phi_t, y_t, _ = compliance_along(trial, h, w)
                mu_t = mu + alpha * dmu
                g_t = beta + 2.0 * c * (trial - target_d)
                r_t = g_t - mu_t * y_t * y_t
                fr = free & ~hit_lo & ~hit_hi
                if (
                    hit_lo.any()
                    or hit_hi.any()
                    or _kkt_norm(r_t[fr], (phi_t - b) / b * scale_g) < norm0
                    or alpha < 1e-3
                ):
                    d, mu = trial, mu_t
                    status[hit_lo] = -1
                    status[hit_hi] = 1
                    accepted = True
                    break
            alpha *= 0.5
        if not accepted:
            return DirectionSolution(d, math.inf, False, it)
    return DirectionSolution(d, math.inf, False, _MAX_NEWTON)


def _kkt_norm(res_f: np.ndarray, res_c: float) -> float:
    return float(math.sqrt(float(res_f @ res_f) + res_c * res_c))


def soften_one(
    j: int, base: np.ndarray, w: np.ndarray, h: np.ndarray, b: float, lo: np.ndarray
) -> np.ndarray | None:
    """``base`` with joint j alone lowered [N m/rad] so that phi = b, by bisection; None if
    even lo_j (or the edge of stability) does not soften enough."""
    top = float(base[j])
    low = float(lo[j])
    d = base.copy()
    d[j] = low
    if is_stable(d, h):
        if compliance_along(d, h, w)[0] < b:
            return None
    for _ in range(60):  # bisection on D_j: phi decreases as D_j grows
        mid = 0.5 * (low + top)
        d[j] = mid
        if not is_stable(d, h) or compliance_along(d, h, w)[0] > b:
            low = mid
        else:
            top = mid
    d[j] = top
    return d

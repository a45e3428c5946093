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
(the preferred point, the stiffest and the least-pressure points, and every subset of joints
softened together from the preferred point; every start is polished) and keeps
the best; the result depends on the input only.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from exoserve.joint_space import compliance_along, compliance_only, is_stable
from exoserve.least_pressure import least_inverse_sum

# Relative tolerance of the KKT checks (bounds, multipliers, the constraint).
KKT_TOLERANCE = 1e-9
_MAX_ACTIVE_SET = 16
_MAX_NEWTON = 60


class DirectionSolution(NamedTuple):
    """A stiffness plan along one direction: D [N m/rad], the objective value, and whether
    every KKT condition was met (``converged``); ``iterations`` counts active-set or Newton steps."""

    d: np.ndarray
    value: float
    converged: bool
    iterations: int


def reach(lo: np.ndarray, hi: np.ndarray, h: np.ndarray, w: np.ndarray) -> tuple[float, float]:
    """(phi at the stiffest plan D = hi, phi at the softest D = lo) [m/N]: the reachable
    compliance along c; +inf where that plan is unstable (phi is then unbounded near it)."""
    return compliance_only(hi, h, w), compliance_only(lo, h, w)


def _solve_small(a: list[list[float]], rhs: list[float]) -> list[float] | None:
    """x with a x = rhs by Gaussian elimination with partial pivoting (a few unknowns, floats:
    several times quicker than numpy.linalg on 1-3 unknowns); None if a is singular."""
    m = len(rhs)
    aug = [row[:] + [r] for row, r in zip(a, rhs, strict=True)]
    for col in range(m):
        piv = max(range(col, m), key=lambda r: abs(aug[r][col]))
        if aug[piv][col] == 0.0:
            return None
        aug[col], aug[piv] = aug[piv], aug[col]
        pivot_row = aug[col]
        inv = 1.0 / pivot_row[col]
        for r in range(col + 1, m):
            f = aug[r][col] * inv
            if f != 0.0:
                row = aug[r]
                for k in range(col, m + 1):
                    row[k] -= f * pivot_row[k]
    x = [0.0] * m
    for r in range(m - 1, -1, -1):
        row = aug[r]
        x[r] = (row[m] - sum(row[k] * x[k] for k in range(r + 1, m))) / row[r]
    return x


def _candidate(free, fixed, d_fixed, sigma, beta, w, h, b):
    """The KKT candidate for a free set (lists of joint indices; floats and lists of floats):
    (y, D, t), or None where t <= 0 or a system is singular."""
    n = len(w)
    v = {i: sigma[i] * math.sqrt(beta[i]) for i in free}
    if fixed:
        a = [[h[i][j] + (d_fixed[i] if i == j else 0.0) for j in fixed] for i in fixed]
        p = _solve_small(a, [w[i] for i in fixed])
        q = _solve_small(a, [sum(h[i][j] * v[j] for j in free) for i in fixed])
        if p is None or q is None:
            return None
        r = [-x for x in q]
        den = sum(w[i] * v[i] for i in free) + sum(w[i] * ri for i, ri in zip(fixed, r, strict=True))
        num = b - sum(w[i] * pi for i, pi in zip(fixed, p, strict=True))
    else:
        p = r = []
        den = sum(w[i] * v[i] for i in free)
        num = b
    if not den != 0.0:
        return None
    t = num / den
    if not t > 0.0:
        return None
    y = [0.0] * n
    for i in free:
        y[i] = t * v[i]
    for i, pi, ri in zip(fixed, p, r, strict=True):
        y[i] = pi + t * ri
    d = list(d_fixed)
    for i in free:
        hy = sum(h[i][j] * y[j] for j in range(n))
        d[i] = (w[i] - hy) / y[i]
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
    bl, wl, hl, lol, hil = (np.asarray(x, float).tolist() for x in (beta, w, h, lo, hi))
    # Start from the active set of the same problem without coupling (H = 0), whose closed form
    # (exoserve.least_pressure, in s = 1/D) is cheap and usually has the final pattern.
    status = [0 if wi != 0.0 else -1 for wi in wl]  # 0 free, -1 at lo, +1 at hi
    w2 = [wi * wi for wi in wl]
    s_lo, s_hi = [1.0 / x for x in hil], [1.0 / x for x in lol]
    b_lo, b_hi = (
        sum(a * x for a, x in zip(w2, s_lo, strict=True)),
        sum(a * x for a, x in zip(w2, s_hi, strict=True)),
    )
    if b_lo <= b <= b_hi:
        s0 = least_inverse_sum(bl, w2, b, s_lo, s_hi)
        for i in range(n):
            if wl[i] != 0.0:
                status[i] = 1 if s0[i] <= s_lo[i] else -1 if s0[i] >= s_hi[i] else 0
    sigma = [1.0 if wi >= 0.0 else -1.0 for wi in wl]
    visited: set[tuple[int, ...]] = set()
    for it in range(1, _MAX_ACTIVE_SET + 1):
        free = [i for i in range(n) if status[i] == 0]
        fixed = [i for i in range(n) if status[i] != 0]
        d_fixed = [hil[i] if status[i] == 1 else lol[i] for i in range(n)]
        key = tuple(status)
        if key in visited:  # the active set came back: stop (the caller's fallback solves it)
            break
        visited.add(key)
        if not free:
            # Every joint at a bound: a KKT point only if phi equals b there.
            d_arr = np.array(d_fixed)
            if not is_stable(d_arr, h):
                break
            phi, y_arr, _ = compliance_along(d_arr, h, w)
            if abs(phi - b) <= KKT_TOLERANCE * b and is_stable(d_arr, h, margin):
                return DirectionSolution(d_arr, float(beta @ d_arr), True, it)
            # At a KKT point the joints held stiffest have the largest y^2/beta, those held
            # softest the smallest: too soft, free the softest-held joint with the largest
            # ratio; too stiff, the stiffest-held one with the smallest.
            ratio = [yi * yi / bi for yi, bi in zip(y_arr.tolist(), bl, strict=True)]
            side = -1 if phi > b else 1
            pool = [i for i in range(n) if status[i] == side and wl[i] != 0.0] or [
                i for i in range(n) if status[i] == side
            ]
            if not pool:
                break
            j = max(pool, key=lambda i: ratio[i]) if side == -1 else min(pool, key=lambda i: ratio[i])
            status[j] = 0
            sigma[j] = 1.0 if y_arr[j] >= 0.0 else -1.0
            continue
        cand = _candidate(free, fixed, d_fixed, sigma, bl, wl, hl, b)
        if cand is None:  # no multiplier for this set (the coupling changed a sign): all free
            status = [0 if wi != 0.0 else -1 for wi in wl]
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
        d = [min(max(di, lo_i), hi_i) for di, lo_i, hi_i in zip(d, lol, hil, strict=True)]
        # Bound multipliers: at lo, y_i^2 <= beta_i t^2; at hi, y_i^2 >= beta_i t^2.
        worst, worst_by = -1, KKT_TOLERANCE
        for i in fixed:
            ratio = y[i] * y[i] / (bl[i] * t * t)
            bad = ratio - 1.0 if status[i] == -1 else 1.0 - ratio
            if bad > worst_by:
                worst, worst_by = i, bad
        if worst >= 0:
            status[worst] = 0
            sigma[worst] = 1.0 if y[worst] >= 0.0 else -1.0
            continue
        d_arr = np.array(d)
        if not is_stable(d_arr, h, margin):
            break
        return DirectionSolution(d_arr, float(beta @ d_arr), True, it)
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
    seen: list[np.ndarray] = []
    for start in starts:
        if any(float(np.abs(start - s0).max()) <= 1e-6 * float(np.abs(s0).max()) for s0 in seen):
            continue  # the same start twice
        seen.append(start)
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
    """A local SQP for :func:`least_change`: Newton steps on the KKT system of the free joints
    (the Lagrangian's Hessian shifted until the KKT matrix has the inertia of a minimum), an
    l1 exact-penalty merit f + nu |phi - b| / b with Armijo backtracking, and a box active set
    (a joint that reaches a bound is held there until its multiplier asks to leave)."""
    n = len(w)
    d = np.minimum(np.maximum(np.asarray(start, float), lo), hi)
    if not is_stable(d, h):
        return DirectionSolution(d, math.inf, False, 0)
    status = np.where(d <= lo, -1, np.where(d >= hi, 1, 0)).astype(np.int8)
    nu = 0.0
    scale_f = float(np.abs(beta).max() + np.abs(2.0 * c * (hi - lo)).max()) + 1e-300

    def merit(z: np.ndarray, penalty: float) -> float:
        return _objective(c, target_d, beta, z) + penalty * abs(compliance_only(z, h, w) - b) / b

    for it in range(1, _MAX_NEWTON + 1):
        phi, y, inv = compliance_along(d, h, w)
        grad_f = beta + 2.0 * c * (d - target_d)
        y2 = y * y
        free = status == 0
        idx = np.flatnonzero(free)
        m = idx.size
        den = float(y2[free] @ y2[free])
        mu = float(grad_f[free] @ y2[free]) / den if den > 0 else 0.0
        res_c = (phi - b) / b
        res_f = grad_f - mu * y2
        if abs(res_c) <= KKT_TOLERANCE and (m == 0 or float(np.abs(res_f[idx]).max()) <= 1e-9 * scale_f):
            # Stationary on this face: release a bound whose multiplier has the wrong sign.
            wrong = np.where(status == -1, -res_f, np.where(status == 1, res_f, -np.inf))
            j = int(np.argmax(wrong))
            if m < n and wrong[j] > 1e-9 * scale_f:
                status[j] = 0
                continue
            return DirectionSolution(d, _objective(c, target_d, beta, d), True, it)
        if m == 0:  # every joint at a bound but the constraint unmet: free the most effective
            status[int(np.argmax(y2 * (hi - lo)))] = 0
            continue
        hess = np.diag(2.0 * c[idx]) + 2.0 * mu * np.outer(y[idx], y[idx]) * inv[np.ix_(idx, idx)]
        a = -y2[idx] / b  # gradient of (phi - b)/b on the free joints
        kkt = np.zeros((m + 1, m + 1))
        kkt[m, :m] = a
        kkt[:m, m] = a
        # Inertia (m, 1) means a minimum on the constraint's tangent space {a.p = 0}: the reduced
        # Hessian Z^T W Z must be positive definite. Start from twice what it lacks (a damped
        # step; the bare deficit leaves it nearly singular and the steps huge).
        shift = 0.0
        if m > 1:
            z = _null_space_of_row(a)
            low = float(np.linalg.eigvalsh(z.T @ hess @ z)[0])
            if low <= 0.0:
                shift = 2.0 * (-low) + 1e-8 * (float(np.abs(hess).max()) + 1e-300)
        for _ in range(60):  # make sure: raise the shift until the inertia is (m, 1)
            kkt[:m, :m] = hess + shift * np.eye(m)
            lam = np.linalg.eigvalsh(kkt)
            if int(np.sum(lam > 0.0)) == m and int(np.sum(lam < 0.0)) == 1:
                break
            shift = max(2.0 * shift, 1e-8 * (float(np.abs(hess).max()) + 1e-300))
        rhs = -np.concatenate([grad_f[idx], [res_c]])
        try:
            sol = np.linalg.solve(kkt, rhs)
        except np.linalg.LinAlgError:
            return DirectionSolution(d, math.inf, False, it)
        step = np.zeros(n)
        step[idx] = sol[:m]
        nu = max(nu, 2.0 * abs(float(sol[m])) + 1e-12 * scale_f)
        # Ratio test: the longest step that stays in the box, and the joint that stops it.
        room = np.where(step < 0.0, (lo - d) / np.where(step < 0.0, step, -1.0), np.inf)
        room = np.where(step > 0.0, (hi - d) / np.where(step > 0.0, step, 1.0), room)
        room = np.where(free, room, np.inf)
        blocking = int(np.argmin(room))
        alpha_max = min(1.0, float(room[blocking]))
        if float(np.abs(step).max()) * max(alpha_max, 1e-300) <= 1e-13 * float(np.abs(d).max()):
            if alpha_max < 1.0:  # pressed against a bound: hold it there
                status[blocking] = -1 if step[blocking] < 0 else 1
                continue
            # no progress possible on this face: stationary up to rounding
            res_f_ok = True
            wrong = np.where(status == -1, -res_f, np.where(status == 1, res_f, -np.inf))
            j = int(np.argmax(wrong))
            if m < n and wrong[j] > 1e-9 * scale_f:
                status[j] = 0
                continue
            if res_f_ok and abs(res_c) <= 1e-7:
                return DirectionSolution(d, _objective(c, target_d, beta, d), True, it)
            return DirectionSolution(d, math.inf, False, it)
        m0 = merit(d, nu)
        slope = float(grad_f[idx] @ sol[:m]) - nu * abs(res_c)
        alpha = alpha_max
        while alpha > 1e-12 * alpha_max:
            trial = d + alpha * step
            if alpha == alpha_max and alpha_max < 1.0:
                trial[blocking] = lo[blocking] if step[blocking] < 0 else hi[blocking]
            trial = np.minimum(np.maximum(trial, lo), hi)
            m_t = merit(trial, nu) if is_stable(trial, h) else math.inf
            if m_t <= m0 + 1e-4 * alpha * min(slope, 0.0) + 1e-14 * abs(m0):
                break
            alpha *= 0.5
        else:
            return DirectionSolution(d, math.inf, False, it)
        if alpha == alpha_max and alpha_max < 1.0:
            status[blocking] = -1 if step[blocking] < 0 else 1
        d = trial
    return DirectionSolution(d, math.inf, False, _MAX_NEWTON)


def _null_space_of_row(a: np.ndarray) -> np.ndarray:
    """(m, m - 1) orthonormal basis of {p : a.p = 0}: the columns of a Householder reflection
    that maps e_1 onto the direction of a, but the first."""
    v = a / float(np.linalg.norm(a))
    v[0] += 1.0 if v[0] >= 0.0 else -1.0
    house = np.eye(a.size) - 2.0 * np.outer(v, v) / float(v @ v)
    return house[:, 1:]


def soften_set(
    joints: tuple[int, ...], base: np.ndarray, w: np.ndarray, h: np.ndarray, b: float, lo: np.ndarray
) -> np.ndarray | None:
    """``base`` with the given joints softened together, D_S = base_S - tau (base_S - lo_S), tau
    in [0, 1] found by bisection so that phi = b [m/N]; None if even tau = 1 (or the edge of
    stability) does not soften enough."""
    sel = list(joints)
    d = base.copy()
    d[sel] = lo[sel]
    if compliance_only(d, h, w) < b:
        return None
    low, top = 1.0, 0.0  # tau: phi grows with tau; a start needs no more than ~1e-6 in tau
    for _ in range(20):
        mid = 0.5 * (low + top)
        d[sel] = base[sel] - mid * (base[sel] - lo[sel])
        if compliance_only(d, h, w) > b:
            low = mid
        else:
            top = mid
    d[sel] = base[sel] - top * (base[sel] - lo[sel])
    return d

r"""One stiffness along one direction with the gravity/load coupling H (docs/model.md §5b, §6).

Variables: the joint stiffnesses :math:`D_i = K_{q,i}` [N m/rad] in their reachable boxes
:math:`[\ell_i, u_i]`; H (n x n) [N m/rad] is fixed by the pose and the torque command. With
:math:`w = J^T c` [m/rad] and :math:`y = (D + H)^{-1} w`, the compliance along c is
:math:`\varphi(D) = w^T y` [m/N] (:mod:`exoserve.stiffness.joint_space`). Both problems below ask for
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

**Least change** (:func:`least_change`, objective ``smooth``): :math:`\min \sum_i c_i (D_i -
d_i)^2 + \beta_\rho^T D` s.t. :math:`\varphi(D) = b`, box, stable. Where the preferred point d is
too soft this is convex (the constraint may be written :math:`\varphi \le b`); where d is too
stiff the feasible side :math:`\varphi \ge b` is not convex and local optima exist (a joint
softened a lot can be cheaper than all softened a little). :func:`least_change` runs a damped
Newton method on the KKT conditions, with box active sets, from every start in a fixed list
(the preferred point, the stiffest and the least-pressure points, and every subset of joints
softened together from the preferred point; every start is polished) and keeps
the best; the result depends on the input only.

**Where the stability margin binds** (docs/model.md §6b), with S = {box, lambda_min(D + H) >=
m}: :func:`softest_with_margin` finds the largest :math:`\varphi` over S (not convex: a
convex function's maximum; a global search over every point where it can lie, see the comment
above it), and :func:`least_pressure_reaching` the least pressure with :math:`\varphi = b` in
S where the cheapest plan in S is stiffer than the target (not convex either: a local barrier
method).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from scipy.linalg.lapack import dpotrf as _potrf
from scipy.linalg.lapack import dpotrs as _potrs

from exoserve import deadline
from exoserve.stiffness.joint_space import compliance_along, compliance_only, is_stable

# Relative tolerance of the KKT checks (bounds, multipliers, the constraint).
KKT_TOLERANCE = 1e-9
MAX_ACTIVE_SET = 16  # most active-set steps of one least-pressure solve
_MAX_NEWTON = 60
# least change's Newton method gives a start up after successive steps that its line search cut
# below a fraction of the longest: 6 below 1e-3 or 10 below 5e-3. Such starts crept (toward the
# edge of stability, or away from phi = b under a large inertia shift) for all their 60 steps,
# up to 40 ms each, and never converged; over 410 starts that converged (600 random smooth
# plans of each of direction, band, band with rest_length) the longest such runs were 2 and 7.
_CRAWLS = ((1e-3, 6), (5e-3, 10))
# ... and gives a start up once its iterate is this close (relative) to an optimum found from
# another start: it would converge there
_BASIN = 1e-4
_EYE_F = {n: np.asfortranarray(np.eye(n)) for n in range(1, 9)}


class DirectionSolution(NamedTuple):
    """A stiffness plan along one direction: D [N m/rad], the objective value, and whether
    every KKT condition was met (``converged``); ``iterations`` counts active-set or Newton steps;
    ``margin_binds``: (least pressure) the optimum without the stability margin was found and
    breaks the margin, so the problem with it is the caller's."""

    d: np.ndarray
    value: float
    converged: bool
    iterations: int
    margin_binds: bool = False


def _floats(x) -> list:
    """An array (or nested sequence) as Python floats; a list is taken as it is."""
    if isinstance(x, list):
        return x
    return x.tolist() if isinstance(x, np.ndarray) else np.asarray(x, float).tolist()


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
    x1 = _solve_small(a, r1)
    x2 = _solve_small(a, r2)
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
    bl, wl, hl, lol, hil = (_floats(x) for x in (beta, w, h, lo, hi))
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
            ratio = y[i] * y[i] / (bl[i] * t * t)
            bad = ratio - 1.0 if status[i] == -1 else 1.0 - ratio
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
    found: list[np.ndarray] = []  # the local optima found so far
    for start in starts:
        if any(float(np.abs(start - s0).max()) <= 1e-6 * float(np.abs(s0).max()) for s0 in seen):
            continue  # the same start twice
        seen.append(start)
        try:
            sol = _kkt_newton(c, target_d, beta, w=w, h=h, b=b, lo=lo, hi=hi, start=start, known=found)
        except deadline.TimedOut:  # stopped: the best local optimum of the starts before, if any
            if best is not None:
                raise deadline.TimedOut(best.d) from None
            raise
        if sol.converged:
            found.append(sol.d)
        if sol.converged and (best is None or sol.value < best.value * (1.0 - 1e-12) - 1e-15):
            best = sol
    if best is None:
        return DirectionSolution(np.asarray(starts[0], float), math.inf, False, 0)
    return best


def _cholesky(m: list[list[float]], diag: list[float] | None = None) -> list[list[float]] | None:
    """Lower Cholesky factor of a small symmetric matrix m (+ diag(``diag``)), lists of floats,
    or None where it is not positive definite."""
    n = len(m)
    chol: list[list[float]] = []
    for j in range(n):
        m_j = m[j]
        row_j = [0.0] * n
        for i in range(j):  # row j below the diagonal, from the rows above
            row_i = chol[i]
            s = m_j[i]
            for k in range(i):
                s -= row_j[k] * row_i[k]
            row_j[i] = s / row_i[i]
        s = m_j[j] if diag is None else m_j[j] + diag[j]
        for k in range(j):
            s -= row_j[k] * row_j[k]
        if not s > 0.0:
            return None
        row_j[j] = math.sqrt(s)
        chol.append(row_j)
    return chol


def _chol_solve(chol: list[list[float]], rhs: list[float]) -> list[float]:
    """x with L L^T x = rhs."""
    n = len(rhs)
    z = [0.0] * n
    for i in range(n):
        row = chol[i]
        s = rhs[i]
        for k in range(i):
            s -= row[k] * z[k]
        z[i] = s / row[i]
    x = [0.0] * n
    for i in range(n - 1, -1, -1):
        s = z[i]
        for k in range(i + 1, n):
            s -= chol[k][i] * x[k]
        x[i] = s / chol[i][i]
    return x


def _chol_inverse(chol: list[list[float]]) -> list[list[float]]:
    """(L L^T)^-1 from L: L^-1 by forward substitution, then L^-T L^-1."""
    n = len(chol)
    linv = [[0.0] * n for _ in range(n)]
    for j in range(n):
        linv[j][j] = 1.0 / chol[j][j]
        for i in range(j + 1, n):
            row = chol[i]
            s = 0.0
            for k in range(j, i):
                s -= row[k] * linv[k][j]
            linv[i][j] = s / row[i]
    inv = [[0.0] * n for _ in range(n)]
    for i in range(n):
        for j in range(i + 1):
            s = 0.0
            for k in range(i, n):
                s += linv[k][i] * linv[k][j]
            inv[i][j] = s
            inv[j][i] = s
    return inv


def _phi_factor(
    d: list[float], h: list[list[float]], w: list[float]
) -> tuple[float, list[list[float]] | None]:
    """(phi = w^T (D + H)^-1 w [m/N], the Cholesky factor L of D + H) on floats, phi as
    |L^-1 w|^2 from the forward substitution done alongside the factorisation (no back
    substitution); (+inf, None) where D + H is not positive definite."""
    n = len(w)
    chol: list[list[float]] = []
    z = [0.0] * n
    phi = 0.0
    for j in range(n):
        h_j = h[j]
        row_j = [0.0] * n
        for i in range(j):
            row_i = chol[i]
            s = h_j[i]
            for k in range(i):
                s -= row_j[k] * row_i[k]
            row_j[i] = s / row_i[i]
        s = h_j[j] + d[j]
        t = w[j]
        for k in range(j):
            s -= row_j[k] * row_j[k]
            t -= row_j[k] * z[k]
        if not s > 0.0:
            return math.inf, None
        pivot = math.sqrt(s)
        row_j[j] = pivot
        z[j] = t / pivot
        phi += z[j] * z[j]
        chol.append(row_j)
    return phi, chol


def _phi_floats(
    d: list[float], h: list[list[float]], w: list[float]
) -> tuple[float, list[list[float]] | None, list[float]]:
    """(phi [m/N], the Cholesky factor of D + H, y = (D + H)^-1 w) on floats; (+inf, None, [])
    where D + H is not positive definite."""
    chol = _cholesky(h, d)
    if chol is None:
        return math.inf, None, []
    y = _chol_solve(chol, w)
    return sum(a * x for a, x in zip(w, y, strict=True)), chol, y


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
    falls back to :func:`least_change`) where it does not settle within its iteration cap.

    Anytime: each iterate lowers the l1 merit (the objective plus the penalised violation of
    phi = b); one stopped at the deadline raises :class:`~exoserve.deadline.TimedOut` with the
    last iterate that keeps the stability ``margin`` [N m/rad] (lambda_min(D + H) >= margin),
    or None before the first such iterate. Start at a plan that meets the target (the
    least-pressure plan) and every iterate stays close to it.
    """
    cl, tl, bl, wl, hl, lol, hil = (_floats(x) for x in (c, target_d, beta, w, h, lo, hi))
    n = len(wl)
    joints = range(n)
    d = [
        lo_i if x < lo_i else hi_i if x > hi_i else x
        for x, lo_i, hi_i in zip(_floats(start), lol, hil, strict=True)
    ]

    def objective(z: list[float]) -> float:
        total = 0.0
        for i in joints:
            e = z[i] - tl[i]
            total += cl[i] * e * e + bl[i] * z[i]
        return total

    def fail(it: int) -> DirectionSolution:
        return DirectionSolution(np.array(d), math.inf, False, it)

    phi, chol, y = _phi_floats(d, hl, wl)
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
    shifted = [hl[i][i] - margin for i in joints]
    h_shift = [[hl[i][j] if i != j else shifted[i] for j in joints] for i in joints]
    for it in range(1, _MAX_NEWTON + 1):
        if margin <= 0.0 or _cholesky(h_shift, d) is not None:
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
        inv = _chol_inverse(chol)
        two_lam = 2.0 * lam
        hess = [[two_lam * y[i] * y[j] * inv[i][j] for j in joints] for i in joints]
        for i in joints:
            hess[i][i] += two_c[i]
        step = [0.0] * n
        held: list[int] = []
        while True:
            rhs_g = [-g[i] - sum(hess[i][j] * step[j] for j in held) for i in free]
            rhs_c = b - phi + sum(y2[j] * step[j] for j in held)
            w_chol = _cholesky([[hess[i][j] for j in free] for i in free])
            if w_chol is None:
                return fail(it)
            x1 = _chol_solve(w_chol, rhs_g)
            a_f = [y2[i] for i in free]
            x2 = _chol_solve(w_chol, a_f)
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
        while True:
            trial = [d[i] + alpha * step[i] for i in joints]
            trial = [
                lo_i if x < lo_i else hi_i if x > hi_i else x
                for x, lo_i, hi_i in zip(trial, lol, hil, strict=True)
            ]
            phi_t, chol_t, y_t = _phi_floats(trial, hl, wl)
            if chol_t is not None:
                m_t = objective(trial) + nu * abs(phi_t - b) / b
                if m_t <= m0 + 1e-4 * alpha * min(slope, 0.0) + 1e-14 * abs(m0):
                    break
            alpha *= 0.5
            if alpha < 1e-12:
                return fail(it)
        # lambda > 0 at the optimum (the constraint is active there): a step that would make
        # it negative is cut short (its Newton estimate far from the optimum)
        lam = max(lam + alpha * d_lam, 0.1 * lam)
        d, chol, phi, y = trial, chol_t, phi_t, y_t
        for j in held:  # a shortened step left a joint short of the bound it was held at
            if d[j] != (hil[j] if status[j] == 1 else lol[j]):
                status[j] = 0
    return fail(_MAX_NEWTON)


def _gauss_solve(a: list[list[float]], rhs: list[float]) -> list[float] | None:
    """x with a x = rhs (a small square matrix, lists of floats) by Gaussian elimination with
    partial pivoting, or None where a pivot is exactly zero (singular, as LAPACK's dgesv)."""
    n = len(rhs)
    m = [row[:] + [r] for row, r in zip(a, rhs, strict=True)]
    for k in range(n):
        p = max(range(k, n), key=lambda i: abs(m[i][k]))
        if m[p][k] == 0.0 or not math.isfinite(m[p][k]):
            return None
        if p != k:
            m[k], m[p] = m[p], m[k]
        row_k = m[k]
        piv = row_k[k]
        for i in range(k + 1, n):
            row_i = m[i]
            f = row_i[k] / piv
            if f != 0.0:
                for j in range(k, n + 1):
                    row_i[j] -= f * row_k[j]
    x = [0.0] * n
    for i in range(n - 1, -1, -1):
        row = m[i]
        s = row[n]
        for j in range(i + 1, n):
            s -= row[j] * x[j]
        x[i] = s / row[i]
    return x


def _null_space_of_row(a: list[float]) -> list[list[float]]:
    """(m, m - 1) orthonormal basis of {p : a.p = 0} (rows of lists): the columns of a
    Householder reflection that maps e_1 onto the direction of a, but the first."""
    norm = math.sqrt(sum(x * x for x in a))
    v = [x / norm for x in a]
    v[0] += 1.0 if v[0] >= 0.0 else -1.0
    vv = sum(x * x for x in v)
    m = len(a)
    return [[(1.0 if i == j else 0.0) - 2.0 * v[i] * v[j] / vv for j in range(1, m)] for i in range(m)]


def _kkt_newton(c, target_d, beta, w, h, b, lo, hi, start, known=()) -> DirectionSolution:
    """A local SQP for :func:`least_change`: Newton steps on the KKT system of the free joints
    (the Lagrangian's Hessian shifted until the KKT matrix has the inertia of a minimum), an
    l1 exact-penalty merit f + nu |phi - b| / b with Armijo backtracking, and a box active set
    (a joint that reaches a bound is held there until its multiplier asks to leave).

    ``known``: local optima found from other starts; a start whose iterate comes within
    (relative, :data:`_BASIN`) of one is given up (unconverged): it would converge there.

    Python floats (n is 4: several times quicker than NumPy on 4-element arrays). The KKT
    matrix [[W + s I, a], [a^T, 0]] (a != 0) has the inertia of a minimum exactly where the
    reduced Hessian Z^T W Z + s I (Z an orthonormal basis of a's null space) is positive
    definite, so the inertia is read from that matrix's Cholesky factorisation."""
    cl, tl, bl, wl, hl, lol, hil = (_floats(x) for x in (c, target_d, beta, w, h, lo, hi))
    n = len(wl)
    joints = range(n)
    d = [
        lo_i if x < lo_i else hi_i if x > hi_i else x
        for x, lo_i, hi_i in zip(_floats(start), lol, hil, strict=True)
    ]
    chol = _cholesky(hl, d)
    if chol is None:
        return DirectionSolution(np.array(d), math.inf, False, 0)
    known_l = [(_floats(k), float(np.abs(k).max())) for k in known]
    status = [-1 if d[i] <= lol[i] else 1 if d[i] >= hil[i] else 0 for i in joints]
    nu = 0.0
    two_c = [2.0 * x for x in cl]
    scale_f = (
        max(map(abs, bl)) + max(abs(tc * (u - v)) for tc, u, v in zip(two_c, hil, lol, strict=True)) + 1e-300
    )
    g_tol = 1e-9 * scale_f

    def objective(z: list[float]) -> float:
        total = 0.0
        for i in joints:
            e = z[i] - tl[i]
            total += cl[i] * e * e + bl[i] * z[i]
        return total

    def clamp(z: list[float]) -> list[float]:
        return [
            lo_i if x < lo_i else hi_i if x > hi_i else x for x, lo_i, hi_i in zip(z, lol, hil, strict=True)
        ]

    def wrong_bound(res_f: list[float]) -> tuple[int, float]:
        """The held joint whose multiplier has the most wrong sign (first of ties), and by how much."""
        j, worst = 0, -math.inf
        for i in joints:
            bad = -res_f[i] if status[i] == -1 else res_f[i] if status[i] == 1 else -math.inf
            if bad > worst:
                j, worst = i, bad
        return j, worst

    crawling = [0] * len(_CRAWLS)  # successive steps cut below each _CRAWLS fraction
    for it in range(1, _MAX_NEWTON + 1):
        try:
            deadline.check()
        except deadline.TimedOut:
            raise deadline.TimedOut(np.array(d)) from None  # every iterate is stable
        for optimum, optimum_max in known_l:
            if max(abs(x - u) for x, u in zip(d, optimum, strict=True)) <= _BASIN * optimum_max:
                return DirectionSolution(np.array(d), math.inf, False, it)  # a known optimum's basin
        y = _chol_solve(chol, wl)
        phi = sum(a * x for a, x in zip(wl, y, strict=True))
        inv = _chol_inverse(chol)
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
                status[j] = 0
                continue
            return DirectionSolution(np.array(d), objective(d), True, it)
        if m == 0:  # every joint at a bound but the constraint unmet: free the most effective
            gain = [y2[i] * (hil[i] - lol[i]) for i in joints]
            status[max(joints, key=lambda i: (gain[i], -i))] = 0
            continue
        two_mu = 2.0 * mu
        hess = [[two_mu * y[i] * y[j] * inv[i][j] for j in idx] for i in idx]
        for k, i in enumerate(idx):
            hess[k][k] += two_c[i]
        a = [-y2[i] / b for i in idx]  # gradient of (phi - b)/b on the free joints
        if not (
            all(math.isfinite(x) for row in hess for x in row) and all(math.isfinite(x) for x in a)
        ) or not any(a):  # overflowed, or the free joints do not move phi: no Newton step here
            return DirectionSolution(np.array(d), math.inf, False, it)
        # Inertia (m, 1) means a minimum on the constraint's tangent space {a.p = 0}: the reduced
        # Hessian Z^T W Z must be positive definite. Start from twice what it lacks (a damped
        # step; the bare deficit leaves it nearly singular and the steps huge).
        h_max = max(abs(x) for row in hess for x in row) + 1e-300
        shift = 0.0
        reduced: list[list[float]] = []
        if m > 1:
            z = _null_space_of_row(a)
            hz = [[sum(hess[r][s] * z[s][q] for s in range(m)) for q in range(m - 1)] for r in range(m)]
            reduced = [
                [sum(z[r][p] * hz[r][q] for r in range(m)) for q in range(m - 1)] for p in range(m - 1)
            ]
            if _cholesky(reduced) is None:
                low = float(np.linalg.eigvalsh(np.array(reduced))[0])
                if low <= 0.0:
                    shift = 2.0 * (-low) + 1e-8 * h_max
        for _ in range(60):  # make sure: raise the shift until the inertia is (m, 1)
            try:
                deadline.check()
            except deadline.TimedOut:
                raise deadline.TimedOut(np.array(d)) from None
            if m == 1 or _cholesky(reduced, [shift] * (m - 1)) is not None:
                break
            shift = max(2.0 * shift, 1e-8 * h_max)
        kkt = [[hess[r][s] + (shift if r == s else 0.0) for s in range(m)] + [a[r]] for r in range(m)]
        kkt.append(a + [0.0])
        sol = _gauss_solve(kkt, [-grad_f[i] for i in idx] + [-res_c])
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
                status[j] = 0
                continue
            if abs(res_c) <= 1e-7:
                return DirectionSolution(np.array(d), objective(d), True, it)
            return DirectionSolution(np.array(d), math.inf, False, it)
        m0 = objective(d) + nu * abs(phi - b) / b
        slope = sum(grad_f[i] * sol[k] for k, i in enumerate(idx)) - nu * abs(res_c)
        accept = m0 + 1e-4 * min(slope, 0.0) + 1e-14 * abs(m0)  # at alpha = 1
        alpha = alpha_max
        while alpha > 1e-12 * alpha_max:
            trial = [d[i] + alpha * step[i] for i in joints]
            if alpha == alpha_max and alpha_max < 1.0:
                trial[blocking] = lol[blocking] if step[blocking] < 0 else hil[blocking]
            trial = clamp(trial)
            phi_t, chol_t = _phi_factor(trial, hl, wl)
            m_t = objective(trial) + nu * abs(phi_t - b) / b if chol_t is not None else math.inf
            if m_t <= m0 + 1e-4 * alpha * min(slope, 0.0) + 1e-14 * abs(m0):
                break
            if alpha == 1.0 and math.isfinite(m_t):
                # A second-order correction (the Maratos effect: near a curved phi = b the l1
                # merit refuses whole Newton steps, which then crept at 1/16 of their length
                # for all 60 iterations): back onto phi = b along its gradient, then judged.
                aa = sum(x * x for x in a)
                soc = trial[:]
                for k, i in enumerate(idx):
                    soc[i] -= ((phi_t - b) / b) * a[k] / aa
                soc = clamp(soc)
                phi_s, chol_s = _phi_factor(soc, hl, wl)
                if chol_s is not None:
                    if objective(soc) + nu * abs(phi_s - b) / b <= accept:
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
    return DirectionSolution(np.array(d), math.inf, False, _MAX_NEWTON)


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


# -- the softest plan with the stability margin -------------------------------------------------
#
# The stable set with the margin, S = {lo <= D <= hi : D + H - m I >= 0}, is convex, but the
# softest plan along c maximises the convex phi over it: not a convex problem (a convex
# function's maximum over a convex set lies at one of its extreme points, and there may be many
# local maxima). The maximum is found among every point where it can lie:
#
# * D = lo, where lo is in S (phi decreases in every D_i);
# * the box's corners in S;
# * the KKT points where lambda_min(D + H) = m is simple, with null vector v: every joint inside
#   its box has y_i^2 = mu v_i^2 (y = (D + H)^-1 w). With u = t v and y_i = sigma_i u_i for the
#   free joints (sigma_i a sign), every row of (D + H - m I) v = 0 and (D + H) y = w is linear in
#   (u, y) once each joint is named free (D_i = m - (H u)_i / u_i) or held at a bound: one small
#   linear system per choice of roles and signs (3^n 2^(n-1) at most, 120 for 4 joints);
# * (4 joints) the points where lambda_min = m is double: there the multiplier is a 2 x 2 matrix
#   and the linear trick no longer applies, but such points form curves. With the pivot block
#   {i, j} of P = D + H - m I positive definite, its Schur complement vanishes: its off-diagonal
#   entry gives D_j as a Moebius function of D_i, its diagonal the other two D's in closed form.
#   phi is maximised along each curve (a scan, then a zoom), its ends on the box included.
#
# Checked against a brute-force search (a dense scan of the stable set's lower boundary, then
# SciPy SLSQP) in tests/test_full_model.py.

_CORANK2_SCAN = 96  # points per parametrised curve
_ZOOM_POINTS = 17  # points per zoom step of a curve's maximum
_ZOOM_STEPS = 6  # each step narrows the bracket eightfold (6: phi to 15 digits, as 10 did)


def _rank1_patterns(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Every choice of joint roles (-1 at lo, 0 free, +1 at hi; at least one free) and signs of
    the free joints (the first free one +1): (roles (C, n) int8, signs (C, n))."""
    cached = _PATTERNS.get(n)
    if cached is not None:
        return cached
    roles, signs = [], []
    for combo in np.ndindex(*(3,) * n):
        role = np.array(combo, np.int8) - 1
        free = np.flatnonzero(role == 0)
        if free.size == 0:
            continue
        for flips in np.ndindex(*(2,) * (free.size - 1)):
            sign = np.zeros(n)
            sign[free] = np.concatenate([[1.0], 1.0 - 2.0 * np.array(flips, float)])
            roles.append(role)
            signs.append(sign)
    out = (np.array(roles, np.int8), np.array(signs))
    _PATTERNS[n] = out
    return out


_PATTERNS: dict[int, tuple[np.ndarray, np.ndarray]] = {}


def _rank1_candidates(w: np.ndarray, h: np.ndarray, lo: np.ndarray, hi: np.ndarray, margin: float):
    """(C, n) D of the KKT points with a simple lambda_min(D + H) = margin, one per choice of
    roles and signs whose linear system is regular and whose D lies in the box (unchecked for
    stability: the caller tests every candidate)."""
    n = w.size
    roles, sign = _rank1_patterns(n)
    pinned = hi - lo <= 1e-12 * np.maximum(np.abs(hi), 1.0)
    keep = ~np.any((roles == 0) & pinned, axis=1)
    roles, sign = roles[keep], sign[keep]
    count = roles.shape[0]
    free = (roles == 0)[:, :, None]
    held = np.where(roles == 1, hi, lo)  # (C, n): the stiffness of the joints at a bound
    eye = np.eye(n)
    sys_ = np.zeros((count, 2 * n, 2 * n))
    # rows 0..n-1, unknowns (u, y): held joint i: (D_i - m) u_i + (H u)_i = 0;
    # free joint i: y_i - sigma_i u_i = 0
    sys_[:, :n, :n] = np.where(free, -sign[:, :, None] * eye, h + (held - margin)[:, :, None] * eye)
    sys_[:, :n, n:] = np.where(free, eye, 0.0)
    # rows n..2n-1: held i: D_i y_i + (H y)_i = w_i; free i: sigma_i (m u_i - (H u)_i) + (H y)_i = w_i
    sys_[:, n:, :n] = np.where(free, sign[:, :, None] * (margin * eye - h), 0.0)
    sys_[:, n:, n:] = h + np.where(free, 0.0, held[:, :, None] * eye)
    rhs = np.concatenate([np.zeros(n), w])
    try:
        x = np.linalg.solve(sys_, np.broadcast_to(rhs, (count, 2 * n))[:, :, None])[:, :, 0]
    except np.linalg.LinAlgError:  # one of them is singular: each alone, the singular ones left out
        x = np.full((count, 2 * n), np.nan)
        for i in range(count):
            try:
                x[i] = np.linalg.solve(sys_[i], rhs)
            except np.linalg.LinAlgError:
                pass
    u = x[:, :n]
    with np.errstate(divide="ignore", invalid="ignore"):
        d = np.where(free[:, :, 0], margin - (u @ h.T) / u, held)
    ok = np.all(np.isfinite(d), axis=1)
    ok &= np.all(d >= lo * (1.0 - KKT_TOLERANCE), axis=1) & np.all(d <= hi * (1.0 + KKT_TOLERANCE), axis=1)
    return np.minimum(np.maximum(d[ok], lo), hi)


def _corank2_curve(x: np.ndarray, pivot: np.ndarray, h: np.ndarray, margin: float) -> np.ndarray:
    """(N, 4) D where D + H - margin I has rank 2, at D_i = x (N,) for the pivots (N, 4) rows
    (i, j, k, m): the block {i, j} positive definite, the Schur complement on {k, m} zero; NaN
    rows where the block is not positive definite."""
    i, j, k, q = pivot.T
    a = x - margin + h[i, i]
    c = h[i, j]
    num = a * h[k, j] * h[j, q] - c * (h[k, i] * h[j, q] + h[k, j] * h[i, q]) + h[k, q] * c * c
    den = h[k, q] * a - h[k, i] * h[i, q]
    rows = np.arange(x.size)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        e = num / den  # the Schur complement's off-diagonal entry vanishes
        det = a * e - c * c
        inv_ii, inv_ij, inv_jj = e / det, -c / det, a / det
        d = np.empty((x.size, 4))
        d[rows, i] = x
        d[rows, j] = e + margin - h[j, j]
        for p in (k, q):  # the Schur complement's diagonal vanishes
            hp_i, hp_j = h[p, i], h[p, j]
            quad = inv_ii * hp_i * hp_i + 2.0 * inv_ij * hp_i * hp_j + inv_jj * hp_j * hp_j
            d[rows, p] = margin - h[p, p] + quad
    d[~((a > 0.0) & (e > 0.0) & (det > 0.0))] = np.nan
    return d


def _compliances_in_box(d: np.ndarray, h: np.ndarray, w: np.ndarray, lo, hi) -> np.ndarray:
    """phi [m/N] at each row of d (N, n), -inf where a row is NaN or outside the box."""
    out = np.full(d.shape[0], -math.inf)
    ok = np.all(d >= lo * (1.0 - KKT_TOLERANCE), axis=1) & np.all(d <= hi * (1.0 + KKT_TOLERANCE), axis=1)
    if ok.any():
        m = h + d[ok][:, :, None] * np.eye(w.size)
        y = np.linalg.solve(m, np.broadcast_to(w, (int(ok.sum()), w.size))[:, :, None])[:, :, 0]
        out[ok] = y @ w
    return out


def _corank2_candidates(w: np.ndarray, h: np.ndarray, lo: np.ndarray, hi: np.ndarray, margin: float):
    """(K, 4) D of the local maxima of phi along the curves where lambda_min(D + H) = margin is
    double (every pivot block, each curve parametrised by either joint of its block), in the
    box; each found by a scan of the curve, then refined by zooming in on it."""
    pivots = _PIVOTS
    scan = np.linspace(0.0, 1.0, _CORANK2_SCAN)
    grids = lo[pivots[:, 0], None] + (hi - lo)[pivots[:, 0], None] * scan  # (12, S): D_i
    rows = np.repeat(pivots, _CORANK2_SCAN, axis=0)
    d = _corank2_curve(grids.ravel(), rows, h, margin)
    f = _compliances_in_box(d, h, w, lo, hi).reshape(len(pivots), _CORANK2_SCAN)
    deadline.check()  # (no candidate is known to keep the margin yet) the scan: ~1,000 solves
    left = np.concatenate([np.full((len(pivots), 1), -math.inf), f[:, :-1]], axis=1)
    right = np.concatenate([f[:, 1:], np.full((len(pivots), 1), -math.inf)], axis=1)
    curve, at = np.nonzero(np.isfinite(f) & (f >= left) & (f >= right))  # the scan's local maxima
    if curve.size == 0:
        return np.empty((0, 4))
    low = grids[curve, np.maximum(at - 1, 0)]
    top = grids[curve, np.minimum(at + 1, _CORANK2_SCAN - 1)]
    piv = np.repeat(pivots[curve], _ZOOM_POINTS, axis=0)
    steps = np.linspace(0.0, 1.0, _ZOOM_POINTS)
    idx = np.arange(curve.size)
    for _ in range(_ZOOM_STEPS):
        x = low[:, None] + (top - low)[:, None] * steps  # (B, P)
        vals = _compliances_in_box(_corank2_curve(x.ravel(), piv, h, margin), h, w, lo, hi)
        best = x[idx, np.argmax(vals.reshape(curve.size, _ZOOM_POINTS), axis=1)]
        width = (top - low) / (_ZOOM_POINTS - 1)
        low, top = np.maximum(best - width, low), np.minimum(best + width, top)
        deadline.check()  # each zoom step: B x 17 solves
    out = _corank2_curve(0.5 * (low + top), pivots[curve], h, margin)
    return out[np.isfinite(_compliances_in_box(out, h, w, lo, hi))]


# (i, j, k, m): the pivot block {i, j} of the 4 joints (either order), the rest {k, m}
_PIVOTS = np.array(
    [(i, j, *(p for p in range(4) if p not in (i, j))) for i in range(4) for j in range(4) if i != j]
)


_SOFTEST: list = [None, None]  # the last call's key and answer (a plan asks twice at most)


def softest_with_margin(
    w: np.ndarray, h: np.ndarray, lo: np.ndarray, hi: np.ndarray, margin: float
) -> DirectionSolution:
    """The softest plan along c that keeps the stability margin (:func:`_softest_with_margin`);
    the last answer is kept, so a plan that needs it twice (smooth's check whether the target
    is reachable with the margin, then its least-pressure fallback) searches once."""
    key = (w.tobytes(), h.tobytes(), lo.tobytes(), hi.tobytes(), float(margin))
    if _SOFTEST[0] == key:
        sol = _SOFTEST[1]
        return sol._replace(d=sol.d.copy())
    sol = _softest_with_margin(w, h, lo, hi, margin)
    _SOFTEST[0], _SOFTEST[1] = key, sol._replace(d=sol.d.copy())
    return sol


def _softest_with_margin(
    w: np.ndarray, h: np.ndarray, lo: np.ndarray, hi: np.ndarray, margin: float
) -> DirectionSolution:
    """The softest plan along c that keeps the stability margin: D [N m/rad] maximising
    phi(D) = w^T (D + H)^-1 w over lo <= D <= hi with lambda_min(D + H) >= ``margin``
    [N m/rad], and phi there (``value``, m/N). The stiffest plan hi must keep the margin.

    A global search among every point where the maximum can lie (see the comment above):
    lo, the box's corners, the KKT points of a simple and (4 joints) of a double smallest
    eigenvalue. ``iterations``: the candidates examined. The answer is strictly inside the
    stable set: lambda_min(D + H) >= margin holds as computed."""
    if is_stable(lo, h, margin):
        return DirectionSolution(lo.copy(), compliance_only(lo, h, w), True, 1)
    n = w.size
    corners = np.array(np.meshgrid(*([[0.0, 1.0]] * n), indexing="ij")).reshape(n, -1).T
    cands = [lo + corners * (hi - lo), _rank1_candidates(w, h, lo, hi, margin)]
    if n == 4:
        cands.append(_corank2_candidates(w, h, lo, hi, margin))
    d = np.concatenate(cands)
    deadline.check()  # (no candidate is known to keep the margin yet)
    # stable with the margin to rounding (a candidate on the boundary may miss it by 1e-15)
    slack = 1e-9 * max(margin, 1.0)
    m = h + (d - (margin - slack))[:, :, None] * np.eye(n)
    stable = np.linalg.eigvalsh(m)[:, 0] > 0.0
    phi = _compliances_in_box(d[stable], h, w, lo, hi)
    best = d[stable][int(np.argmax(phi))] if phi.size else hi.copy()
    # onto the stable side: toward the stiffest plan, as little as it takes
    for theta in (0.0, 1e-12, 1e-10, 1e-8, 1e-6, 1e-4, 1e-2, 1.0):
        inner = best + theta * (hi - best)
        if is_stable(inner, h, margin):
            return DirectionSolution(inner, compliance_only(inner, h, w), True, d.shape[0])
    return DirectionSolution(hi.copy(), compliance_only(hi, h, w), True, d.shape[0])


def _toward(d_from: np.ndarray, d_to: np.ndarray, h: np.ndarray, w: np.ndarray, b: float) -> np.ndarray:
    """The point of the segment from d_from (phi >= b [m/N]) to d_to (phi < b) where phi = b, on
    the d_from side (bisection: phi is convex along the segment, so it crosses b once)."""
    t_in, t_out = 0.0, 1.0
    for _ in range(60):
        mid = 0.5 * (t_in + t_out)
        if compliance_only(d_from + mid * (d_to - d_from), h, w) >= b:
            t_in = mid
        else:
            t_out = mid
    return d_from + t_in * (d_to - d_from)


def least_pressure_reaching(
    beta: np.ndarray,
    w: np.ndarray,
    h: np.ndarray,
    b: float,
    lo: np.ndarray,
    hi: np.ndarray,
    margin: float,
    soft: np.ndarray,
    cheap: np.ndarray,
) -> DirectionSolution:
    """Least beta.D [kPa + const] with phi(D) = b [m/N], lo <= D <= hi, lambda_min(D + H) >=
    ``margin``, where the margin binds: ``cheap``, the least-pressure plan with the margin, is
    stiffer than the target (phi(cheap) < b) and ``soft``, a plan with the margin, softer
    (phi(soft) > b).

    Not convex: phi >= b is the outside of a convex set. The optimum lies on both the margin
    and phi = b. A log-barrier method, every iterate strictly inside (phi > b, the margin, the
    box), each centring a Newton method whose Hessian (the constraint's part is not positive
    semi-definite) is shifted until positive definite, started on the segment from ``soft`` to
    ``cheap`` just softer than the target; the answer is a local optimum, moved along the
    segment to ``cheap`` onto phi = b (which only lowers the pressure). Where no strictly
    feasible start is found, that segment's point at phi = b is returned (``converged``
    False). ``iterations``: Newton steps."""
    n = w.size
    free = hi - lo > 1e-12 * np.maximum(np.abs(hi), 1.0)
    phi_soft = compliance_only(soft, h, w)
    room = 1e-6 * (hi - lo)
    start = _toward(soft, cheap, h, w, min(b * 1.01, 0.5 * (b + phi_soft)))
    start = np.where(free, np.minimum(np.maximum(start, lo + room), hi - room), lo)
    scale = float(beta @ hi)
    g_obj = beta / scale
    eye = np.eye(n)

    def barrier_value(d: np.ndarray) -> float:
        """The barrier's value at d; +inf outside its domain (the box, the margin, phi > b)."""
        below, above = d[free] - lo[free], hi[free] - d[free]
        if not (np.all(below > 0.0) and np.all(above > 0.0)):
            return math.inf
        chol, info = _potrf(h + np.diag(d - margin), lower=1, clean=0)
        if info != 0:
            return math.inf
        r = compliance_only(d, h, w) / b - 1.0
        if not r > 0.0:
            return math.inf
        return (
            -math.log(r)
            - 2.0 * float(np.sum(np.log(np.diag(chol))))
            - float(np.sum(np.log(below)) + np.sum(np.log(above)))
        )

    def barrier_terms(d: np.ndarray):
        """The barrier's gradient and Hessian at d (inside its domain)."""
        below, above = d[free] - lo[free], hi[free] - d[free]
        _, y, inv = compliance_along(d, h, w)
        r = float(w @ y) / b - 1.0  # phi / b - 1 > 0
        chol, _ = _potrf(h + np.diag(d - margin), lower=1, clean=0)
        n_inv = _potrs(chol, _EYE_F[n], lower=1)[0]  # (D + H - m I)^-1
        y2 = y * y
        grad = y2 / (b * r) - np.diag(n_inv)
        grad[free] += 1.0 / above - 1.0 / below
        # -log(phi/b - 1): Hessian -phi''/(b r) + phi' phi'^T / (b r)^2, phi'' = 2 (y y^T o inv)
        hess = np.outer(y2, y2) / (b * r) ** 2 - 2.0 * np.outer(y, y) * inv / (b * r) + n_inv * n_inv
        hess[free, free] += 1.0 / below**2 + 1.0 / above**2
        return grad, hess

    value0 = barrier_value(start)
    if value0 == math.inf:
        seg = _toward(soft, cheap, h, w, b)
        return DirectionSolution(seg, float(beta @ seg), False, 0)
    d = start
    n_terms = 2 + n + 2 * int(free.sum())
    t = max(1.0, n_terms / max(float(g_obj @ d), 1e-12))
    steps = 0
    converged = False
    for _ in range(40):
        current = t * float(g_obj @ d) + barrier_value(d)
        for _ in range(_MAX_NEWTON):
            deadline.check(d)  # strictly inside: phi > b and the margin kept
            b_grad, hess = barrier_terms(d)
            grad = t * g_obj + b_grad
            grad[~free] = 0.0
            hess[~free, :] = 0.0
            hess[:, ~free] = 0.0
            hess[~free, ~free] = 1.0
            shift = 0.0
            while True:  # positive definite: shifted as little as it takes
                chol, info = _potrf(hess + shift * eye, lower=1, clean=0)
                if info == 0:
                    break
                shift = max(4.0 * shift, 1e-10 * float(np.abs(hess).max()))
            step = -_potrs(chol, grad, lower=1)[0]
            decrement = -float(grad @ step)
            steps += 1
            if decrement <= 1e-14 * max(1.0, abs(current)):
                break
            # from 99 % of the room left in the box (not halving back into it)
            room = np.where(step < 0.0, (lo - d) / np.where(step < 0.0, step, -1.0), np.inf)
            room = np.where(step > 0.0, (hi - d) / np.where(step > 0.0, step, 1.0), room)
            alpha = min(1.0, 0.99 * float(np.min(np.where(free, room, np.inf))))
            while alpha > 1e-14:
                trial = d + alpha * step
                v_trial = t * float(g_obj @ trial) + barrier_value(trial)
                if v_trial <= current - 0.25 * alpha * decrement:
                    break
                alpha *= 0.5
            else:
                break
            moved = alpha * float(np.abs(step).max())
            d, current = trial, v_trial
            if moved <= 1e-13 * float(np.abs(d).max()):
                break  # no progress in double precision: centred as far as it goes
        if n_terms / t <= 1e-10 * max(1.0, float(g_obj @ d)):
            converged = True
            break
        t *= 50.0
    d = _toward(d, cheap, h, w, b)
    return DirectionSolution(d, float(beta @ d), converged, steps)

r"""A log-barrier interior-point method for the full model's small convex planning problems.

Solves, for joint stiffnesses D (n of them, a few) [N m/rad],

.. math::

    \min_D f(D) \quad\text{s.t.}\quad g_j(D) \le 0,\quad D + H - m I \succeq 0,\quad
    \ell \le D \le u,

with f convex (linear: total pressure; or a separable quadratic) and each :math:`g_j` convex
and smooth on the stable set (e.g. :math:`k\,w^T (D+H)^{-1} w - 1`: a stiffness lower bound
along a direction). The stability margin m enters as the barrier :math:`-\log\det(D + H - mI)`,
so every iterate is strictly stable and the margin is met exactly where it binds. Newton's
method minimises :math:`t f - \sum_j \log(-g_j) - \log\det(\cdot) - \sum_i \log(D_i - \ell_i)
- \sum_i \log(u_i - D_i)` for increasing t; the duality gap after each centring is at most
(number of barrier terms)/t, so the answer is optimal to a stated relative tolerance
(Boyd & Vandenberghe, *Convex Optimization*, §11.3). Joints whose box is a single point (an
infeasible joint pinned at its closest pressures) are held fixed.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import NamedTuple

import numpy as np
from scipy.linalg.lapack import dpotrf as _potrf
from scipy.linalg.lapack import dpotrs as _potrs

from exoserve import deadline
from exoserve.planning import kkt_polish
from exoserve.planning.small_linalg import (
    box_room,
    chol_inverse,
    chol_inverse4,
    chol_solve,
    chol_solve4,
    cholesky,
    cholesky4,
    floats,
    gauss_solve,
    gauss_solve4,
    phi_factor,
    shifted,
)

# (value, gradient, Hessian) of a smooth function of D.
Smooth = Callable[[np.ndarray], tuple[float, np.ndarray, np.ndarray]]


class Batched:
    """Several constraints evaluated together: ``count`` of them; a call at D gives their
    values (m,), gradients (m, n) and Hessians (m, n, n) (e.g. stiffness lower bounds along
    several directions from one inverse of D + H, where one call each factored it m times)."""

    count: int

    def __call__(self, d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        raise NotImplementedError


_MAX_NEWTON = 60
_MAX_OUTER = 40
# solve_bounds with a linear objective: from a gap bound this small (relative to the
# objective) on, each centring is followed by the active-set Newton finish
# (:mod:`exoserve.planning.kkt_polish`); where that fails, the barrier goes on as before
_FINISH_GAP = 1e-2
_FINISH_TRIES = 2  # ... at most this many times (as in stability_margin)
# ... and its first t, times n_terms / |objective| at the start (a gap bound of a tenth of the
# objective): the first centring from t x 1 went out toward the analytic centre and back. The
# problem is convex, so this changes the work, not the answer (546 plans that reached it,
# of 45,000 random band and direction plans: the same plans to 2.3e-8 N m/rad, 63 % of the
# Newton steps with the finish). Not for smooth's quadratic objective (least_change's solves)
_T0 = 10.0
# solve_bounds with smooth's quadratic objective (min_stiffness from a previous plan; no finish
# there): each centring from a predictor along the central path (the tangent x_s = t^2 H^-1 g
# in s = 1/t, H the Hessian of t f + barrier at the centre, g the objective's gradient), not
# from the last centre. The problem is convex: the same optima, in fewer steps (issue 28:
# smooth min_stiffness plans from 0 kPa, the 15 with the most Newton steps of 3,000 bench
# bodies, 1,074 -> 760 steps; the same pressures to 1e-3 kPa in 5,100 smooth bench plans).
# t still grows a hundredfold (thirtyfold took 775 steps, 300-fold 925, 1000-fold 1,507)
_PREDICT = True  # (False: each centring starts at the last centre)


class BarrierSolution(NamedTuple):
    """D [N m/rad], whether the gap tolerance was reached, Newton steps taken, final gap bound."""

    d: np.ndarray
    converged: bool
    iterations: int
    gap: float


_EYE = {n: np.asfortranarray(np.eye(n)) for n in range(1, 9)}


def _margin_factor(d: np.ndarray, h: np.ndarray, margin: float) -> np.ndarray | None:
    """Lower Cholesky factor of D + H - margin I, or None outside the stable-with-margin set
    (LAPACK's dpotrf: a few microseconds at 4 joints, where numpy.linalg's wrapper costs tens)."""
    m = h.copy()
    m.flat[:: m.shape[0] + 1] += d - margin
    chol, info = _potrf(m, lower=1, clean=1)
    return chol if info == 0 else None


def solve(
    objective: Smooth,
    constraints: Sequence[Smooth] | Batched,
    lo: np.ndarray,
    hi: np.ndarray,
    h: np.ndarray,
    margin: float,
    start: np.ndarray,
    tolerance: float = 1e-11,
) -> BarrierSolution:
    """Minimise ``objective`` under ``constraints`` (each g(D) <= 0), the stability margin
    [N m/rad] and the box; ``start`` must be strictly feasible for the constraints and strictly
    stable with the margin (a point inside the box is found from it). ``tolerance`` bounds the
    duality gap relative to max(1, |f|)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    free = hi - lo > 1e-12 * np.maximum(np.abs(hi), 1.0)
    d = np.where(free, np.minimum(np.maximum(start, lo), hi), lo).astype(float)
    # Strictly inside the box: pull the start a little toward the box's centre.
    centre = 0.5 * (lo + hi)
    d = np.where(free, d + 1e-3 * (centre - d), d)
    n_cons = constraints.count if isinstance(constraints, Batched) else len(constraints)
    n_terms = n_cons + 2 * int(free.sum()) + d.size

    def terms(x: np.ndarray) -> tuple[float, np.ndarray, np.ndarray] | None:
        """The barrier part's value, gradient, Hessian at x; None outside the domain."""
        below, above = x[free] - lo[free], hi[free] - x[free]
        if np.any(below <= 0.0) or np.any(above <= 0.0):  # (the cheap test first)
            return None
        chol = _margin_factor(x, h, margin)
        if chol is None:
            return None
        n_inv = _potrs(chol, _EYE[x.size], lower=1)[0]  # (D + H - m I)^-1 from the factor
        n_inv = 0.5 * (n_inv + n_inv.T)  # (symmetric to the last bit)
        value = -2.0 * float(np.sum(np.log(np.diag(chol))))
        grad = -np.diag(n_inv).copy()
        hess = n_inv * n_inv
        value -= float(np.sum(np.log(below)) + np.sum(np.log(above)))
        g_box = np.zeros_like(x)
        g_box[free] = -1.0 / below + 1.0 / above
        grad += g_box
        hess[free, free] += 1.0 / below**2 + 1.0 / above**2
        if isinstance(constraints, Batched):
            vals, grs, hes = constraints(x)
            if not np.all(vals < 0.0):
                return None
            inv_neg = -1.0 / vals
            value -= float(np.sum(np.log(-vals)))
            grad += inv_neg @ grs
            hess += np.tensordot(inv_neg, hes, axes=1) + (grs.T * (inv_neg * inv_neg)) @ grs
            return value, grad, hess
        for g in constraints:
            val, gr, he = g(x)
            if not val < 0.0:
                return None
            value -= math.log(-val)
            grad += gr / (-val)
            hess += he / (-val) + np.outer(gr, gr) / (val * val)
        return value, grad, hess

    current = terms(d)
    if current is None:
        return BarrierSolution(d, False, 0, math.inf)
    f0 = objective(d)[0]
    t = max(1.0, n_terms / max(abs(f0), 1e-12))
    steps = 0
    gap = n_terms / t
    for _ in range(_MAX_OUTER):
        for _ in range(_MAX_NEWTON):  # centring: Newton on t f + barrier
            deadline.check(d)  # strictly feasible and stable with the margin
            f, fg, fh = objective(d)
            b = current  # the barrier terms at d (kept from the line search that reached d)
            value = t * f + b[0]
            grad = t * fg + b[1]
            hess = t * fh + b[2]
            grad[~free] = 0.0
            hess[~free, :] = 0.0
            hess[:, ~free] = 0.0
            hess[~free, ~free] = 1.0
            try:
                step = -np.linalg.solve(hess, grad)
            except np.linalg.LinAlgError:
                return BarrierSolution(d, False, steps, gap)
            decrement = -float(grad @ step)
            steps += 1
            if decrement <= 1e-14 * max(1.0, abs(value)):
                break
            # the longest step that stays inside the box (99 % of it): the line search starts
            # there rather than halving its way back in (up to 40 evaluations a step)
            room = np.where(step < 0.0, (lo - d) / np.where(step < 0.0, step, -1.0), np.inf)
            room = np.where(step > 0.0, (hi - d) / np.where(step > 0.0, step, 1.0), room)
            alpha = min(1.0, 0.99 * float(np.min(np.where(free, room, np.inf))))
            if alpha * float(np.abs(step).max()) <= 1e-13 * float(np.abs(d).max()):
                break  # no progress in double precision: centred as far as it goes
            while alpha > 1e-14:
                deadline.check(d)  # each trial evaluates every constraint: up to ~50 of them
                trial = d + alpha * step
                bt = terms(trial)
                if bt is not None and t * objective(trial)[0] + bt[0] <= value - 0.25 * alpha * decrement:
                    break
                alpha *= 0.5
            else:
                break  # no progress in double precision: centred as far as it goes
            moved = alpha * float(np.abs(step).max())
            assert bt is not None  # (the line search stops only at a point in the domain)
            d, current = trial, bt
            if moved <= 1e-13 * float(np.abs(d).max()):
                break  # (as above)
        gap = n_terms / t
        if gap <= tolerance * max(1.0, abs(objective(d)[0])):
            return BarrierSolution(d, True, steps, gap)
        t *= 100.0
    return BarrierSolution(d, False, steps, gap)


def solve_along(
    beta: np.ndarray,
    w: np.ndarray,
    h: np.ndarray,
    b: float,
    lo: np.ndarray,
    hi: np.ndarray,
    margin: float,
    start: np.ndarray,
    tolerance: float = 1e-11,
) -> BarrierSolution:
    """:func:`solve` for least pressure along one direction: min beta.D [kPa + const] with
    phi(D) = w^T (D + H)^-1 w <= b [m/N], the stability margin [N m/rad] and the box
    lo <= D <= hi [N m/rad] (the objective :func:`~exoserve.planning.problem.total_pressure`
    scaled by beta.hi, the constraint :func:`~exoserve.planning.problem.at_least`):
    :func:`solve_bounds` with one bound, started deeper inside than ``start`` [N m/rad] (a
    strictly feasible plan, e.g. the stiffest): at the first of the points ``_INNER`` of the
    way to lo that is strictly feasible too."""
    bl, hil = floats(beta), floats(hi)
    scale = sum(x * y for x, y in zip(bl, hil, strict=True))
    start = _inner_start(start, w, h, b=b, lo=lo, margin=margin)
    return solve_bounds(
        [x / scale for x in bl],
        None,
        [w],
        [b],
        lo=lo,
        hi=hi,
        h=h,
        margin=margin,
        start=start,
        tolerance=tolerance,
    )


# solve_along's start: these fractions of the way from the caller's start (the stiffest plan)
# to the softest, tried in turn; the first strictly inside phi < b and the margin is taken. From
# the stiffest plan (1e-3 of the box from its corner) the first centring spent ~10 of its ~18
# Newton steps leaving the corner's box barriers. The problem is convex: the start changes the
# work, not the answer (969 solves of the margin-binding plans: the same plans, Newton steps
# 31,619 -> 21,636)
_INNER = (0.9, 0.75, 0.5, 0.25, 0.1, 0.03, 0.01)


def _inner_start(start: np.ndarray, w, h, *, b: float, lo, margin: float) -> np.ndarray:
    """The first of start + f (lo - start) [N m/rad], f in ``_INNER``, strictly inside phi(D) <
    b [m/N] and lambda_min(D + H) > ``margin`` [N m/rad]; ``start`` itself where none is."""
    sl, lol, hl, wl = floats(start), floats(lo), floats(h), floats(w)
    h_margin = shifted(hl, margin)
    for f in _INNER:
        d = [x + f * (v - x) for x, v in zip(sl, lol, strict=True)]
        if cholesky(h_margin, d) is not None and phi_factor(d, hl, wl)[0] < b:
            return np.array(d)
    return start


# solve_bounds's centring, compiled (exoserve/planning/_bounds_barrier.c, built by the install):
# the same operations in the same order as its Python centring (tests/test_bounds_native.py
# compares the answers to the bit), several times quicker a Newton step (issue 28: the
# least-pressure barrier was about a third of the slowest smooth plans' CPU once least change
# and the reaching barrier were compiled). False, a tree that was not built, more than 4 joints
# or more than 8 bounds: the Python centring (the reference).
try:
    from exoserve.planning import _bounds_barrier as _native
except ImportError:  # a source tree that was not installed (e.g. a bench's --checkout)
    _native = None  # type: ignore[assignment]
_NATIVE = True

# solve_bounds's size with its kernels written out (_terms4, _derivs4, gauss_solve4, the
# objective and the Newton decrement); the loops at other sizes (0 in a test: the loops at 4 too)
_WRITTEN_OUT = 4
_HUGE = 8e307  # (_derivs4: 2 y is exact below this)


class _Bounds(NamedTuple):
    """solve_bounds's barrier, as floats: the free joints, the box lo, hi [N m/rad], H - m I
    and H [N m/rad], the bounds' w_j [m/rad] and b_j [m/N]."""

    free_j: list[int]
    lo: list[float]
    hi: list[float]
    h_margin: list[list[float]]
    h: list[list[float]]
    ws: list[list[float]]
    bs: list[float]


# what _terms found at a point, kept for _derivs: the factors of D + H - m I and D + H, and
# each bound's (phi_j / b_j - 1, (D + H)^-1 w_j, b_j)
_Found = tuple[list[list[float]], list[list[float]], list[tuple[float, list[float], float]]]


def _terms(x: list[float], pb: _Bounds) -> tuple[float, _Found] | None:
    """The barrier part's value at x [N m/rad] (box, margin, bounds) and what its gradient and
    Hessian are built from (:func:`_derivs`); None outside the domain. Loops at any n;
    :func:`_terms4` at 4 joints."""
    value = 0.0
    lol, hil = pb.lo, pb.hi
    for i in pb.free_j:
        below, above = x[i] - lol[i], hil[i] - x[i]
        if below <= 0.0 or above <= 0.0:  # (the cheap test first)
            return None
        value -= math.log(below) + math.log(above)
    chol_m = cholesky(pb.h_margin, x)
    if chol_m is None:
        return None
    value -= 2.0 * sum(math.log(chol_m[i][i]) for i in range(len(x)))
    chol_d = cholesky(pb.h, x)
    if chol_d is None:
        return None
    bounds = []
    for wl, b in zip(pb.ws, pb.bs, strict=True):
        y = chol_solve(chol_d, wl)  # (D + H)^-1 w_j
        val = sum(a * v for a, v in zip(wl, y, strict=True)) / b - 1.0  # phi_j / b_j - 1
        if not val < 0.0:
            return None
        value -= math.log(-val)
        bounds.append((val, y, b))
    return value, (chol_m, chol_d, bounds)


def _terms4(x: list[float], pb: _Bounds) -> tuple[float, _Found] | None:
    """:func:`_terms` at 4 joints written out (the same operations in the same order, so the
    same bits: tests/test_min_stiffness_kernels.py)."""
    log = math.log
    if len(pb.free_j) == 4:
        (x0, x1, x2, x3), (l0, l1, l2, l3), (u0, u1, u2, u3) = x, pb.lo, pb.hi
        b0, a0, b1, a1, b2, a2, b3, a3 = (
            x0 - l0,
            u0 - x0,
            x1 - l1,
            u1 - x1,
            x2 - l2,
            u2 - x2,
            x3 - l3,
            u3 - x3,
        )
        if (
            b0 <= 0.0
            or a0 <= 0.0
            or b1 <= 0.0
            or a1 <= 0.0
            or b2 <= 0.0
            or a2 <= 0.0
            or b3 <= 0.0
            or a3 <= 0.0
        ):
            return None
        value = 0.0 - (log(b0) + log(a0))
        value = value - (log(b1) + log(a1))
        value = value - (log(b2) + log(a2))
        value = value - (log(b3) + log(a3))
    else:
        value = 0.0
        lol, hil = pb.lo, pb.hi
        for i in pb.free_j:
            below, above = x[i] - lol[i], hil[i] - x[i]
            if below <= 0.0 or above <= 0.0:
                return None
            value -= log(below) + log(above)
    chol_m = cholesky4(pb.h_margin, x)
    if chol_m is None:
        return None
    # (sum's start 0 adds nothing to a logarithm: never -0.0)
    value -= 2.0 * (log(chol_m[0][0]) + log(chol_m[1][1]) + log(chol_m[2][2]) + log(chol_m[3][3]))
    chol_d = cholesky4(pb.h, x)
    if chol_d is None:
        return None
    bounds = []
    for wl, b in zip(pb.ws, pb.bs, strict=True):
        y = chol_solve4(chol_d, wl)
        val = (0.0 + wl[0] * y[0] + wl[1] * y[1] + wl[2] * y[2] + wl[3] * y[3]) / b - 1.0
        if not val < 0.0:
            return None
        value -= log(-val)
        bounds.append((val, y, b))
    return value, (chol_m, chol_d, bounds)


def _derivs(x: list[float], pb: _Bounds, found: _Found) -> tuple[list[float], list[list[float]]]:
    """The barrier part's gradient and Hessian at x [N m/rad] from what :func:`_terms` found
    there. Loops at any n; :func:`_derivs4` at 4 joints."""
    chol_m, chol_d, bounds = found
    joints = range(len(x))
    n_inv = chol_inverse(chol_m)  # (D + H - m I)^-1
    inv = chol_inverse(chol_d)
    grad = [-n_inv[i][i] for i in joints]
    hess = [[n_inv[i][j] ** 2 for j in joints] for i in joints]
    for val, y, b in bounds:
        # the constraint's gradient -y^2/b and Hessian 2 (y y^T o inv)/b, over -val > 0
        gr = [-(v * v) / b for v in y]
        for i in joints:
            grad[i] = grad[i] + gr[i] / (-val)
            row, hrow = inv[i], hess[i]
            for j in joints:
                hrow[j] = hrow[j] + (2.0 * y[i] * y[j] * row[j] / b) / (-val) + gr[i] * gr[j] / (val * val)
    _add_box(x, pb, grad, hess)
    return grad, hess


def _derivs4(x: list[float], pb: _Bounds, found: _Found) -> tuple[list[float], list[list[float]]]:
    """:func:`_derivs` at 4 joints written out (the same bits: each entry's terms in the loop's
    order), its upper triangle mirrored: the loop's Hessian is symmetric to the bit. Its start,
    the squares of the symmetric (D + H - m I)^-1, is; each bound adds (2 y_i) y_j inv_ij, and
    2 y_i is exact, so (2 y_i) y_j and (2 y_j) y_i are one rounding of the same product; g_i g_j
    commutes; the box adds to the diagonal only. Where some |y_i| > 8e307 (2 y_i could round to
    infinity), the loop itself."""
    chol_m, chol_d, bounds = found
    (n00, n01, n02, n03), (_, n11, n12, n13), (_, _, n22, n23), (_, _, _, n33) = chol_inverse4(chol_m)
    (i00, i01, i02, i03), (_, i11, i12, i13), (_, _, i22, i23), (_, _, _, i33) = chol_inverse4(chol_d)
    d0, d1, d2, d3 = -n00, -n11, -n22, -n33
    h00, h01, h02, h03, h11, h12, h13, h22, h23, h33 = (
        n00**2,
        n01**2,
        n02**2,
        n03**2,
        n11**2,
        n12**2,
        n13**2,
        n22**2,
        n23**2,
        n33**2,
    )
    for val, (y0, y1, y2, y3), b in bounds:
        if not (abs(y0) <= _HUGE and abs(y1) <= _HUGE and abs(y2) <= _HUGE and abs(y3) <= _HUGE):
            return _derivs(x, pb, found)
        neg, sq = -val, val * val
        g0, g1, g2, g3 = -(y0 * y0) / b, -(y1 * y1) / b, -(y2 * y2) / b, -(y3 * y3) / b
        d0 = d0 + g0 / neg
        d1 = d1 + g1 / neg
        d2 = d2 + g2 / neg
        d3 = d3 + g3 / neg
        t0, t1, t2, t3 = 2.0 * y0, 2.0 * y1, 2.0 * y2, 2.0 * y3
        h00 = h00 + (t0 * y0 * i00 / b) / neg + g0 * g0 / sq
        h01 = h01 + (t0 * y1 * i01 / b) / neg + g0 * g1 / sq
        h02 = h02 + (t0 * y2 * i02 / b) / neg + g0 * g2 / sq
        h03 = h03 + (t0 * y3 * i03 / b) / neg + g0 * g3 / sq
        h11 = h11 + (t1 * y1 * i11 / b) / neg + g1 * g1 / sq
        h12 = h12 + (t1 * y2 * i12 / b) / neg + g1 * g2 / sq
        h13 = h13 + (t1 * y3 * i13 / b) / neg + g1 * g3 / sq
        h22 = h22 + (t2 * y2 * i22 / b) / neg + g2 * g2 / sq
        h23 = h23 + (t2 * y3 * i23 / b) / neg + g2 * g3 / sq
        h33 = h33 + (t3 * y3 * i33 / b) / neg + g3 * g3 / sq
    grad = [d0, d1, d2, d3]
    hess = [[h00, h01, h02, h03], [h01, h11, h12, h13], [h02, h12, h22, h23], [h03, h13, h23, h33]]
    _add_box(x, pb, grad, hess)
    return grad, hess


def _add_box(x: list[float], pb: _Bounds, grad: list[float], hess: list[list[float]]) -> None:
    """The box barriers' gradient and Hessian [per N m/rad, squared] added, in place."""
    lol, hil = pb.lo, pb.hi
    for i in pb.free_j:
        below, above = x[i] - lol[i], hil[i] - x[i]
        grad[i] += -1.0 / below + 1.0 / above
        hess[i][i] += 1.0 / (below * below) + 1.0 / (above * above)


def solve_bounds(
    linear: list[float],
    quadratic: tuple[list[float], list[float], float] | None,
    ws: Sequence[np.ndarray] | np.ndarray,
    bs: Sequence[float] | np.ndarray,
    *,
    lo: np.ndarray,
    hi: np.ndarray,
    h: np.ndarray,
    margin: float,
    start: np.ndarray,
    tolerance: float = 1e-11,
) -> BarrierSolution:
    """:func:`solve` for stiffness lower bounds along directions: min f(D) with
    phi_j(D) = w_j^T (D + H)^-1 w_j <= b_j [m/N] for each row w_j of ``ws`` [m/rad], the
    stability margin [N m/rad] and the box lo <= D <= hi [N m/rad] (each constraint
    :func:`~exoserve.planning.problem.at_least`).

    f(D) = linear . D without ``quadratic``; with ``quadratic`` = (cc, t, scale), f(D) =
    (sum cc_i (D_i - t_i)^2 + linear . D) / scale (smooth's objective, cc [kPa^2 per
    (N m/rad)^2], t [N m/rad]; ``linear`` then in kPa^2 per N m/rad).

    The same method, start, schedule of t, line search and stopping rules as :func:`solve`, on
    Python floats (n is 4: each barrier evaluation is one factorisation of D + H for every
    bound and one of D + H - m I, several times quicker than the NumPy and LAPACK calls of the
    general method); the answers agree to rounding. At 4 joints the barrier's terms, its
    Newton system and the objective are written out (the loops' floats, bit for bit), and the
    line search's accepted point is not factored again for its gradient and Hessian."""
    wls = [floats(w) for w in ws]
    b_l = [float(x) for x in bs]
    hl, lol, hil = (floats(x) for x in (h, lo, hi))
    n = len(hil)
    joints = range(n)
    free = [u - v > 1e-12 * max(abs(u), 1.0) for u, v in zip(hil, lol, strict=True)]
    free_j = [i for i in joints if free[i]]
    all_free = len(free_j) == n
    d = [min(max(x, v), u) if f else v for f, x, v, u in zip(free, floats(start), lol, hil, strict=True)]
    # strictly inside the box: pulled a little toward the box's centre
    d = [x + 1e-3 * (0.5 * (v + u) - x) if f else x for f, x, v, u in zip(free, d, lol, hil, strict=True)]
    n_terms = len(b_l) + 2 * len(free_j) + n
    pb = _Bounds(free_j=free_j, lo=lol, hi=hil, h_margin=shifted(hl, margin), h=hl, ws=wls, bs=b_l)
    four = n == _WRITTEN_OUT
    terms_at = _terms4 if four else _terms
    derivs_at = _derivs4 if four else _derivs
    solve_newton = gauss_solve4 if four else gauss_solve
    if quadratic is None:
        if four:
            l0, l1, l2, l3 = linear

            def obj(x: list[float]) -> float:
                return 0.0 + l0 * x[0] + l1 * x[1] + l2 * x[2] + l3 * x[3]  # (sum's bits)

        else:

            def obj(x: list[float]) -> float:
                return sum(g * v for g, v in zip(linear, x, strict=True))

        def obj_grad(x: list[float]) -> list[float]:
            return linear

        obj_hess = [0.0] * n
    else:
        cc, t0, q_scale = quadratic
        if four:
            c0, c1, c2, c3 = cc
            u0, u1, u2, u3 = t0
            l0, l1, l2, l3 = linear

            def obj(x: list[float]) -> float:
                x0, x1, x2, x3 = x
                quad = 0.0 + c0 * (x0 - u0) * (x0 - u0) + c1 * (x1 - u1) * (x1 - u1)
                quad = quad + c2 * (x2 - u2) * (x2 - u2) + c3 * (x3 - u3) * (x3 - u3)
                return (quad + (0.0 + l0 * x0 + l1 * x1 + l2 * x2 + l3 * x3)) / q_scale

        else:

            def obj(x: list[float]) -> float:
                quad = sum(c * (v - u) * (v - u) for c, v, u in zip(cc, x, t0, strict=True))
                return (quad + sum(g * v for g, v in zip(linear, x, strict=True))) / q_scale

        def obj_grad(x: list[float]) -> list[float]:
            return [(2.0 * c * (v - u) + g) / q_scale for c, v, u, g in zip(cc, x, t0, linear, strict=True)]

        obj_hess = [2.0 * c / q_scale for c in cc]
    curved = [i for i in joints if free[i] and obj_hess[i]]

    def inside(x: list[float]) -> bool:
        """Strictly inside every constraint (the barrier's own domain)."""
        return terms_at(x, pb) is not None

    def newton_hessian(barrier_hess: list[list[float]], t: float) -> list[list[float]]:
        """The Hessian of t f + barrier from the barrier's, on the free joints (1 on the held
        joints' diagonal, 0 elsewhere in their rows and columns)."""
        if all_free:
            hess = [row[:] for row in barrier_hess]
        else:
            hess = [[barrier_hess[i][j] if free[i] and free[j] else 0.0 for j in joints] for i in joints]
            for i in joints:
                if not free[i]:
                    hess[i][i] = 1.0
        for i in curved:
            hess[i][i] += t * obj_hess[i]
        return hess

    found = terms_at(d, pb)
    if found is None:
        return BarrierSolution(np.array(d), False, 0, math.inf)
    current = (found[0], *derivs_at(d, pb, found[1]))
    f_d = obj(d)  # (the objective at d, kept from the line search that reached d)
    t = (_T0 if quadratic is None else 1.0) * max(1.0, n_terms / max(abs(f_d), 1e-12))
    steps = tries = 0
    gap = n_terms / t

    def check() -> None:
        try:
            deadline.check()
        except deadline.TimedOut:
            raise deadline.TimedOut(np.array(d)) from None  # strictly feasible, with the margin

    native = _native if _NATIVE and n <= 4 and len(b_l) <= 8 else None
    barrier_data = {  # the barrier, for the compiled centring
        "linear": linear, "quadratic": quadratic, "ws": wls, "bs": b_l, "lo": lol, "hi": hil, "h": hl,
        "margin": float(margin), "free": [float(x) for x in free],
    }  # fmt: skip
    for _ in range(_MAX_OUTER):
        if native is not None:  # the same centring compiled (_bounds_barrier.c), the same bits
            code, d, steps = native.centre(
                **barrier_data, d=d, t=t, steps=steps, max_newton=_MAX_NEWTON, check=deadline.check,
                timed_out=deadline.TimedOut,
            )  # fmt: skip
            if code == 2:
                raise deadline.TimedOut(np.array(d))  # strictly feasible, with the margin
            if code == 3:  # the Newton system was singular at d
                return BarrierSolution(np.array(d), False, steps, gap)
            f_d = obj(d)
            if quadratic is not None and _PREDICT:  # (the predictor starts from the centre's terms)
                at_centre = terms_at(d, pb)
                assert at_centre is not None  # (every iterate is inside the domain)
                current = (at_centre[0], *derivs_at(d, pb, at_centre[1]))
        else:
            for _ in range(_MAX_NEWTON):  # centring: Newton on t f + barrier
                check()
                value = t * f_d + current[0]
                g_obj = obj_grad(d)
                if all_free:
                    grad = [t * g + c for g, c in zip(g_obj, current[1], strict=True)]
                else:
                    grad = [t * g_obj[i] + current[1][i] if free[i] else 0.0 for i in joints]
                sol = solve_newton(newton_hessian(current[2], t), grad)
                if sol is None:
                    return BarrierSolution(np.array(d), False, steps, gap)
                step = [-x for x in sol]
                if four:
                    decrement = -(
                        0.0 + grad[0] * step[0] + grad[1] * step[1] + grad[2] * step[2] + grad[3] * step[3]
                    )
                else:
                    decrement = -sum(g * s for g, s in zip(grad, step, strict=True))
                steps += 1
                if decrement <= 1e-14 * max(1.0, abs(value)):
                    break
                # the longest step that stays inside the box (99 % of it)
                alpha = min(1.0, 0.99 * box_room(d, step, lol, hil, free_j))
                longest = max(map(abs, step))
                if alpha * longest <= 1e-13 * max(map(abs, d)):
                    break  # no progress in double precision: centred as far as it goes
                while alpha > 1e-14:
                    check()
                    trial = [x + alpha * s for x, s in zip(d, step, strict=True)]
                    bt = terms_at(trial, pb)
                    if bt is not None:
                        f_trial = obj(trial)
                        if t * f_trial + bt[0] <= value - 0.25 * alpha * decrement:
                            break
                    alpha *= 0.5
                else:
                    break  # no progress in double precision: centred as far as it goes
                assert bt is not None  # (the line search stops only at a point in the domain)
                moved = alpha * longest
                d, f_d = trial, f_trial
                current = (bt[0], *derivs_at(d, pb, bt[1]))
                if moved <= 1e-13 * max(map(abs, d)):
                    break  # (as above)
        gap = n_terms / t
        if gap <= tolerance * max(1.0, abs(f_d)):
            return BarrierSolution(np.array(d), True, steps, gap)
        finish = quadratic is None and tries < _FINISH_TRIES
        if finish and gap <= _FINISH_GAP * max(1.0, abs(f_d)):
            tries += 1  # the binding constraints are plain: the active-set Newton finish
            done = kkt_polish.finish(
                linear,
                wls,
                b_l,
                [1.0] * len(b_l),
                h=h,
                lo=lol,
                hi=hil,
                margin=margin,
                d=d,
                free=free,
                gap=gap,
                strictly_feasible=inside,
            )
            if done is not None:  # (its gap: the answer's objective above the optimum found)
                return BarrierSolution(np.array(done[0]), True, steps + done[1], done[2])
        t_next = 100.0 * t
        if quadratic is not None and _PREDICT:
            ahead = _predicted(
                d,
                f_d,
                current,
                t=t,
                t_next=t_next,
                obj=obj,
                g_obj=obj_grad(d),
                hess=newton_hessian(current[2], t),
                pb=pb,
                free=free,
                solve_newton=solve_newton,
            )
            if ahead is not None:
                d, f_d, current = ahead
        t = t_next
    return BarrierSolution(np.array(d), False, steps, gap)


_Centre = tuple[float, list[float], list[list[float]]]  # the barrier's value, gradient, Hessian


def _predicted(
    d: list[float],
    f_d: float,
    current: _Centre,
    *,
    t: float,
    t_next: float,
    obj: Callable[[list[float]], float],
    g_obj: list[float],
    hess: list[list[float]],
    pb: _Bounds,
    free: list[bool],
    solve_newton: Callable[[list[list[float]], list[float]], list[float] | None],
) -> tuple[list[float], float, _Centre] | None:
    """The next centring's start from the centre d at t: the central path's point at t_next
    to first order in s = 1/t (x_s = t^2 H^-1 g, ``hess`` H the Hessian of t f + barrier at
    d, g the objective's gradient), the step halved until it is inside the barrier's domain with
    a merit at t_next below d's; None where no halving is (then the centring starts at d)."""
    n = len(d)
    x_s = solve_newton(hess, [g if f else 0.0 for g, f in zip(g_obj, free, strict=True)])
    if x_s is None:
        return None
    ds = (1.0 / t_next - 1.0 / t) * t * t
    step = [ds * x for x in x_s]
    alpha = min(1.0, 0.99 * box_room(d, step, pb.lo, pb.hi, pb.free_j))
    merit = t_next * f_d + current[0]
    while alpha > 1e-6:
        trial = [x + alpha * s for x, s in zip(d, step, strict=True)]
        bt = _terms4(trial, pb) if n == _WRITTEN_OUT else _terms(trial, pb)
        if bt is not None:
            f_trial = obj(trial)
            if t_next * f_trial + bt[0] < merit:
                derivs = _derivs4(trial, pb, bt[1]) if n == _WRITTEN_OUT else _derivs(trial, pb, bt[1])
                return trial, f_trial, (bt[0], *derivs)
        alpha *= 0.5
    return None

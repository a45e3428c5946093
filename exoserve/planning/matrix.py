r"""The ``matrix`` target: a full 3x3 Cartesian stiffness K_t [N/m].

Its piece of the problem: the residual of the six weighted entries of the compliance,
:math:`\lVert B_c - K_t^{-1} \rVert_F / \lVert K_t^{-1} \rVert_F`. In the joints model B_c(s) is
linear in s = 1/Kq and the match is a convex QP over the box (proxsuite,
:mod:`exoserve.planning.qp`); where its optima form a set the secondary objective picks one by
SQP. In the full model Gauss-Newton on J (D + H)^-1 J^T starts from that optimum. A residual
above :data:`~exoserve.planning.plans.MATRIX_TOLERANCE` is ``approximate`` (a 4-joint arm sets
only 4 of the 6 entries).
"""

from __future__ import annotations

import numpy as np

from exoserve import deadline
from exoserve.deadline import TimedOut
from exoserve.errors import SingularConfiguration
from exoserve.planning.context import PlanContext
from exoserve.planning.objectives import PlanObjective, in_scaled_compliances
from exoserve.planning.plans import MATRIX_TOLERANCE
from exoserve.planning.problem import UNSTABLE, Point, Solution
from exoserve.planning.qp import Objective, SolverError
from exoserve.planning.small_linalg import (
    chol_inverse,
    cholesky,
    dots,
    rows_dot_rows,
    solve_small,
    solve_small4,
)
from exoserve.planning.targets import MatrixTarget
from exoserve.stiffness.compliance import SINGULAR_COMPLIANCE, SINGULAR_RATIO, det_and_trace, is_singular
from exoserve.stiffness.joint_space import is_stable

_TRIU = ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))
_TRIU_W = np.array([1.0, 1.0, 1.0, np.sqrt(2.0), np.sqrt(2.0), np.sqrt(2.0)])
# The full model's match stops after three steps in a row that lower the squared residual by
# less than this fraction (the residual is then settled to about 1e-10 of itself).
_STALL = 1e-10
# solve_full's Gauss-Newton loop compiled (exoserve/planning/_matrix_fit.c, built by the install):
# the same operations in the same order as the Python loop (tests/test_matrix_fit_native.py
# compares the answers to the bit); the fit was 87 % of the slowest matrix plans' CPU (issue 28).
# False, a tree that was not built, or more than 4 joints: the Python loop (the reference).
try:
    from exoserve.planning import _matrix_fit as _native
except ImportError:  # a source tree that was not installed (e.g. a bench's --checkout)
    _native = None  # type: ignore[assignment]
_NATIVE = True


class MatrixTask:
    """A full 3x3 stiffness, matched in the least-squares sense of the compliance."""

    keeps_margin_when_stopped = False  # its iterates are kept stable without the margin

    @staticmethod
    def check(ctx: PlanContext, target: MatrixTarget) -> None:
        """The eigenvalues [N/m] within the configured range."""
        ctx.check_stiffness(np.linalg.eigvalsh(target.stiffness), "target stiffness matrix eigenvalues")

    @staticmethod
    def directions(p: Point, target: MatrixTarget) -> tuple[None, None]:
        return None, None

    @staticmethod
    def solve(ctx: PlanContext, p: Point, target: MatrixTarget, objective: PlanObjective) -> Solution:
        refuse_singular(p)
        sol = solve_joints(ctx, p, target, in_scaled_compliances(p, objective))
        if p.model == "joints":
            return sol
        full = solve_full(ctx, p, target, 1.0 / np.array(sol.s))
        full.iterations += sol.iterations
        return full


_KQ_SLACK = 1e-6  # [-] relative widening of the joint stiffness box in refuse_singular


def refuse_singular(p: Point) -> None:
    r"""Refuse, before any solve, a pose where every plan's Cartesian compliance would be refused
    as singular by :func:`~exoserve.stiffness.compliance.cartesian_stiffness` after the plan
    (its test: det(Bc) <= :data:`~exoserve.stiffness.compliance.SINGULAR_RATIO` tr(Bc)^3): the
    same error and message, without the plan (at q3 = q4 = 0 the Jacobian J [m/rad] has rank 2
    and the joints model's SQP on its two free directions ran into its caps first, 43 ms,
    matrix:14378).

    The proof, for every joint stiffness Kq [N m/rad] a plan can answer (the joints' boxes
    [Kq_lo, Kq_hi] of the prepared point, widened by a relative 1e-6 for the solvers' tolerances
    and the forward model's rounding; a joint that cannot hold its torque has its one stiffness)
    and M = H + diag(Kq): with lambda_1 >= lambda_2 >= lambda_3 the eigenvalues of
    Bc = J M^-1 J^T, det(Bc) <= (tr/2)^2 lambda_3; lambda_3 <= u^T Bc u <= |J^T u|^2 / lambda_min(M)
    for the unit u of J's least singular value, and tr >= sigma_1^2 / lambda_max(M). So
    det/tr^3 <= |J^T u|^2 lambda_max(M) / (4 sigma_1^2 lambda_min(M)), with lambda_min(M) >=
    lambda_min(H + diag(Kq_lo)) and lambda_max(M) <= lambda_max(H + diag(Kq_hi)) (Weyl). Where that
    bound is below a tenth of the ratio (and every such M is positive definite, well conditioned
    enough, < 1e8, for the Cholesky factor that computes Bc: so no plan is ``unstable``), the
    rounding of Bc's and det's computation (a few 1e-16 of tr^3) cannot lift any plan's det
    above the test: every plan would be refused. Elsewhere nothing is decided here. (A plan a
    deadline would have cut is refused too: the test runs before the solve.)

    Raises:
        SingularConfiguration: every plan's Bc is singular at this pose."""
    jac = p.jacobian
    gram = (jac @ jac.T).tolist()
    (a, b, c), (_, d, e), (_, _, f) = gram
    det, trace = det_and_trace((a, b, c, d, e, f))
    # det(J J^T) / tr^3 <= sigma_3^2 / sigma_1^2 <= 4 x the bound below: above this no proof
    if not trace > 0.0 or det > 1e-12 * trace * trace * trace:
        return
    u_mat, sv, _ = np.linalg.svd(jac)
    rho = float(np.linalg.norm(jac.T @ u_mat[:, 2])) + 1e-15 * float(sv[0])  # |J^T u|, rounding
    # every plan's joint stiffness, widened for the solvers' tolerances and the forward model's
    # rounding (a clamped joint's box is its one stiffness)
    lo, hi = p.d_lo * (1.0 - _KQ_SLACK), p.d_hi * (1.0 + _KQ_SLACK)
    m_hi = float(np.linalg.eigvalsh(p.coupling + np.diag(hi))[-1])
    m_lo = float(np.linalg.eigvalsh(p.coupling + np.diag(lo))[0]) - 1e-12 * abs(m_hi)
    if not (m_lo > 0.0 and m_hi <= 1e8 * m_lo):
        return
    if rho * rho * m_hi / (4.0 * float(sv[0]) ** 2 * m_lo) <= 0.1 * SINGULAR_RATIO:
        raise SingularConfiguration(SINGULAR_COMPLIANCE)


def solve_joints(ctx: PlanContext, p: Point, target: MatrixTarget, obj: Objective) -> Solution:
    """Joints model: the convex QP in x = s / s_hi, then the objective over its optima."""
    scale = np.array(p.s_hi)
    x_lo, x_hi = np.array(p.s_lo) / scale, np.ones(ctx.h)
    jac = p.jacobian
    b_t = target.compliance
    M = np.array([w * jac[i] * jac[j] for w, (i, j) in zip(_TRIU_W, _TRIU, strict=True)]) * scale
    t = np.array([w * b_t[i, j] for w, (i, j) in zip(_TRIU_W, _TRIU, strict=True)])
    norm = float(np.linalg.norm(t))
    Ms, ts = M / norm, t / norm
    notes = []
    try:
        x = ctx.qp.solve(Ms.T @ Ms, -Ms.T @ ts, A=None, b=None, C=None, u=None, lo=x_lo, hi=x_hi)
    except SolverError:  # rounding made proxsuite fail: the box-clipped least squares
        x = np.minimum(np.maximum(np.linalg.lstsq(Ms, ts, rcond=None)[0], x_lo), x_hi)
        notes.append("the QP solver failed: the clipped least-squares plan")
    iters = 1
    _, sv, vt = np.linalg.svd(Ms)
    rank = int(np.sum(sv > 1e-9 * sv[0]))
    if rank == ctx.h - 1:  # the optima form a segment: the objective's least point on it
        deadline.check(1.0 / (x * scale))  # (every point of the box is stable here)
        x, evaluations = line_minimum(obj, x, vt[rank], x_lo, x_hi)
        iters += evaluations > 0  # one exact step along the segment (none on a single point)
    elif rank < ctx.h:  # the least-squares optima form a set: pick by the secondary objective
        E = vt[:rank]
        try:
            x, more = ctx.qp.sqp(
                obj,
                E,
                E @ x,
                C=None,
                u=None,
                lo=x_lo,
                hi=x_hi,
                x0=x,
                max_iterations=ctx.max_iterations,
                tolerance=ctx.tolerance,
            )
        except TimedOut as exc:  # every point of the box is stable in the joints model
            raise TimedOut(None if exc.best is None else 1.0 / (exc.best * scale)) from None
        except SolverError:  # the least-squares point found first, without the objective
            notes.append("the secondary objective was not optimised (the QP solver failed)")
        else:
            iters += more
    residual = float(np.linalg.norm(Ms @ x - ts))
    # a solver that failed leaves the plan unoptimised: approximate, never a quiet ok
    status, message = ("approximate" if notes else "ok"), "; ".join(notes)
    if residual > MATRIX_TOLERANCE:
        status, message = _approximate(residual, 1.0 / (x * scale), 1.0 / scale, 1.0 / (x_lo * scale))
        message = "; ".join([message, *notes])
    return Solution(
        s=(x * scale).tolist(), status=status, message=message, iterations=iters, residual=residual
    )


def line_minimum(
    obj: Objective, x0: np.ndarray, n: np.ndarray, lo: np.ndarray, hi: np.ndarray
) -> tuple[np.ndarray, int]:
    """The least ``obj`` on the segment x0 + z n inside the box lo <= x <= hi (unit-free
    scaled compliances): the optima of a match of rank h - 1, n the unit null direction of
    its matrix. Returns (x, objective evaluations).

    What the SQP on E x = E x0 did, exactly and in one dimension: that SQP's QPs (equality
    rows and box faces nearly dependent where the segment is short) ran into proxsuite's
    iteration caps at every step, 60 steps of about a millisecond (matrix:40210, whose segment
    is the single point x0). Here: the segment's ends from the box, the objective on a grid of
    :data:`_LINE_GRID` + 1 points and at x0, around each of the (at most three) best grid
    minima a zoom (a grid as fine on the two cells beside the best point, until they are 1e-12
    of the segment), and the best point found, so never costlier than x0;
    a non-convex objective (smooth's squared changes) may have several local minima on the
    segment, and this takes the least it finds, where the SQP took the one it slid into."""
    z_lo, z_hi = -np.inf, np.inf
    # a coordinate ends the segment where it would leave the box by more than _LINE_SLACK
    # (the point is then clipped back): a component of n at rounding level (2e-16) beside a
    # joint on its bound would otherwise make the segment a point
    for x, v, a, b in zip(x0.tolist(), n.tolist(), lo.tolist(), hi.tolist(), strict=True):
        a, b = a - _LINE_SLACK, b + _LINE_SLACK
        if v > 0.0:
            z_lo, z_hi = max(z_lo, (a - x) / v), min(z_hi, (b - x) / v)
        elif v < 0.0:
            z_lo, z_hi = max(z_lo, (b - x) / v), min(z_hi, (a - x) / v)
    z_lo, z_hi = min(z_lo, 0.0), max(z_hi, 0.0)  # (x0 is in the box: rounding only)
    if not z_hi - z_lo > 4.0 * _LINE_SLACK:  # a single point (either way leaves the box)
        return x0, 0

    def at(z):  # the points at z (m,) as rows, clipped back into the box
        return np.minimum(np.maximum(x0 + np.multiply.outer(z, n), lo), hi)

    zs = np.linspace(z_lo, z_hi, _LINE_GRID + 1)
    fs = obj.values(at(np.append(zs, 0.0)))  # and x0 itself (never costlier than x0)
    evals, f_x0, fs = fs.size, float(fs[-1]), fs[:-1]
    last = zs.size - 1
    inner = (fs[1:-1] <= fs[:-2]) & (fs[1:-1] <= fs[2:])
    minima = [i for i in (0, last) if fs[i] <= fs[1 if i == 0 else last - 1]]
    minima += (np.flatnonzero(inner) + 1).tolist()
    best_z, best_f = 0.0, f_x0
    width0 = z_hi - z_lo
    for i in sorted(minima, key=lambda k: float(fs[k]))[:3]:
        a, b = float(zs[max(i - 1, 0)]), float(zs[min(i + 1, last)])
        z, fz = float(zs[i]), float(fs[i])
        while b - a > 1e-12 * width0:  # zoom: a grid on the two cells around the best point
            sub = np.linspace(a, b, _LINE_GRID + 1)
            fsub = obj.values(at(sub))
            evals += sub.size
            k = int(np.argmin(fsub))
            if fsub[k] < fz:
                z, fz = float(sub[k]), float(fsub[k])
            a, b = float(sub[max(k - 1, 0)]), float(sub[min(k + 1, _LINE_GRID)])
        if fz < best_f:
            best_z, best_f = z, fz
    return at(np.array([best_z]))[0], evals


_LINE_GRID = 32
_LINE_SLACK = 1e-12  # [scaled compliance, x <= 1]: proxsuite's eps_abs on this scale


def solve_full(ctx: PlanContext, p: Point, target: MatrixTarget, d0: np.ndarray) -> Solution:
    """Gauss-Newton (Levenberg-Marquardt damped) on the weighted compliance entries of
    J (D + H)^-1 J^T, in the joint compliances s = 1/D [rad/(N m)], from the joints model's
    optimum d0 [N m/rad]; a local least-squares match (each step a proxsuite QP in the box).

    In s the match is linear where H = 0 (the joints model's convex QP) and nearly so where the
    coupling is small, so the steps are nearly exact; in D, ill-conditioned matches crawled
    along a curved valley for all 60 iterations (steps cut to 1/1000). Anytime: each iterate
    is stable and lowers the residual; one stopped at the deadline carries the last.

    Each trial point is factorised once, in plain floats: the Cholesky factor that tests its
    stability gives M^-1, and the Jacobian is formed only for the accepted point. The whole loop
    is plain floats (the iterate, the box, the damped normal matrix and its products
    :func:`_normal` and :func:`_times`, :func:`box_qp_floats`, the written-out solves of
    :mod:`~exoserve.planning.small_linalg`), and compiled where the module was built
    (_matrix_fit.c: the same floats, bit for bit). The slow
    matches are those whose joints-model optimum is unstable with H: they start at the stiffest
    point and their infimum lies at the stability boundary (one eigenvalue of M about 1e-3 of
    the next, Bc growing as its inverse), where the path (and so the answer) changes with
    rounding (a start moved by 1e-15 changed 7 of 3,000 bench answers). There plain
    Gauss-Newton zig-zags (one step whole, the next cut to 1/16) and ran all 60 steps, most of
    them far from the valley's end: a match still damped after :data:`_GEODESIC_AFTER` steps
    takes the geodesic acceleration (:func:`_curvature`, :func:`_acceleration`; the trial
    points follow the valley's curve) and damping changed by 2 rather than 10 (of 47 such
    bench bodies, 34 now end within 60 steps; 43 match closer, the other 4 within 1e-9).
    An iterate whose Bc :func:`~exoserve.stiffness.compliance.cartesian_stiffness` would
    refuse as singular is passed through but never answered where an earlier one was regular:
    the last regular iterate is."""
    lo, hi, h, jac = p.d_lo, p.d_hi, p.coupling, p.jacobian
    if not is_stable(hi, h):
        return Solution.of_stiffness(hi, "unstable", UNSTABLE)
    b_t = target.compliance
    t = np.array([w * b_t[i, j] for w, (i, j) in zip(_TRIU_W, _TRIU, strict=True)])
    norm = float(np.linalg.norm(t))
    s_lo, s_hi = 1.0 / hi, 1.0 / lo
    wn = _TRIU_W / norm

    tn = t / norm
    rows_j, wnl, tnl = jac.tolist(), wn.tolist(), tn.tolist()
    w0, w1, w2, w3, w4, w5 = wnl  # the entries' weights and targets, in _TRIU's order
    c0, c1, c2, c3, c4, c5 = tnl
    hl = h.tolist()
    entries = [(w, i, j) for w, (i, j) in zip(wnl, _TRIU, strict=True)]
    j0, j1, j2 = rows_j

    def evaluate(d: list[float]):
        """At joint stiffness d [N m/rad]: (the squared residual, the residual (6,), G = J M^-1
        (3, n), M^-1, Bc's entries in :data:`_TRIU`'s order) with M = H + diag(d), or None where
        M is not positive definite (the stability test). Plain floats (4 joints: quicker than
        LAPACK calls on 4 x 4 arrays): M^-1 from the Cholesky factor that tests the stability."""
        chol = cholesky(hl, d)
        if chol is None:
            return None
        w = chol_inverse(chol)
        g = rows_dot_rows(rows_j, w)  # (W symmetric: row = column)
        g0, g1, g2 = g
        bc = dots([(g0, j0), (g1, j1), (g2, j2), (g0, j1), (g0, j2), (g1, j2)], len(w))  # as _TRIU
        b0, b1, b2, b3, b4, b5 = bc
        r0, r1, r2, r3, r4, r5 = (
            w0 * b0 - c0,
            w1 * b1 - c1,
            w2 * b2 - c2,
            w3 * b3 - c3,
            w4 * b4 - c4,
            w5 * b5 - c5,
        )
        r = [r0, r1, r2, r3, r4, r5]
        return 0.0 + r0 * r0 + r1 * r1 + r2 * r2 + r3 * r3 + r4 * r4 + r5 * r5, r, g, w, bc

    def jacobian(g: list[list[float]], d: list[float]) -> list[list[float]]:
        """The residual's Jacobian in s (6 rows of n): d(M^-1)/ds_i = M^-1 e_i e_i^T M^-1 D_i^2
        (D_i = 1/s_i); its entries as w_k g_ri g_ci D_i^2."""
        if len(d) == 4:
            e0, e1, e2, e3 = d[0] * d[0], d[1] * d[1], d[2] * d[2], d[3] * d[3]
            return [
                [wk * a0 * b0 * e0, wk * a1 * b1 * e1, wk * a2 * b2 * e2, wk * a3 * b3 * e3]
                for wk, (a0, a1, a2, a3), (b0, b1, b2, b3) in [(wk, g[i], g[j]) for wk, i, j in entries]
            ]
        dd = [x * x for x in d]
        return [[wk * x * y * z for x, y, z in zip(g[i], g[j], dd, strict=True)] for wk, i, j in entries]

    d_arr = np.minimum(np.maximum(d0, lo), hi)
    at = evaluate(d_arr.tolist())
    if at is None:
        d_arr = hi.copy()
        at = evaluate(d_arr.tolist())
    if at is None:  # (rounding: is_stable's test passed where this factor did not)
        return Solution.of_stiffness(hi, "unstable", UNSTABLE)
    f, r_l, g_l, w_l, bc = at
    d, s = d_arr.tolist(), (1.0 / d_arr).tolist()
    if _NATIVE and _native is not None and len(d) <= 4:  # compiled: the same operations, the same bits
        code, iters, path = _native.fit(
            h=hl, jac=rows_j, wn=wnl, tn=tnl, lo=lo.tolist(), hi=hi.tolist(), s_lo=s_lo.tolist(),
            s_hi=s_hi.tolist(), d=d, max_iterations=ctx.max_iterations, every_face=_every_face_floats,
            lin_alg_error=np.linalg.LinAlgError, check=deadline.check, timed_out=TimedOut, stall=_STALL,
            geodesic=_GEODESIC, geodesic_after=_GEODESIC_AFTER,
        )  # fmt: skip
        if code == 2:  # the last iterate is stable; each lowered the residual
            raise TimedOut(np.array(path[-1][0]))
        d, r_l = path[-1][0], path[-1][1]  # (the last iterate, as the loop leaves it)
    else:
        iters = 0
        a = jacobian(g_l, d)
        path = [(d, r_l, bc)]  # the iterates (the answer: the last whose Bc it would not refuse)
        mu = 0.0  # Levenberg-Marquardt damping, relative to the largest curvature
        stalled = 0  # successive steps that lowered the squared residual by less than _STALL
        face = [0] * len(d)  # the box's face the last step's QP settled on
        bounds = list(zip(s_lo.tolist(), s_hi.tolist(), lo.tolist(), hi.tolist(), strict=True))
        while iters < ctx.max_iterations:
            try:
                deadline.check()
            except TimedOut:  # d is stable; each iterate lowers the residual
                raise TimedOut(np.array(d)) from None
            iters += 1
            ata, atr = _normal(a), _times(a, r_l)
            damped = ata
            if mu > 0.0:  # (as ata + c I in floats: c on the diagonal, + 0.0 off it)
                diag = [row[i] for i, row in enumerate(ata)]
                c = mu * max(diag)
                damped = [[x + 0.0 for x in row] for row in ata]
                for i, row in enumerate(damped):
                    row[i] = diag[i] + c
            room_lo = [s_a - x for x, (s_a, _, _, _) in zip(s, bounds, strict=True)]
            room_hi = [s_b - x for x, (_, s_b, _, _) in zip(s, bounds, strict=True)]
            try:
                stl = box_qp_floats(damped, atr, room_lo, room_hi, face)
            except np.linalg.LinAlgError:
                break
            # a match still crawling (past _GEODESIC_AFTER steps, the last step cut: damped) takes
            # the geodesic acceleration: its trial points follow the valley's curve,
            # s + alpha step + alpha^2 acc / 2
            acc = None
            if mu > 0.0 and iters > _GEODESIC_AFTER:
                r_vv = [wk * x for wk, x in zip(wnl, _curvature(g_l, w_l, d, stl), strict=True)]
                acc = _acceleration(damped, a, r_vv, stl, face)
            f0 = f
            acl = [0.0] * len(s) if acc is None else acc
            lines = [(x, v, u, *box) for x, v, u, box in zip(s, stl, acl, bounds, strict=True)]
            alpha = 1.0
            while alpha > 1e-8:
                c = 0.5 * alpha * alpha if acc is not None else 0.0
                s_t, trial = [], []
                for x, v, u, s_a, s_b, d_a, d_b in lines:  # each clipped into its box: min(max(., a), b)
                    t = x + (alpha * v + c * u)
                    t = s_a if s_a > t else t  # (max(t, a) is t but where a > t; NaN stays)
                    t = s_b if s_b < t else t  # (min(t, b) is t but where b < t)
                    s_t.append(t)
                    t = 1.0 / t
                    t = d_a if d_a > t else t
                    trial.append(d_b if d_b < t else t)
                at = evaluate(trial)
                if at is not None and at[0] <= f0:  # stable, and no worse
                    break
                alpha *= 0.5
            else:
                break
            # A step cut short says the Gauss-Newton model is poor this far out: damp the next
            # (shorter steps, better aimed); a whole step, less damping. (A crawling match, in
            # smaller factors: by 10 its damping swung between two values, one step whole and the
            # next cut to 1/16.)
            if iters > _GEODESIC_AFTER:
                mu = max(2.0 * mu, 1e-8) if alpha < 1.0 else (0.5 * mu if mu > 1e-14 else 0.0)
            else:
                mu = max(10.0 * mu, 1e-8) if alpha < 0.5 else (0.1 * mu if mu > 1e-14 else 0.0)
            f, r_l, g_l, w_l, bc = at
            moved = max([abs(x - y) for x, y in zip(trial, d, strict=True)])
            stalled = stalled + 1 if f0 - f <= _STALL * f0 else 0
            d, s = trial, s_t
            a = jacobian(g_l, d)
            path.append((d, r_l, bc))
            if moved <= 1e-12 * max(map(abs, d)) or stalled >= 3:
                break
    for d_k, r_k, bc_k in reversed(path):  # (one the answer would refuse as singular: the last
        if _regular(bc_k):  # it would not; the last of all where none passes)
            d, r_l = d_k, r_k
            break
    d_arr = np.array(d)
    residual = float(np.linalg.norm(np.array(r_l)))
    status, message = "ok", ""
    if residual > MATRIX_TOLERANCE:
        status, message = _approximate(residual, d_arr, lo, hi)
    return Solution.of_stiffness(d_arr, status, message, iters, residual)


def _normal(a: list[list[float]]) -> list[list[float]]:
    """A^T A from A's rows (6 of n: the residual's Jacobian) in plain floats: entry (i, j) the sum
    of a_ki a_kj over the rows k, in order, from 0.0 (symmetric to the bit: the products commute).
    The compiled fit (_matrix_fit.c) sums the same products in the same order. (This was NumPy's
    BLAS product, whose fused multiply-adds in its own order no loop repeats: the fit's answers
    moved by rounding when it became this.)"""
    cols = range(len(a[0]))
    ata = [[0.0] * len(a[0]) for _ in cols]
    for row in a:
        for i in cols:
            out, ri = ata[i], row[i]
            for j in cols:
                out[j] = out[j] + ri * row[j]
    return ata


def _times(a: list[list[float]], r: list[float]) -> list[float]:
    """A^T r from A's rows and r (6,) in plain floats, as :func:`_normal` sums."""
    cols = range(len(a[0]))
    atr = [0.0] * len(a[0])
    for row, rk in zip(a, r, strict=True):
        for i in cols:
            atr[i] = atr[i] + row[i] * rk
    return atr


def _regular(bc: list[float]) -> bool:
    """Whether the answer would keep a Bc [m/N] given by its entries in :data:`_TRIU`'s order
    (:func:`~exoserve.stiffness.compliance.is_singular` false)."""
    b00, b11, b22, b01, b02, b12 = bc
    return not is_singular(*det_and_trace((b00, b01, b02, b11, b12, b22)))


def _curvature(g: list[list[float]], w: list[list[float]], d: list[float], v: list[float]) -> list[float]:
    r"""The second derivative [m/N] of the Cartesian compliance B_c = J (H + D)^-1 J^T along the
    line s + t v of joint compliances s = 1/D [rad/(N m)] (v [rad/(N m)], t unit-free), at t = 0:
    with W = (H + D)^-1 [rad/(N m)], D' = -v D^2 and D'' = 2 v^2 D^3,
    B_c'' = J (2 W D' W D' W - W D'' W) J^T = 2 G D' W D' G^T - G D'' G^T with G = J W.
    ``g`` is G (3 rows of n), ``w`` W (n x n), ``d`` D [N m/rad] (n); it returns B_c''s entries
    00, 11, 22, 01, 02, 12 (the order of :data:`_TRIU`). Plain floats."""
    if len(d) == 4:
        return _curvature4(g, w, d, v)
    return _curvature_loop(g, w, d, v)


def _curvature_loop(
    g: list[list[float]], w: list[list[float]], d: list[float], v: list[float]
) -> list[float]:
    """:func:`_curvature` at any number of joints."""
    n = len(d)
    c1 = [-x * y * y for x, y in zip(v, d, strict=True)]  # D'
    c2 = [2.0 * x * x * y * y * y for x, y in zip(v, d, strict=True)]  # D''
    gd = [[x * y for x, y in zip(gi, c1, strict=True)] for gi in g]  # G D'
    wgd = rows_dot_rows(gd, w)  # W D' G^T, column j as a row
    gc = [[x * y for x, y in zip(gi, c2, strict=True)] for gi in g]  # G D''
    first = dots([(gd[i], wgd[j]) for i, j in _TRIU], n)
    second = dots([(gc[i], g[j]) for i, j in _TRIU], n)
    return [2.0 * x - y for x, y in zip(first, second, strict=True)]


def _curvature4(g: list[list[float]], w: list[list[float]], d: list[float], v: list[float]) -> list[float]:
    """:func:`_curvature_loop` written out at 4 joints (the same bits)."""
    v0, v1, v2, v3 = v
    d0, d1, d2, d3 = d
    e0, e1, e2, e3 = -v0 * d0 * d0, -v1 * d1 * d1, -v2 * d2 * d2, -v3 * d3 * d3  # D'
    f0, f1, f2, f3 = (  # D''
        2.0 * v0 * v0 * d0 * d0 * d0,
        2.0 * v1 * v1 * d1 * d1 * d1,
        2.0 * v2 * v2 * d2 * d2 * d2,
        2.0 * v3 * v3 * d3 * d3 * d3,
    )
    gd0, gd1, gd2 = [[a0 * e0, a1 * e1, a2 * e2, a3 * e3] for a0, a1, a2, a3 in g]  # G D'
    gc0, gc1, gc2 = [[a0 * f0, a1 * f1, a2 * f2, a3 * f3] for a0, a1, a2, a3 in g]  # G D''
    w0, w1, w2 = rows_dot_rows([gd0, gd1, gd2], w)  # W D' G^T, column j as a row
    g0, g1, g2 = g
    first = dots([(gd0, w0), (gd1, w1), (gd2, w2), (gd0, w1), (gd0, w2), (gd1, w2)], 4)  # _TRIU's order
    second = dots([(gc0, g0), (gc1, g1), (gc2, g2), (gc0, g1), (gc0, g2), (gc1, g2)], 4)
    return [2.0 * x - y for x, y in zip(first, second, strict=True)]


_GEODESIC = 1.5  # [-] largest 2 |acc| relative to |step| kept (Transtrum and Sethna's alpha)
_GEODESIC_AFTER = 10  # Gauss-Newton steps before the acceleration (the quick matches keep their path)


def _acceleration(
    damped: list[list[float]], a: list[list[float]], r_vv: list[float], step: list[float], face: list[int]
) -> list[float] | None:
    """Levenberg-Marquardt's geodesic acceleration (Transtrum and Sethna 2012): the second-order
    correction acc = -(A^T A + damping)^-1 A^T r_vv of the step [rad/(N m)] on the joints its
    box QP left free (``face`` 0), r_vv the residual's second derivative along the step; None
    where no joint is free, its system is singular, or 2 |acc| > :data:`_GEODESIC` |step| (a
    correction that large says the quadratic path is poor too). Plain floats."""
    free = [i for i, role in enumerate(face) if role == 0]
    if not free:
        return None
    rhs = _times(a, r_vv)
    sub = damped if len(free) == len(face) else [[damped[i][j] for j in free] for i in free]
    sol = solve_small4(sub, [-rhs[i] for i in free])
    if sol is None:
        return None
    acc = [0.0] * len(face)
    for k, i in enumerate(free):
        acc[i] = sol[k]
    acc2, step2 = dots([(acc, acc), (step, step)], len(acc))  # (sum(x * x ...)'s floats)
    if not 4.0 * acc2 <= _GEODESIC * _GEODESIC * step2:
        return None  # (NaN too)
    return acc


def _faces(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Every face of an n-box: (F, n) roles (-1 at lo, 0 free, +1 at hi) and (F, n, n) masks of
    the free rows."""
    cached = _FACES.get(n)
    if cached is None:
        roles = np.array(np.meshgrid(*([[-1, 0, 1]] * n), indexing="ij")).reshape(n, -1).T
        cached = _FACES[n] = (roles, np.broadcast_to((roles == 0)[:, :, None], (roles.shape[0], n, n)))
    return cached


_FACES: dict[int, tuple[np.ndarray, np.ndarray]] = {}


def box_qp(
    hess: np.ndarray, g: np.ndarray, lo: np.ndarray, hi: np.ndarray, face: list[int] | None = None
) -> np.ndarray:
    """The minimiser of 1/2 x^T hess x + g^T x over lo <= x <= hi (hess positive
    semi-definite; a few variables): the stationary point of every face of the box at once
    (3^n small systems, one batched solve), the best one inside the box. Exact, where
    proxsuite at its iteration caps was not, and a tenth of its time at these sizes.

    First a few steps of an active set (the free joints' system solved, those that leave the
    box held at the bound they cross, a held one whose multiplier asks to leave freed): most
    steps settle in one to three solves; the enumeration of every face is the fallback. ``face``
    (optional, n roles: -1 at lo, 0 free, +1 at hi) is where the active set starts, and is set
    to the face it settles on: a sequence of similar problems (Gauss-Newton's steps) starts each
    from the last one's face (left as it was where the enumeration decides). The answer is the
    same from any start that settles on the same face (it is solved from that face alone).

    Raises:
        numpy.linalg.LinAlgError: no face's system is regular."""
    return np.array(box_qp_floats(hess.tolist(), g.tolist(), lo.tolist(), hi.tolist(), face))


def box_qp_floats(
    hess: list[list[float]], g: list[float], lo: list[float], hi: list[float], face: list[int] | None = None
) -> list[float]:
    """:func:`box_qp` on lists of floats (the same numbers): the minimiser as a list.

    Raises:
        numpy.linalg.LinAlgError: no face's system is regular."""
    n = len(g)
    hl = [row[:] for row in hess]
    ridge = 1e-13 * max(max([abs(row[i]) for i, row in enumerate(hl)]), 1e-300)
    for i, row in enumerate(hl):
        row[i] += ridge
    held = [0] * n if face is None else face[:]  # -1 at lo, +1 at hi, 0 free
    above, below = [], []  # the bounds widened by 1e-12 of the box's width (1e-300 at least)
    for a, b in zip(lo, hi, strict=True):
        e = b - a
        e = 1e-12 * (1e-300 if 1e-300 > e else e)  # (max(e, 1e-300))
        above.append(b + e)
        below.append(a - e)
    g_tol = None  # the multipliers' tolerance, once a joint is held
    seen = set()
    for _ in range(8):  # Python floats: a few variables
        key = tuple(held)
        if key in seen:
            break
        seen.add(key)
        if 1 in held or -1 in held:
            free = [i for i in range(n) if held[i] == 0]
            fixed = [i for i in range(n) if held[i] != 0]
            x = [hi[i] if held[i] == 1 else lo[i] for i in range(n)]
            if free:
                rhs = [-g[i] - sum([hl[i][j] * x[j] for j in fixed]) for i in free]
                sol = solve_small4([[hl[i][j] for j in free] for i in free], rhs)
                if sol is None:
                    break
                for k, i in enumerate(free):
                    x[i] = sol[k]
        else:  # (no joint held: the whole system, -g - 0 = -g)
            free, fixed = list(range(n)), []
            whole = solve_small4(hl, [-v for v in g])
            if whole is None:
                break
            x = whole
        moved = False
        for i in free:
            if x[i] > above[i]:
                held[i], moved = 1, True
            elif x[i] < below[i]:
                held[i], moved = -1, True
        if moved:
            continue
        wrong = False
        if fixed:  # at lo the multiplier is the gradient (>= 0), at hi its negative
            if g_tol is None:
                g_tol = 1e-12 * (max(map(abs, g)) + 1e-300)
            for i, grad in zip(fixed, dots([(hl[i], x) for i in fixed], n), strict=True):
                if (grad + g[i]) * held[i] > g_tol:
                    held[i], wrong = 0, True
        if not wrong:
            if face is not None:
                face[:] = held
            return _clipped(x, lo, hi)
    settled = _primal_active_set(hl, g, lo, hi, 1e-12 * (max(map(abs, g)) + 1e-300))
    if settled is not None:
        x, held = settled
        if face is not None:
            face[:] = held
        return _clipped(x, lo, hi)
    return _every_face(np.array(hess), np.array(g), np.array(lo), np.array(hi)).tolist()


def _clipped(x: list[float], lo: list[float], hi: list[float]) -> list[float]:
    """[min(max(v, a), b)] of x in the box, the same floats (NaN and signed zeros as min and max
    give them) without a Python call per entry."""
    out = []
    for v, a, b in zip(x, lo, hi, strict=True):
        v = a if a > v else v
        out.append(b if b < v else v)
    return out


def _every_face(hess: np.ndarray, g: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """:func:`box_qp`'s fallback: the stationary point of every face at once, the best inside."""
    n = g.size
    ridge = 1e-13 * max(float(np.max(np.abs(np.diag(hess)))), 1e-300)
    h = hess + ridge * np.eye(n)
    roles, free_rows = _faces(n)
    eye = np.eye(n)
    sys_ = np.where(free_rows, h, eye)
    bound = np.where(roles == 1, hi, lo)
    face_rhs = np.where(roles == 0, -g, bound)
    xs = np.linalg.solve(sys_, face_rhs[:, :, None])[:, :, 0]
    slack = 1e-12 * np.maximum(hi - lo, 1e-300)
    inside = np.all((xs >= lo - slack) & (xs <= hi + slack), axis=1) & np.all(np.isfinite(xs), axis=1)
    if not inside.any():
        raise np.linalg.LinAlgError("no face of the box has a stationary point in it")
    xs = np.minimum(np.maximum(xs[inside], lo), hi)
    value = 0.5 * np.einsum("ki,ij,kj->k", xs, hess, xs) + xs @ g
    return xs[int(np.argmin(value))]


def _every_face_floats(
    hess: list[list[float]], g: list[float], lo: list[float], hi: list[float]
) -> list[float]:
    """:func:`_every_face` on lists of floats (the compiled fit's call back)."""
    return _every_face(np.array(hess), np.array(g), np.array(lo), np.array(hi)).tolist()


def _primal_active_set(
    hl: list[list[float]], gl: list[float], lo: list[float], hi: list[float], g_tol: float
) -> tuple[list[float], list[int]] | None:
    """:func:`box_qp`'s second try, where its quick active set cycles (a held joint's multiplier
    at rounding level, matrix:50010 at every one of its 60 steps): the primal active-set method
    with feasible iterates (each step to the face's minimiser or to the first bound it meets,
    which is then held; at a face's minimiser the one held joint whose multiplier is most wrong
    is freed), which ends for a positive definite ``hl`` (the ridged Hessian). Plain floats;
    returns (x, roles) or None where a face's system is singular or it has not ended in
    :data:`_ACTIVE_SET_STEPS` steps (the enumeration of every face decides then)."""
    n = len(gl)
    x = [min(max(0.0, a), b) for a, b in zip(lo, hi, strict=True)]  # (0 is in Gauss-Newton's box)
    held = [-1 if x[i] <= lo[i] else 1 if x[i] >= hi[i] else 0 for i in range(n)]
    for _ in range(_ACTIVE_SET_STEPS):
        free = [i for i in range(n) if held[i] == 0]
        target = x[:]
        if free:
            fixed = [j for j in range(n) if held[j] != 0]
            rhs = [-gl[i] - sum(hl[i][j] * x[j] for j in fixed) for i in free]
            sol = solve_small([[hl[i][j] for j in free] for i in free], rhs)
            if sol is None:
                return None
            for k, i in enumerate(free):
                target[i] = sol[k]
        alpha, block = 1.0, -1
        for i in free:  # the ratio test: the first bound the step to the minimiser meets
            step = target[i] - x[i]
            if step > 0.0 and x[i] + step > hi[i]:
                a = (hi[i] - x[i]) / step
            elif step < 0.0 and x[i] + step < lo[i]:
                a = (lo[i] - x[i]) / step
            else:
                continue
            if a < alpha:
                alpha, block = a, i
        if block >= 0:
            x = [xi + alpha * (ti - xi) for xi, ti in zip(x, target, strict=True)]
            x[block] = hi[block] if target[block] > x[block] else lo[block]
            held[block] = 1 if x[block] >= hi[block] else -1
            continue
        x = target
        worst, which = g_tol, -1
        for i in range(n):  # at lo the multiplier is the gradient (>= 0), at hi its negative
            if held[i] != 0:
                wrong = (sum(hl[i][j] * x[j] for j in range(n)) + gl[i]) * held[i]
                if wrong > worst:
                    worst, which = wrong, i
        if which < 0:
            return x, held
        held[which] = 0
    return None


_ACTIVE_SET_STEPS = 30


def _approximate(residual: float, d, lo, hi) -> tuple[str, str]:
    at = []
    if np.any(d >= hi * (1.0 - 1e-9)):
        at.append("some joints at their stiffest")
    if np.any(d <= lo * (1.0 + 1e-9)):
        at.append("some joints at their softest")
    where = f" ({', '.join(at)})" if at else ""
    return "approximate", (
        "the target matrix is matched in the least-squares sense only: relative compliance "
        f"error {residual:.3g} (Frobenius){where}; a 4-joint arm sets only 4 of the 6 entries "
        "of a 3x3 stiffness; compare principal_stiffness with target_principal_stiffness"
    )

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
from exoserve.planning.context import PlanContext
from exoserve.planning.objectives import PlanObjective, in_scaled_compliances
from exoserve.planning.plans import MATRIX_TOLERANCE
from exoserve.planning.problem import UNSTABLE, Point, Solution
from exoserve.planning.qp import Objective, SolverError
from exoserve.planning.targets import MatrixTarget
from exoserve.stiffness.joint_space import is_stable

_TRIU = ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))
_TRIU_W = np.array([1.0, 1.0, 1.0, np.sqrt(2.0), np.sqrt(2.0), np.sqrt(2.0)])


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
        sol = solve_joints(ctx, p, target, in_scaled_compliances(p, objective))
        if p.model == "joints":
            return sol
        full = solve_full(ctx, p, target, 1.0 / np.array(sol.s))
        full.iterations += sol.iterations
        return full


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
    if rank < ctx.h:  # the least-squares optima form a set: pick by the secondary objective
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


def solve_full(ctx: PlanContext, p: Point, target: MatrixTarget, d0: np.ndarray) -> Solution:
    """Gauss-Newton on the weighted compliance entries of J (D + H)^-1 J^T, from the joints
    model's optimum d0 [N m/rad]; a local least-squares match (each step a proxsuite QP)."""
    lo, hi, h, jac = p.d_lo, p.d_hi, p.coupling, p.jacobian
    if not is_stable(hi, h):
        return Solution.of_stiffness(hi, "unstable", UNSTABLE)
    b_t = target.compliance
    t = np.array([w * b_t[i, j] for w, (i, j) in zip(_TRIU_W, _TRIU, strict=True)])
    norm = float(np.linalg.norm(t))

    def resid(d):
        inv = np.linalg.inv(h + np.diag(d))
        g = jac @ inv  # column i: J M^-1 e_i
        bc = g @ jac.T
        r = np.array([w * bc[i, j] for w, (i, j) in zip(_TRIU_W, _TRIU, strict=True)]) - t
        a = -np.array([w * g[i] * g[j] for w, (i, j) in zip(_TRIU_W, _TRIU, strict=True)])
        return r / norm, a / norm

    d = np.minimum(np.maximum(d0, lo), hi)
    if not is_stable(d, h):
        d = hi.copy()
    iters = 0
    r, a = resid(d)
    while iters < ctx.max_iterations:
        deadline.check(d)  # d is stable
        iters += 1
        try:
            step = ctx.qp.solve(a.T @ a, a.T @ r, A=None, b=None, C=None, u=None, lo=lo - d, hi=hi - d)
        except SolverError:
            break
        f0 = float(r @ r)
        alpha = 1.0
        while alpha > 1e-8:
            trial = np.minimum(np.maximum(d + alpha * step, lo), hi)
            if is_stable(trial, h):
                r_t, a_t = resid(trial)
                if float(r_t @ r_t) <= f0:
                    break
            alpha *= 0.5
        else:
            break
        moved = float(np.abs(trial - d).max())
        d, r, a = trial, r_t, a_t
        if moved <= 1e-12 * float(np.abs(d).max()):
            break
    residual = float(np.linalg.norm(r))
    status, message = "ok", ""
    if residual > MATRIX_TOLERANCE:
        status, message = _approximate(residual, d, lo, hi)
    return Solution.of_stiffness(d, status, message, iters, residual)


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

r"""The ``min_stiffness`` target: lower bounds k_j [N/m] along several unit directions c_j.

Its piece of the problem, in the joint stiffnesses D [N m/rad]: for each j,
:math:`\varphi_j(D) = w_j^T (D + H)^{-1} w_j \le 1/k_j` with w_j = J^T c_j (convex in D), with
the stability margin; a bound that even the stiffest joints cannot meet is relaxed to what they
reach (``saturated_high``). Solved by the log-barrier method (:mod:`exoserve.planning.barrier`)
with either objective.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg.lapack import dpotrf as _potrf
from scipy.linalg.lapack import dpotrs as _potrs

from exoserve.planning import barrier
from exoserve.planning.context import PlanContext
from exoserve.planning.objectives import PlanObjective, smooth_terms
from exoserve.planning.plans import EDGE_TOLERANCE
from exoserve.planning.problem import UNSTABLE, Point, Solution, acting
from exoserve.planning.targets import MinStiffnessTarget
from exoserve.stiffness.joint_space import compliance_along, is_stable


class MinStiffnessTask:
    """Stiffness at least k_j along each direction c_j."""

    keeps_margin_when_stopped = True

    @staticmethod
    def check(ctx: PlanContext, target: MinStiffnessTarget) -> None:
        """Every bound [N/m] within the configured range."""
        ctx.check_stiffness(np.atleast_1d(target.stiffness), "target.stiffness")

    @staticmethod
    def directions(p: Point, target: MinStiffnessTarget) -> tuple[np.ndarray, np.ndarray]:
        """(n, 3) unit directions and (n,) lower bounds [N/m]."""
        return target.directions, target.stiffness

    @staticmethod
    def solve(ctx: PlanContext, p: Point, target: MinStiffnessTarget, objective: PlanObjective) -> Solution:
        lo, hi, h = p.d_lo, p.d_hi, p.coupling
        if not is_stable(hi, h):
            return Solution.of_stiffness(hi, "unstable", UNSTABLE)
        ws = np.array([acting(wj, p.jacobian) for wj in target.directions @ p.jacobian])  # w_j = J^T c_j
        bounds = 1.0 / target.stiffness
        reach = np.array([compliance_along(hi, h, wj)[0] for wj in ws])  # least compliance
        unmet = reach > bounds * (1.0 + EDGE_TOLERANCE)
        status, message = "ok", ""
        if unmet.any():
            status = "saturated_high"
            message = "stiffness lower bounds above what this pose reaches: " + ", ".join(
                f"#{j}: {target.stiffness[j]:.6g} -> {1.0 / reach[j]:.6g} N/m" for j in np.flatnonzero(unmet)
            )
            bounds = np.maximum(bounds, reach * (1.0 + 1e-9))  # met, just, by the stiffest plan
        beta = p.beta
        margin = ctx.margin(p.model)
        if not is_stable(hi, h, margin):
            return Solution.of_stiffness(hi, "unstable", UNSTABLE)
        ws, bounds = _binding_somewhere(ws, bounds, lo, h, margin)
        # Python floats (barrier.solve_bounds): the same method as barrier.solve with
        # total_pressure or smooth's objective and AtLeastAlong, several times quicker at 4 joints
        if objective.previous is None:
            scale = float(beta @ hi)
            sol = barrier.solve_bounds(
                [float(x) / scale for x in beta], None, ws, bounds, lo=lo, hi=hi, h=h, margin=margin, start=hi
            )
        else:
            terms = smooth_terms(p, objective)  # type: ignore[arg-type]  # (a previous: LeastChange)
            cc, t, beta_rho = terms.cc, terms.t, terms.beta_rho
            scale = max(float(cc @ (hi - lo) ** 2), 1e-12)
            quadratic = ([float(x) for x in cc], [float(x) for x in t], scale)
            sol = barrier.solve_bounds(
                [float(x) for x in beta_rho],
                quadratic,
                ws,
                bounds,
                lo=lo,
                hi=hi,
                h=h,
                margin=margin,
                start=hi,
            )
        if not sol.converged:
            message = (message + "; " if message else "") + "the solver stopped before its tolerance"
        return Solution.of_stiffness(sol.d, status, message, sol.iterations)


def _binding_somewhere(
    ws: np.ndarray, bounds: np.ndarray, lo: np.ndarray, h: np.ndarray, margin: float
) -> tuple[np.ndarray, np.ndarray]:
    """The bounds phi_j(D) = w_j^T (D + H)^-1 w_j <= b_j [m/N] that some plan in the box and
    the margin could break (w_j [m/rad], lo [N m/rad], H [N m/rad], margin [N m/rad]); the
    others hold at every such plan, so they are left out of the barrier (fewer terms in each
    of its evaluations; the same optimum).

    Proved, not estimated: every plan D has D >= lo and D + H - mI >= 0 (the margin m). Where
    lo + H is positive definite, (D + H)^-1 <= (lo + H)^-1 (the inverse is operator-monotone
    decreasing), so phi_j(D) <= phi_j(lo); with m > 0, D + H >= mI gives phi_j(D) <= |w_j|^2/m.
    A bound above the lesser of the two (by 1e-9 of itself) never binds. At least one bound is
    kept (the barrier's problem keeps its form)."""
    m = h.copy()
    m.flat[:: h.shape[0] + 1] += lo
    chol, info = _potrf(m, lower=1, clean=1)
    most = np.einsum("ij,ij->i", ws, ws) / margin if margin > 0.0 else np.full(len(bounds), np.inf)
    if info == 0:  # lo + H positive definite: phi_j(lo) for every j, one factorisation
        at_lo = np.einsum("ij,ji->i", ws, _potrs(chol, ws.T, lower=1)[0])
        most = np.minimum(most, at_lo)
    keep = np.flatnonzero(most > bounds * (1.0 - 1e-9)).tolist()
    if len(keep) == len(bounds):
        return ws, bounds
    if not keep:
        keep = [int(np.argmax(most / bounds))]
    return ws[keep], bounds[keep]

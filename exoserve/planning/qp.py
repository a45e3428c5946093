r"""Sequential quadratic programming on joint compliances with proxsuite.

The planner's general problems (matrix targets, stiffness lower bounds, the ``smooth``
objective) are

.. math::

    \min_x f(x) \quad\text{s.t.}\quad A x = b,\ C x \le u,\ x_{lo} \le x \le x_{hi},

with x the joint compliances scaled to ``x = s / s_max`` and a separable f (diagonal Hessian).
Each step solves the convex QP of f's second-order model (exact Newton for a convex f,
Gauss-Newton for a sum of squares) with proxsuite's dense solver; one solver object is kept per
problem shape and warm-started with the previous result.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import proxsuite

from exoserve import deadline
from exoserve.errors import ExoserveError

_proxqp = proxsuite.proxqp
_INF = 1e20
# proxsuite's iteration caps: outer (proximal) iterations and inner (semi-smooth Newton) ones
# per outer iteration. Each inner iteration of these 4-variable problems costs a few
# microseconds; uncapped (10,000 x 1,500), an ill-conditioned least-squares step (condition
# number ~1e13) once ran 1.7 s in one native call, holding the GIL. Capped, one call stays
# below about a millisecond (bench/bench_bounded.py), so a plan's deadline is checked at least
# that often; a capped solve returns its last iterate, projected on the box (an inexact step
# that the callers' line searches and residual checks judge).
MAX_OUTER_ITERATIONS = 100
MAX_INNER_ITERATIONS = 10
# SQP steps (in scaled compliance) shorter than this are taken without a line search.
FULL_STEP = 1e-3


class SolverError(ExoserveError):
    """The QP solver failed on a problem that should be solvable (a bug, not bad input)."""


_SOLVED = _proxqp.QPSolverOutput.PROXQP_SOLVED
_MAX_ITER = _proxqp.QPSolverOutput.PROXQP_MAX_ITER_REACHED


class Objective:
    """A separable objective of the scaled compliances x: gradient and diagonal Hessian."""

    def derivatives(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError

    def value(self, x: np.ndarray) -> float:
        raise NotImplementedError

    def values(self, xs: np.ndarray) -> np.ndarray:
        """:meth:`value` at each row of xs (m, n), at once."""
        return np.array([self.value(x) for x in xs])

    def nonconvex(self, x: np.ndarray) -> bool:
        """True if some variable sits where the objective is not locally convex."""
        return False

    def unconstrained_minimiser(self, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """A start point: the per-variable minimiser on the box (default: the upper bound)."""
        return hi.copy()


class InverseSum(Objective):
    """f(x) = sum_i c_i / x_i with c >= 0: the total pressure up to a constant (exact Newton)."""

    def __init__(self, c: np.ndarray) -> None:
        self.c = c / max(float(np.sum(c)), 1e-300)

    def derivatives(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        inv = 1.0 / x
        g = -self.c * inv * inv
        return g, -2.0 * g * inv

    def value(self, x: np.ndarray) -> float:
        return float((self.c / x).sum())

    def values(self, xs: np.ndarray) -> np.ndarray:
        return (self.c / xs).sum(axis=1)


class SquaredResiduals(Objective):
    """f(x) = sum_k m_k (alpha_k + gam_k / x_{j(k)} - ref_k)^2 / scale^2, arrays shaped (K, h):
    the squared change of pressures affine in 1/x (Gauss-Newton Hessian)."""

    def __init__(
        self, alpha: np.ndarray, gam: np.ndarray, ref: np.ndarray, mask: np.ndarray, scale: float
    ) -> None:
        self.alpha, self.gam, self.ref = alpha / scale, gam / scale, ref / scale
        self.mask = mask

    def residuals(self, x: np.ndarray) -> np.ndarray:
        return (self.alpha + self.gam / x - self.ref) * self.mask

    def derivatives(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        inv = 1.0 / x
        r = self.residuals(x)
        dr = -self.gam * inv * inv * self.mask
        d2r = -2.0 * dr * inv
        # Gauss-Newton plus the positive part of the curvature term: a convex model that is
        # exact Newton wherever the objective is locally convex.
        curvature = np.maximum(2.0 * r * d2r, 0.0)
        return (2.0 * r * dr).sum(axis=0), (2.0 * dr * dr + curvature).sum(axis=0) + 1e-12

    def value(self, x: np.ndarray) -> float:
        r = self.residuals(x)
        return float((r * r).sum())

    def values(self, xs: np.ndarray) -> np.ndarray:
        r = self.residuals(xs[:, None, :])  # (m, K, h): each row's residuals, broadcast
        return (r * r).sum(axis=(1, 2))

    def nonconvex(self, x: np.ndarray) -> bool:
        """True if some variable sits where its term is not convex (its curvature < 0)."""
        inv = 1.0 / x
        r = self.residuals(x)
        dr = -self.gam * inv * inv * self.mask
        return bool(((2.0 * dr * dr - 4.0 * r * dr * inv).sum(axis=0) < 0.0).any())

    def unconstrained_minimiser(self, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """Per-variable minimiser on the box: the residuals are affine in y = 1/x, so the best
        y_j is a 1-D least-squares solution, clipped (a start point near the optimum)."""
        g, m = self.gam * self.mask, self.mask
        num = -np.sum(g * (self.alpha - self.ref) * m, axis=0)
        den = np.sum(g * g, axis=0)
        y = np.where(den > 0, num / np.where(den > 0, den, 1.0), 1.0 / hi)
        with np.errstate(divide="ignore"):
            x = np.where(y > 0, 1.0 / np.where(y > 0, y, 1.0), hi)
        return np.minimum(np.maximum(x, lo), hi)


@dataclass
class QPSolvers:
    """proxsuite dense QPs for n variables with a box. Every solve starts cold from a fresh
    solver, so a result depends on its problem only, never on earlier solves. ``exact`` says
    whether the last solve met its tolerance (False: it stopped at the iteration caps)."""

    n: int
    eps: float = 1e-12
    max_iter: int = MAX_OUTER_ITERATIONS
    max_iter_in: int = MAX_INNER_ITERATIONS
    exact: bool = True

    def solve(self, H, g, A, b, C, u, lo, hi, same_constraints: bool = False) -> np.ndarray:
        """Minimiser of 1/2 x'Hx + g'x s.t. Ax = b, Cx <= u, lo <= x <= hi.

        At the iteration caps the last iterate, projected on the box, is returned and
        :attr:`exact` is False.

        Raises:
            SolverError: proxsuite did not solve the QP (e.g. primal infeasible) or gave a
                non-finite iterate; callers turn it into an honest status, never an HTTP 500.
        """
        del same_constraints  # kept for callers; every solve is cold
        n_eq = 0 if A is None else A.shape[0]
        n_in = 0 if C is None else C.shape[0]
        l_in = None if C is None else np.full(n_in, -_INF)
        # Scale the objective to a unit Hessian: the minimiser is unchanged, the tolerance
        # eps_abs becomes meaningful whatever the objective's units.
        scale = float(np.abs(H).max())
        if scale > 0.0:
            H, g = H / scale, g / scale
        qp = _proxqp.dense.QP(self.n, n_eq, n_in, True)
        qp.settings.eps_abs = self.eps
        qp.settings.eps_rel = 0.0
        qp.settings.max_iter = self.max_iter
        qp.settings.max_iter_in = self.max_iter_in
        qp.init(H, g, A, b, C, l_in, u, lo, hi, compute_preconditioner=False)
        qp.solve()
        status = qp.results.info.status
        if status == _SOLVED:
            self.exact = True
        elif status == _MAX_ITER:
            self.exact = False
        else:
            raise SolverError(f"proxsuite: {status}")
        x = np.asarray(qp.results.x)
        if not np.all(np.isfinite(x)):
            raise SolverError(f"proxsuite: a non-finite iterate ({status})")
        self.last_duals = np.array(qp.results.z[:n_in]) if n_in else np.zeros(0)
        return np.minimum(np.maximum(x, lo), hi)

    def sqp(
        self,
        obj: Objective,
        A,
        b,
        C,
        u,
        lo,
        hi,
        x0: np.ndarray,
        max_iterations: int = 60,
        tolerance: float = 1e-9,
    ) -> tuple[np.ndarray, int]:
        """Minimise ``obj`` s.t. A x = b, C x <= u, lo <= x <= hi, starting from x0.

        Each step solves the QP of obj's convex second-order model; the step to its solution is
        shortened by Armijo backtracking (every point between two feasible points is feasible,
        the constraints being linear), so the objective decreases monotonically.
        Returns (x, iterations).

        Raises:
            deadline.TimedOut: the plan's deadline passed; ``best`` is the current iterate x
                (feasible for the box, in this solver's scaled variables).
        """
        x = x0
        f = obj.value(x)
        for it in range(1, max_iterations + 1):
            deadline.check(x)
            grad, hess = obj.derivatives(x)
            x_qp = self.solve(
                np.diag(hess), grad - hess * x, A, b=b, C=C, u=u, lo=lo, hi=hi, same_constraints=it > 1
            )
            d = x_qp - x
            size = float(np.abs(d).max())
            if size < tolerance:
                return x_qp, it
            slope = float(grad @ d)
            alpha = 1.0
            x_new, f_new = x_qp, obj.value(x_qp)
            # The first step lands on the feasible set (x0 need not be on it); small steps are
            # Newton's local regime and are taken whole; larger ones are searched (Armijo).
            if it > 1 and size > FULL_STEP:
                while f_new > f + 1e-4 * alpha * slope and alpha > 1e-6:
                    alpha *= 0.5
                    x_new = x + alpha * d
                    f_new = obj.value(x_new)
            x, f = x_new, f_new
            if alpha * size < tolerance:
                return x, it
        return x, max_iterations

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

from dataclasses import dataclass, field

import numpy as np
import proxsuite

from exoserve.errors import ExoserveError

_proxqp = proxsuite.proxqp
_INF = 1e20


class SolverError(ExoserveError):
    """The QP solver failed on a problem that should be solvable (a bug, not bad input)."""


class Objective:
    """A separable objective of the scaled compliances x: gradient and diagonal Hessian."""

    def derivatives(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError

    def value(self, x: np.ndarray) -> float:
        raise NotImplementedError


class InverseSum(Objective):
    """f(x) = sum_i c_i / x_i with c >= 0: the total pressure up to a constant (exact Newton)."""

    def __init__(self, c: np.ndarray) -> None:
        self.c = c / max(float(np.sum(c)), 1e-300)

    def derivatives(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        inv = 1.0 / x
        g = -self.c * inv * inv
        return g, -2.0 * g * inv

    def value(self, x: np.ndarray) -> float:
        return float(np.sum(self.c / x))


class SquaredResiduals(Objective):
    """f(x) = sum_k m_k (alpha_k + gam_k / x_{j(k)} - ref_k)^2 / scale^2, arrays shaped (K, h):
    the squared change of pressures affine in 1/x (Gauss-Newton Hessian)."""

    def __init__(self, alpha: np.ndarray, gam: np.ndarray, ref: np.ndarray, mask: np.ndarray,
                 scale: float) -> None:
        self.alpha, self.gam, self.ref = alpha / scale, gam / scale, ref / scale
        self.mask = mask

    def residuals(self, x: np.ndarray) -> np.ndarray:
        return (self.alpha + self.gam / x - self.ref) * self.mask

    def derivatives(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        inv = 1.0 / x
        r = self.residuals(x)
        dr = -self.gam * inv * inv * self.mask
        return np.sum(2.0 * r * dr, axis=0), np.sum(2.0 * dr * dr, axis=0) + 1e-12

    def value(self, x: np.ndarray) -> float:
        return float(np.sum(self.residuals(x) ** 2))


@dataclass
class QPSolvers:
    """Warm-started proxsuite dense QPs, one per (n_eq, n_in), for n variables with a box."""

    n: int
    eps: float = 1e-10
    solvers: dict[tuple[int, int], object] = field(default_factory=dict)

    def solve(self, H, g, A, b, C, u, lo, hi, same_constraints: bool = False) -> np.ndarray:
        """Minimiser of 1/2 x'Hx + g'x s.t. Ax = b, Cx <= u, lo <= x <= hi.

        ``same_constraints``: A, b, C, u, lo, hi are those of the previous call of this shape
        (an SQP step), so only H and g are sent to the solver.
        """
        key = (0 if A is None else A.shape[0], 0 if C is None else C.shape[0])
        l_in = None if C is None else np.full(C.shape[0], -_INF)
        qp = self.solvers.get(key)
        if qp is None:
            qp = _proxqp.dense.QP(self.n, key[0], key[1], True)
            qp.settings.eps_abs = self.eps
            qp.settings.eps_rel = 0.0
            qp.settings.max_iter = 10_000
            qp.init(H, g, A, b, C, l_in, u, lo, hi, compute_preconditioner=False)
            qp.solve()  # the first solve is cold: there is no previous result to start from
            qp.settings.initial_guess = _proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
            self.solvers[key] = qp
        else:
            if same_constraints:
                qp.update(H=H, g=g, update_preconditioner=False)
            else:
                qp.update(H=H, g=g, A=A, b=b, C=C, l=l_in, u=u, l_box=lo, u_box=hi,
                          update_preconditioner=False)
            qp.solve()
        if qp.results.info.status != _proxqp.QPSolverOutput.PROXQP_SOLVED:
            # A stale warm start can stall: retry cold once before giving up.
            qp.settings.initial_guess = _proxqp.InitialGuess.NO_INITIAL_GUESS
            qp.solve()
            qp.settings.initial_guess = _proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
            if qp.results.info.status != _proxqp.QPSolverOutput.PROXQP_SOLVED:
                raise SolverError(f"proxsuite: {qp.results.info.status}")
        return np.minimum(np.maximum(qp.results.x, lo), hi)

    def sqp(self, obj: Objective, A, b, C, u, lo, hi, x0: np.ndarray,
            max_iterations: int = 60, tolerance: float = 1e-9) -> tuple[np.ndarray, int]:
        """Minimise ``obj`` s.t. A x = b, C x <= u, lo <= x <= hi from x0; (x, iterations)."""
        x = x0
        for it in range(1, max_iterations + 1):
            grad, hess = obj.derivatives(x)
            x_new = self.solve(np.diag(hess), grad - hess * x, A, b, C, u, lo, hi,
                               same_constraints=it > 1)
            step = float(np.max(np.abs(x_new - x)))
            x = x_new
            if step < tolerance:
                return x, it
        return x, max_iterations

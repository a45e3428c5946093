"""What every task of the planner shares: the prepared point, a solution, the messages.

A :class:`Point` is one pose prepared for planning (the torque command, the joint boxes, the
coupling H of the stiffness model); a :class:`Solution` is what a task returns, in the joint
compliances s = 1/Kq [rad/(N m)]; :func:`exoserve.planning.forward.finish` turns it into a
:class:`~exoserve.planning.plans.PlanResult` through the forward model.
Units: rad, m, N m, N m/rad, kPa; the robot base frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from exoserve.errors import SingularConfiguration
from exoserve.model.joint import JointInterval
from exoserve.planning.barrier import Batched
from exoserve.planning.plans import SINGULAR_DIRECTION, SINGULAR_WEIGHT
from exoserve.stiffness.joint_space import compliance_along


@dataclass(slots=True)
class Point:
    """What every solve needs at one point: angles, kinematics, torque command, joint boxes."""

    q: list[float]
    position: np.ndarray
    jacobian: np.ndarray
    tau: np.ndarray
    intervals: list[JointInterval]
    clamp: dict[int, tuple[float, float]]  # infeasible joint -> its closest pressures
    s_lo: list[float]  # joint compliance box [rad/(N m)]
    s_hi: list[float]
    coupling: np.ndarray  # H [N m/rad] of the stiffness model (zero for "joints")
    model: str
    band_force: np.ndarray | None
    band_direction: np.ndarray | None = None  # unit hand -> anchor, for a band target

    # Built when first used (the joints model's closed form works in s and needs none of them;
    # plain properties: functools.cached_property takes a lock when it first computes, in 3.11).
    _d_lo: np.ndarray | None = None
    _d_hi: np.ndarray | None = None
    _beta: np.ndarray | None = None

    @property
    def d_lo(self) -> np.ndarray:
        """Joint stiffness box, lower ends [N m/rad]."""
        if self._d_lo is None:
            self._d_lo = 1.0 / np.array(self.s_hi)
        return self._d_lo

    @property
    def d_hi(self) -> np.ndarray:
        """Joint stiffness box, upper ends [N m/rad]."""
        if self._d_hi is None:
            self._d_hi = 1.0 / np.array(self.s_lo)
        return self._d_hi

    @property
    def beta(self) -> np.ndarray:
        """d(pa + pb)/dKq per joint [kPa per N m/rad]."""
        if self._beta is None:
            self._beta = np.array([(1.0 + iv.v) / iv.sigma for iv in self.intervals])
        return self._beta


@dataclass(slots=True)
class Solution:
    """A task's answer: the joint compliances s [rad/(N m)], its status and message, the
    solver's iterations and (matrix targets) the relative compliance residual."""

    s: list[float]
    status: str
    message: str
    iterations: int = 0
    residual: float | None = None

    @classmethod
    def of_stiffness(
        cls, d: np.ndarray, status: str, message: str, iterations: int = 0, residual: float | None = None
    ) -> Solution:
        """The solution at joint stiffnesses d [N m/rad] (s = 1/d)."""
        return cls(
            s=(1.0 / d).tolist(), status=status, message=message, iterations=iterations, residual=residual
        )


UNSTABLE = (
    "no pressures give a stable equilibrium here: gravity and the hand load soften the arm more "
    "than the stiffest muscles stiffen it (K = diag(Kq) + H is not positive definite); the "
    "stiffest pressures are returned and no Cartesian stiffness is reported"
)


def moves_along(w: np.ndarray, jacobian: np.ndarray) -> bool:
    """Whether the hand can move along c, given w = J^T c [m/rad] (see SINGULAR_WEIGHT)."""
    return float(np.abs(w).max()) > SINGULAR_WEIGHT * float(np.abs(jacobian).max())


def acting(w: np.ndarray, jacobian: np.ndarray) -> np.ndarray:
    """w = J^T c [m/rad] with the joints that cannot move the hand along c zeroed (|w_i| at
    most SINGULAR_WEIGHT of the Jacobian's largest entry: subnormal weights made NaN plans).

    Raises:
        SingularConfiguration: no joint moves the hand along c."""
    tiny = SINGULAR_WEIGHT * float(np.abs(jacobian).max())
    if not float(np.abs(w).max()) > tiny:
        raise SingularConfiguration(SINGULAR_DIRECTION)
    return np.where(np.abs(w) <= tiny, 0.0, w)


def total_pressure(beta: np.ndarray, scale: float):
    """The total pressure beta.D / scale as a barrier objective: (value, gradient, Hessian)."""
    zero = np.zeros((beta.size, beta.size))

    def value(d: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        return float(beta @ d) / scale, beta / scale, zero

    return value


def at_least(h: np.ndarray, w: np.ndarray, b: float):
    """The constraint phi(D)/b - 1 <= 0 (stiffness along w = J^T c at least 1/b [N/m]) with
    its gradient -y^2/b and Hessian 2 (y y^T o (D + H)^-1)/b (docs/model.md §5b)."""

    def g(d: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        phi, y, inv = compliance_along(d, h, w)
        return phi / b - 1.0, -(y * y) / b, 2.0 * np.outer(y, y) * inv / b

    return g


class AtLeastAlong(Batched):
    """The constraints phi_j(D)/b_j - 1 <= 0 along every row w_j of ``ws`` (m, n) [m/rad],
    b_j [m/N] (:func:`at_least` for each, from one inverse of D + H): a
    :class:`exoserve.planning.barrier.Batched` of values (m,), gradients (m, n), Hessians
    (m, n, n)."""

    def __init__(self, h: np.ndarray, ws: np.ndarray, bs: np.ndarray) -> None:
        self.h, self.ws, self.bs = h, ws, np.asarray(bs, float)
        self.count = int(ws.shape[0])

    def __call__(self, d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        inv = np.linalg.inv(self.h + np.diag(d))
        y = self.ws @ inv  # (m, n): row j is (D + H)^-1 w_j (inv is symmetric)
        phi = np.einsum("ij,ij->i", self.ws, y)
        scale = 1.0 / self.bs
        hess = (2.0 * scale)[:, None, None] * (y[:, :, None] * y[:, None, :]) * inv
        return phi * scale - 1.0, -(y * y) * scale[:, None], hess

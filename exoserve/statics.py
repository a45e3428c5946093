r"""Nonlinear static equilibrium at fixed pressures, and how far the linear stiffness holds.

At fixed pressures p the arm rests where the muscles, gravity and the user's hand force F_u
balance (docs/model.md §5b):

.. math::

    r(q) = \tau_m(q, p) - G(q) + J(q)^T F_u = 0, \qquad
    \partial r/\partial q = -(\mathrm{diag}(K_q) + \partial G/\partial q - \partial (J^T F_u)/\partial q)

(the muscles' exact quadratic forces, Pinocchio's G and J). :func:`equilibrium` solves it by
Newton's method from the planned configuration. :func:`push_range` pushes the hand along a
unit direction c with growing force and reports how far [m] it can be pushed before the
secant stiffness F / (c . dX) leaves a band around the planned (tangent) stiffness: the range
in which the user feels the stiffness the plan promises.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from exoserve.exoskeleton import Arm
from exoserve.robot import load_stiffness


class Equilibrium(NamedTuple):
    """q [rad] where the arm rests, the hand position there [m], and whether Newton converged
    (False also where the push drives a joint out of its actuation range)."""

    q: np.ndarray
    position: np.ndarray
    converged: bool


def equilibrium(
    arm: Arm, q0: np.ndarray, pa: np.ndarray, pb: np.ndarray, user_force: np.ndarray, iterations: int = 40
) -> Equilibrium:
    """Static equilibrium [rad] near q0 at pressures pa, pb [kPa] under the user's constant hand
    force [N] (base frame)."""
    joint = arm.joints.stacked()
    q = np.array(q0, float)
    for _ in range(iterations):
        if np.any(q < joint.qmin) or np.any(q > joint.qmax):
            return Equilibrium(q, arm.chain.position(q), False)
        statics = arm.chain.statics(q)
        kin = statics.kinematics
        torque, kq = joint.torque_and_stiffness(q, pa, pb)
        residual = torque - kin.gravity + kin.jacobian.T @ user_force
        if float(np.abs(residual).max()) < 1e-12:
            return Equilibrium(q, kin.position, True)
        k = np.diag(kq) + statics.gravity_stiffness - load_stiffness(kin.jacobian, statics.axes, user_force)
        q = q + np.linalg.solve(k, residual)
    return Equilibrium(q, arm.chain.position(q), False)


class PushRange(NamedTuple):
    """How far the planned stiffness holds along c.

    Attributes:
        displacement: the hand's travel along c [m] at which the secant stiffness first leaves
            the band (the smaller of pushing along +c and -c).
        force: the push [N] that gives that travel.
        limited: True where the band was not left before the search's limits (the joint ranges
            or ``max_force``): the stiffness holds at least that far.
    """

    displacement: float
    force: float
    limited: bool


def push_range(
    arm: Arm,
    q0: np.ndarray,
    pa: np.ndarray,
    pb: np.ndarray,
    device_force: np.ndarray | None,
    c: np.ndarray,
    stiffness: float,
    band: float = 0.05,
    max_force: float = 200.0,
) -> PushRange:
    """Travel [m] along unit c (both senses) before the secant stiffness of the nonlinear
    statics leaves ``stiffness`` [N/m] x (1 +- band); pressures [kPa] held, the device's force
    [N] in the torque command held as the user's counter-force."""
    base = np.zeros(3) if device_force is None else -np.asarray(device_force, float)
    x0 = equilibrium(arm, q0, pa, pb, base).position
    best = PushRange(np.inf, np.inf, True)
    for sign in (1.0, -1.0):

        def secant_ok(force: float, sign=sign) -> tuple[bool, float, bool]:
            eq = equilibrium(arm, q0, pa, pb, base + sign * force * c)
            if not eq.converged:
                return False, np.nan, False
            travel = float(sign * c @ (eq.position - x0))
            if not travel > 0.0:
                return False, travel, True
            return abs(force / travel / stiffness - 1.0) <= band, travel, True

        low, high = 0.0, None
        force = 1e-3 * max(stiffness, 1.0)  # a first push of about a millimetre
        while force <= max_force:
            ok, _, _ = secant_ok(force)
            if not ok:
                high = force
                break
            low, force = force, force * 2.0
        if high is None:  # held up to the largest push
            _, travel, _ = secant_ok(low)
            candidate = PushRange(travel, low, True)
        else:
            for _ in range(30):  # bisection on the push [N]
                mid = 0.5 * (low + high)
                if secant_ok(mid)[0]:
                    low = mid
                else:
                    high = mid
            _, travel, _ = secant_ok(low)
            candidate = PushRange(travel if low > 0 else 0.0, low, False)
        if candidate.displacement < best.displacement:
            best = candidate
    return best

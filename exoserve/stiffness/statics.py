r"""Nonlinear static equilibrium at fixed pressures, and how far the linear stiffness holds.

At fixed pressures p the arm rests where the muscles, gravity and the user's hand force F_u
balance (docs/model.md §5b):

.. math::

    r(q) = \tau_m(q, p) - G(q) + J(q)^T F_u = 0, \qquad
    \partial r/\partial q = -(\mathrm{diag}(K_q) + \partial G/\partial q - \partial (J^T F_u)/\partial q)

(the muscles' exact quadratic forces, Pinocchio's G and J). :func:`equilibrium` solves it by
Newton's method from the planned configuration. :func:`push_range` pushes the hand along a
unit direction c with growing force, following the equilibrium branch the arm is in
(:func:`follow`), and reports how far [m] it can be pushed before the secant stiffness
F / (c . dX) leaves a band around the planned (tangent) stiffness, or before that equilibrium
is lost (the branch folds: the arm would snap to another), whichever comes first: the range in
which the user feels the stiffness the plan promises.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from exoserve.model.robot import load_stiffness
from exoserve.stiffness.exoskeleton import Arm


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
    """How far the planned stiffness holds along c, and where the equilibrium is lost.

    Attributes:
        displacement: the hand's travel along c [m] at which the secant stiffness first leaves
            the band, or the equilibrium is first lost (the smaller of pushing along +c and -c).
        force: the push [N] that gives that travel.
        limited: True where neither happened before the search's limits (the joint ranges or
            ``max_force``): the stiffness holds at least that far.
        lost: True where that limit is a loss of equilibrium (see ``lost_at``) before the
            secant leaves the band.
        sign: +1 where that limit is met pushing along +c, -1 against it.
        lost_at: the hand's travel [m] at the first loss of equilibrium, in either sense (the
            smaller): a push a little larger has no equilibrium near the one the arm is in (its
            branch folds, the tangent stiffness singular: the arm snaps to another); inf where
            the equilibrium holds to the search's limits both ways.
        lost_sign: the sense of that push (+1 along c, -1 against; 0 where none is lost).
    """

    displacement: float
    force: float
    limited: bool
    lost: bool = False
    sign: float = 1.0
    lost_at: float = float("inf")
    lost_sign: float = 0.0


# Largest change of any joint angle [rad] between two points of a followed equilibrium branch:
# smaller steps in force are taken until each Newton solve starts this close to its answer.
BRANCH_STEP = 0.01
# The smallest step in force before the branch counts as lost, as a fraction of the push
# followed [-] (a fold within that push is then located by the caller's bisection).
BRANCH_RESOLUTION = 1e-3
# Newton iterations of one step (each starts within BRANCH_STEP of its answer).
BRANCH_NEWTON = 15


def _stable(arm: Arm, q: np.ndarray, pa: np.ndarray, pb: np.ndarray, user_force: np.ndarray) -> bool:
    """Whether the equilibrium at q is stable: the tangent stiffness diag(Kq) + dG/dq -
    d(J^T F_u)/dq [N m/rad] positive definite."""
    statics = arm.chain.statics(q)
    _, kq = arm.joints.stacked().torque_and_stiffness(q, pa, pb)
    load = load_stiffness(statics.kinematics.jacobian, statics.axes, user_force)
    k = np.diag(kq) + statics.gravity_stiffness - load
    try:
        np.linalg.cholesky(0.5 * (k + k.T))
    except np.linalg.LinAlgError:
        return False
    return True


@dataclass
class _Known:
    """A push [N] along the followed direction and the equilibrium on the branch there."""

    force: float
    equilibrium: Equilibrium


class Branch(NamedTuple):
    """Where :func:`follow` got to: the equilibrium at the push asked for (None where the
    branch was lost before it), and whether it was lost at an end of a joint's actuation range
    (the search's limit, not a fold)."""

    equilibrium: Equilibrium | None
    at_range_end: bool = False


def follow(
    arm: Arm,
    start: Equilibrium,
    f_from: float,
    f_to: float,
    pa: np.ndarray,
    pb: np.ndarray,
    base: np.ndarray,
    direction: np.ndarray,
) -> Branch:
    """The equilibrium branch through ``start`` (at the user force base + f_from direction [N])
    followed to base + f_to direction: steps in force, each Newton solve from the last point,
    halved until it converges to a stable equilibrium within :data:`BRANCH_STEP` of it. The
    branch is lost where no such step is left before f_to: it folds (the tangent stiffness
    becomes singular and the arm snaps to another equilibrium), or it leaves a joint's range."""
    joint = arm.joints.stacked()
    f, q = f_from, start.q
    step = f_to - f_from
    tiny = max(BRANCH_RESOLUTION * abs(f_to - f_from), 1e-12 * max(abs(f_to), 1e-3))
    eq = start
    while f != f_to:
        nxt = f_to if abs(f_to - f) <= abs(step) else f + step
        user = base + nxt * direction
        trial = equilibrium(arm, q, pa, pb=pb, user_force=user, iterations=BRANCH_NEWTON)
        if (
            trial.converged
            and float(np.abs(trial.q - q).max()) <= BRANCH_STEP
            and _stable(arm, trial.q, pa, pb, user)
        ):
            f, q, eq = nxt, trial.q, trial
            step *= 2.0
            continue
        step *= 0.5
        if abs(step) < tiny:
            outside = bool(np.any(trial.q < joint.qmin) or np.any(trial.q > joint.qmax))
            return Branch(None, outside)
    return Branch(eq)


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
    statics leaves ``stiffness`` [N/m] x (1 +- band), or the equilibrium is lost, whichever
    comes first, and where the equilibrium is first lost; pressures [kPa] held, the device's
    force [N] in the torque command held as the user's counter-force. The push grows along the
    equilibrium branch the arm is in (:func:`follow`): a Newton solve from the planned
    configuration alone can land on another branch past a fold, where the arm would have
    snapped."""
    base = np.zeros(3) if device_force is None else -np.asarray(device_force, float)
    start = equilibrium(arm, q0, pa, pb, base)
    x0 = start.position
    best = PushRange(np.inf, np.inf, True)
    lost_at, lost_sign = np.inf, 0.0
    for sign in (1.0, -1.0):
        direction = sign * np.asarray(c, float)
        held = _Known(0.0, start)  # the largest push known to keep the band
        far = _Known(0.0, start)  # the largest push known to keep an equilibrium on the branch
        gone = [np.inf]  # the least push [N] known to lose it

        def reach(force: float, direction=direction, held=held, far=far, gone=gone) -> Branch:
            """The branch at this push, followed from the furthest point known below it."""
            known = held if force < far.force else far
            branch = follow(
                arm, known.equilibrium, known.force, f_to=force, pa=pa, pb=pb, base=base, direction=direction
            )
            if branch.equilibrium is not None and force > far.force:
                far.force, far.equilibrium = force, branch.equilibrium
            elif branch.equilibrium is None and not branch.at_range_end:
                gone[0] = min(gone[0], force)
            return branch

        def probe(force: float, held=held, sign=sign, reach=reach) -> str:
            """``ok`` (the secant is within the band at this push: it becomes the branch's
            new starting point), ``band`` (it is not), ``lost`` (the equilibrium is lost
            before it) or ``range`` (the branch leaves a joint's range before it)."""
            branch = reach(force)
            if branch.equilibrium is None:
                return "range" if branch.at_range_end else "lost"
            travel = float(sign * c @ (branch.equilibrium.position - x0))
            if travel > 0.0 and abs(force / travel / stiffness - 1.0) <= band:
                held.force, held.equilibrium = force, branch.equilibrium
                return "ok"
            return "band"

        high, why = None, "ok"
        force = 1e-3 * max(stiffness, 1.0)  # a first push of about a millimetre
        while force <= max_force:
            why = probe(force)
            if why != "ok":
                high = force
                break
            force = force * 2.0
        if high is not None:
            for _ in range(30):  # bisection on the push [N]
                mid = 0.5 * (held.force + high)
                result = probe(mid)
                if result != "ok":
                    high, why = mid, result
        low = held.force
        travel = float(sign * c @ (held.equilibrium.position - x0)) if low > 0 else 0.0
        limited = high is None or why == "range"  # held to the search's limits
        candidate = PushRange(travel, low, limited, why == "lost", sign)
        if candidate.displacement < best.displacement:
            best = candidate
        # the loss of equilibrium: the branch followed further, then a bisection on the push
        force = max(2.0 * far.force, 1e-3 * max(stiffness, 1.0))
        while gone[0] == np.inf and force <= max_force:
            if reach(force).equilibrium is None:
                break  # lost (or at a range end: no loss)
            force *= 2.0
        if gone[0] < np.inf:
            for _ in range(30):
                reach(0.5 * (far.force + gone[0]))
            where = float(sign * c @ (far.equilibrium.position - x0)) if far.force > 0 else 0.0
            if where < lost_at:
                lost_at, lost_sign = where, sign
    return best._replace(lost_at=lost_at, lost_sign=lost_sign)

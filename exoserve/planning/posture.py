r"""A reference posture for a hand position: inverse kinematics with a posture preference.

With 4 joints for a 3-D hand position the posture is redundant. The controllers (and the
stream's rendering session, :mod:`exoserve.planning.render`) plan at
:math:`q_{ref} = \arg\min |q - q_{pref}|^2` subject to :math:`X(q) = X` (and q within the
actuation ranges): Gauss-Newton steps :math:`\Delta q = J^+ (X - X(q)) + (I - J^+ J)(q_{pref} - q)`,
clipped onto the ranges. Planning the torque command at the sensed q instead makes every
posture of that hand position an equilibrium, and the redundant motion drifts
(docs/simulation.md).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from exoserve.stiffness.exoskeleton import Arm

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
# Damping [m^2/rad^2] of the least-squares inverse J^T (J J^T + lambda I)^-1 (near singularities).
DAMPING = 1e-8


class ReferencePosture:
    """IK toward a preferred posture ``preferred`` [rad] on ``arm``'s chain (its own Pinocchio
    ``Data``); ``iterations`` Gauss-Newton steps per solve (warm-started: 2 are plenty when the
    hand moves a few millimetres between solves)."""

    def __init__(self, arm: Arm, preferred: np.ndarray, iterations: int = 2) -> None:
        chain = arm.chain
        if not chain._identity:
            raise ValueError("the arm's chain must list its joints in the model's order")
        self.model, self.frame_id = chain.model, chain.frame_id
        self.data = self.model.createData()
        self.preferred = np.asarray(preferred, float).copy()
        self.lower, self.upper = arm.joints.qmin, arm.joints.qmax
        self.iterations = iterations
        self._eye_q, self._damp = np.eye(self.preferred.size), DAMPING * np.eye(3)

    def hand(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Hand position [m] and translational Jacobian (3, nq) [m/rad] at q [rad]."""
        model, data = self.model, self.data
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacement(model, data, self.frame_id)
        jac = pin.getFrameJacobian(model, data, self.frame_id, _LWA)[:3]
        return data.oMf[self.frame_id].translation, jac

    def solve(
        self,
        x: np.ndarray,
        start: np.ndarray,
        preferred: np.ndarray | None = None,
        iterations: int | None = None,
        step_tolerance: float = -1.0,
        max_move: float | None = None,
    ) -> tuple[np.ndarray, float]:
        """(q_ref [rad], residual |X(q_ref) - x| [m]) from ``start`` [rad] for hand position x [m],
        toward ``preferred`` [rad] (default: the one given at construction); at most
        ``iterations`` steps (default: the construction's), fewer once a step moves no joint by
        more than ``step_tolerance`` [rad] (default: never); ``max_move`` [rad]: each step
        scaled down so that no joint moves more (a trust region for far starts; default: none)."""
        pref = self.preferred if preferred is None else preferred
        q = np.minimum(np.maximum(np.asarray(start, float), self.lower), self.upper)
        free = np.ones(q.size, bool)
        for _ in range(self.iterations if iterations is None else iterations):
            position, jac = self.hand(q)
            jac = jac * free  # joints held at a range end take no part
            pinv = jac.T @ np.linalg.inv(jac @ jac.T + self._damp)
            null = (self._eye_q - pinv @ jac) * free
            step = pinv @ (x - position) + null @ (pref - q)
            if max_move is not None:
                largest = float(np.max(np.abs(step)))
                if largest > max_move:
                    step *= max_move / largest
            q_new = q + step
            out = (q_new < self.lower) | (q_new > self.upper)
            q_new = np.minimum(np.maximum(q_new, self.lower), self.upper)
            free &= ~out  # a joint that hits a range end stays there (an active set)
            moved = float(np.max(np.abs(q_new - q)))
            q = q_new
            if moved <= step_tolerance:
                break
        position, _ = self.hand(q)
        return q, float(np.linalg.norm(x - position))

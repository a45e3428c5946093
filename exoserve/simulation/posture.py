r"""A reference posture for a hand position: inverse kinematics with a posture preference.

With 4 joints for a 3-D hand position the posture is redundant. The controllers plan at
:math:`q_{ref} = \arg\min |q - q_{pref}|^2` subject to :math:`X(q) = X` (and q within the
actuation ranges): Gauss-Newton steps :math:`\Delta q = J^+ (X - X(q)) + (I - J^+ J)(q_{pref} - q)`,
clipped onto the ranges. Planning the torque command at the sensed q instead makes every
posture of that hand position an equilibrium, and the redundant motion drifts
(docs/simulation.md).
"""

from __future__ import annotations

import numpy as np

from exoserve.stiffness.exoskeleton import Arm

# Damping [m^2/rad^2] of the least-squares inverse J^T (J J^T + lambda I)^-1 (near singularities).
DAMPING = 1e-8


class ReferencePosture:
    """IK toward a preferred posture ``preferred`` [rad] on ``arm``'s chain."""

    def __init__(self, arm: Arm, preferred: np.ndarray, iterations: int = 3) -> None:
        self.chain = arm.chain
        self.preferred = np.asarray(preferred, float).copy()
        self.lower, self.upper = arm.joints.qmin, arm.joints.qmax
        self.iterations = iterations

    def solve(self, x: np.ndarray, start: np.ndarray) -> tuple[np.ndarray, float]:
        """(q_ref [rad], residual |X(q_ref) - x| [m]) from ``start`` [rad] for hand position x [m]."""
        q = np.clip(np.asarray(start, float), self.lower, self.upper)
        free = np.ones(q.size, bool)
        for _ in range(self.iterations):
            kin = self.chain.kinematics(q)
            err = x - kin.position
            jac = kin.jacobian * free  # joints held at a range end take no part
            pinv = jac.T @ np.linalg.inv(jac @ jac.T + DAMPING * np.eye(3))
            null = (np.eye(q.size) - pinv @ jac) * free
            step = pinv @ err + null @ (self.preferred - q)
            q_new = q + step
            out = (q_new < self.lower) | (q_new > self.upper)
            q = np.clip(q_new, self.lower, self.upper)
            free &= ~out  # a joint that hits a range end stays there (an active set)
        residual = float(np.linalg.norm(x - self.chain.position(q)))
        return q, residual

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

from operator import mul

import numpy as np
import pinocchio as pin

from exoserve.stiffness.exoskeleton import Arm
from exoserve.stiffness.inverse_dynamics import damped_gram_solve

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
        self._lower, self._upper = self.lower.tolist(), self.upper.tolist()
        self.iterations = iterations
        self._view()

    def _view(self) -> None:
        self._placement = self.data.oMf[self.frame_id]  # a reference into Data: the frame as placed
        # its translation [m]: an array over Data's memory, read without building it anew
        self._position = self._placement.translation

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        del state["_placement"], state["_position"]  # into this Data: made again for the copy's own
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._view()

    def hand(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Hand position [m] and translational Jacobian (3, nq) [m/rad] at q [rad]."""
        jac = pin.computeFrameJacobian(self.model, self.data, q, self.frame_id, _LWA)[:3]
        return self._placement.translation, jac

    def solve(
        self,
        x: np.ndarray,
        start: np.ndarray,
        preferred: np.ndarray | None = None,
        iterations: int | None = None,
        step_tolerance: float = -1.0,
        max_move: float | None = None,
    ) -> tuple[np.ndarray, float]:
        r"""(q_ref [rad], residual |X(q_ref) - x| [m]) from ``start`` [rad] for hand position x [m],
        toward ``preferred`` [rad] (default: the one given at construction); at most
        ``iterations`` steps (default: the construction's), fewer once a step moves no joint by
        more than ``step_tolerance`` [rad] (default: never); ``max_move`` [rad]: each step
        scaled down so that no joint moves more (a trust region for far starts; default: none).

        Each step is :math:`J^+ e + (I - J^+ J)\,d` with e = x - X(q), d = q_pref - q (both
        restricted to the free joints) and :math:`J^+ = J^T A^{-1}`, :math:`A = J J^T + \lambda I`,
        formed as :math:`d + J^T A^{-1} (e - J d)` on floats (one 3x3 solve, by its adjugate)."""
        qa = self.reference(x, start, preferred, iterations, step_tolerance=step_tolerance, max_move=max_move)
        pin.computeFrameJacobian(self.model, self.data, qa, self.frame_id, _LWA)
        pos = self._placement.translation
        return qa, float(np.linalg.norm(np.asarray(x, float) - pos))

    def reference(
        self,
        x: np.ndarray | list[float],
        start: np.ndarray,
        preferred: np.ndarray | None = None,
        iterations: int | None = None,
        step_tolerance: float = -1.0,
        max_move: float | None = None,
    ) -> np.ndarray:
        """:meth:`solve`'s q_ref [rad] alone, without its residual (one Pinocchio call fewer: the
        controllers' and the rendering session's per-frame path). The arguments are
        :meth:`solve`'s."""
        model, data, fid, position = self.model, self.data, self.frame_id, self._position
        pref = (self.preferred if preferred is None else np.asarray(preferred, float)).tolist()
        lower, upper = self._lower, self._upper
        q = [
            min(max(a, lo), hi)
            for a, lo, hi in zip(np.asarray(start, float).tolist(), lower, upper, strict=True)
        ]
        n = len(q)
        free = [True] * n
        xt = np.asarray(x, float).tolist()
        lam = DAMPING
        for _ in range(self.iterations if iterations is None else iterations):
            rows = pin.computeFrameJacobian(model, data, np.array(q), fid, _LWA)[:3].tolist()
            pos = position.tolist()
            if all(free):  # the common case: no joint has met a range end (the masks change nothing)
                d = [p - a for p, a in zip(pref, q, strict=True)]
            else:
                rows = [[c if f else 0.0 for c, f in zip(row, free, strict=True)] for row in rows]
                d = [(p - a) if f else 0.0 for p, a, f in zip(pref, q, free, strict=True)]
            if n == 4:  # an arm's four joints: sum()'s own order written out (0.0 + each product)
                d0, d1, d2, d3 = d
                r = [
                    xt[i] - pos[i] - (0.0 + row[0] * d0 + row[1] * d1 + row[2] * d2 + row[3] * d3)
                    for i, row in enumerate(rows)
                ]
            else:
                r = [xt[i] - pos[i] - sum(map(mul, rows[i], d)) for i in range(3)]
            y = damped_gram_solve(rows, r, lam)
            step = [d[j] + rows[0][j] * y[0] + rows[1][j] * y[1] + rows[2][j] * y[2] for j in range(n)]
            if max_move is not None:
                largest = max(abs(a) for a in step)
                if largest > max_move:
                    scale = max_move / largest
                    step = [a * scale for a in step]
            moved = 0.0
            for j in range(n):
                qj = q[j] + step[j]
                if qj < lower[j] or qj > upper[j]:  # a joint that hits a range end stays there
                    free[j] = False
                    qj = min(max(qj, lower[j]), upper[j])
                moved = max(moved, abs(qj - q[j]))
                q[j] = qj
            if moved <= step_tolerance:
                break
        return np.array(q)

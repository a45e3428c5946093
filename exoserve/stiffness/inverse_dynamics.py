r"""The torque the arm's own motion needs: inverse dynamics for a feedforward (docs/simulation.md).

The planner's torque command is quasi-static: :math:`Q = G(q) + J^T F_{dev}` holds the arm still
against gravity and the device's force on the hand. An arm that moves also needs

.. math::

    \tau_{ff} = M(q)\,\ddot q + C(q, \dot q)\,\dot q + D\,\dot q

(the inertia, the Coriolis and centrifugal terms and the joints' viscous damping D [N m s/rad]);
without it the user feels the arm's mass and damping on top of the rendered force. With
:math:`\tau_m = Q + \tau_{ff}` the muscles cancel those terms, as the paper's feedforward does
for gravity. :math:`\ddot q` must be the motion the scene *intends* (a trajectory, or a hand
acceleration a client knows); the measured acceleration fed back makes an algebraic loop.

:func:`inertia_coriolis_damping_torque` is RNEA(q, v, a) - G(q) + D v (Pinocchio's RNEA on a copy
of the chain without gravity, which is that difference in one call);
:func:`joint_motion_for_hand` turns an intended hand velocity [m/s] and acceleration [m/s^2]
into joint ones at q: :math:`\dot q = J^+ \dot X`, :math:`\ddot q = J^+(\ddot X - \dot J \dot q)`
(least-norm, damped pseudo-inverse: the redundant joint is given no motion of its own), plus,
where the caller knows it, a motion of the redundant joint's own (any joint velocity and
acceleration, projected onto the Jacobian's null space, :math:`(I - J^+ J)\,\dot q_n`: the
rendering session's reference posture moving along the redundant motion).
"""

from __future__ import annotations

import math
from operator import mul

import numpy as np
import pinocchio as pin

from exoserve.model.robot import Chain

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
# Damping [m^2/rad^2] of the least-squares inverse J^T (J J^T + lambda I)^-1 (near singularities).
PSEUDO_INVERSE_DAMPING = 1e-9


class InverseDynamics:
    """One arm chain's inverse dynamics with its own Pinocchio ``Data`` (not thread-safe).

    Args:
        chain: the arm's chain (joints in the model's order).
        damping: the joints' viscous damping D [N m s/rad] (a number, or one per joint).
    """

    def __init__(self, chain: Chain, damping: float | np.ndarray) -> None:
        if not chain._identity:
            raise ValueError("the arm's chain must list its joints in the model's order")
        self.model, self.frame_id = chain.model, chain.frame_id
        self.data = self.model.createData()
        self.damping = np.broadcast_to(np.asarray(damping, float), (chain.nq,)).copy()
        self.nq = chain.nq
        # The same chain without gravity, its own Data: RNEA there is M a + C v (gravity is the
        # planner's), one Pinocchio call where RNEA less the gravity torque took two.
        self.inertial = self.model.copy()
        self.inertial.gravity = pin.Motion.Zero()
        self.inertial_data = self.inertial.createData()
        self._zero = np.zeros(self.nq)

    def inertia_coriolis_damping_torque(self, q: np.ndarray, v: np.ndarray, a: np.ndarray) -> np.ndarray:
        """M(q) a + C(q, v) v + D v [N m] at angles q [rad], velocities v [rad/s] and
        accelerations a [rad/s^2] (RNEA less the gravity torque; gravity is the planner's)."""
        q, v, a = np.asarray(q, float), np.asarray(v, float), np.asarray(a, float)
        shape = (self.nq,)
        # one cheap check first (a per-point call of offline guidance, and of each rendered
        # frame: on floats, where three NumPy sums cost twice as much); the detailed one names
        # what is wrong
        if not (
            q.shape == v.shape == a.shape == shape
            and all(map(math.isfinite, q.tolist() + v.tolist() + a.tolist()))
        ):
            for name, x in (("q", q), ("v", v), ("a", a)):
                if x.shape != shape or not np.all(np.isfinite(x)):
                    raise ValueError(f"{name} must be {self.nq} finite numbers, got {x!r}")
        tau = pin.rnea(self.inertial, self.inertial_data, q, v, a)  # RNEA without gravity
        return np.asarray(tau) + self.damping * v

    def kinetic_energy(self, q: np.ndarray, v: np.ndarray) -> float:
        """The arm's kinetic energy v^T M(q) v / 2 [J] at angles q [rad] and velocities v
        [rad/s] (M v as RNEA(q, 0, v) without gravity)."""
        q, v = np.asarray(q, float), np.asarray(v, float)
        mv = pin.rnea(self.inertial, self.inertial_data, q, self._zero, v)
        return 0.5 * float(v @ mv)

    def joint_motion_for_hand(
        self,
        q: np.ndarray,
        hand_velocity: np.ndarray | list[float],
        hand_acceleration: np.ndarray | list[float],
        null_velocity: np.ndarray | None = None,
        null_acceleration: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """(v [rad/s], a [rad/s^2]): the least-norm joint motion at q [rad] whose hand moves at
        ``hand_velocity`` [m/s] with ``hand_acceleration`` [m/s^2] (robot frame), plus the null
        space's share of ``null_velocity`` [rad/s] and ``null_acceleration`` [rad/s^2] (None:
        none; motion that leaves the hand where it is, module doc). The hand's acceleration
        bias (J-dot times the joint velocity) is taken at the whole joint velocity."""
        model, data, fid = self.model, self.data, self.frame_id
        q = np.asarray(q, float)
        rows = pin.computeFrameJacobian(model, data, q, fid, _LWA).tolist()[:3]  # places the frame
        lam = PSEUDO_INVERSE_DAMPING
        v = np.array(_pinv_times(rows, _floats(hand_velocity), lam))
        if null_velocity is not None:
            v = v + _null_part(rows, null_velocity, lam)
        pin.forwardKinematics(model, data, q, v, self._zero)
        bias = pin.getFrameClassicalAcceleration(model, data, fid, _LWA).linear  # Jdot v
        rhs = [x - b for x, b in zip(_floats(hand_acceleration), bias.tolist(), strict=True)]
        acc = np.array(_pinv_times(rows, rhs, lam))
        if null_acceleration is not None:
            acc = acc + _null_part(rows, null_acceleration, lam)
        return v, acc

    def feedforward_for_hand(
        self,
        q: np.ndarray,
        hand_velocity: np.ndarray | list[float],
        hand_acceleration: np.ndarray | list[float],
        null_velocity: np.ndarray | None = None,
        null_acceleration: np.ndarray | None = None,
    ) -> np.ndarray:
        """:meth:`inertia_coriolis_damping_torque` [N m] of :meth:`joint_motion_for_hand`: the
        torque that moves the arm at q [rad] with the hand's intended velocity [m/s] and
        acceleration [m/s^2] (and the null space's share of ``null_velocity`` [rad/s] and
        ``null_acceleration`` [rad/s^2], as there)."""
        v, a = self.joint_motion_for_hand(
            q, hand_velocity, hand_acceleration, null_velocity, null_acceleration
        )
        return self.inertia_coriolis_damping_torque(q, v, a)


def _pinv_times(rows: list[list[float]], rhs: list[float], lam: float) -> list[float]:
    """J^+ rhs = J^T (J J^T + lam I)^-1 rhs, J by its three rows (floats) and ``lam`` the
    pseudo-inverse's damping [m^2/rad^2]: the least-norm joint vector whose hand moves by rhs."""
    y0, y1, y2 = damped_gram_solve(rows, rhs, lam)
    return [a * y0 + b * y1 + c * y2 for a, b, c in zip(*rows, strict=True)]


def _null_part(rows: list[list[float]], x: np.ndarray, lam: float) -> np.ndarray:
    """(I - J^+ J) x: the share of the joint vector x that moves no hand, J by its three rows
    (floats) and J^+ the damped pseudo-inverse (damping ``lam`` [m^2/rad^2])."""
    xs = _floats(x)
    moved = _pinv_times(rows, [sum(map(mul, row, xs)) for row in rows], lam)
    return np.array([e - m for e, m in zip(xs, moved, strict=True)])


def _floats(x: np.ndarray | list[float]) -> list[float]:
    """A vector as floats (a list of floats as it is: the rendering session's per-frame call)."""
    if type(x) is list and all(type(e) is float for e in x):
        return x
    return np.asarray(x, float).tolist()  # type: ignore[no-any-return]


def damped_gram_solve(rows: list[list[float]], r: list[float], lam: float) -> list[float]:
    """y with (J J^T + lam I) y = r, for a Jacobian J given by its three rows (floats; any
    units: J^T y is then the damped least-squares J^+ r) by the adjugate of that symmetric 3x3
    matrix (positive definite for lam > 0; a singular one gives inf or nan). On floats: a few
    times quicker than NumPy's inverse at this size."""
    j0, j1, j2 = rows
    if len(j0) == 4:  # an arm's four joints written out: sum()'s own order, 0.0 + each product in turn
        (x0, x1, x2, x3), (y0, y1, y2, y3), (z0, z1, z2, z3) = j0, j1, j2
        a00 = 0.0 + x0 * x0 + x1 * x1 + x2 * x2 + x3 * x3 + lam
        a01 = 0.0 + x0 * y0 + x1 * y1 + x2 * y2 + x3 * y3
        a02 = 0.0 + x0 * z0 + x1 * z1 + x2 * z2 + x3 * z3
        a11 = 0.0 + y0 * y0 + y1 * y1 + y2 * y2 + y3 * y3 + lam
        a12 = 0.0 + y0 * z0 + y1 * z1 + y2 * z2 + y3 * z3
        a22 = 0.0 + z0 * z0 + z1 * z1 + z2 * z2 + z3 * z3 + lam
    else:
        a00 = sum(map(mul, j0, j0)) + lam
        a01 = sum(map(mul, j0, j1))
        a02 = sum(map(mul, j0, j2))
        a11 = sum(map(mul, j1, j1)) + lam
        a12 = sum(map(mul, j1, j2))
        a22 = sum(map(mul, j2, j2)) + lam
    c00 = a11 * a22 - a12 * a12
    c01 = a02 * a12 - a01 * a22
    c02 = a01 * a12 - a02 * a11
    c11 = a00 * a22 - a02 * a02
    c12 = a01 * a02 - a00 * a12
    c22 = a00 * a11 - a01 * a01
    det = a00 * c00 + a01 * c01 + a02 * c02
    r0, r1, r2 = r
    return [
        (c00 * r0 + c01 * r1 + c02 * r2) / det,
        (c01 * r0 + c11 * r1 + c12 * r2) / det,
        (c02 * r0 + c12 * r1 + c22 * r2) / det,
    ]

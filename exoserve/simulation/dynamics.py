r"""The arm's forward dynamics under its muscles (docs/simulation.md).

.. math::

    M(q)\,\ddot q + C(q, \dot q)\,\dot q + G(q) = \tau_m(q, p) - D\,\dot q + J(q)^T F_u

with :math:`\tau_m` the antagonistic joints' torque r (F_b - F_a) at the bundles' actual
pressures p [kPa] (docs/model.md §3), D the viscous joint damping [N m s/rad], J the hand's
translational Jacobian [m/rad] and F_u the force the user applies to the device's hand [N].
Pinocchio's ABA solves it for :math:`\ddot q` (gravity is in the model).

A bundle cannot push: where a joint is driven past the end of its actuation range so far that a
bundle would be shorter than its minimum length, its force is held at zero. Built once per arm:
the reduced Pinocchio model of the arm's chain and one ``Data``.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from exoserve.stiffness.exoskeleton import Arm

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


class ArmDynamics:
    """One arm's forward dynamics; not thread-safe (one ``Data``).

    Args:
        arm: the arm (its chain's Pinocchio model and its joints).
        damping: viscous joint damping D [N m s/rad], the same on each joint.
    """

    def __init__(self, arm: Arm, damping: float) -> None:
        chain = arm.dynamics  # the whole arm (a wearer's full inertia and weight)
        if not chain._identity:
            raise ValueError("the arm's chain must list its joints in the model's order")
        self.arm = arm
        self.model = chain.model
        self.data = self.model.createData()
        self.frame_id = chain.frame_id
        self.damping = float(damping)
        j = arm.joints.stacked()
        self.r, self.qmin, self.qmax, self.cmax = j.r, j.qmin, j.qmax, j.cmax
        self.k0a, self.k1a, self.k0b, self.k1b = j.k0a, j.k1a, j.k0b, j.k1b
        self.h = arm.joints.h
        # both bundles at once, rows (a, b): d = offset + sign r q, e = k0 + k1 p, F = e d^2
        self._offset = np.array([self.cmax - self.r * self.qmax, self.cmax + self.r * self.qmin])
        self._slope = np.array([self.r, -self.r])
        self._k0 = np.array([self.k0a, self.k0b])
        self._k1 = np.array([self.k1a, self.k1b])

    # -- the muscles --------------------------------------------------------------------------
    def lengths_left(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(d_a, d_b) = Cmax - C of each bundle [m], at least 0 (a bundle at its minimum length)."""
        d_a = np.maximum(self.cmax - self.r * (self.qmax - q), 0.0)
        d_b = np.maximum(self.cmax - self.r * (q - self.qmin), 0.0)
        return d_a, d_b

    def muscle_torque_stacked(self, q: np.ndarray, p: np.ndarray) -> np.ndarray:
        """:meth:`muscle_torque` [N m] with p (8,) = (pa, pb) [kPa] (the loop's layout)."""
        d = np.maximum(self._offset + self._slope * q, 0.0)
        f = (self._k0 + self._k1 * p.reshape(2, -1)) * d * d
        return self.r * (f[1] - f[0])

    def muscle_torque(self, q: np.ndarray, pa: np.ndarray, pb: np.ndarray) -> np.ndarray:
        """tau_m = r (F_b - F_a) [N m] at angles q [rad] and pressures pa, pb [kPa]."""
        r = self.r
        d_a = np.maximum(self.cmax - r * (self.qmax - q), 0.0)
        d_b = np.maximum(self.cmax - r * (q - self.qmin), 0.0)
        return r * ((self.k0b + self.k1b * pb) * d_b * d_b - (self.k0a + self.k1a * pa) * d_a * d_a)

    def muscle_energy(self, q: np.ndarray, pa: np.ndarray, pb: np.ndarray) -> float:
        """The muscles' potential [J] at fixed pressures: sum of (k0 + k1 p) d^3 / 3, whose
        negative gradient in q is :meth:`muscle_torque`."""
        d_a, d_b = self.lengths_left(q)
        ea, eb = self.k0a + self.k1a * pa, self.k0b + self.k1b * pb
        return float(np.sum(ea * d_a**3 + eb * d_b**3) / 3.0)

    # -- the chain ----------------------------------------------------------------------------
    def hand(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Hand position X [m] and translational Jacobian J (3, 4) [m/rad] at q [rad]."""
        model, data = self.model, self.data
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacement(model, data, self.frame_id)
        jac = pin.getFrameJacobian(model, data, self.frame_id, _LWA)[:3]
        return data.oMf[self.frame_id].translation.copy(), jac

    def acceleration(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """q'' [rad/s^2] from ABA at q [rad], v [rad/s] under joint torques tau [N m] (gravity
        and the Coriolis terms are the model's)."""
        return np.array(pin.aba(self.model, self.data, q, v, tau))

    def torque(
        self, q: np.ndarray, v: np.ndarray, pa: np.ndarray, pb: np.ndarray, jac: np.ndarray, user: np.ndarray
    ) -> np.ndarray:
        """tau = tau_m(q, p) - D v + J^T F_u [N m]: user force F_u [N] on the device's hand."""
        return self.muscle_torque(q, pa, pb) - self.damping * v + jac.T @ user

    def mechanical_energy(self, q: np.ndarray, v: np.ndarray) -> float:
        """Kinetic plus gravitational potential energy [J] of the arm (Pinocchio's)."""
        kinetic = pin.computeKineticEnergy(self.model, self.data, q, v)
        potential = pin.computePotentialEnergy(self.model, self.data, q)
        return float(kinetic + potential)
